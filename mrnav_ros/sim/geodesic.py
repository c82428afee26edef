"""Geodesic goal distance: the progress of the training reward measured around obstacles.

Not in the paper. The paper's goal term pays the decrease of the centroid's straight-line
distance to the goal (``core.reward``). Every random100 scene puts an obstacle on that line, so
the straight-line potential has a trap in front of it: the sideways motion that goes round the
obstacle earns nothing, and backing out of a pocket is paid for as a loss. With
``progress: geodesic`` (``BatchedWorld(progress=...)``, world key ``progress`` of the sim config)
the same term pays the decrease of the centroid's shortest-path distance to the goal instead:
the path a single robot disc could take, on the generator's clearance grid. The goal reward,
the goal test and every other term are unchanged, and the sum of the progress over an episode
is still a difference of potentials (start minus end), so it rewards reaching the goal, not
wandering.

It is training-time knowledge only (centralized learning): the reward is computed by the
simulator, which knows the map; the policy still sees only its lidar and teammates.

The field of one scene and goal (:func:`goal_field`):

1. free cells: :class:`core.clearance.ClearanceGrid` with margin 0 (cell centres at least R from
   every obstacle and the border), plus the goal's own cell;
2. Dijkstra from the goal cell over the 16-neighbourhood with the corner rules of
   :func:`core.guide.cost_to_go` (same lengths, same answer, ``test/test_geodesic.py`` checks it);
3. the cells that are not free (within R of an obstacle, where a centroid can be when the team
   straddles an obstacle) get the cost of their *nearest* free cell plus the grid distance to it
   (through non-free cells). So the field is continuous where the free region ends, and the
   band in front of a gap too narrow for a robot keeps the cost of its own side: the team is
   not paid for pushing its centroid into a gap it cannot pass. The field jumps only along
   the middle of non-free regions, which a centroid reaches only with robots on both sides;
4. cells that do not connect to the goal stay ``inf``.

:meth:`GeodesicFields.distance` reads the field bilinearly between cell centres (nearest cell
where a corner is ``inf``) and returns NaN where it has no finite value; the world then falls
back to the straight-line progress for that step.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from heapq import heapify, heappop, heappush

import numba as nb
import numpy as np

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.guide import STEPS
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = ["PROGRESS_KINDS", "STEP_TABLE", "GeodesicFields", "field_from_free", "fill_unfree",
           "free_cells", "goal_field", "weighted_dijkstra"]

PROGRESS_KINDS = ("euclidean", "geodesic")
"""What the goal term's progress measures: the paper's straight line, or the shortest path."""

RESOLUTION = 0.1
"""Grid cell size of the fields [m]."""

# core.guide.STEPS (the 16-neighbourhood) as one float64 row per step for the kernels
# (also the teacher's, mrnav_ros.sim.teacher):
# (di, dj, length in cells, beside cell 1 (di, dj), beside cell 2 (di, dj), number of beside
# cells, 0 or 2).
STEP_TABLE = np.array([(di, dj, length, *(beside[0] if beside else (0, 0)),
                        *(beside[1] if beside else (0, 0)), len(beside))
                       for di, dj, length, beside in STEPS], dtype=np.float64)


@nb.njit(cache=True, fastmath=False)
def _free_at(free, i, j):  # pragma: no cover - numba
    m, n = free.shape
    return 0 <= i < m and 0 <= j < n and free[i, j]


@nb.njit(cache=True, fastmath=False)
def weighted_dijkstra(free, gi, gj, res, steps, weight, cost):  # pragma: no cover - numba
    """Shortest path costs [m] to (gi, gj) over free cells into ``cost`` (inf-filled).

    A step costs its length times the mean ``weight`` of the two cells it joins (all ones:
    plain path length).
    """
    m, n = free.shape
    done = np.zeros((m, n), np.bool_)
    heap = [(0.0, gi, gj)]
    cost[gi, gj] = 0.0
    while len(heap) > 0:
        c, i, j = heappop(heap)
        if done[i, j]:
            continue
        done[i, j] = True
        for k in range(steps.shape[0]):
            di = int(steps[k, 0])
            dj = int(steps[k, 1])
            a = i + di
            b = j + dj
            if not _free_at(free, a, b) or done[a, b]:
                continue
            if steps[k, 7] > 0 and not (
                    _free_at(free, i + int(steps[k, 3]), j + int(steps[k, 4]))
                    and _free_at(free, i + int(steps[k, 5]), j + int(steps[k, 6]))):
                continue
            nc = c + steps[k, 2] * res * 0.5 * (weight[i, j] + weight[a, b])
            if nc < cost[a, b]:
                cost[a, b] = nc
                heappush(heap, (nc, a, b))


@nb.njit(cache=True, fastmath=False)
def fill_unfree(free, res, steps, cost):  # pragma: no cover - numba
    """Give each non-free cell the cost of its nearest free cell plus the distance to it.

    Nearest by grid distance over the 16-neighbourhood, through non-free cells only. A cell
    takes the nearest free cell's cost, not the cheapest, so the band in front of a gap that a
    robot cannot pass never takes its cost from the far side of the gap.
    """
    m, n = free.shape
    heap = [(0.0, 0, 0, 0.0)]
    heap.pop()
    for i in range(m):
        for j in range(n):
            if not (free[i, j] and cost[i, j] < np.inf):
                continue
            # Only free cells with a non-free neighbour can be a nearest free cell.
            for k in range(steps.shape[0]):
                a = i + int(steps[k, 0])
                b = j + int(steps[k, 1])
                if 0 <= a < m and 0 <= b < n and not free[a, b]:
                    heap.append((0.0, i, j, cost[i, j]))
                    break
    heapify(heap)
    done = free.copy()
    dist = np.full((m, n), np.inf)
    while len(heap) > 0:
        d, i, j, base = heappop(heap)
        if not free[i, j]:
            if done[i, j]:
                continue
            done[i, j] = True
            cost[i, j] = base + d
        for k in range(steps.shape[0]):
            a = i + int(steps[k, 0])
            b = j + int(steps[k, 1])
            if a < 0 or a >= m or b < 0 or b >= n or done[a, b]:
                continue
            nd = d + steps[k, 2] * res
            if nd < dist[a, b]:
                dist[a, b] = nd
                heappush(heap, (nd, a, b, base))


def free_cells(scenario: Scenario, spec: TeamSpec, resolution: float = RESOLUTION) -> np.ndarray:
    """The cells a robot's centre may occupy: ``ClearanceGrid(margin=0).free`` ``(m, m)``."""
    return ClearanceGrid(scenario.obstacles, spec, resolution, 0.0).free


