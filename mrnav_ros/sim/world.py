"""The batched world: B environments x N holonomic robots stepped together.

One step of every environment, in this order (all arrays carry a leading ``B``):

1. ``a`` (body frame) -> ``core.observation.clip_action`` -> ``body_to_world`` = the command
   ``v_{t+1}`` (world frame; what ``o_v`` reports and the smoothness term compares).
2. ``p_{t+1} = p_t + dt * (v_{t+1} + action noise)``.
3. Swept collisions along the motion (``kernels.swept_clearance`` against obstacles and walls,
   ``kernels.swept_pair_distance`` between robots): a robot cannot tunnel through a thin wall.
4. ``core.reward.team_reward`` on ``(p_t, p_{t+1}, v_t, v_{t+1}, goal, collided)``.
5. ``core.metrics.episode_status`` with ``t+1`` and the horizon (collision > success >
   timeout); episode statistics accumulate (return, ``core.metrics.connectivity_violation``).
6. The sector lidar at ``p_{t+1}`` (``kernels.sector_lidar``: obstacles, walls and teammates),
   sensor noise, then ``core.observation.observe_team``, then the observation latency FIFO.
7. Finished environments reset on their own (new scene, random headings) and their slot of
   ``obs`` holds the first observation of the new episode; ``terminal_obs`` and
   ``terminal_positions`` keep the last observation and positions of the finished episode.

With ``auto_reset=False`` step 7 is skipped: a finished environment is **frozen** at its
terminal state until :meth:`BatchedWorld.reset_envs` (or :meth:`~BatchedWorld.reset`) revives
it. While frozen, its actions are ignored and its state (positions, velocities, ``t``,
episode statistics) does not change; every step reports ``frozen`` and ``done`` true, the
final ``status`` (and ``truncated``) of its episode again, reward and every reward term 0,
``collided`` false, the same ``obs`` as on its last step, and no episode statistics (NaN / 0:
each episode is reported once, on the step it ends, and :meth:`StepOut.records` lists it once).
``horizon=None`` means no timeout (an episode ends only on success or collision), e.g. for the
ROS sim node, which steps one never-ending episode.

Goal curriculum (:attr:`BatchedWorld.goal_fraction`, training only; 1.0 by default and in
evaluation): with ``f < 1`` every reset pulls the scene's goal towards the start centroid
``c_0``, to ``c_0 + f' (g - c_0)`` for the ``f'`` of the grid ``0.05, 0.10, ..., 1`` nearest to
``f`` whose point keeps :data:`PULLED_GOAL_CLEARANCE` from every obstacle and wall (room for the
team around it); the scene's own goal (``f' = 1``) is the fallback. The trainer raises ``f``
to 1 over the first part of its budget (``PPOConfig.goal_curriculum``): a random policy
reaches a goal 1-2 m away often enough to learn that reaching pays, long before it could cross
a cluttered arena.

Observation, reward, termination and metrics are the core's functions, called on the batch;
the compiled kernels do only geometry, and ``test/test_sim_kernels.py`` holds them to the
float64 reference ``core.geometry`` within 1e-5 m. There is no second definition in this
module. The optional ``backend="fused"`` is the one exception, for speed at small B (the ROS
sim node steps B = 1, where numpy's per-call overhead of the core functions costs ~0.4 ms per
step): ``kernels._fused_env`` performs steps 1-6 in one compiled call, transcribing
``clip_action``, ``body_to_world``, ``team_reward``, ``episode_status`` and ``observe_team``
operation by operation in the same float32 arithmetic. It is not a second definition to
maintain freely: ``test/test_world.py`` checks every step of it against the core functions and
requires bit-identical positions, observations and statuses between the two backends (rewards
agree within 1e-5: numpy's float32 ``arccos`` is not correctly rounded, numba's is), so any
change to a core definition fails the tests until the transcription follows. Resets always use
the core functions.

Speed (``mrnav-bench-sim``, random100 obstacles, lidar on, CPU time per step on this 2-core
machine): B = 512 costs about 3.3 ms (core) / 2.6 ms (fused), i.e. 155k / 195k team-steps per
CPU-second; B = 1 costs about 300 us (core: numpy's per-call overhead) / 22 us (fused).

Episode horizon: 256 steps = 128 s by default. The straight-line lower bound across the arena
is 10*sqrt(2) m / 0.7 m/s = 20 s = 40 steps; detours around clutter and a team that keeps
formation take several times that, and an episode cut too short teaches the value function
that timeouts are normal. The paper's T = 128 is the PPO rollout length per worker, not an
episode length (see ``config/train.yaml``).

Scenes (:class:`SceneSource`): a **pool** of random scenes generated once (cached on disk,
optionally multiplied by the 8 symmetries of the square arena), **fresh** random scenes at
every reset (about 50 ms of generation each: diverse but slow), or an explicit **list** of
scenarios (evaluation suites, named scenes). Headings are drawn uniformly in [-pi, pi) at
every reset unless the scenario fixes them: the policy must not depend on the world frame.
"""

from __future__ import annotations

import dataclasses
import functools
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
from mrnav_ros.core import scenarios as core_scenarios
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.metrics import (
    EpisodeRecord,
    EpisodeStatus,
    connectivity_violation,
    episode_connectivity,
    episode_efficiency,
    episode_status,
)
from mrnav_ros.core.observation import body_to_world, clip_action, observe_team
from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.reward import (
    SPEED_EPS,
    RewardTerms,
    goal_distance,
    team_reward,
    with_progress,
)
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.sim import kernels
from mrnav_ros.sim.geodesic import PROGRESS_KINDS, GeodesicFields
from mrnav_ros.sim.kernels import PackedScenes
from mrnav_ros.sim.noise import SimNoise, load_sim_config

