"""The map-aware teacher's fields, per scene and per batch (:mod:`mrnav_ros.sim.teacher`).

Per scene and goal (:func:`scene_fields`, computed once and cached per scene):

1. ``clearance``: each grid cell centre's distance to the nearest obstacle or arena border,
   less R (so a robot centred there keeps that much air; negative where it would touch).
2. **Places.** With a plan (the reference planner's, :mod:`mrnav_ros.baselines.planner`),
   robot i's place is its planned end and its route its planned track. Without one,
   :func:`goal_placement` takes the placement around the goal (N-gon or line, several sides
   and turns) whose places keep ``slot_clearance`` of air and are cheapest to reach from the
   start centroid, and :func:`team_route` is one route for the whole team.
3. ``cost``: per place, the shortest path cost to it over the cells with ``clearance >= 0``
   (the 16-neighbourhood of :mod:`mrnav_ros.sim.geodesic`), where a step costs its length
   times ``1 + clearance_weight * (1 - clearance / clearance_pref)^2`` near obstacles and
   times ``1 + route_weight * (distance from the route - route_width)`` away from the route.
   So paths keep about ``clearance_pref`` of air where there is room, still pass gaps that
   only just fit a robot, and all robots go round an obstacle on the same side. Cells a robot
   centre cannot occupy get the cost of their nearest free cell plus the distance to it (as the
   geodesic progress does), so a state against a wall still has a way out.

:class:`TeacherFields` holds the fields of every environment of a batch, computes them once
per scene (about 140 ms) and caches them; its :meth:`~TeacherFields.actions` is the teacher's
label for the batch's state (:func:`mrnav_ros.sim.teacher.teacher_actions`).
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from mrnav_ros.core.collision import point_polygon_distance
from mrnav_ros.core.formations import goal_formations
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.geodesic import STEP_TABLE, fill_from_nearest, nearest_free, weighted_dijkstra
from mrnav_ros.sim.teacher import TeacherConfig, descend, teacher_actions

__all__ = ["SceneFields", "TeacherFields", "clearance_grid", "goal_placement", "plan_fields",
           "scene_fields", "team_route"]


@dataclasses.dataclass(frozen=True)
class SceneFields:
    """The teacher's grids of one scene and goal, ``(m, m)`` float32 each."""

    cost: np.ndarray
    """``(N, m, m)`` clearance-weighted path cost to each slot [m] (inf: not connected)."""
    clearance: np.ndarray
    """``(m, m)`` distance from the cell centre to the nearest obstacle or border, less R [m]."""
    slots: np.ndarray
    """``(N, 2)`` the goal placement: where the robots stand when the centroid is on the goal."""
    fixed: bool = False
    """Robot i always heads for slot i (fields from a plan); else the cheapest assignment."""
    route: np.ndarray | None = None
    """``(K, 2)`` the route the fields prefer (robot 0's with a plan) [m]."""


def clearance_grid(scenario: Scenario, spec: TeamSpec, resolution: float) -> np.ndarray:
    """Distance [m] from every cell centre to the nearest obstacle or border, less R."""
    m = int(math.ceil(spec.arena_size / resolution - 1e-9))
    c = (np.arange(m) + 0.5) * resolution
    x, y = np.meshgrid(c, c, indexing="ij")
    dist = np.minimum(np.minimum(x, spec.arena_size - x), np.minimum(y, spec.arena_size - y))
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    for poly in scenario.obstacles:
        dist = np.minimum(dist, point_polygon_distance(pts, np.asarray(poly)).reshape(m, m))
    return dist - spec.radius


def scene_fields(scenario: Scenario, spec: TeamSpec, goal: np.ndarray | None = None,
                 config: TeacherConfig | None = None,
                 plan: np.ndarray | None = None) -> SceneFields:
    """The teacher's cost and clearance grids of ``scenario`` towards ``goal``.

    With ``plan`` (``(K + 1, N, 2)`` positions, e.g. the reference planner's
    :attr:`baselines.planner.TeamPlan.positions`), robot i's place is the plan's last position
    of robot i and its field prefers robot i's planned track (fixed assignment); without, the
    places come from :func:`goal_placement` and every field prefers the team's route.
    """
    cfg = config or TeacherConfig()
    goal = np.asarray(scenario.goal if goal is None else goal, dtype=np.float64)
    clear = clearance_grid(scenario, spec, cfg.resolution)
    return plan_fields(clear, goal, scenario.start_centroid, spec, cfg, plan=plan)