def field_from_free(free: np.ndarray, goal: np.ndarray,
                    resolution: float = RESOLUTION) -> np.ndarray:
    """The geodesic field towards ``goal`` on the free cells ``free`` (steps 2-4 above)."""
    goal = np.asarray(goal, dtype=np.float64)
    if goal.shape != (2,) or not np.isfinite(goal).all():
        raise ValueError(f"goal_field: goal must be a finite (2,) position, got {goal!r}")
    m = free.shape[0]
    gi, gj = np.clip(np.floor(goal / resolution).astype(int), 0, m - 1)
    free = free.copy()
    free[gi, gj] = True
    cost = np.full(free.shape, np.inf)
    weighted_dijkstra(free, int(gi), int(gj), float(resolution), STEP_TABLE,
                      np.ones(free.shape), cost)
    fill_unfree(free, float(resolution), STEP_TABLE, cost)
    return cost


def goal_field(scenario: Scenario, spec: TeamSpec, goal: np.ndarray | None = None,
               resolution: float = RESOLUTION) -> np.ndarray:
    """The geodesic distance [m] from every cell centre to ``goal`` (default: the scene's).

    ``(m, m)`` float64, ``m = ceil(arena_size / resolution)``; see the module docstring.
    """
    goal = np.asarray(scenario.goal if goal is None else goal, dtype=np.float64)
    return field_from_free(free_cells(scenario, spec, resolution), goal, resolution)