__all__ = [
    "BatchedWorld",
    "DEFAULT_HORIZON",
    "POOL_SEED_BASE",
    "SceneSource",
    "StepOut",
    "pool_cache_dir",
]

DEFAULT_HORIZON = 256
"""Episode length limit [steps] (128 s at dt = 0.5 s); see the module docstring."""

PULLED_GOAL_CLEARANCE = 1.0
"""[m] clearance a pulled goal (goal curriculum) keeps from obstacles and walls: room for the
team's discs (R = 0.5) in a line or a tight triangle around it."""
GOAL_FRACTIONS = np.arange(1, 21, dtype=np.float32) / 20
"""The goal curriculum's grid of fractions (0.05 ... 1), tried nearest to the target first."""

POOL_SEED_BASE = 2_000_000
"""Pool scene j of pool seed s is ``random_scenario(POOL_SEED_BASE + s * size + j)``.

Far from the ``random100`` evaluation seeds (10000..10099), so training never sees them."""

FRESH_SEED_LOW = 1 << 31
"""Fresh scenes draw their seeds from ``[2^31, 2^62)``: never an evaluation seed."""

_LOG = logging.getLogger(__name__)
_CACHE_VERSION = 2
_RUNNING = int(EpisodeStatus.RUNNING)
_TIMEOUT = int(EpisodeStatus.TIMEOUT)
_SOURCE_KINDS = ("pool", "random", "list")
_TERM_NAMES = RewardTerms._fields
_NO_HORIZON = int(np.iinfo(np.int32).max)  # t (int32) never reaches it: no timeout
# The modules whose code decides what random_scenario generates (the pool cache key hashes them).
_GENERATOR_MODULES = (random_scenes, core_scenarios, clearance, formations, geometry, collision)


def pool_cache_dir() -> Path:
    """Directory of cached scene pools: ``$MRNAV_ROS_CACHE/scene_pools`` or ``~/.cache/...``."""
    root = os.environ.get("MRNAV_ROS_CACHE")
    if root:
        return Path(root) / "scene_pools"
    home = os.environ.get("HOME")
    base = Path(home) / ".cache" if home else Path(tempfile.gettempdir())
    return base / "mrnav_ros" / "scene_pools"


