"""Navigation scenarios: the Scenario type, its YAML file schema, validation, the named scenes.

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
    team_starts:                # optional: the starts for other team sizes, N -> N centres;
      5: [[x, y], ...]          # load_scenario takes them for a spec of that n_robots (the
                                # obstacles and the goal are shared; not with headings)

Validation (:func:`validate_scenario`, run by :func:`load_scenario` and on every generated
scene): each polygon is valid (``core.geometry.validate_polygon``) and inside the arena;
there are ``spec.n_robots`` starts; each start disc (radius R) lies inside the arena and overlaps
no obstacle and no wall (``core.collision``'s rule: closer than R is an overlap, exactly
touching is not); no two robots overlap (distance < 2R, per ``core.collision.robots_collide``);
every pair of robots starts within the communication range d (a team that starts disconnected
is rejected: the connectivity term would punish it before it moved; with
``spec.connectivity = "mst"`` every edge of the team's minimum spanning tree); the goal lies
at least goal_eps inside the arena and its goal_eps disc overlaps no obstacle; the start
centroid is not already in the goal zone. Errors are :class:`ScenarioError` and read
``<file>: field '<field>': <what is wrong>``.

Random scenes come from :mod:`mrnav_ros.core.random_scenes`, the fixed benchmark suites from
:mod:`mrnav_ros.core.suites`, the clearance grid from :mod:`mrnav_ros.core.clearance`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from mrnav_ros.core import collision, geometry
from mrnav_ros.core.metrics import connection_lengths
from mrnav_ros.core.spec import ConfigError, TeamSpec, load_yaml_mapping

__all__ = [
    "NAMED_SCENARIOS",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "named_scenarios",
    "save_scenario",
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

_SCENARIO_KEYS = ("name", "obstacles", "starts", "goal", "headings", "team_starts")
_OBSTACLE_KEYS = ("vertices",)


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


def _team_starts(value: Any, where: str) -> dict[int, list[list[float]]]:
    """The ``team_starts`` mapping ``N -> N points`` from YAML (structure only)."""
    if not isinstance(value, dict):
        raise _fail(where, "team_starts", f"expected a mapping N -> [[x, y], ...], got {value!r}")
    out = {}
    for key, points in value.items():
        if isinstance(key, bool) or not isinstance(key, int) or key < 1:
            raise _fail(where, "team_starts", f"keys are team sizes (integers >= 1), got {key!r}")
        field = f"team_starts[{key}]"
        out[key] = _point_list(points, field, where)
        if len(out[key]) != key:
            raise _fail(where, field, f"expected {key} starts, got {len(out[key])}")
    return out


def _scenario_from_mapping(data: Mapping[str, Any], where: str, default_name: str,
                           n_robots: int | None = None) -> Scenario:
    """Parse the file schema into a Scenario (structure only; see validate_scenario).

    ``n_robots`` (the team size to load the scene for) picks ``team_starts[n_robots]`` when
    ``starts`` holds another number of robots; None: ``starts``.
    """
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
    if data.get("team_starts") is not None:
        if headings is not None:
            raise _fail(where, "team_starts", "not allowed with fixed headings (they are for "
                                              "the team of 'starts')")
        sized = _team_starts(data["team_starts"], where)
        if n_robots is not None and n_robots != len(starts):
            if n_robots not in sized:
                raise _fail(where, "team_starts", f"no starts for a team of {n_robots} robots "
                                                  f"(has {sorted({len(starts), *sized})})")
            starts = sized[n_robots]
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
        if collision.circle_hits_obstacles(centre, radius, _polygon_set([poly], spec, where)):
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
    hits = np.asarray(collision.circle_hits_obstacles(starts, radius, obstacles))
    if hits.any():
        i = int(np.argmax(hits))
        j = _first_hit(starts[i], radius, polygons, spec, where)
        raise _fail(where, f"starts[{i}]", f"robot overlaps obstacle {j}")
    if n > 1:
        gaps = np.linalg.norm(starts[:, None, :] - starts[None, :, :], axis=-1)
        iu = np.triu_indices(n, 1)
        if bool(np.any(collision.robots_collide(starts, radius))):
            k = int(np.argmin(gaps[iu]))
            i, j = int(iu[0][k]), int(iu[1][k])
            raise _fail(where, f"starts[{j}]",
                        f"robot overlaps robot {i} (distance {gaps[i, j]:.3f} m, "
                        f"needs >= 2R = {2 * radius:g} m)")
        k = int(np.argmax(gaps[iu]))
        i, j = int(iu[0][k]), int(iu[1][k])
        if spec.connectivity == "pairwise" and gaps[i, j] > spec.comm_range:
            raise _fail(where, f"starts[{j}]",
                        f"robot is {gaps[i, j]:.3f} m from robot {i}, beyond the communication "
                        f"range d = {spec.comm_range:g} m (the team must start connected)")
        longest = float(connection_lengths(starts, spec.connectivity).max())
        if longest > spec.comm_range:
            raise _fail(where, "starts",
                        f"the team's minimum spanning tree has an edge of {longest:.3f} m, "
                        f"beyond the communication range d = {spec.comm_range:g} m (the team "
                        f"must start connected)")
    goal = scenario.goal
    eps = spec.goal_eps
    if not np.all((goal >= eps) & (goal <= size - eps)):
        raise _fail(where, "goal", f"goal ({goal[0]:g}, {goal[1]:g}) is not inside the arena "
                                   f"[{eps:g}, {size - eps:g}]^2")
    for j, poly in enumerate(polygons):
        if bool(np.asarray(geometry.point_in_polygon(goal, poly))):
            raise _fail(where, "goal", f"goal lies inside obstacle {j}")
    if collision.circle_hits_obstacles(goal, eps, obstacles):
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
    scenario = _scenario_from_mapping(data, where, default_name=path.stem,
                                      n_robots=spec.n_robots)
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
