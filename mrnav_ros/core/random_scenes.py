"""The seeded random scene generator (the paper's Fig. "Random scenarios").

:func:`random_scenario` draws scenes from :class:`RandomSceneParams`
(``config/random_scenes.yaml`` documents every default): 4-10 convex and concave obstacles,
0.5-2.5 m across (size = diameter), covering 8-20 % of the arena (a target drawn first, met
exactly), at least one of them (>= 1 m across) on the straight line from the start centroid to
a goal >= 5 m away, and a solvability check on a clearance grid
(:func:`core.clearance.team_can_reach_goal`). It is rejection sampling, deterministic per seed
(``np.random.default_rng(seed)``) and pure numpy; about 30-50 ms CPU per scene here, about a
third of the laid-out scenes being rejected as unsolvable. Every generated scene passes
:func:`core.scenarios.validate_scenario`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mrnav_ros.core.clearance import team_can_reach_goal
from mrnav_ros.core.collision import point_polygon_distance, segment_segment_distance
from mrnav_ros.core.formations import ngon_formation
from mrnav_ros.core.geometry import (
    point_in_polygon,
    polygon_area,
    polygon_diameter,
    polygon_edges,
    rotate,
)
from mrnav_ros.core.metrics import connection_lengths
from mrnav_ros.core.scenarios import Scenario, ScenarioError, validate_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec, load_yaml_mapping

__all__ = [
    "CONCAVE_KINDS",
    "SHAPE_KINDS",
    "RandomSceneParams",
    "random_scenario",
]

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

_ROUND_DECIMALS = 4
"""Generated coordinates are rounded to 0.1 mm so suites hash the same on every platform."""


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


class _Attempt(Exception):
    """One rejection-sampling attempt failed; start over."""


def _sample_team(rng: np.random.Generator, spec: TeamSpec, p: RandomSceneParams
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Start positions (N, 2) and goal (2,) at least min_goal_distance apart.

    The start is a jittered regular N-gon of a side drawn in the formation range (N = 2: two
    robots that far apart); a draw whose pairs come within 2R + 0.05 m or whose team is not
    connected under ``spec.connectivity`` with 0.05 m to spare is drawn again (for N = 6 under
    the pairwise rule that keeps the sides below about 1.7 m).
    """
    n, radius, size = spec.n_robots, spec.radius, spec.arena_size
    for _ in range(200):
        side = rng.uniform(p.formation_side_min, p.formation_side_max)
        offsets = rotate(ngon_formation(n, side), rng.uniform(0, 2 * math.pi))
        offsets = offsets + rng.uniform(-p.formation_jitter, p.formation_jitter, (n, 2))
        offsets -= offsets.mean(axis=0)
        if n > 1:
            gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)[np.triu_indices(n, 1)]
            # The team starts connected under the spec's rule, with 5 cm to spare.
            spread = gaps.max() if spec.connectivity == "pairwise" \
                else connection_lengths(offsets, spec.connectivity).max()
            if gaps.min() < 2 * radius + 0.05 or spread > spec.comm_range - 0.05:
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
    return np.round(rotate(poly, angle) + centre, _ROUND_DECIMALS)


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
    edges = np.concatenate([polygon_edges(q) for q in close])
    lo, hi = poly.min(axis=0) - p.obstacle_gap, poly.max(axis=0) + p.obstacle_gap
    keep = ((np.maximum(edges[:, 0], edges[:, 2]) >= lo[0])
            & (np.minimum(edges[:, 0], edges[:, 2]) <= hi[0])
            & (np.maximum(edges[:, 1], edges[:, 3]) >= lo[1])
            & (np.minimum(edges[:, 1], edges[:, 3]) <= hi[1]))
    if keep.any():
        gaps = segment_segment_distance(poly, np.roll(poly, -1, axis=0), edges[keep])
        if float(np.min(gaps)) < p.obstacle_gap:
            return False
    # No edge comes close, so each polygon lies wholly inside or outside the other.
    return not any(point_in_polygon(poly[:1], q)[0] or point_in_polygon(q[:1], poly)[0]
                   for q in close)


def _segment_polygon_distance(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> float:
    """Distance from segment ab to a polygon region (0 if they meet)."""
    if point_in_polygon(a[None], poly)[0]:
        return 0.0
    return float(np.min(segment_segment_distance(a, b, polygon_edges(poly))))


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
