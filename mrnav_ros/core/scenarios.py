"""Navigation scenarios: named scenes from YAML, a seeded random generator, evaluation suites.

A :class:`Scenario` is everything an episode needs besides the team spec: the polygonal
obstacles, the robots' start positions, the team's goal (for the centroid) and optionally fixed
headings (``None``: random at reset, the contract's default).

YAML schema of a scenario file (``config/scenarios/<name>.yaml``; unknown keys are rejected at
every level, every number must be a finite int/float)::

    name: block                 # optional, defaults to the file stem
    obstacles:                  # list, may be empty
      - vertices: [[x, y], ...] # >= 3 vertices, a simple polygon, either orientation,
                                # inside the arena [0, arena_size]^2 (touching the border is ok)
    starts: [[x, y], ...]       # exactly spec.n_robots robot centres
    goal: [x, y]                # the team centroid's goal
    headings: [yaw, ...]        # optional: spec.n_robots fixed yaws [rad]; omit or null = random

Validation (:func:`validate_scenario`, run by :func:`load_scenario` and on every generated
scene): each polygon is valid (``geometry.validate_polygon``) and inside the arena; there are
``spec.n_robots`` starts; each start disc (radius R) lies inside the arena and overlaps no
obstacle and no wall (``geometry``'s rule: closer than R is an overlap, exactly touching is
not); no two robots overlap (distance < 2R, per ``geometry.robots_collide``); every pair of
robots starts within the communication range d (a team that starts disconnected is rejected:
the connectivity term would punish it before it moved);
the goal lies at least goal_eps inside the arena and its goal_eps disc overlaps no obstacle; the
start centroid is not already in the goal zone. Errors are :class:`ScenarioError` and read
``<file>: field '<field>': <what is wrong>``.

The random generator (:func:`random_scenario`) draws scenes like the paper's Fig. "Random
scenarios" from :class:`RandomSceneParams` (``config/random_scenes.yaml`` documents every
default): 4-10 convex and concave obstacles, 0.5-2.5 m across (size = diameter), covering
8-20 % of the arena (a target drawn first, met exactly), at least one of them (>= 1 m across)
on the straight line from the start centroid to a goal >= 5 m away, and a solvability check on
a clearance grid (see :func:`team_can_reach_goal`). It is rejection sampling, deterministic per
seed (``np.random.default_rng(seed)``) and pure numpy; about 30-50 ms CPU per scene here, about
a third of the laid-out scenes being rejected as unsolvable.

:func:`evaluation_suite` defines the fixed benchmark suites: ``"random100"`` (the paper's 100
random scenes, seeds 10000..10099 with the code defaults of :class:`RandomSceneParams`, so
editing the training YAML never changes the benchmark) and ``"named"`` (the five named scenes).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from mrnav_ros.core import geometry
from mrnav_ros.core.spec import ConfigError, TeamSpec, load_yaml_mapping

__all__ = [
    "CONCAVE_KINDS",
    "ClearanceGrid",
    "NAMED_SCENARIOS",
    "RANDOM100_SEEDS",
    "VALIDATION200_SEEDS",
    "SHAPE_KINDS",
    "SUITES",
    "RandomSceneParams",
    "Scenario",
    "ScenarioError",
    "evaluation_suite",
    "goal_formations",
    "point_polygon_distance",
    "load_scenario",
    "named_scenarios",
    "polygon_area",
    "polygon_diameter",
    "random_scenario",
    "save_scenario",
    "team_can_reach_goal",
    "validate_scenario",
]

NAMED_SCENARIOS: tuple[str, ...] = (
    "block",
    "gear",
    "groove",
    "narrow_passageway",
    "corridor_with_corners",
)
"""The paper's named simulation scenes (Figs. "Avoid obstacles of different shapes" and
"Navigation in narrow scenarios"), one YAML file each in ``config/scenarios/``."""

RANDOM100_SEEDS: tuple[int, ...] = tuple(10_000 + i for i in range(100))
"""Seeds of the ``random100`` evaluation suite (paper Sec. IV-C: 100 random scenarios)."""

VALIDATION200_SEEDS: tuple[int, ...] = tuple(20_000 + i for i in range(200))
"""Seeds of the ``validation200`` suite: the same distribution as ``random100``, disjoint from it
and from the training pools (``mrnav_ros.sim.world.POOL_SEED_BASE`` = 2,000,000 upwards), for
choosing among checkpoints without touching the benchmark."""

SUITES: tuple[str, ...] = ("random100", "named", "validation200")
"""Names accepted by :func:`evaluation_suite`."""

SHAPE_KINDS: tuple[str, ...] = (
    "rectangle",
    "triangle",
    "convex",
    "l_shape",
    "groove",
    "cross",
    "star",
)
"""Obstacle shapes of the random generator; the last four are concave."""

CONCAVE_KINDS: frozenset[str] = frozenset({"l_shape", "groove", "cross", "star"})
"""The concave members of SHAPE_KINDS."""

_SCENARIO_KEYS = ("name", "obstacles", "starts", "goal", "headings")
_OBSTACLE_KEYS = ("vertices",)
_ROUND_DECIMALS = 4
"""Generated coordinates are rounded to 0.1 mm so suites hash the same on every platform."""


class ScenarioError(ConfigError):
    """A scenario file or scenario is invalid; the message names the file and the field."""


def _fail(where: str, field: str | None, message: str) -> ScenarioError:
    """Build the error ``<where>: field '<field>': <message>``."""
    if field is None:
        return ScenarioError(f"{where}: {message}")
    return ScenarioError(f"{where}: field {field!r}: {message}")


def _frozen_array(value: Any, shape_tail: tuple[int, ...], what: str, where: str) -> np.ndarray:
    """A read-only float64 copy of ``value`` whose trailing shape is ``shape_tail``."""
    arr = np.array(value, dtype=np.float64)
    if arr.ndim != len(shape_tail) or any(
        want != -1 and got != want for got, want in zip(arr.shape, shape_tail)
    ):
        raise _fail(where, what, f"expected shape {shape_tail} (-1: any), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _fail(where, what, "values must be finite")
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """One navigation task: obstacles, robot starts, the centroid's goal (contract "Scenarios").

    Arrays are float64 and read-only. Equality compares names and all arrays exactly; ``source``
    (where the scene came from) is not part of equality or of :meth:`fingerprint`.
    """

    name: str
    """Scene name (file stem for named scenes, ``random_<seed>`` for generated ones)."""
    obstacles: tuple[np.ndarray, ...]
    """Polygons, each a (K, 2) array of vertices [m], counter-clockwise."""
    starts: np.ndarray
    """(N, 2) robot start positions [m]."""
    goal: np.ndarray
    """(2,) goal of the team centroid [m]."""
    headings: np.ndarray | None = None
    """(N,) fixed yaws [rad], or None: random at every reset."""
    source: str = "<memory>"
    """File path, or ``generated:seed=<seed>`` for generated scenes."""

    def __post_init__(self) -> None:
        """Check shapes and finiteness and freeze the arrays (semantics: validate_scenario)."""
        where = self.source
        if not isinstance(self.name, str) or not self.name:
            raise _fail(where, "name", f"expected a non-empty string, got {self.name!r}")
        polys = tuple(
            _frozen_array(p, (-1, 2), f"obstacles[{j}].vertices", where)
            for j, p in enumerate(self.obstacles)
        )
        starts = _frozen_array(self.starts, (-1, 2), "starts", where)
        goal = _frozen_array(self.goal, (2,), "goal", where)
        headings = None
        if self.headings is not None:
            headings = _frozen_array(self.headings, (starts.shape[0],), "headings", where)
        object.__setattr__(self, "obstacles", polys)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "headings", headings)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return int(self.starts.shape[0])

    @property
    def start_centroid(self) -> np.ndarray:
        """(2,) centroid of the start positions."""
        return self.starts.mean(axis=0)

    def __eq__(self, other: object) -> bool:
        """Exact equality of name, obstacles, starts, goal and headings."""
        if not isinstance(other, Scenario):
            return NotImplemented
        if self.name != other.name or len(self.obstacles) != len(other.obstacles):
            return False
        if (self.headings is None) != (other.headings is None):
            return False
        pairs = [(self.starts, other.starts), (self.goal, other.goal)]
        pairs += list(zip(self.obstacles, other.obstacles))
        if self.headings is not None:
            pairs.append((self.headings, other.headings))
        return all(a.shape == b.shape and np.array_equal(a, b) for a, b in pairs)

    __hash__ = None  # type: ignore[assignment]  # mutable-free but array-valued: not hashable

    def fingerprint(self) -> str:
        """SHA-256 hex digest of the scene content (name and exact float64 values)."""
        digest = hashlib.sha256()
        digest.update(self.name.encode())
        arrays = [self.starts, self.goal, *self.obstacles]
        if self.headings is not None:
            arrays.append(self.headings)
        digest.update(f"|{len(self.obstacles)}|{self.headings is None}|".encode())
        for arr in arrays:
            digest.update(str(arr.shape).encode())
            digest.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
        return digest.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML-ready mapping in the file schema (floats exact)."""
        data: dict[str, Any] = {
            "name": self.name,
            "obstacles": [{"vertices": p.tolist()} for p in self.obstacles],
            "starts": self.starts.tolist(),
            "goal": self.goal.tolist(),
        }
        if self.headings is not None:
            data["headings"] = self.headings.tolist()
        return data