def plan_fields(clear: np.ndarray, goal: np.ndarray, start: np.ndarray, spec: TeamSpec,
                config: TeacherConfig, plan: np.ndarray | None = None,
                slots: np.ndarray | None = None) -> SceneFields:
    """The teacher's fields on the clearance grid ``clear (m, m)``, the team at ``start``.

    The one definition behind :func:`scene_fields` (the map's clearance) and the sensed
    teacher (:mod:`mrnav_ros.sim.sensed_teacher`, the clearance of what the team has sensed).
    ``start`` is the team centroid the route and the placement are planned from; ``slots``
    keeps a placement chosen before instead of choosing one; ``plan`` as in
    :func:`scene_fields`.
    """
    cfg = config
    goal = np.asarray(goal, dtype=np.float64)
    if goal.shape != (2,) or not np.isfinite(goal).all():
        raise ValueError(f"scene_fields: goal must be a finite (2,) position, got {goal!r}")
    res = cfg.resolution
    clear = np.asarray(clear, dtype=np.float64)
    air = np.clip(clear / cfg.clearance_pref, 0.0, 1.0)
    weight = 1.0 + cfg.clearance_weight * (1.0 - air) ** 2
    m = clear.shape[0]
    centres = (np.arange(m) + 0.5) * res
    if plan is not None:
        plan = np.asarray(plan, dtype=np.float64)
        if plan.ndim != 3 or plan.shape[1:] != (spec.n_robots, 2) or len(plan) < 1 \
                or not np.isfinite(plan).all():
            raise ValueError(f"scene_fields: plan must be finite (K + 1, {spec.n_robots}, 2) "
                             f"positions, got shape {plan.shape}")
        slots = plan[-1].copy()
        routes = [plan[:, i] for i in range(spec.n_robots)]
    else:
        if slots is None:
            slots = goal_placement(goal, clear, spec, cfg, start_cost(start, clear, weight, res))
        routes = [team_route(start, goal, clear, weight, res)] * spec.n_robots
    by_route: dict[int, np.ndarray] = {}  # without a plan every robot shares one route
    for route in routes:
        if id(route) not in by_route:
            by_route[id(route)] = weight if cfg.route_weight <= 0 else weight * (
                1.0 + cfg.route_weight * np.clip(
                    polyline_distance(centres, route, 0.5 * res, cfg.route_width + cfg.route_cap)
                    - cfg.route_width, 0.0, cfg.route_cap))
    weights = [by_route[id(route)] for route in routes]
    cost = np.full((len(slots), m, m), np.inf)
    nearest = None  # (free, reachable, source, dist): slots in one free region share it
    for k, slot in enumerate(slots):
        free = clear >= 0.0
        gi, gj = np.clip(np.floor(slot / res).astype(int), 0, m - 1)
        free[gi, gj] = True
        weighted_dijkstra(free, int(gi), int(gj), float(res), STEP_TABLE, weights[k], cost[k])
        reachable = free & np.isfinite(cost[k])
        if nearest is None or not (np.array_equal(free, nearest[0])
                                   and np.array_equal(reachable, nearest[1])):
            nearest = (free, reachable,
                       *nearest_free(free, reachable, float(res), STEP_TABLE))
        fill_from_nearest(nearest[2], nearest[3], cost[k])
    return SceneFields(cost.astype(np.float32), clear.astype(np.float32), np.array(slots),
                       plan is not None, routes[0])


def team_route(start: np.ndarray, goal: np.ndarray, clear: np.ndarray, weight: np.ndarray,
               res: float) -> np.ndarray:
    """``(K, 2)`` the path of least ``weight`` cost from ``start`` (a centroid) to the goal.

    It starts at the free cell nearest the start centroid: one corridor for the whole team.
    """
    m = clear.shape[0]
    free = clear >= 0.0
    gi, gj = np.clip(np.floor(goal / res).astype(int), 0, m - 1)
    free[gi, gj] = True
    cost = np.full((m, m), np.inf)
    # The search may end at the free cell nearest the start: if it connects to the goal it is
    # also the connected cell nearest the start, and the descent from it only reads cells the
    # search has settled (weighted_dijkstra's ``stop``).
    near = _nearest_cell(free, start, res)
    stop = -1 if near is None else int(near[0]) * m + int(near[1])
    if not weighted_dijkstra(free, int(gi), int(gj), float(res), STEP_TABLE, weight, cost,
                             stop):
        near = _nearest_cell(np.isfinite(cost), start, res)
    centres = (np.arange(m) + 0.5) * res
    if near is None:
        return np.asarray(goal, dtype=np.float64)[None]
    path = np.empty((m * m, 2))
    count, _ = descend(cost, clear, STEP_TABLE, centres[near[0]], centres[near[1]],
                        float(goal[0]), float(goal[1]), res, np.inf, path)
    return np.vstack([[centres[near[0]], centres[near[1]]], path[:count]])


