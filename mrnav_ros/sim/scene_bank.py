"""Where the batched world's scenes come from, and the bank it resets them from.

:class:`SceneSource` says where: a **pool** of random scenes generated once (cached on disk
under :func:`pool_cache_dir`, optionally multiplied by the 8 symmetries of the square arena),
**fresh** random scenes at every reset (about 50 ms of generation each: diverse but slow), or an
explicit **list** of scenarios (evaluation suites, named scenes). :class:`SceneBank` holds the
scenes in the form the world reads at every reset: the packed obstacle table of the compiled
kernels (:class:`~mrnav_ros.sim.packed_scenes.PackedScenes`) and the starts, goals and fixed
headings as float32 arrays.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core import clearance, collision, formations, geometry, random_scenes, suites
from mrnav_ros.core import metrics as core_metrics
from mrnav_ros.core import scenarios as core_scenarios
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.sim.packed_scenes import PackedScenes, empty_table, pack_scenes

__all__ = [
    "FRESH_SEED_LOW",
    "POOL_SEED_BASE",
    "SceneBank",
    "SceneSampler",
    "SceneSource",
    "bank_from_scenarios",
    "build_pool",
    "empty_bank",
    "obstacle_table",
    "pool_cache_dir",
]

POOL_SEED_BASE = 2_000_000
"""Pool scene j of pool seed s is ``random_scenario(POOL_SEED_BASE + s * size + j)``.