# --------------------------------------------------------------------------- YAML parsing


def _number(value: Any, field: str, where: str) -> float:
    """A finite float from a YAML scalar (bools and strings rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise _fail(where, field, f"expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise _fail(where, field, f"expected a finite number, got {value!r}")
    return out


def _point(value: Any, field: str, where: str) -> list[float]:
    """``[x, y]`` from YAML."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise _fail(where, field, f"expected a point [x, y], got {value!r}")
    return [_number(v, f"{field}[{i}]", where) for i, v in enumerate(value)]


def _point_list(value: Any, field: str, where: str) -> list[list[float]]:
    """A list of ``[x, y]`` points from YAML."""
    if not isinstance(value, (list, tuple)):
        raise _fail(where, field, f"expected a list of points [[x, y], ...], got {value!r}")
    return [_point(v, f"{field}[{i}]", where) for i, v in enumerate(value)]


def _reject_unknown(data: Mapping[str, Any], known: Sequence[str], field: str | None,
                    where: str) -> None:
    """Raise if ``data`` has keys outside ``known``."""
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise _fail(where, field, f"unknown key(s) {unknown}; known keys: {list(known)}")


def _scenario_from_mapping(data: Mapping[str, Any], where: str, default_name: str) -> Scenario:
    """Parse the file schema into a Scenario (structure only; see validate_scenario)."""
    _reject_unknown(data, _SCENARIO_KEYS, None, where)
    for key in ("obstacles", "starts", "goal"):
        if key not in data:
            raise _fail(where, key, "missing required field")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise _fail(where, "name", f"expected a non-empty string, got {name!r}")
    raw_obstacles = data["obstacles"]
    if raw_obstacles is None:
        raw_obstacles = []
    if not isinstance(raw_obstacles, list):
        raise _fail(where, "obstacles", f"expected a list, got {type(raw_obstacles).__name__}")
    polygons = []
    for j, entry in enumerate(raw_obstacles):
        field = f"obstacles[{j}]"
        if not isinstance(entry, dict):
            raise _fail(where, field, f"expected a mapping {{vertices: [[x, y], ...]}}, "
                                      f"got {entry!r}")
        _reject_unknown(entry, _OBSTACLE_KEYS, field, where)
        if "vertices" not in entry:
            raise _fail(where, f"{field}.vertices", "missing required field")
        vertices = _point_list(entry["vertices"], f"{field}.vertices", where)
        polygons.append(_checked_polygon(vertices, f"{field}.vertices", where))
    starts = _point_list(data["starts"], "starts", where)
    if not starts:
        raise _fail(where, "starts", "expected at least one robot start")
    goal = _point(data["goal"], "goal", where)
    headings = data.get("headings")
    if headings is not None:
        if not isinstance(headings, (list, tuple)):
            raise _fail(where, "headings", f"expected a list of yaws [rad], got {headings!r}")
        headings = [_number(h, f"headings[{i}]", where) for i, h in enumerate(headings)]
        if len(headings) != len(starts):
            raise _fail(where, "headings", f"expected {len(starts)} values (one per start), "
                                           f"got {len(headings)}")
    return Scenario(name=name.strip(), obstacles=tuple(polygons), starts=np.array(starts),
                    goal=np.array(goal), headings=None if headings is None else
                    np.array(headings), source=where)