def polyline_distance(centres: np.ndarray, route: np.ndarray, step: float = 0.05,
                      limit: float = np.inf) -> np.ndarray:
    """``(m, m)`` distance [m] from every grid cell centre to the polyline ``route (K, 2)``.

    The polyline is sampled every ``step`` at most, and a cell's distance is to the nearest
    sample. Distances of ``limit`` or more read ``limit`` (the route cost clips them there).
    """
    route = np.asarray(route, dtype=np.float64)
    a, delta = route[:-1], np.diff(route, axis=0)
    k = np.maximum(1, np.ceil(np.hypot(delta[:, 0], delta[:, 1]) / step)).astype(np.int64)
    seg = np.repeat(np.arange(len(k)), k)  # sample s lies on segment seg[s], at n[s] / k
    n = np.arange(len(seg)) - np.repeat(np.cumsum(k) - k, k) + 1
    dense = np.vstack([route[:1], a[seg] + delta[seg] * (n / k[seg])[:, None]])
    dense = np.ascontiguousarray(dense[np.argsort(dense[:, 1], kind="stable")])
    dist = np.full((len(centres), len(centres)), float(limit))
    _nearest_point_distance(np.asarray(centres, np.float64), dense, float(limit), dist)
    return dist


@nb.njit(cache=True, fastmath=False)
def _nearest_point_distance(centres, points, limit, dist):  # pragma: no cover - numba
    """``dist[i, j]`` = least of ``limit`` and the distances from the cell to ``points``.

    The cell's centre is (centres[i], centres[j]); ``points`` are sorted by y. Along one grid
    row (x fixed) the squared distance to point k is the parabola ``(y - y_k)^2 + (x -
    x_k)^2`` in y, so the nearest point at each cell of the row is the parabola on the lower
    envelope there (the 1-D distance transform of Felzenszwalb and Huttenlocher, with the
    parabolas' vertices anywhere): O(K + m) per row instead of O(K m). The envelope's pick and
    its two neighbours are measured with ``math.hypot``, so rounding in the envelope's
    crossings cannot change the result beyond the last bit of a near tie.
    """
    m = centres.shape[0]
    n = points.shape[0]
    keep = np.empty(n, dtype=np.int64)
    offset = np.empty(n)
    env = np.empty(n, dtype=np.int64)
    cross = np.empty(n + 1)
    for i in range(m):
        x = centres[i]
        count = 0
        for k in range(n):  # a point beyond the limit in x cannot beat it anywhere on the row
            dx = x - points[k, 0]
            if abs(dx) < limit:
                keep[count] = k
                offset[k] = dx * dx
                count += 1
        if count == 0:
            continue
        top = 0
        env[0] = keep[0]
        cross[0] = -np.inf
        cross[1] = np.inf
        for c in range(1, count):
            q = keep[c]
            yq = points[q, 1]
            fq = offset[q] + yq * yq
            while True:
                v = env[top]
                yv = points[v, 1]
                if yq == yv:  # the same vertex: the lower parabola wins everywhere
                    if offset[q] < offset[v]:
                        if top == 0:
                            env[0] = q
                            break
                        top -= 1
                        continue
                    break
                s = (fq - (offset[v] + yv * yv)) / (2.0 * (yq - yv))
                if s <= cross[top] and top > 0:
                    top -= 1
                    continue
                top += 1
                env[top] = q
                cross[top] = s
                cross[top + 1] = np.inf
                break
        e = 0
        for j in range(m):
            y = centres[j]
            while cross[e + 1] < y:
                e += 1
            best = dist[i, j]
            for f in range(max(e - 1, 0), min(e + 2, top + 1)):
                k = env[f]
                d = math.hypot(x - points[k, 0], y - points[k, 1])
                if d < best:
                    best = d
            dist[i, j] = best


def start_cost(start: np.ndarray, clear: np.ndarray, weight: np.ndarray,
               res: float) -> np.ndarray:
    """``(m, m)`` path cost of ``weight`` from the free cell nearest ``start``."""
    free = clear >= 0.0
    cost = np.full(free.shape, np.inf)
    near = _nearest_cell(free, start, res)
    if near is not None:
        weighted_dijkstra(free, int(near[0]), int(near[1]), float(res), STEP_TABLE, weight,
                          cost)
    return cost