# --------------------------------------------------------------------------- scene sources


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
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        for i, s in enumerate(self.scenarios):
            if not isinstance(s, Scenario):
                raise ConfigError(f"scene source: scenarios[{i}] is a {type(s).__name__}, "
                                  "not a Scenario")

    @classmethod
    def pool(cls, size: int = 1024, params: RandomSceneParams | None = None, seed: int = 0,
             symmetries: bool = True, cache: bool = True) -> "SceneSource":
        """A pool of ``size`` random scenes (see the class docstring)."""
        return cls(kind="pool", params=params, size=int(size), seed=int(seed),
                   symmetries=symmetries, cache=cache)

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
        ``pool_size``, ``pool_seed``, ``symmetries`` and ``order`` refine it.
        """
        scenes = str(world.get("scenes", "pool"))
        order = str(world.get("order", "cycle"))
        if scenes == "pool":
            return cls.pool(size=int(world.get("pool_size", 1024)),
                            seed=int(world.get("pool_seed", 0)),
                            symmetries=bool(world.get("symmetries", True)))
        if scenes == "random":
            return cls.random()
        if scenes.startswith("suite:"):
            return cls.suite(scenes[len("suite:"):], spec, order=order)
        if scenes.startswith("named:"):
            names = [n.strip() for n in scenes[len("named:"):].split(",") if n.strip()]
            return cls.named(names, spec, order=order)
        raise ConfigError(f"{source}: field 'scenes': expected pool, random, suite:<name> or "
                          f"named:<a>,<b>, got {scenes!r}")


def _obstacle_table(scenes: Sequence[Scenario], spec: TeamSpec) -> PackedScenes:
    """Pack the obstacles (and arena walls) of scenarios via ``core.geometry.ObstacleSet``."""
    sets = [ObstacleSet.from_polygons(s.obstacles, spec, where=s.source) for s in scenes]
    return kernels.pack_scenes([(o.segments, o.seg_poly) for o in sets])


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
class _SceneBank:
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


def _bank_from_scenarios(scenes: Sequence[Scenario], spec: TeamSpec,
                         table: PackedScenes | None = None) -> _SceneBank:
    """A bank holding ``scenes`` in order (no symmetries)."""
    n = spec.n_robots
    for s in scenes:
        if s.n_robots != n:
            raise ConfigError(f"{s.source}: scenario has {s.n_robots} robots, the team has {n}")
    heads = np.full((len(scenes), n), np.nan, np.float32)
    for j, s in enumerate(scenes):
        if s.headings is not None:
            heads[j] = s.headings
    return _SceneBank(
        table=_obstacle_table(scenes, spec) if table is None else table,
        starts=np.stack([s.starts for s in scenes]).astype(np.float32),
        goal=np.stack([s.goal for s in scenes]).astype(np.float32),
        headings=heads, base=list(scenes), n_sym=1)


def _with_symmetries(bank: _SceneBank, size: float) -> _SceneBank:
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
    return _SceneBank(table=table, starts=interleave(starts), goal=interleave(goal),
                      headings=interleave(heads), base=bank.base, n_sym=8)


def _pool_key(spec: TeamSpec, params: RandomSceneParams, first: int, size: int) -> str:
    """Cache key: spec, params, seeds and the source code of the generator and its geometry."""
    code = hashlib.sha256("".join(inspect.getsource(m) for m in _GENERATOR_MODULES).encode())
    code = code.hexdigest()
    blob = json.dumps({"v": _CACHE_VERSION, "spec": spec.to_dict(),
                       "params": dataclasses.asdict(params), "first": first, "size": size,
                       "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _save_pool(path: Path, scenes: Sequence[Scenario], bank: _SceneBank) -> None:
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


def _build_pool(src: SceneSource, spec: TeamSpec) -> _SceneBank:
    """Generate (or load from the cache) the scenes of a pool source."""
    params = RandomSceneParams.load() if src.params is None else src.params
    first = POOL_SEED_BASE + src.seed * src.size
    path = pool_cache_dir() / f"pool_{_pool_key(spec, params, first, src.size)}.npz"
    scenes = None
    if src.cache and path.is_file():
        try:
            scenes, table = _load_pool(path, spec)
            bank = _bank_from_scenarios(scenes, spec, table=table)
        except (OSError, ValueError, KeyError):
            scenes = None  # a corrupt or stale cache file: regenerate
    if scenes is None:
        _LOG.info("generating a pool of %d random scenes (about 50 ms each; cached as %s)",
                  src.size, path if src.cache else "nothing")
        scenes = [random_scenario(first + j, spec, params) for j in range(src.size)]
        bank = _bank_from_scenarios(scenes, spec)
        if src.cache:
            try:
                _save_pool(path, scenes, bank)
            except OSError:
                pass  # a read-only home: work without the cache
    return _with_symmetries(bank, spec.arena_size) if src.symmetries else bank


# --------------------------------------------------------------------------- step output


@dataclasses.dataclass
class StepOut:
    """Everything one :meth:`BatchedWorld.step` returns, arrays with leading dimension B.

    Episode statistics (``episode_*``, ``violation_sum``, ``start_centroid_dist``,
    ``connectivity``, ``efficiency``) are set for the environments whose episode ended on this
    step (``done`` and not ``frozen``) and NaN / 0 elsewhere.
    """

    obs: np.ndarray
    """``(B, N, obs_dim)`` float32, after the automatic reset of finished environments (with
    ``auto_reset=False``: the finished environment's last observation)."""
    reward: np.ndarray
    """``(B,)`` float32 team reward (``terms['total']``)."""
    terms: dict[str, np.ndarray]
    """``RewardTerms`` fields, each ``(B,)`` float32."""
    status: np.ndarray
    """``(B,)`` int8 :class:`EpisodeStatus` of the step."""
    done: np.ndarray
    """``(B,)`` bool, ``status != RUNNING`` (also true on every step of a frozen environment)."""
    truncated: np.ndarray
    """``(B,)`` bool, ``status == TIMEOUT``."""
    terminal_obs: np.ndarray
    """``(B, N, obs_dim)``: the last observation of the finished episode; equals ``obs`` where
    not done (it is the same array object when no environment finished, and always with
    ``auto_reset=False``)."""
    terminal_positions: np.ndarray
    """``(B, N, 2)`` float32 positions at the end of the step, before any automatic reset (a
    copy): the final positions of a finished episode; equal to :attr:`BatchedWorld.positions`
    where not done."""
    frozen: np.ndarray
    """``(B,)`` bool, the environment had finished on an earlier step and waits for
    :meth:`BatchedWorld.reset_envs` (``auto_reset=False`` only; see the module docstring):
    nothing moved, reward 0, ``status`` repeats the episode's final one, no statistics."""
    collided: np.ndarray
    """``(B,)`` bool, the step had a collision (robot-obstacle, robot-wall or robot-robot)."""
    episode_return: np.ndarray
    """``(B,)`` float64 undiscounted team return of the finished episode."""
    episode_length: np.ndarray
    """``(B,)`` int32 steps T' of the finished episode (0 where not done)."""
    violation_sum: np.ndarray
    """``(B,)`` float64 ``sum_t c_t`` of the finished episode (core.metrics)."""
    start_centroid_dist: np.ndarray
    """``(B,)`` float64 ``|c_0 - g|`` of the finished episode."""
    connectivity: np.ndarray
    """``(B,)`` float64 ``core.metrics.episode_connectivity`` of the finished episode."""
    efficiency: np.ndarray
    """``(B,)`` float64 ``core.metrics.episode_efficiency`` (meaningful for successes)."""

    def records(self) -> list[tuple[int, EpisodeRecord]]:
        """``(env index, core.metrics.EpisodeRecord)`` for every episode that ended on this step.

        Frozen environments (``auto_reset=False``) are not listed again.
        """
        return [(int(b), EpisodeRecord(EpisodeStatus(int(self.status[b])),
                                       int(self.episode_length[b]),
                                       float(self.start_centroid_dist[b]),
                                       float(self.violation_sum[b])))
                for b in np.flatnonzero(self.done & ~self.frozen)]


# --------------------------------------------------------------------------- the world


class BatchedWorld:
    """B environments of an N-robot team in float32 state arrays (contract "Batched world").

    Args:
        spec: the team spec (N, R, v_max, lidar, dt, reward weights, ...).
        n_envs: B.
        scenes: a :class:`SceneSource` (default: a cached pool of 1024 random scenes with
            symmetries), or a sequence of Scenarios (a cycling list).
        horizon: episode length limit [steps] (``t >= horizon`` times out); None: no timeout.
        noise: sim-to-real knobs, all off by default.
        lidar: compute the lidar (False: every beam reads ``lidar_range``; for benchmarks).
        seed: seeds the generator of scene draws, headings and noise.
        backend: ``"core"`` (the core's numpy functions on the batch; the definition) or
            ``"fused"`` (one compiled kernel per step, tested to match ``core``; faster at
            every B and 13x at B = 1, e.g. for the ROS sim node).
        auto_reset: reset finished environments within :meth:`step` (True, for training) or
            freeze them at their terminal state until :meth:`reset_envs` (False; see the
            module docstring).
        progress: what the goal term's progress measures, ``"euclidean"`` (the paper's
            straight-line distance) or ``"geodesic"`` (the shortest-path distance round the
            obstacles, :mod:`mrnav_ros.sim.geodesic`; ours, for training).

    State arrays (read them, do not write): ``positions (B,N,2)``, ``headings (B,N)``,
    ``velocities (B,N,2)`` (world frame; the last command), ``goal (B,2)``, ``t (B,)``,
    ``scene_of (B,)`` (scene index into the packed table ``scene_table``).
    """

    def __init__(self, spec: TeamSpec, n_envs: int, scenes: SceneSource | Sequence[Scenario]
                 | None = None, horizon: int | None = DEFAULT_HORIZON,
                 noise: SimNoise | None = None, lidar: bool = True, seed: int = 0,
                 backend: str = "core", auto_reset: bool = True,
                 progress: str = "euclidean") -> None:
        """Build the scene bank and allocate the state; call :meth:`reset` before stepping."""
        if isinstance(n_envs, bool) or int(n_envs) < 1:
            raise ValueError(f"BatchedWorld: n_envs must be >= 1, got {n_envs!r}")
        if horizon is not None and (isinstance(horizon, bool) or int(horizon) < 1):
            raise ValueError(f"BatchedWorld: horizon must be >= 1 or None, got {horizon!r}")
        if backend not in ("core", "fused"):
            raise ValueError(f"BatchedWorld: backend must be 'core' or 'fused', got {backend!r}")
        if progress not in PROGRESS_KINDS:
            raise ValueError(f"BatchedWorld: progress must be one of {PROGRESS_KINDS}, "
                             f"got {progress!r}")
        if not isinstance(auto_reset, (bool, np.bool_)):
            raise ValueError(f"BatchedWorld: auto_reset must be a bool, got {auto_reset!r}")
        if scenes is None:
            scenes = SceneSource.pool()
        elif not isinstance(scenes, SceneSource):
            scenes = SceneSource.from_scenarios(list(scenes))
        self.spec = spec
        self.n_envs = int(n_envs)
        self.horizon = None if horizon is None else int(horizon)
        # What the status rule compares t with: "no timeout" is a horizon t never reaches.
        self._horizon_steps = _NO_HORIZON if horizon is None else int(horizon)
        self.auto_reset = bool(auto_reset)
        self.noise = SimNoise() if noise is None else noise
        self.lidar = bool(lidar)
        self.backend = backend
        self.source = scenes
        self.seed = int(seed)
        b, n = self.n_envs, spec.n_robots
        self.obs_dim = spec.obs_dim
        self._rng = np.random.default_rng(self.seed)
        self._cursor = 0
        if scenes.kind == "random":
            self._params = RandomSceneParams.load() if scenes.params is None else scenes.params
            # One table slot per environment, rewritten at its reset.
            self._bank = _SceneBank(
                table=kernels._empty_table(b, 4 + 12 * self._params.n_obstacles_max,
                                           4 + self._params.n_obstacles_max),
                starts=np.zeros((b, n, 2), np.float32), goal=np.zeros((b, 2), np.float32),
                headings=np.full((b, n), np.nan, np.float32),
                base=[None] * b, n_sym=1)  # type: ignore[list-item]
        elif scenes.kind == "pool":
            self._bank = _build_pool(scenes, spec)
        else:
            self._bank = _bank_from_scenarios(scenes.scenarios, spec)
        self._beams = kernels.beam_table(spec.n_beams, spec.beam_half_width)
        self._arena = float(spec.arena_size) if spec.arena_walls else 0.0
        self.positions = np.zeros((b, n, 2), np.float32)
        self.headings = np.zeros((b, n), np.float32)
        self.velocities = np.zeros((b, n, 2), np.float32)
        self.goal = np.zeros((b, 2), np.float32)
        self.t = np.zeros(b, np.int32)
        self.scene_of = np.zeros(b, np.int32)
        self._return = np.zeros(b, np.float64)
        self._violation = np.zeros(b, np.float64)
        self._start_dist = np.zeros(b, np.float64)
        self._fifo: np.ndarray | None = None
        self._fifo_head = 0
        self._obs: np.ndarray | None = None
        self._cos_h = np.ones((b, n), np.float32)
        self._sin_h = np.zeros((b, n), np.float32)
        # auto_reset=False: environments whose episode ended, and the status it ended with.
        self._frozen = np.zeros(b, bool)
        self._any_frozen = False
        self._final_status = np.zeros(b, np.int8)
        self._none_frozen = np.zeros(b, bool)  # StepOut.frozen when nothing is frozen
        self._none_frozen.setflags(write=False)
        self._fused = _FusedStepper(self) if backend == "fused" else None
        self._goal_fraction = 1.0
        self.progress = progress
        self._geodesic = GeodesicFields(spec, b) if progress == "geodesic" else None

    @property
    def goal_fraction(self) -> float:
        """Goal curriculum: the share of the start-goal distance kept at reset (module doc)."""
        return self._goal_fraction

    @goal_fraction.setter
    def goal_fraction(self, value: float) -> None:
        f = float(value)
        if not 0.0 < f <= 1.0:
            raise ValueError(f"BatchedWorld.goal_fraction must be in (0, 1], got {value!r}")
        self._goal_fraction = f

    # ------------------------------------------------------------------ scenes

    @property
    def scene_table(self) -> PackedScenes:
        """The packed obstacle table the kernels read (environment b uses ``scene_of[b]``)."""
        return self._bank.table

    @property
    def n_scenes(self) -> int:
        """Number of scenes in the bank (pool x symmetries, list length, or B for fresh)."""
        return self._bank.n_scenes

    def scenario(self, env: int) -> Scenario:
        """The Scenario environment ``env`` runs now (its start state, not the robots' state)."""
        return self._bank.scenario(int(self.scene_of[env]), self.spec.arena_size)

    def _draw_scenes(self, idx: np.ndarray, scene_index: np.ndarray | None) -> None:
        """Point the environments ``idx`` at their next scene."""
        bank = self._bank
        if scene_index is not None:
            if self.source.kind == "random":
                raise ValueError("reset_envs: scene_index needs a pool or list source")
            scene_index = np.asarray(scene_index, dtype=np.int64).reshape(-1)
            if scene_index.shape != idx.shape:
                raise ValueError(f"reset_envs: scene_index must have one entry per reset "
                                 f"environment ({len(idx)}), got {scene_index.shape}")
            if np.any((scene_index < 0) | (scene_index >= bank.n_scenes)):
                raise ValueError(f"reset_envs: scene_index out of range [0, {bank.n_scenes})")
            self.scene_of[idx] = scene_index
            return
        kind = self.source.kind
        if kind == "pool" or (kind == "list" and self.source.order == "random"):
            self.scene_of[idx] = self._rng.integers(0, bank.n_scenes, len(idx))
        elif kind == "list":
            self.scene_of[idx] = (self._cursor + np.arange(len(idx))) % bank.n_scenes
            self._cursor = (self._cursor + len(idx)) % bank.n_scenes
        else:
            for b in idx:
                seed = int(self._rng.integers(FRESH_SEED_LOW, 1 << 62))
                scn = random_scenario(seed, self.spec, self._params)
                packed = _obstacle_table([scn], self.spec)
                table = bank.table
                if (packed.segments.shape[1] > table.segments.shape[1]
                        or packed.groups.shape[1] > table.groups.shape[1]):
                    bank.table = table.widened(packed.segments.shape[1], packed.groups.shape[1])
                bank.table.assign(int(b), packed)
                bank.starts[b] = scn.starts
                bank.goal[b] = scn.goal
                bank.headings[b] = np.nan if scn.headings is None else scn.headings
                bank.base[b] = scn
                self.scene_of[b] = b

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every environment; with ``seed`` the generator is re-seeded first.

        Returns the first observation ``(B, N, obs_dim)`` float32.
        """
        if seed is not None:
            self.seed = int(seed)
            self._rng = np.random.default_rng(self.seed)
            self._cursor = 0
        self._obs = np.zeros((self.n_envs, self.spec.n_robots, self.obs_dim), np.float32)
        k = self.noise.obs_latency
        self._fifo = np.zeros((k, *self._obs.shape), np.float32) if k else None
        self._fifo_head = 0
        self.reset_envs(np.ones(self.n_envs, bool))
        return self._obs.copy()

    def reset_envs(self, mask: np.ndarray, scene_index: np.ndarray | None = None) -> np.ndarray:
        """Reset the environments where ``mask (B,)`` is true, leaving the others untouched.

        ``scene_index`` optionally names the bank scene of each reset environment (in
        increasing environment order); otherwise the source decides. Returns the indices reset.
        Their first observation is written into the world's current observation (see
        :attr:`obs`).
        """
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() before reset_envs()")
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_envs,):
            raise ValueError(f"reset_envs: mask must have shape ({self.n_envs},), "
                             f"got {mask.shape}")
        idx = np.flatnonzero(mask)
        if len(idx):
            # Arrays handed out by step() stay as they were.
            self._obs = self._obs.copy()
            self._reset_envs(idx, scene_index)
        return idx

    def _reset_envs(self, idx: np.ndarray, scene_index: np.ndarray | None) -> None:
        """Reset the environments ``idx`` (see :meth:`reset_envs`), writing into ``_obs``."""
        self._draw_scenes(idx, scene_index)
        sc = self.scene_of[idx]
        bank = self._bank
        self.positions[idx] = bank.starts[sc]
        self.goal[idx] = bank.goal[sc]
        if self._goal_fraction < 1.0:
            self._pull_goals(idx)
        heads = bank.headings[sc]
        free = np.isnan(heads)
        if free.any():
            drawn = self._rng.uniform(-math.pi, math.pi, heads.shape).astype(np.float32)
            heads = np.where(free, drawn, heads)
        self.headings[idx] = heads
        # The fused backend's body-frame rotation uses numpy's float32 cos/sin, exactly as
        # core.observation does, so both backends rotate by bit-identical factors.
        self._cos_h[idx] = np.cos(heads)
        self._sin_h[idx] = np.sin(heads)
        self.velocities[idx] = 0.0
        self.t[idx] = 0
        self._frozen[idx] = False
        self._any_frozen = bool(self._frozen.any())
        self._final_status[idx] = _RUNNING
        self._return[idx] = 0.0
        self._violation[idx] = 0.0
        self._start_dist[idx] = goal_distance(self.positions[idx].astype(np.float64),
                                              self.goal[idx].astype(np.float64))
        if self._geodesic is not None:
            # A random source reuses slot b for every fresh scene: nothing to cache there.
            cached = self.source.kind != "random"
            for b in idx:
                scene = int(self.scene_of[b])
                self._geodesic.assign(int(b), scene if cached else None,
                                      functools.partial(self.scenario, int(b)), self.goal[b])
        fresh = self._observe(idx)
        self._obs[idx] = fresh
        if self._fifo is not None:
            self._fifo[:, idx] = fresh

    def _pull_goals(self, idx: np.ndarray) -> None:
        """Goal curriculum: move the goals of the environments idx towards their start."""
        order = np.argsort(np.abs(GOAL_FRACTIONS - self._goal_fraction), kind="stable")
        fractions = GOAL_FRACTIONS[order]  # (K,), nearest first; 1.0 is among them
        c0 = self.positions[idx].mean(axis=1)  # (k, 2)
        g = self.goal[idx]
        cand = np.ascontiguousarray(
            c0[:, None, :] + fractions[None, :, None] * (g - c0)[:, None, :], dtype=np.float32)
        clear = kernels.swept_clearance(cand, cand, np.ascontiguousarray(self.scene_of[idx]),
                                        self._bank.table, PULLED_GOAL_CLEARANCE, self._arena)
        ok = clear >= PULLED_GOAL_CLEARANCE
        ok[:, fractions == 1.0] = True  # the scene's own goal
        self.goal[idx] = cand[np.arange(len(idx)), ok.argmax(axis=1)]

    @property
    def obs(self) -> np.ndarray:
        """The current observation ``(B, N, obs_dim)`` (a copy)."""
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() first")
        return self._obs.copy()

    # ------------------------------------------------------------------ sensing

    def _scan(self, idx: np.ndarray | slice) -> np.ndarray:
        """True (noise-free) lidar of the environments ``idx``: ``(len, N, n_beams)``."""
        spec = self.spec
        if not self.lidar:
            n = self.n_envs if isinstance(idx, slice) else len(idx)
            return np.full((n, spec.n_robots, spec.n_beams), spec.lidar_range, np.float32)
        if isinstance(idx, slice):
            pos, head, scene_of = self.positions, self.headings, self.scene_of
        else:
            pos = np.ascontiguousarray(self.positions[idx])
            head = np.ascontiguousarray(self.headings[idx])
            scene_of = np.ascontiguousarray(self.scene_of[idx])
        return kernels.sector_lidar(pos, head, scene_of, self._bank.table, self._beams,
                                    spec.beam_half_width, spec.lidar_range, spec.radius)

    def _perturb_ranges(self, ranges: np.ndarray) -> np.ndarray:
        """Apply lidar range noise and beam drop-outs (in place when on)."""
        nz = self.noise
        spec = self.spec
        if nz.lidar_noise_std > 0:
            ranges += self._rng.normal(0.0, nz.lidar_noise_std, ranges.shape).astype(np.float32)
            np.clip(ranges, 0.0, spec.lidar_range, out=ranges)
        if nz.beam_dropout > 0:
            ranges[self._rng.random(ranges.shape) < nz.beam_dropout] = spec.lidar_range
        return ranges

    def _observe(self, idx: np.ndarray | slice) -> np.ndarray:
        """Fresh observation (sensor noise on, latency not applied) of the environments idx."""
        ranges = self._perturb_ranges(self._scan(idx))
        pos = self.positions[idx]
        if self.noise.mocap_noise_std > 0:
            pos = pos + self._rng.normal(0.0, self.noise.mocap_noise_std,
                                         pos.shape).astype(np.float32)
        return observe_team(pos, self.headings[idx], self.velocities[idx], self.goal[idx],
                            ranges)

    # ------------------------------------------------------------------ step

    def _check_actions(self, actions: Any) -> np.ndarray:
        """Actions as ``(B, N, 2)`` float32, or ValueError."""
        a = np.asarray(actions)
        want = (self.n_envs, self.spec.n_robots, 2)
        if a.shape != want:
            raise ValueError(f"BatchedWorld.step: actions must have shape {want} (body frame), "
                             f"got {a.shape}")
        if a.dtype.kind not in "fiu":
            raise ValueError(f"BatchedWorld.step: actions must be numeric, got {a.dtype}")
        return a.astype(np.float32, copy=False)

    def step(self, actions: Any) -> StepOut:
        """Advance every environment by one control interval dt (see the module docstring)."""
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() before step()")
        a = self._check_actions(actions)
        prev_obs = self._obs
        frozen = self._frozen.copy() if self._any_frozen else None
        held = self._hold(frozen) if frozen is not None else None
        before = self.positions.mean(axis=1) if self._geodesic is not None else None
        if self._fused is not None:
            fresh, terms, status, collided, done, truncated, any_done = self._fused.step(a)
        else:
            fresh, terms, status, collided = self._core_step(a)
            done = status != _RUNNING
            truncated = status == _TIMEOUT
            any_done = bool(done.any())
        if before is not None:
            terms = self._geodesic_terms(terms, before)
        if frozen is not None:
            self._restore(frozen, held)
            terms = {k: np.where(frozen, v.dtype.type(0), v) for k, v in terms.items()}
            status = np.where(frozen, self._final_status, status).astype(np.int8)
            collided = collided & ~frozen
            done = done | frozen
            truncated = np.where(frozen, self._final_status == _TIMEOUT, truncated)
        return self._finish(fresh, terms, status, collided, done, truncated, any_done, frozen,
                            prev_obs)

    def _core_step(self, a: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray,
                                                 np.ndarray]:
        """Steps 1-6 with the core's functions: ``(fresh obs, terms, status, collided)``."""
        spec = self.spec
        v_next = body_to_world(clip_action(a, spec.v_max), self.headings)
        move = v_next
        if self.noise.action_noise_std > 0:
            move = v_next + self._rng.normal(0.0, self.noise.action_noise_std,
                                             v_next.shape).astype(np.float32)
        p0 = self.positions
        p1 = p0 + np.float32(spec.dt) * move
        collided = self._collisions(p0, p1)
        terms = team_reward(p0, p1, self.velocities, v_next, self.goal, collided, spec)
        self.positions = p1
        self.velocities = v_next
        self.t += 1
        status = episode_status(goal_distance(p1, self.goal), collided, self.t,
                                self._horizon_steps, spec)
        self._return += terms.total
        self._violation += connectivity_violation(p1, spec.comm_range)
        fresh = self._observe(slice(None))
        return fresh, terms._asdict(), status, collided

    def _geodesic_terms(self, terms: dict[str, np.ndarray],
                        before: np.ndarray) -> dict[str, np.ndarray]:
        """``progress="geodesic"``: the step's terms with the geodesic progress (sim.geodesic).

        The running return is corrected by the change of the total.
        """
        fields = self._geodesic
        assert fields is not None
        d0 = fields.distance(before)
        d1 = fields.distance(self.positions.mean(axis=1))
        new = with_progress(RewardTerms(**terms), self.positions, self.goal, d0 - d1, self.spec)
        self._return += new.total.astype(np.float64) - terms["total"].astype(np.float64)
        return new._asdict()

    def _hold(self, frozen: np.ndarray) -> tuple[np.ndarray, ...]:
        """The state of the frozen environments, to put back after the batched step."""
        return (self.positions[frozen], self.velocities[frozen], self.t[frozen],
                self._return[frozen], self._violation[frozen])

    def _restore(self, frozen: np.ndarray, held: tuple[np.ndarray, ...]) -> None:
        """Undo the batched step for the frozen environments (see :meth:`_hold`)."""
        pos, vel, t, ret, vio = held
        self.positions[frozen] = pos
        self.velocities[frozen] = vel
        self.t[frozen] = t
        self._return[frozen] = ret
        self._violation[frozen] = vio

    def _collisions(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Swept collision of every environment's step ``(B,)`` bool."""
        r = self.spec.radius
        clear = kernels.swept_clearance(p0, p1, self.scene_of, self._bank.table, r, self._arena)
        hit = (clear < r).any(axis=1)
        if self.spec.n_robots > 1:
            hit |= kernels.swept_pair_distance(p0, p1) < 2.0 * r
        return hit

    def _finish(self, fresh: np.ndarray, terms: dict[str, np.ndarray], status: np.ndarray,
                collided: np.ndarray, done: np.ndarray, truncated: np.ndarray, any_done: bool,
                frozen: np.ndarray | None, prev_obs: np.ndarray) -> StepOut:
        """Latency FIFO, episode statistics, automatic resets or freezing; build the StepOut.

        ``any_done``: whether the batched step finished any episode (frozen ones aside).
        ``frozen`` (None: none) marks the environments frozen before this step; their
        observation stays ``prev_obs``.
        """
        if self._fifo is not None:
            obs = self._fifo[self._fifo_head].copy()
            self._fifo[self._fifo_head] = fresh
            self._fifo_head = (self._fifo_head + 1) % len(self._fifo)
        else:
            obs = fresh
        if frozen is None:
            frozen = self._none_frozen
            ended = done
        else:
            obs[frozen] = prev_obs[frozen]
            ended = done & ~frozen
            any_done = bool(ended.any())
        self._obs = obs
        b = self.n_envs
        ep_ret, vsum, start, conn, eff = np.full((5, b), np.nan)
        ep_len = np.zeros(b, np.int32)
        terminal = obs
        terminal_pos = self.positions.copy()
        if any_done:
            idx = np.flatnonzero(ended)
            ep_ret[idx] = self._return[idx]
            ep_len[idx] = self.t[idx]
            vsum[idx] = self._violation[idx]
            start[idx] = self._start_dist[idx]
            conn[idx] = episode_connectivity(vsum[idx], ep_len[idx])
            eff[idx] = episode_efficiency(start[idx], ep_len[idx], self.spec)
            if self.auto_reset:
                terminal = obs.copy()
                self._reset_envs(idx, None)
            else:
                self._frozen[idx] = True
                self._any_frozen = True
                self._final_status[idx] = status[idx]
        return StepOut(obs=obs, reward=terms["total"], terms=terms, status=status, done=done,
                       truncated=truncated, terminal_obs=terminal,
                       terminal_positions=terminal_pos, frozen=frozen,
                       collided=collided, episode_return=ep_ret, episode_length=ep_len,
                       violation_sum=vsum, start_centroid_dist=start, connectivity=conn,
                       efficiency=eff)

    # ------------------------------------------------------------------ config

    @classmethod
    def from_config(cls, spec: TeamSpec, n_envs: int, path: str | Path | None = None,
                    **overrides: Any) -> "BatchedWorld":
        """Build from ``config/sim.yaml`` (or ``path``); keyword arguments override it.

        The ``world`` section may set ``horizon`` (``null``: no timeout), ``lidar``,
        ``backend``, ``auto_reset``, ``seed`` and the scene source (``scenes``, ``pool_size``,
        ``pool_seed``, ``symmetries``, ``order``); the ``noise`` section holds the
        :class:`SimNoise` knobs.
        """
        config, source = load_sim_config(path)
        world = dict(config.get("world") or {})
        known = ("horizon", "lidar", "backend", "auto_reset", "seed", "scenes", "pool_size",
                 "pool_seed", "symmetries", "order", "progress")
        unknown = sorted(str(k) for k in world if k not in known)
        if unknown:
            raise ConfigError(f"{source}: unknown world key(s) {unknown}; known: {list(known)}")
        horizon = world.get("horizon", DEFAULT_HORIZON)
        progress = world.get("progress", "euclidean")
        if progress not in PROGRESS_KINDS:
            raise ConfigError(f"{source}: field 'progress': expected one of "
                              f"{list(PROGRESS_KINDS)}, got {progress!r}")
        auto_reset = world.get("auto_reset", True)
        if not isinstance(auto_reset, bool):
            raise ConfigError(f"{source}: field 'auto_reset': expected true or false, "
                              f"got {auto_reset!r}")
        kwargs: dict[str, Any] = {
            "scenes": SceneSource.from_config(world, spec, source),
            "horizon": None if horizon is None else int(horizon),
            "lidar": bool(world.get("lidar", True)),
            "backend": str(world.get("backend", "core")),
            "auto_reset": auto_reset,
            "seed": int(world.get("seed", 0)),
            "progress": progress,
            "noise": SimNoise.from_dict(config.get("noise") or {}, f"{source}: noise"),
        }
        kwargs.update(overrides)
        return cls(spec, n_envs, **kwargs)


class _FusedStepper:
    """``backend="fused"``: one compiled call per step (see the module docstring)."""

    def __init__(self, world: BatchedWorld) -> None:
        """Pack the scalar parameters and the scratch arrays for ``world``."""
        spec = world.spec
        values = {"v_max": spec.v_max, "dt": spec.dt, "radius": spec.radius,
                  "lidar_range": spec.lidar_range, "half_width": spec.beam_half_width,
                  "spacing": spec.beam_spacing, "arena": world._arena,
                  "comm_range": spec.comm_range, "goal_eps": spec.goal_eps,
                  "r_goal": spec.r_goal, "r_collision": spec.r_collision, "r_e": spec.r_e,
                  "w_g": spec.w_g, "w_c": spec.w_c, "w_f": spec.w_f, "w_p": spec.w_p,
                  "speed_eps": SPEED_EPS}
        self.world = world
        self.params = np.array([values[k] for k in kernels.FUSED_PARAMS], np.float64)
        b, n = world.n_envs, spec.n_robots
        self.kernel = kernels.fused_kernel(b * n)
        self.clear = np.empty((b, n), np.float64)
        self.pair = np.empty(b, np.float64)
        self.ranges = np.empty((b, n, spec.n_beams), np.float32)
        self.none3 = np.zeros((0, 0, 0), np.float32)
        self.none_mask = np.zeros((0, 0, 0), np.bool_)

    def step(self, a: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray,
                                            np.ndarray, np.ndarray, np.ndarray, bool]:
        """Steps 1-6 of every environment (actions already checked).

        Returns ``(fresh obs, terms, status, collided, done, truncated, any done)``.
        """
        w = self.world
        spec = w.spec
        nz = w.noise
        rng = w._rng
        b, n, nb = w.n_envs, spec.n_robots, spec.n_beams
        # Noise is drawn in the same order as the core path (same stream, same trajectories).
        move = self.none3
        if nz.action_noise_std > 0:
            move = rng.normal(0.0, nz.action_noise_std, (b, n, 2)).astype(np.float32)
        range_noise = self.none3
        if nz.lidar_noise_std > 0:
            range_noise = rng.normal(0.0, nz.lidar_noise_std, (b, n, nb)).astype(np.float32)
        dropped = self.none_mask
        if nz.beam_dropout > 0:
            dropped = rng.random((b, n, nb)) < nz.beam_dropout
        mocap = self.none3
        if nz.mocap_noise_std > 0:
            mocap = rng.normal(0.0, nz.mocap_noise_std, (b, n, 2)).astype(np.float32)
        new_pos = np.empty((b, n, 2), np.float32)
        new_vel = np.empty((b, n, 2), np.float32)
        obs = np.empty((b, n, w.obs_dim), np.float32)
        terms = np.empty((kernels.N_TERMS, b), np.float32)
        status = np.empty(b, np.int8)
        flags = np.empty((3, b), np.bool_)  # collided, done, truncated
        table = w._bank.table
        n_done = self.kernel(
            a, w.positions, w.headings, w._cos_h, w._sin_h, w.velocities, w.goal, w.t,
            w._horizon_steps, w.scene_of, table.segments, table.groups, table.group_circle,
            table.group_poly, table.n_groups, w._beams, self.params, w.lidar, move, range_noise,
            dropped, mocap, new_pos, new_vel, self.ranges, obs, terms, status, flags[0],
            w._return, w._violation, flags[1], flags[2], self.clear, self.pair)
        w.positions = new_pos
        w.velocities = new_vel
        return (obs, dict(zip(_TERM_NAMES, terms)), status, flags[0], flags[1], flags[2],
                n_done > 0)