Far from the ``random100`` evaluation seeds (10000..10099), so training never sees them."""

FRESH_SEED_LOW = 1 << 31
"""Fresh scenes draw their seeds from ``[2^31, 2^62)``: never an evaluation seed."""

_LOG = logging.getLogger(__name__)
_CACHE_VERSION = 2
_SOURCE_KINDS = ("pool", "random", "list")
# The modules whose code decides what random_scenario generates (the pool cache key hashes them).
_GENERATOR_MODULES = (random_scenes, core_scenarios, clearance, formations, geometry, collision,
                      core_metrics)


def pool_cache_dir() -> Path:
    """Directory of cached scene pools: ``$MRNAV_ROS_CACHE/scene_pools`` or ``~/.cache/...``."""
    root = os.environ.get("MRNAV_ROS_CACHE")
    if root:
        return Path(root) / "scene_pools"
    home = os.environ.get("HOME")
    base = Path(home) / ".cache" if home else Path(tempfile.gettempdir())
    return base / "mrnav_ros" / "scene_pools"


@dataclasses.dataclass(frozen=True)
class SceneSource:
    """Where the scenes of resets come from (build with the class methods).

    - :meth:`pool`: ``size`` random scenes generated once from :class:`RandomSceneParams`
      (cached under :func:`pool_cache_dir`), drawn uniformly at every reset; with
      ``symmetries`` each scene also appears rotated by 90/180/270 deg and mirrored (the
      square arena's 8 symmetries keep every scene valid), 8x the variety for free.
    - :meth:`random`: a newly generated random scene at every reset (~50 ms each).
    - :meth:`from_scenarios`: a fixed list, in ``order`` ``"cycle"`` (each reset takes the
      next one; deterministic evaluation) or ``"random"``.

    ``replay_failed`` (pool and ``random``-order list only; 0 = off, uniform draws) is the
    failure replay of training: that share of resets draws, uniformly, among the bank scenes
    whose latest full-distance episode failed (a timeout or a collision), the rest uniformly
    from the whole bank. A scene leaves the replay set when an episode in it succeeds. It
    spends the rollout on the scenes the policy still fails (a simple form of prioritized
    level replay, Jiang et al. 2021), where the random distribution holds few dead ends.
    """

    kind: str = "pool"
    """``pool``, ``random`` or ``list``."""
    params: RandomSceneParams | None = None
    """Random scene distribution (``pool``/``random``); None = ``config/random_scenes.yaml``."""
    scenarios: tuple[Scenario, ...] = ()
    """The scenes of a ``list`` source."""
    size: int = 1024
    """Number of generated scenes of a ``pool`` (before symmetries)."""
    seed: int = 0
    """Pool seed: which block of generator seeds the pool uses (see POOL_SEED_BASE)."""
    symmetries: bool = True
    """Pool only: add the 8 symmetries of the square arena."""
    order: str = "cycle"
    """List only: ``cycle`` or ``random``."""
    cache: bool = True
    """Pool only: read and write the on-disk cache."""
    replay_failed: float = 0.0
    """Share of resets drawn from the scenes whose latest episode failed (class docstring)."""

    def __post_init__(self) -> None:
        """Reject unknown kinds and inconsistent fields."""
        if self.kind not in _SOURCE_KINDS:
            raise ConfigError(f"scene source: kind must be one of {list(_SOURCE_KINDS)}, "
                              f"got {self.kind!r}")
        if self.kind == "list" and not self.scenarios:
            raise ConfigError("scene source: a 'list' source needs at least one scenario")
        if self.kind == "pool" and (isinstance(self.size, bool) or int(self.size) < 1):
            raise ConfigError(f"scene source: pool size must be >= 1, got {self.size!r}")
        if self.order not in ("cycle", "random"):
            raise ConfigError(f"scene source: order must be 'cycle' or 'random', "
                              f"got {self.order!r}")
        replay = self.replay_failed
        if isinstance(replay, bool) or not isinstance(replay, (int, float, np.floating)) \
                or not 0.0 <= replay < 1.0:
            raise ConfigError(f"scene source: replay_failed must be a number in [0, 1), "
                              f"got {replay!r}")
        if replay and not (self.kind == "pool"
                           or (self.kind == "list" and self.order == "random")):
            raise ConfigError("scene source: replay_failed needs a pool or a random-order list "
                              f"(kind {self.kind!r}, order {self.order!r})")
        object.__setattr__(self, "replay_failed", float(replay))
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        for i, s in enumerate(self.scenarios):
            if not isinstance(s, Scenario):
                raise ConfigError(f"scene source: scenarios[{i}] is a {type(s).__name__}, "
                                  "not a Scenario")

    @classmethod
    def pool(cls, size: int = 1024, params: RandomSceneParams | None = None, seed: int = 0,
             symmetries: bool = True, cache: bool = True,
             replay_failed: float = 0.0) -> "SceneSource":
        """A pool of ``size`` random scenes (see the class docstring)."""
        return cls(kind="pool", params=params, size=int(size), seed=int(seed),
                   symmetries=symmetries, cache=cache, replay_failed=replay_failed)

    @classmethod
    def random(cls, params: RandomSceneParams | None = None) -> "SceneSource":
        """A fresh random scene at every reset."""
        return cls(kind="random", params=params)

    @classmethod
    def from_scenarios(cls, scenarios: Sequence[Scenario],
                       order: str = "cycle") -> "SceneSource":
        """A fixed list of scenarios."""
        return cls(kind="list", scenarios=tuple(scenarios), order=order)

    @classmethod
    def suite(cls, name: str, spec: TeamSpec, order: str = "cycle") -> "SceneSource":
        """The scenes of ``core.suites.evaluation_suite(name)`` as a list source."""
        return cls.from_scenarios(suites.evaluation_suite(name, spec), order=order)

    @classmethod
    def named(cls, names: Sequence[str], spec: TeamSpec, order: str = "cycle") -> "SceneSource":
        """Named scenes (``config/scenarios/<name>.yaml``) or scenario file paths."""
        return cls.from_scenarios([core_scenarios.load_scenario(n, spec) for n in names],
                                  order=order)

    @classmethod
    def from_config(cls, world: dict[str, Any], spec: TeamSpec,
                    source: str = "<config>") -> "SceneSource":
        """Build from the ``scenes`` entry of ``config/sim.yaml``'s ``world`` section.

        ``scenes`` is ``pool``, ``random``, ``suite:<name>`` or ``named:<a>,<b>,...``;
        ``pool_size``, ``pool_seed``, ``symmetries``, ``order`` and ``replay_failed`` refine it.
        """
        scenes = str(world.get("scenes", "pool"))
        order = str(world.get("order", "cycle"))
        if scenes == "pool":
            src = cls.pool(size=int(world.get("pool_size", 1024)),
                           seed=int(world.get("pool_seed", 0)),
                           symmetries=bool(world.get("symmetries", True)))
        elif scenes == "random":
            src = cls.random()
        elif scenes.startswith("suite:"):
            src = cls.suite(scenes[len("suite:"):], spec, order=order)
        elif scenes.startswith("named:"):
            names = [n.strip() for n in scenes[len("named:"):].split(",") if n.strip()]
            src = cls.named(names, spec, order=order)
        else:
            raise ConfigError(f"{source}: field 'scenes': expected pool, random, suite:<name> "
                              f"or named:<a>,<b>, got {scenes!r}")
        if "replay_failed" not in world:
            return src
        try:  # the source's own checks: a number in [0, 1), a pool or a random-order list
            return dataclasses.replace(src, replay_failed=world["replay_failed"])
        except ConfigError as exc:
            raise ConfigError(f"{source}: field 'replay_failed': {exc}") from None


def obstacle_table(scenes: Sequence[Scenario], spec: TeamSpec) -> PackedScenes:
    """Pack the obstacles (and arena walls) of scenarios via ``core.geometry.ObstacleSet``."""
    sets = [ObstacleSet.from_polygons(s.obstacles, spec, where=s.source) for s in scenes]
    return pack_scenes([(o.segments, o.seg_poly) for o in sets])


def _symmetry_points(xy: np.ndarray, k: int, size: float) -> np.ndarray:
    """Apply symmetry k (0-3: rotation by k*90 deg about the centre; 4-7: then mirror x)."""
    x = xy[..., 0]
    y = xy[..., 1]
    r = k % 4
    if r == 0:
        nx, ny = x, y
    elif r == 1:
        nx, ny = size - y, x
    elif r == 2:
        nx, ny = size - x, size - y
    else:
        nx, ny = y, size - x
    if k >= 4:
        nx = size - nx
    return np.stack([nx, ny], axis=-1).astype(xy.dtype)


def _symmetry_headings(h: np.ndarray, k: int) -> np.ndarray:
    """Headings under symmetry k (rotation adds k*90 deg; the mirror maps theta to pi - theta)."""
    out = h + (k % 4) * (math.pi / 2)
    if k >= 4:
        out = math.pi - out
    return np.arctan2(np.sin(out), np.cos(out)).astype(h.dtype)


@dataclasses.dataclass
class SceneBank:
    """The scenes the world can reset to, in kernel form, plus what rebuilds a Scenario."""

    table: PackedScenes
    starts: np.ndarray  # (S, N, 2) float32
    goal: np.ndarray  # (S, 2) float32
    headings: np.ndarray  # (S, N) float32, NaN = random at reset
    base: list[Scenario]  # scenarios before symmetries
    n_sym: int  # 1 or 8; scene j is base[j // n_sym] under symmetry j % n_sym

    @property
    def n_scenes(self) -> int:
        """Number of scenes S."""
        return self.table.n_scenes

    def scenario(self, j: int, size: float) -> Scenario:
        """The Scenario of scene j (symmetry applied)."""
        s = self.base[j // self.n_sym]
        k = j % self.n_sym
        if k == 0:
            return s
        heads = None if s.headings is None else _symmetry_headings(s.headings, k)
        return Scenario(name=f"{s.name}~sym{k}", source=f"{s.source} (symmetry {k})",
                        obstacles=tuple(_symmetry_points(p, k, size) for p in s.obstacles),
                        starts=_symmetry_points(s.starts, k, size),
                        goal=_symmetry_points(s.goal, k, size), headings=heads)

    def assign(self, slot: int, scenario: Scenario, spec: TeamSpec) -> None:
        """Overwrite scene ``slot`` with ``scenario`` (a bank without symmetries; fresh scenes).

        The packed table is widened first when the scenario does not fit it.
        """
        packed = obstacle_table([scenario], spec)
        table = self.table
        if (packed.segments.shape[1] > table.segments.shape[1]
                or packed.groups.shape[1] > table.groups.shape[1]):
            self.table = table.widened(packed.segments.shape[1], packed.groups.shape[1])
        self.table.assign(slot, packed)
        self.starts[slot] = scenario.starts
        self.goal[slot] = scenario.goal
        self.headings[slot] = np.nan if scenario.headings is None else scenario.headings
        self.base[slot] = scenario


def bank_from_scenarios(scenes: Sequence[Scenario], spec: TeamSpec,
                         table: PackedScenes | None = None) -> SceneBank:
    """A bank holding ``scenes`` in order (no symmetries)."""
    n = spec.n_robots
    for s in scenes:
        if s.n_robots != n:
            raise ConfigError(f"{s.source}: scenario has {s.n_robots} robots, the team has {n}")
    heads = np.full((len(scenes), n), np.nan, np.float32)
    for j, s in enumerate(scenes):
        if s.headings is not None:
            heads[j] = s.headings
    return SceneBank(
        table=obstacle_table(scenes, spec) if table is None else table,
        starts=np.stack([s.starts for s in scenes]).astype(np.float32),
        goal=np.stack([s.goal for s in scenes]).astype(np.float32),
        headings=heads, base=list(scenes), n_sym=1)



def empty_bank(n_slots: int, n_robots: int, params: RandomSceneParams) -> SceneBank:
    """A bank of ``n_slots`` empty scenes, sized for ``params``, to :meth:`SceneBank.assign`."""
    return SceneBank(
        table=empty_table(n_slots, 4 + 12 * params.n_obstacles_max, 4 + params.n_obstacles_max),
        starts=np.zeros((n_slots, n_robots, 2), np.float32),
        goal=np.zeros((n_slots, 2), np.float32),
        headings=np.full((n_slots, n_robots), np.nan, np.float32),
        base=[None] * n_slots, n_sym=1)  # type: ignore[list-item]

def _with_symmetries(bank: SceneBank, size: float) -> SceneBank:
    """The bank with each scene followed by its 7 other symmetric versions."""
    t = bank.table
    m = t.n_scenes
    segs, circles, starts, goal, heads = [], [], [], [], []
    for k in range(8):
        sg = t.segments.copy()
        sg[..., 0:2] = _symmetry_points(t.segments[..., 0:2], k, size)
        sg[..., 2:4] = _symmetry_points(t.segments[..., 2:4], k, size)
        segs.append(sg)
        gc = t.group_circle.copy()
        gc[..., 0:2] = _symmetry_points(t.group_circle[..., 0:2], k, size)
        circles.append(gc)
        starts.append(_symmetry_points(bank.starts, k, size))
        goal.append(_symmetry_points(bank.goal, k, size))
        heads.append(_symmetry_headings(bank.headings, k))  # NaN stays NaN

    def interleave(parts: list[np.ndarray]) -> np.ndarray:
        return np.ascontiguousarray(np.stack(parts, axis=1).reshape(m * 8, *parts[0].shape[1:]))

    def repeat(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.repeat(a, 8, axis=0))

    # A mirror reverses every polygon's orientation (its sign in group_poly).
    polys = [t.group_poly if k < 4 else -t.group_poly for k in range(8)]
    table = PackedScenes(segments=interleave(segs), n_segments=repeat(t.n_segments),
                         groups=repeat(t.groups), group_circle=interleave(circles),
                         group_poly=interleave(polys), n_groups=repeat(t.n_groups))
    return SceneBank(table=table, starts=interleave(starts), goal=interleave(goal),
                      headings=interleave(heads), base=bank.base, n_sym=8)


def _pool_key(spec: TeamSpec, params: RandomSceneParams, first: int, size: int) -> str:
    """Cache key: spec, params, seeds and the source code of the generator and its geometry."""
    code = hashlib.sha256("".join(inspect.getsource(m) for m in _GENERATOR_MODULES).encode())
    code = code.hexdigest()
    blob = json.dumps({"v": _CACHE_VERSION, "spec": spec.to_dict(),
                       "params": dataclasses.asdict(params), "first": first, "size": size,
                       "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _save_pool(path: Path, scenes: Sequence[Scenario], bank: SceneBank) -> None:
    """Write a pool (scenario geometry and packed table) atomically as .npz."""
    verts = [p for s in scenes for p in s.obstacles]
    counts = np.array([len(s.obstacles) for s in scenes], np.int64)
    sizes = np.array([len(p) for p in verts], np.int64)
    t = bank.table
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz", delete=False) as fh:
        np.savez(fh, names=np.array([s.name for s in scenes]),
                 sources=np.array([s.source for s in scenes]),
                 starts=np.stack([s.starts for s in scenes]),
                 goal=np.stack([s.goal for s in scenes]),
                 vertices=np.concatenate(verts) if verts else np.zeros((0, 2)),
                 poly_sizes=sizes, poly_counts=counts,
                 **{f.name: getattr(t, f.name) for f in dataclasses.fields(t)})
    os.chmod(fh.name, 0o644)
    os.replace(fh.name, path)


def _load_pool(path: Path, spec: TeamSpec) -> tuple[list[Scenario], PackedScenes]:
    """Read a pool written by :func:`_save_pool`."""
    with np.load(path) as z:
        table = PackedScenes(**{f.name: z[f.name] for f in dataclasses.fields(PackedScenes)})
        verts = z["vertices"]
        sizes = z["poly_sizes"]
        counts = z["poly_counts"]
        polys = np.split(verts, np.cumsum(sizes)[:-1]) if len(sizes) else []
        cuts = np.cumsum(counts)[:-1]
        per_scene = np.split(np.arange(len(polys)), cuts)
        scenes = [Scenario(name=str(z["names"][j]), source=str(z["sources"][j]),
                           obstacles=tuple(polys[i] for i in per_scene[j]),
                           starts=z["starts"][j], goal=z["goal"][j])
                  for j in range(len(counts))]
    return scenes, table


def build_pool(src: SceneSource, spec: TeamSpec) -> SceneBank:
    """Generate (or load from the cache) the scenes of a pool source."""
    params = RandomSceneParams.load() if src.params is None else src.params
    first = POOL_SEED_BASE + src.seed * src.size
    path = pool_cache_dir() / f"pool_{_pool_key(spec, params, first, src.size)}.npz"
    scenes = None
    if src.cache and path.is_file():
        try:
            scenes, table = _load_pool(path, spec)
            bank = bank_from_scenarios(scenes, spec, table=table)
        except (OSError, ValueError, KeyError):
            scenes = None  # a corrupt or stale cache file: regenerate
    if scenes is None:
        _LOG.info("generating a pool of %d random scenes (about 50 ms each; cached as %s)",
                  src.size, path if src.cache else "nothing")
        scenes = [random_scenario(first + j, spec, params) for j in range(src.size)]
        bank = bank_from_scenarios(scenes, spec)
        if src.cache:
            try:
                _save_pool(path, scenes, bank)
            except OSError:
                pass  # a read-only home: work without the cache
    return _with_symmetries(bank, spec.arena_size) if src.symmetries else bank


class SceneSampler:
    """The bank of a :class:`SceneSource` and which of its scenes each reset environment gets."""

    def __init__(self, source: SceneSource, spec: TeamSpec, n_envs: int) -> None:
        """Build (or load) the bank: a pool, a list, or one slot per environment for fresh."""
        self.source = source
        self.spec = spec
        self.cursor = 0
        """Next scene of a ``cycle`` list."""
        self.params: RandomSceneParams | None = None
        if source.kind == "random":
            self.params = RandomSceneParams.load() if source.params is None else source.params
            # One table slot per environment, rewritten at its reset.
            self.bank = empty_bank(n_envs, spec.n_robots, self.params)
        elif source.kind == "pool":
            self.bank = build_pool(source, spec)
        else:
            self.bank = bank_from_scenarios(source.scenarios, spec)
        self.failed = np.zeros(self.bank.n_scenes if source.kind != "random" else 0, bool)
        """Failure replay: the bank scenes whose latest full-distance episode failed."""

    def record(self, scenes: np.ndarray, succeeded: np.ndarray) -> None:
        """Failure replay: the outcome of full-distance episodes that ended in ``scenes``.

        Nothing is kept without ``replay_failed``, so the draws stay those of a plain source.
        """
        if not self.source.replay_failed:
            return
        self.failed[np.asarray(scenes, dtype=np.int64)] = ~np.asarray(succeeded, dtype=bool)

    def draw(self, idx: np.ndarray, scene_index: np.ndarray | None,
             rng: np.random.Generator) -> np.ndarray:
        """The bank scene of each environment ``idx`` (increasing) at its reset.

        ``scene_index`` names them (pool and list sources only); otherwise the source decides:
        uniform draws from ``rng`` (pool, ``random``-order list), the next ones of a ``cycle``
        list, or, for fresh scenes, a new random scene (seeded from ``rng``) written into the
        environment's own slot.
        """
        bank = self.bank
        if scene_index is not None:
            if self.source.kind == "random":
                raise ValueError("reset_envs: scene_index needs a pool or list source")
            scene_index = np.asarray(scene_index, dtype=np.int64).reshape(-1)
            if scene_index.shape != idx.shape:
                raise ValueError(f"reset_envs: scene_index must have one entry per reset "
                                 f"environment ({len(idx)}), got {scene_index.shape}")
            if np.any((scene_index < 0) | (scene_index >= bank.n_scenes)):
                raise ValueError(f"reset_envs: scene_index out of range [0, {bank.n_scenes})")
            return scene_index
        kind = self.source.kind
        if kind == "pool" or (kind == "list" and self.source.order == "random"):
            drawn = rng.integers(0, bank.n_scenes, len(idx))
            if self.source.replay_failed:
                failed = np.flatnonzero(self.failed)
                replay = rng.random(len(idx)) < self.source.replay_failed
                if len(failed) and replay.any():
                    drawn[replay] = failed[rng.integers(0, len(failed), int(replay.sum()))]
            return drawn
        if kind == "list":
            drawn = (self.cursor + np.arange(len(idx))) % bank.n_scenes
            self.cursor = (self.cursor + len(idx)) % bank.n_scenes
            return drawn
        assert self.params is not None
        for b in idx:
            seed = int(rng.integers(FRESH_SEED_LOW, 1 << 62))
            bank.assign(int(b), random_scenario(seed, self.spec, self.params), self.spec)
        return idx