def _nearest_cell(cells: np.ndarray, point: np.ndarray, res: float) -> np.ndarray | None:
    """Index ``(2,)`` of the ``True`` cell of ``cells`` whose centre is nearest ``point``."""
    idx = np.argwhere(cells)
    if len(idx) == 0:
        return None
    centres = (idx + 0.5) * res
    return idx[int(np.argmin(np.hypot(*(centres - np.asarray(point, np.float64)).T)))]


def goal_placement(goal: np.ndarray, clear: np.ndarray, spec: TeamSpec,
                   config: TeacherConfig, from_start: np.ndarray | None = None) -> np.ndarray:
    """``(N, 2)`` places around ``goal`` with their centroid on it, clear of obstacles.

    The candidates are :func:`core.scenarios.goal_formations` at every side in
    ``config.slot_sides``, each also turned by 15 deg (48 per side). Of those whose every
    place keeps ``slot_clearance`` of air (or, where none does, 0.02 m), the one with the
    least sum of squared ``from_start`` costs at its places (the team's way in; without it,
    the most air at the tightest place). No placement fits at all: every robot's place is the
    goal itself (the spacing terms then share it out).
    """
    res = config.resolution
    m = clear.shape[0]
    goal = np.asarray(goal, dtype=np.float64)
    c, s = math.cos(math.pi / 12), math.sin(math.pi / 12)
    turn = np.array([[c, s], [-s, c]])
    cand = []
    for side in config.slot_sides:
        base = goal_formations(goal, spec, side)
        cand += [base, goal + (base - goal) @ turn]
    cand = np.concatenate(cand)
    inside = ((cand >= 0) & (cand <= spec.arena_size)).all(axis=(1, 2))
    idx = np.clip(np.floor(cand / res).astype(int), 0, m - 1)
    air = np.where(inside, clear[idx[..., 0], idx[..., 1]].min(axis=1), -np.inf)
    for bar in (config.slot_clearance, min(0.02, config.slot_clearance)):
        ok = air >= bar
        if not ok.any():
            continue
        if from_start is None:
            return cand[int(np.argmax(air))]
        travel = (from_start[idx[..., 0], idx[..., 1]] ** 2).sum(axis=1)
        travel = np.where(ok & np.isfinite(travel), travel, np.inf)
        if np.isfinite(travel).any():
            return cand[int(np.argmin(travel))]
    return np.repeat(goal[None], spec.n_robots, axis=0)


class TeacherFields:
    """The teacher's grids for every environment of a batch, cached per scene key."""

    def __init__(self, spec: TeamSpec, n_envs: int, config: TeacherConfig | None = None,
                 cache_size: int = 4096) -> None:
        self.spec = spec
        self.config = config or TeacherConfig()
        self.m = int(math.ceil(spec.arena_size / self.config.resolution - 1e-9))
        n = spec.n_robots
        self.cost = np.full((int(n_envs), n, self.m, self.m), np.inf, np.float32)
        self.slots = np.zeros((int(n_envs), n, 2), np.float64)
        self.fixed = np.zeros(int(n_envs), np.bool_)
        self.clearance = np.zeros((int(n_envs), self.m, self.m), np.float32)
        self.goal = np.zeros((int(n_envs), 2), np.float64)
        self.cache_size = int(cache_size)
        self._cache: dict[tuple[int, bytes], SceneFields] = {}
        self.computed = 0
        """Fields computed so far (cache misses)."""

    @property
    def n_envs(self) -> int:
        """Environments of the batch."""
        return int(self.cost.shape[0])

    def assign(self, env: int, scenario: Scenario, goal: np.ndarray | None = None,
               key: int | None = None, plan: np.ndarray | None = None) -> None:
        """Install the grids of environment ``env`` (cached under ``key`` when given)."""
        goal = np.asarray(scenario.goal if goal is None else goal, dtype=np.float64)
        full = None if key is None else (int(key), goal.astype(np.float32).tobytes())
        fields = self._cache.get(full) if full is not None else None
        if fields is None:
            fields = scene_fields(scenario, self.spec, goal, self.config, plan)
            self.computed += 1
            if full is not None:
                if len(self._cache) >= self.cache_size:
                    self._cache.pop(next(iter(self._cache)))
                self._cache[full] = fields
        self.cost[env] = fields.cost
        self.clearance[env] = fields.clearance
        self.slots[env] = fields.slots
        self.fixed[env] = fields.fixed
        self.goal[env] = goal

    def actions(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Body-frame teacher commands ``(B, N, 2)`` float32 for positions ``(B, N, 2)``."""
        return teacher_actions(positions, headings, self.slots, self.cost, self.clearance,
                               self.spec, self.config, self.fixed)