def _checked_polygon(vertices: Any, field: str, where: str) -> np.ndarray:
    """``geometry.validate_polygon`` with its error re-raised as a ScenarioError."""
    try:
        return np.asarray(geometry.validate_polygon(vertices, where=f"{where}: {field}"),
                          dtype=np.float64)
    except ValueError as exc:  # GeometryError is a ValueError
        detail = str(exc)
        prefix = f"{where}: {field}"
        if detail.startswith(prefix):
            detail = detail[len(prefix):].lstrip(": ")
        raise _fail(where, field, f"invalid polygon: {detail}") from None


# --------------------------------------------------------------------------- validation


def _polygon_set(polygons: Sequence[np.ndarray], spec: TeamSpec,
                 where: str) -> geometry.ObstacleSet:
    """Polygons packed without walls (the arena border is checked analytically)."""
    try:
        return geometry.ObstacleSet.from_polygons(list(polygons), spec.replace(arena_walls=False))
    except ValueError:
        for j, poly in enumerate(polygons):  # name the offending polygon
            _checked_polygon(poly, f"obstacles[{j}].vertices", where)
        raise


def _first_hit(centre: np.ndarray, radius: float, polygons: Sequence[np.ndarray],
               spec: TeamSpec, where: str) -> int:
    """Index of the first polygon a disc overlaps (called once a hit is known)."""
    for j, poly in enumerate(polygons):
        if geometry.circle_hits_obstacles(centre, radius, _polygon_set([poly], spec, where)):
            return j
    return -1  # pragma: no cover - the packed and the single-polygon tests agree


def validate_scenario(scenario: Scenario, spec: TeamSpec, where: str | None = None) -> Scenario:
    """Check a scenario against the team spec (rules in the module docstring); return it.

    Raises :class:`ScenarioError` naming ``where`` (default ``scenario.source``) and the field.
    The arena border is treated as a wall here whether or not ``spec.arena_walls`` is set: a
    robot must start, and the goal must lie, inside the arena.
    """
    where = scenario.source if where is None else where
    size = spec.arena_size
    radius = spec.radius
    polygons = scenario.obstacles
    obstacles = _polygon_set(polygons, spec, where)
    for j, poly in enumerate(polygons):
        if poly.min() < 0.0 or poly.max() > size:
            raise _fail(where, f"obstacles[{j}].vertices",
                        f"polygon leaves the arena [0, {size:g}]^2")
    starts = scenario.starts
    n = starts.shape[0]
    if n != spec.n_robots:
        raise _fail(where, "starts", f"expected {spec.n_robots} robot starts (spec.n_robots), "
                                     f"got {n}")
    for i, p in enumerate(starts):
        if not np.all((p >= radius) & (p <= size - radius)):
            raise _fail(where, f"starts[{i}]", f"robot at ({p[0]:g}, {p[1]:g}) overlaps the arena "
                                               f"wall (needs R={radius:g} <= x, y <= "
                                               f"{size - radius:g})")
    hits = np.asarray(geometry.circle_hits_obstacles(starts, radius, obstacles))
    if hits.any():
        i = int(np.argmax(hits))
        j = _first_hit(starts[i], radius, polygons, spec, where)
        raise _fail(where, f"starts[{i}]", f"robot overlaps obstacle {j}")
    if n > 1:
        gaps = np.linalg.norm(starts[:, None, :] - starts[None, :, :], axis=-1)
        iu = np.triu_indices(n, 1)
        if bool(np.any(geometry.robots_collide(starts, radius))):
            k = int(np.argmin(gaps[iu]))
            i, j = int(iu[0][k]), int(iu[1][k])
            raise _fail(where, f"starts[{j}]",
                        f"robot overlaps robot {i} (distance {gaps[i, j]:.3f} m, "
                        f"needs >= 2R = {2 * radius:g} m)")
        k = int(np.argmax(gaps[iu]))
        i, j = int(iu[0][k]), int(iu[1][k])
        if gaps[i, j] > spec.comm_range:
            raise _fail(where, f"starts[{j}]",
                        f"robot is {gaps[i, j]:.3f} m from robot {i}, beyond the communication "
                        f"range d = {spec.comm_range:g} m (the team must start connected)")
    goal = scenario.goal
    eps = spec.goal_eps
    if not np.all((goal >= eps) & (goal <= size - eps)):
        raise _fail(where, "goal", f"goal ({goal[0]:g}, {goal[1]:g}) is not inside the arena "
                                   f"[{eps:g}, {size - eps:g}]^2")
    for j, poly in enumerate(polygons):
        if bool(np.asarray(geometry.point_in_polygon(goal, poly))):
            raise _fail(where, "goal", f"goal lies inside obstacle {j}")
    if geometry.circle_hits_obstacles(goal, eps, obstacles):
        j = _first_hit(goal, eps, polygons, spec, where)
        raise _fail(where, "goal", f"goal is closer than goal_eps = {eps:g} m to obstacle {j}")
    dist = float(np.linalg.norm(starts.mean(axis=0) - goal))
    if dist <= eps:
        raise _fail(where, "goal", f"the start centroid is already in the goal zone "
                                   f"({dist:.3f} m <= goal_eps = {eps:g} m)")
    return scenario