class GeodesicFields:
    """One geodesic field per environment of a batched world, and the centroid lookup.

    ``assign(env, key, scenario, goal)`` installs the field of an environment's new scene
    (``scenario`` is a callable, called only on a cache miss). With a key (the bank scene index
    of a pool or list source) the field of that scene and goal is cached (least recently used,
    ``cache_size`` fields of 40 kB each).
    """

    def __init__(self, spec: TeamSpec, n_envs: int, resolution: float = RESOLUTION,
                 cache_size: int = 8192) -> None:
        self.spec = spec
        self.res = float(resolution)
        self.m = int(math.ceil(spec.arena_size / resolution - 1e-9))
        self.fields = np.full((int(n_envs), self.m, self.m), np.inf, np.float32)
        self.cache_size = int(cache_size)
        self._cache: collections.OrderedDict[tuple[int, bytes], np.ndarray] = \
            collections.OrderedDict()
        # The free cells per key: a goal curriculum asks for several goals in one scene.
        self._free: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self.computed = 0
        """Fields computed so far (cache misses)."""

    def field(self, key: int | None, scenario: Callable[[], Scenario],
              goal: np.ndarray) -> np.ndarray:
        """The float32 field of ``scenario()`` towards ``goal`` (cached under ``key``).

        ``scenario`` is called only when the field is not cached.
        """
        goal = np.asarray(goal, dtype=np.float32)
        full = None if key is None else (int(key), goal.tobytes())
        if full is not None and full in self._cache:
            self._cache.move_to_end(full)
            return self._cache[full]
        if key is None:
            free = free_cells(scenario(), self.spec, self.res)
        else:
            free = self._free.get(int(key))
            if free is None:
                free = self._free[int(key)] = free_cells(scenario(), self.spec, self.res)
            self._free.move_to_end(int(key))
            while len(self._free) > self.cache_size:
                self._free.popitem(last=False)
        out = field_from_free(free, goal.astype(np.float64), self.res).astype(np.float32)
        self.computed += 1
        if full is not None:
            self._cache[full] = out
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return out

    def assign(self, env: int, key: int | None, scenario: Callable[[], Scenario],
               goal: np.ndarray) -> None:
        """Install the field of environment ``env``."""
        self.fields[env] = self.field(key, scenario, goal)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Geodesic distance ``(B,)`` float64 of one point per environment ``(B, 2)``.

        Bilinear between cell centres; the nearest cell's value where one of the four corners
        is ``inf``; NaN where that is ``inf`` too (or the point is not finite).
        """
        p = np.asarray(points, dtype=np.float64)
        b = self.fields.shape[0]
        if p.shape != (b, 2):
            raise ValueError(f"GeodesicFields.distance: points must have shape ({b}, 2), "
                             f"got {p.shape}")
        ok = np.isfinite(p).all(axis=1)
        cell = np.where(ok[:, None], p, 0.0) / self.res  # in cells; non-finite points at 0
        u = cell - 0.5
        top = self.m - 1
        i0 = np.clip(np.floor(u).astype(np.int64), 0, top - 1)
        f = np.clip(u - i0, 0.0, 1.0)
        rows = np.arange(b)
        c00 = self.fields[rows, i0[:, 0], i0[:, 1]].astype(np.float64)
        c10 = self.fields[rows, i0[:, 0] + 1, i0[:, 1]].astype(np.float64)
        c01 = self.fields[rows, i0[:, 0], i0[:, 1] + 1].astype(np.float64)
        c11 = self.fields[rows, i0[:, 0] + 1, i0[:, 1] + 1].astype(np.float64)
        fx, fy = f[:, 0], f[:, 1]
        with np.errstate(invalid="ignore"):
            bilinear = ((1 - fx) * (1 - fy) * c00 + fx * (1 - fy) * c10
                        + (1 - fx) * fy * c01 + fx * fy * c11)
        near = np.clip(np.floor(cell).astype(np.int64), 0, top)
        nearest = self.fields[rows, near[:, 0], near[:, 1]].astype(np.float64)
        out = np.where(np.isfinite(bilinear), bilinear, nearest)
        return np.where(ok & np.isfinite(out), out, np.nan)