# --------------------------------------------------------------------------- load / save


def named_scenarios() -> tuple[str, ...]:
    """Names of the paper's named scenes, loadable with :func:`load_scenario`."""
    return NAMED_SCENARIOS


def _resolve(name_or_path: str | Path) -> Path:
    """A scenario file from a name in ``config/scenarios/`` or from a path."""
    text = str(name_or_path)
    path = Path(text)
    if isinstance(name_or_path, Path) or path.suffix in (".yaml", ".yml") or "/" in text:
        return path
    from mrnav_ros.resources import scenario_dir

    directory = scenario_dir()
    found = directory / f"{text}.yaml"
    if not found.is_file():
        known = sorted(p.stem for p in directory.glob("*.yaml"))
        raise ScenarioError(f"{text}: no such named scenario in {directory}; known: {known}")
    return found


def load_scenario(name_or_path: str | Path, spec: TeamSpec) -> Scenario:
    """Load and validate a scenario by name (``config/scenarios/<name>.yaml``) or by path."""
    path = _resolve(name_or_path)
    where = str(path)
    try:
        data = load_yaml_mapping(path)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None
    scenario = _scenario_from_mapping(data, where, default_name=path.stem)
    return validate_scenario(scenario, spec, where)


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write ``scenario`` in the file schema; :func:`load_scenario` reads it back exactly."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = f"# Scenario {scenario.name!r} (from {scenario.source}); schema: " \
             "mrnav_ros/core/scenarios.py\n"
    body = yaml.safe_dump(scenario.to_dict(), sort_keys=False, default_flow_style=None)
    path.write_text(header + body)
    return path


# --------------------------------------------------------------------------- random scenes


@dataclasses.dataclass(frozen=True)
class RandomSceneParams:
    """Distribution of random scenes (``config/random_scenes.yaml`` documents each default)."""

    n_obstacles_min: int = 4
    """Fewest obstacles per scene."""
    n_obstacles_max: int = 10
    """Most obstacles per scene."""
    size_min: float = 0.5
    """Smallest obstacle size [m]; size = diameter (largest vertex-to-vertex distance)."""
    size_max: float = 2.5
    """Largest obstacle size [m]."""
    coverage_min: float = 0.08
    """Smallest fraction of the arena area covered by obstacles."""
    coverage_max: float = 0.20
    """Largest fraction of the arena area covered by obstacles."""
    shape_weights: Mapping[str, float] = dataclasses.field(default_factory=lambda: {
        "rectangle": 1.0, "triangle": 1.0, "convex": 1.0,
        "l_shape": 1.0, "groove": 1.0, "cross": 1.0, "star": 1.0,
    })
    """Relative frequency of each shape kind (SHAPE_KINDS; missing kinds weigh 0)."""
    min_goal_distance: float = 5.0
    """Smallest distance from the start centroid to the goal [m]."""
    blocker_offset: float = 0.5
    """The blocking obstacle's centre lies within this distance of the start-goal segment [m]."""
    blocker_distance: float = 0.5
    """Some obstacle of size >= blocker_size_min must come this close to the start-goal
    segment [m]."""
    blocker_size_min: float = 1.0
    """Smallest size of that blocking obstacle [m] (default: a robot diameter, not a pebble)."""
    obstacle_gap: float = 0.2
    """Smallest distance between two obstacles [m]."""
    wall_gap: float = 0.1
    """Smallest distance between an obstacle and the arena border [m]."""
    start_clearance: float = 0.2
    """Smallest gap between a start robot disc and any obstacle or wall [m]."""
    goal_clearance: float = 0.3
    """The goal is at least R + this from every obstacle and wall [m]."""
    formation_side_min: float = 1.3
    """Shortest side of the start formation (regular N-gon) before jitter [m]."""
    formation_side_max: float = 2.0
    """Longest side of the start formation before jitter [m]."""
    formation_jitter: float = 0.1
    """Each start robot is moved by up to this much in x and y [m]."""
    grid_resolution: float = 0.1
    """Cell size of the solvability clearance grid [m]."""
    path_margin: float = 0.1
    """Solvability: a path of cells with clearance >= R + path_margin must exist [m]."""
    max_attempts: int = 500
    """Whole-scene rejection-sampling attempts before giving up."""
    placement_tries: int = 40
    """Placement tries per obstacle within one attempt."""

    def __post_init__(self) -> None:
        """Reject inconsistent values with a message naming the field."""
        weights = dict(self.shape_weights)
        unknown = sorted(set(weights) - set(SHAPE_KINDS))
        if unknown:
            raise ConfigError(f"random scene params: field 'shape_weights': unknown shape(s) "
                              f"{unknown}; known: {list(SHAPE_KINDS)}")
        checks = {
            "n_obstacles_min": 0 <= self.n_obstacles_min,
            "n_obstacles_max": self.n_obstacles_min <= self.n_obstacles_max,
            "size_min": 0 < self.size_min,
            "size_max": self.size_min <= self.size_max,
            "coverage_min": 0 <= self.coverage_min < 1,
            "coverage_max": self.coverage_min <= self.coverage_max < 1,
            "shape_weights": all(math.isfinite(w) and w >= 0 for w in weights.values())
            and (sum(weights.values()) > 0 or self.n_obstacles_max == 0),
            "min_goal_distance": self.min_goal_distance >= 0,
            "blocker_offset": self.blocker_offset >= 0,
            "blocker_distance": self.blocker_distance >= 0,
            "blocker_size_min": self.size_min <= self.blocker_size_min <= self.size_max,
            "obstacle_gap": self.obstacle_gap >= 0,
            "wall_gap": self.wall_gap >= 0,
            "start_clearance": self.start_clearance >= 0,
            "goal_clearance": self.goal_clearance >= 0,
            "formation_side_min": self.formation_side_min > 0,
            "formation_side_max": self.formation_side_min <= self.formation_side_max,
            "formation_jitter": self.formation_jitter >= 0,
            "grid_resolution": 0 < self.grid_resolution <= 0.5,
            "path_margin": self.path_margin >= self.grid_resolution / math.sqrt(2),
            "max_attempts": self.max_attempts >= 1,
            "placement_tries": self.placement_tries >= 1,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                ok = False
            if not ok:
                raise ConfigError(f"random scene params: invalid value {name}={value!r}")
        object.__setattr__(self, "shape_weights", {k: float(weights.get(k, 0.0))
                                                   for k in SHAPE_KINDS})

    @classmethod
    def from_dict(cls, data: Mapping[str, Any],
                  source: str = "<dict>") -> "RandomSceneParams":
        """Build params from a mapping, rejecting unknown keys and wrong types."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(str(k) for k in data if k not in fields)
        if unknown:
            raise ConfigError(f"{source}: unknown random scene key(s) {unknown}; "
                              f"known keys: {sorted(fields)}")
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            where = f"{source}: field {key!r}"
            if key == "shape_weights":
                if not isinstance(value, dict):
                    raise ConfigError(f"{where} must be a mapping shape -> weight")
                kwargs[key] = {str(k): _config_number(v, f"{where}[{k!r}]", float)
                               for k, v in value.items()}
            else:
                kind = int if fields[key].type in ("int", int) else float
                kwargs[key] = _config_number(value, where, kind)
        try:
            return cls(**kwargs)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> "RandomSceneParams":
        """Load ``config/random_scenes.yaml`` (or ``path``).

        The keys may sit at the top level or under a ``random_scenes:`` key.
        """
        if path is None:
            from mrnav_ros.resources import config_path

            path = config_path("random_scenes.yaml")
        data = load_yaml_mapping(path)
        data = data.get("random_scenes", data)
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: field 'random_scenes' must be a mapping")
        return cls.from_dict(data, source=str(path))


def _config_number(value: Any, where: str, kind: type) -> float | int:
    """An int or finite float from YAML, else ConfigError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if kind is int:
        if float(value) != int(value):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if not math.isfinite(float(value)):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    return float(value)


@functools.lru_cache(maxsize=4)
def _default_params(path: str, mtime: float) -> RandomSceneParams:
    """The YAML defaults, cached per file version (the simulator calls at every reset)."""
    return RandomSceneParams.load(path)


def _yaml_params() -> RandomSceneParams:
    """``RandomSceneParams.load()`` with caching."""
    from mrnav_ros.resources import config_path

    path = config_path("random_scenes.yaml")
    return _default_params(str(path), path.stat().st_mtime)


# ---- polygon measures (numpy, private to the generator; collision semantics live in geometry)


def polygon_area(vertices: np.ndarray) -> float:
    """Area of a simple polygon (shoelace formula, orientation-free) [m^2]."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_diameter(vertices: np.ndarray) -> float:
    """Largest vertex-to-vertex distance [m] (the generator's obstacle "size")."""
    v = np.asarray(vertices, dtype=np.float64)
    return float(np.max(np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)))


def _edges(poly: np.ndarray) -> np.ndarray:
    """(K, 4) edges [x1, y1, x2, y2] of a closed polygon."""
    return np.concatenate([poly, np.roll(poly, -1, axis=0)], axis=1)


def _point_edge_distance(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(M,) distance from each point to the nearest of the segments ``edges`` (E, 4)."""
    return np.min(geometry.point_segment_distance(points, edges), axis=-1)


def _inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(M,) points inside ``poly`` (``geometry.point_in_polygon``)."""
    return np.asarray(geometry.point_in_polygon(points, poly), dtype=bool)


def point_polygon_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(M,) distance from each point to the polygon region (0 inside)."""
    dist = _point_edge_distance(points, _edges(poly))
    return np.where(_inside(points, poly), 0.0, dist)


# ---- shapes: unit diameter, centred at the vertex mean


def _shape(kind: str, rng: np.random.Generator) -> np.ndarray:
    """A random polygon of the given kind, counter-clockwise, before scaling."""
    if kind == "rectangle":
        aspect = rng.uniform(0.25, 1.0)
        return np.array([[-1, -aspect], [1, -aspect], [1, aspect], [-1, aspect]]) * 0.5
    if kind == "triangle":
        while True:
            angles = np.sort(rng.uniform(0.0, 2 * math.pi, 3))
            gaps = np.diff(np.append(angles, angles[0] + 2 * math.pi))
            if gaps.min() > math.pi / 4:
                return np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if kind == "convex":
        k = int(rng.integers(5, 9))
        while True:
            angles = np.sort(rng.uniform(0.0, 2 * math.pi, k))
            gaps = np.diff(np.append(angles, angles[0] + 2 * math.pi))
            if gaps.min() > 0.3 and gaps.max() < math.pi * 0.9:
                break
        squash = rng.uniform(0.5, 1.0)
        return np.stack([np.cos(angles), squash * np.sin(angles)], axis=1)
    if kind == "l_shape":
        h, t = rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.45)
        return np.array([[0, 0], [1, 0], [1, t], [t, t], [t, h], [0, h]])
    if kind == "groove":
        h, t = rng.uniform(0.6, 1.0), rng.uniform(0.18, 0.28)
        return np.array([[0, 0], [1, 0], [1, h], [1 - t, h], [1 - t, t], [t, t], [t, h], [0, h]])
    if kind == "cross":
        t = rng.uniform(0.25, 0.45) / 2
        arm = np.array([[0.5, -t], [0.5, t], [t, t]])
        out = []
        for quarter in range(4):
            c, s = math.cos(quarter * math.pi / 2), math.sin(quarter * math.pi / 2)
            out.extend(arm @ np.array([[c, s], [-s, c]]))
        return np.array(out)
    if kind == "star":
        k = int(rng.integers(5, 9))
        inner = rng.uniform(0.45, 0.7)
        angles = np.arange(2 * k) * math.pi / k
        radii = np.where(np.arange(2 * k) % 2 == 0, 1.0, inner)
        return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    raise ValueError(f"unknown shape kind {kind!r}")


def _unit_shape(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A shape scaled to diameter 1 and centred at its vertex mean, with its area."""
    poly = np.asarray(_shape(kind, rng), dtype=np.float64)
    poly = poly - poly.mean(axis=0)
    poly = poly / polygon_diameter(poly)
    return poly, polygon_area(poly)


def _rotate(poly: np.ndarray, angle: float) -> np.ndarray:
    """Rotate about the origin by ``angle`` (CCW)."""
    c, s = math.cos(angle), math.sin(angle)
    return poly @ np.array([[c, s], [-s, c]])


def _formation(n: int, side: float) -> np.ndarray:
    """(n, 2) regular n-gon of side ``side`` centred at the origin (a segment for n=2)."""
    if n == 1:
        return np.zeros((1, 2))
    circum = side / (2.0 * math.sin(math.pi / n))
    angles = np.arange(n) * 2.0 * math.pi / n
    return circum * np.stack([np.cos(angles), np.sin(angles)], axis=1)


class ClearanceGrid:
    """Cells whose centre is at least R + margin from every obstacle and the arena border.

    ``free[i, j]`` is the cell whose centre is ``((i + 0.5) res, (j + 0.5) res)``. Used by the
    generator's solvability check and by the guide-point planner (:mod:`core.guide`).
    """

    def __init__(self, polygons: Sequence[np.ndarray], spec: TeamSpec, resolution: float,
                 margin: float) -> None:
        self.res = resolution
        self.size = spec.arena_size
        self.m = int(math.ceil(spec.arena_size / resolution - 1e-9))
        self.need = spec.radius + margin
        c = (np.arange(self.m) + 0.5) * resolution
        self.centres = c
        x, y = np.meshgrid(c, c, indexing="ij")
        # The border counts even without walls: the arena is where the team lives.
        free = ((x >= self.need) & (x <= self.size - self.need)
                & (y >= self.need) & (y <= self.size - self.need))
        for poly in polygons:
            lo = poly.min(axis=0) - self.need
            hi = poly.max(axis=0) + self.need
            i0, j0 = np.maximum(np.floor(lo / resolution).astype(int), 0)
            i1, j1 = np.minimum(np.ceil(hi / resolution).astype(int) + 1, self.m)
            if i0 >= i1 or j0 >= j1:
                continue
            sub = np.stack([x[i0:i1, j0:j1].ravel(), y[i0:i1, j0:j1].ravel()], axis=1)
            keep = free[i0:i1, j0:j1].ravel()
            if not keep.any():
                continue
            dist = np.full(sub.shape[0], np.inf)
            dist[keep] = point_polygon_distance(sub[keep], poly)
            blocked = (dist < self.need).reshape(i1 - i0, j1 - j0)
            free[i0:i1, j0:j1] &= ~blocked
        self.free = free

    def cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index (i, j) of the cell containing each point (clipped to the grid)."""
        idx = np.clip(np.floor(np.asarray(points) / self.res).astype(int), 0, self.m - 1)
        return idx[..., 0], idx[..., 1]

    def component(self, seeds: np.ndarray) -> np.ndarray:
        """4-connected free cells reachable from the free cells among ``seeds`` (M, 2)."""
        reach = np.zeros_like(self.free)
        i, j = self.cells(seeds)
        reach[i, j] = self.free[i, j]
        while True:
            grown = reach.copy()
            grown[1:, :] |= reach[:-1, :]
            grown[:-1, :] |= reach[1:, :]
            grown[:, 1:] |= reach[:, :-1]
            grown[:, :-1] |= reach[:, 1:]
            grown &= self.free
            if np.array_equal(grown, reach):
                return reach
            reach = grown


def goal_formations(goal: Any, spec: TeamSpec, side: float) -> np.ndarray:
    """(C, N, 2) candidate team placements with centroid at ``goal``: polygon and line.

    The start-like N-gon of side ``side`` and the line of robots ``side`` apart, each in 12
    rotations 30 deg apart (C = 24). Used by the solvability test and the reference planner.
    """
    goal = np.asarray(goal, dtype=np.float64)
    n = spec.n_robots
    out = []
    for angle in np.arange(12) * math.pi / 6:
        out.append(_rotate(_formation(n, side), angle))
        line = (np.arange(n) - (n - 1) / 2.0)[:, None] * side
        out.append(line * np.array([math.cos(angle), math.sin(angle)]))
    return goal + np.stack(out)


def team_can_reach_goal(scenario: Scenario, spec: TeamSpec, resolution: float = 0.1,
                        margin: float = 0.1) -> bool:
    """Solvability test used by the generator (grid clearance map, no policy involved).

    True iff, on a grid of ``resolution`` cells, every robot's start cell and every robot cell of
    at least one team placement centred at the goal (the start-like N-gon or a line, side
    2R + margin, 12 rotations) lie in one 4-connected component of cells whose centre is at
    least R + margin from all obstacles and the arena border. With ``margin >= resolution /
    sqrt(2)`` each such grid path is a continuous path along which a robot disc of radius R
    touches nothing, so the centroid can reach the goal with the team in line formation.
    """
    grid = ClearanceGrid(scenario.obstacles, spec, resolution, margin)
    reach = grid.component(scenario.starts)
    si, sj = grid.cells(scenario.starts)
    if not reach[si, sj].all():
        return False
    candidates = goal_formations(scenario.goal, spec, 2 * spec.radius + margin)
    inside = np.all((candidates >= grid.need) & (candidates <= spec.arena_size - grid.need),
                    axis=(1, 2))
    gi, gj = grid.cells(candidates)
    return bool(np.any(inside & reach[gi, gj].all(axis=1)))


class _Attempt(Exception):
    """One rejection-sampling attempt failed; start over."""


def _sample_team(rng: np.random.Generator, spec: TeamSpec, p: RandomSceneParams
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Start positions (N, 2) and goal (2,) at least min_goal_distance apart."""
    n, radius, size = spec.n_robots, spec.radius, spec.arena_size
    for _ in range(200):
        side = rng.uniform(p.formation_side_min, p.formation_side_max)
        offsets = _rotate(_formation(n, side), rng.uniform(0, 2 * math.pi))
        offsets = offsets + rng.uniform(-p.formation_jitter, p.formation_jitter, (n, 2))
        offsets -= offsets.mean(axis=0)
        if n > 1:
            gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)[np.triu_indices(n, 1)]
            if gaps.min() < 2 * radius + 0.05 or gaps.max() > spec.comm_range - 0.05:
                continue
        pad = radius + p.start_clearance
        lo = pad - offsets.min(axis=0)
        hi = size - pad - offsets.max(axis=0)
        if np.any(lo >= hi):
            continue
        centroid = rng.uniform(lo, hi)
        gpad = radius + p.goal_clearance
        goal = rng.uniform(gpad, size - gpad, 2)
        if np.linalg.norm(goal - centroid) < max(p.min_goal_distance, spec.goal_eps * 1.01):
            continue
        return np.round(centroid + offsets, _ROUND_DECIMALS), np.round(goal, _ROUND_DECIMALS)
    raise _Attempt


def _sample_shapes(rng: np.random.Generator, spec: TeamSpec, p: RandomSceneParams
                   ) -> list[tuple[str, np.ndarray]]:
    """Kinds and polygons with sizes in range whose total area hits a drawn coverage target.

    The coverage target is drawn first (uniform in range); the count and the shapes are
    redrawn until the target is reachable with sizes in range (so scenes with few obstacles
    have lower coverage). With unit-diameter areas a_i and random u_i in [0, 1], sizes are
    ``s_i^2 = min(size_max^2, size_min^2 + lam * u_i * (size_max^2 - size_min^2))`` with the
    ``lam`` (bisection) that makes ``sum a_i s_i^2`` equal the target.
    """
    arena = spec.arena_size ** 2
    target = rng.uniform(p.coverage_min, p.coverage_max) * arena
    kinds = list(p.shape_weights)
    weights = np.array([p.shape_weights[k] for k in kinds])
    lo2, hi2 = p.size_min ** 2, p.size_max ** 2
    for _ in range(50):
        n = int(rng.integers(p.n_obstacles_min, p.n_obstacles_max + 1))
        if n == 0:
            if p.coverage_min == 0.0:
                return []
            continue
        chosen = rng.choice(len(kinds), size=n, p=weights / weights.sum())
        shapes = [(kinds[c], *_unit_shape(kinds[c], rng)) for c in chosen]
        areas = np.array([a for _, _, a in shapes])
        if not lo2 * areas.sum() <= target <= hi2 * areas.sum():
            continue
        u = rng.uniform(0.05, 1.0, n)

        def covered(lam: float) -> float:
            return float(np.dot(areas, np.minimum(hi2, lo2 + lam * u * (hi2 - lo2))))

        lam_lo, lam_hi = 0.0, 1.0 / float(u.min())
        for _ in range(40):
            mid = 0.5 * (lam_lo + lam_hi)
            lam_lo, lam_hi = (mid, lam_hi) if covered(mid) < target else (lam_lo, mid)
        sizes = np.sqrt(np.minimum(hi2, lo2 + lam_hi * u * (hi2 - lo2)))
        return [(kind, poly * size) for (kind, poly, _), size in zip(shapes, sizes)]
    raise _Attempt


def _place(poly: np.ndarray, centre: np.ndarray, angle: float) -> np.ndarray:
    """Rotate ``poly`` about its vertex mean, move it to ``centre``, round to 0.1 mm."""
    return np.round(_rotate(poly, angle) + centre, _ROUND_DECIMALS)


def _bounding_circle(poly: np.ndarray) -> tuple[np.ndarray, float]:
    """Vertex mean and the largest vertex distance from it."""
    centre = poly.mean(axis=0)
    return centre, float(np.max(np.linalg.norm(poly - centre, axis=1)))


def _fits(poly: np.ndarray, placed: list[tuple[np.ndarray, np.ndarray, float]],
          starts: np.ndarray, goal: np.ndarray, spec: TeamSpec, p: RandomSceneParams) -> bool:
    """Whether a placed polygon keeps all clearances (border, starts, goal, other obstacles).

    ``placed`` holds (polygon, centre, reach) of the obstacles already placed.
    """
    size = spec.arena_size
    if poly.min() < p.wall_gap or poly.max() > size - p.wall_gap:
        return False
    centre, reach = _bounding_circle(poly)
    points = np.vstack([starts, goal[None]])
    need = np.append(np.full(len(starts), spec.radius + p.start_clearance),
                     spec.radius + p.goal_clearance)
    near = np.linalg.norm(points - centre, axis=1) < reach + need
    if near.any() and np.any(point_polygon_distance(points[near], poly) < need[near]):
        return False
    close = [q for q, q_centre, q_reach in placed
             if math.dist(q_centre, centre) < reach + q_reach + p.obstacle_gap]
    if not close:
        return True
    edges = np.concatenate([_edges(q) for q in close])
    lo, hi = poly.min(axis=0) - p.obstacle_gap, poly.max(axis=0) + p.obstacle_gap
    keep = ((np.maximum(edges[:, 0], edges[:, 2]) >= lo[0])
            & (np.minimum(edges[:, 0], edges[:, 2]) <= hi[0])
            & (np.maximum(edges[:, 1], edges[:, 3]) >= lo[1])
            & (np.minimum(edges[:, 1], edges[:, 3]) <= hi[1]))
    if keep.any():
        gaps = geometry.segment_segment_distance(poly, np.roll(poly, -1, axis=0), edges[keep])
        if float(np.min(gaps)) < p.obstacle_gap:
            return False
    # No edge comes close, so each polygon lies wholly inside or outside the other.
    return not any(_inside(poly[:1], q)[0] or _inside(q[:1], poly)[0] for q in close)


def _segment_polygon_distance(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> float:
    """Distance from segment ab to a polygon region (0 if they meet)."""
    if _inside(a[None], poly)[0]:
        return 0.0
    return float(np.min(geometry.segment_segment_distance(a, b, _edges(poly))))


def _attempt(rng: np.random.Generator, spec: TeamSpec, p: RandomSceneParams
             ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """One rejection-sampling attempt: obstacles, starts, goal (raises _Attempt).

    A random obstacle of size >= blocker_size_min is placed first, across the straight
    start-goal line; the others follow largest first, uniformly in the arena.
    """
    starts, goal = _sample_team(rng, spec, p)
    centroid = starts.mean(axis=0)
    shapes = _sample_shapes(rng, spec, p)
    sizes = np.array([polygon_diameter(poly) for _, poly in shapes])
    order = list(np.argsort(-sizes, kind="stable"))
    if shapes:
        big = np.flatnonzero(sizes >= p.blocker_size_min)
        if big.size == 0:
            raise _Attempt
        blocker = int(rng.choice(big))
        order.remove(blocker)
        order.insert(0, blocker)
    placed: list[tuple[np.ndarray, np.ndarray, float]] = []
    direction = goal - centroid
    normal = np.array([-direction[1], direction[0]]) / max(np.linalg.norm(direction), 1e-12)
    size = spec.arena_size
    for rank, index in enumerate(order):
        poly = shapes[index][1]
        reach = float(np.max(np.linalg.norm(poly, axis=1)))
        for _ in range(p.placement_tries):
            if rank == 0:  # the blocker, across the straight start-goal line
                centre = centroid + rng.uniform(0.3, 0.7) * direction
                centre = centre + rng.uniform(-p.blocker_offset, p.blocker_offset) * normal
            else:
                lo, hi = reach + p.wall_gap, size - reach - p.wall_gap
                if lo >= hi:
                    raise _Attempt
                centre = rng.uniform(lo, hi, 2)
            candidate = _place(poly, centre, rng.uniform(0, 2 * math.pi))
            if _fits(candidate, placed, starts, goal, spec, p):
                placed.append((candidate, *_bounding_circle(candidate)))
                break
        else:
            raise _Attempt
    polygons = [q for q, _, _ in placed]
    if polygons and not any(polygon_diameter(q) >= p.blocker_size_min - 1e-3
                            and _segment_polygon_distance(centroid, goal, q)
                            <= p.blocker_distance for q in polygons):
        raise _Attempt
    return polygons, starts, goal


def random_scenario(seed: int, spec: TeamSpec,
                    params: RandomSceneParams | None = None) -> Scenario:
    """A random solvable scene, the same for the same (seed, spec, params).

    ``params`` defaults to ``config/random_scenes.yaml``. Raises :class:`ScenarioError` if no
    scene satisfies the constraints within ``params.max_attempts`` attempts.
    """
    p = _yaml_params() if params is None else params
    rng = np.random.default_rng(seed)
    source = f"generated:seed={seed}"
    for _ in range(p.max_attempts):
        try:
            polygons, starts, goal = _attempt(rng, spec, p)
        except _Attempt:
            continue
        scenario = Scenario(name=f"random_{seed}", obstacles=tuple(polygons), starts=starts,
                            goal=goal, headings=None, source=source)
        if not team_can_reach_goal(scenario, spec, p.grid_resolution, p.path_margin):
            continue
        # A bug check: every generated scene passes the loader's validation.
        return validate_scenario(scenario, spec)
    raise ScenarioError(f"{source}: no valid scene found in {p.max_attempts} attempts; "
                        "loosen config/random_scenes.yaml (coverage, sizes, goal distance)")


# --------------------------------------------------------------------------- suites


@functools.lru_cache(maxsize=8)
def _suite(name: str, spec: TeamSpec) -> tuple[Scenario, ...]:
    """Build a suite once per (name, spec)."""
    seeds = {"random100": RANDOM100_SEEDS, "validation200": VALIDATION200_SEEDS}.get(name)
    if seeds is not None:
        params = RandomSceneParams()
        return tuple(random_scenario(seed, spec, params) for seed in seeds)
    if name == "named":
        return tuple(load_scenario(n, spec) for n in NAMED_SCENARIOS)
    raise ScenarioError(f"evaluation suite {name!r}: unknown suite; known: {list(SUITES)}")


def evaluation_suite(name: str, spec: TeamSpec) -> list[Scenario]:
    """The fixed scenes of a suite: ``"random100"``, ``"named"`` or ``"validation200"``."""
    if name not in SUITES:
        raise ScenarioError(f"evaluation suite {name!r}: unknown suite; known: {list(SUITES)}")
    return list(_suite(name, spec))
