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

import numba as nb
import numpy as np

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.guide import STEPS
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = ["PROGRESS_KINDS", "STEP_TABLE", "GeodesicFields", "field_from_free",
           "fill_from_nearest", "fill_unfree", "free_cells", "goal_field", "nearest_free",
           "weighted_dijkstra"]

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
def _sift_up(heap, where, key, s):  # pragma: no cover - numba
    """Move heap entry ``s`` up while it orders before its parent (by ``key``, then cell)."""
    c = heap[s]
    while s > 0:
        p = (s - 1) >> 1
        q = heap[p]
        if key[q] < key[c] or (key[q] == key[c] and q < c):
            break
        heap[s] = q
        where[q] = s
        s = p
    heap[s] = c
    where[c] = s


@nb.njit(cache=True, fastmath=False)
def _pop(heap, where, key, size):  # pragma: no cover - numba
    """Remove and return the first cell of the heap of ``size`` entries (by ``key``, then cell).

    An indexed binary heap over flat cell numbers: ``where[cell]`` is the cell's entry (-1:
    not in the heap), so a cell is held once and lowering its key moves it up
    (:func:`_sift_up`). The order is total, so the cells leave in the order of Python's
    ``heapq`` on ``(key, i, j)`` tuples.
    """
    top = heap[0]
    where[top] = -1
    size -= 1
    if size == 0:
        return top
    c = heap[size]
    s = 0
    while True:
        child = 2 * s + 1
        if child >= size:
            break
        r = child + 1
        if r < size and (key[heap[r]] < key[heap[child]]
                         or (key[heap[r]] == key[heap[child]] and heap[r] < heap[child])):
            child = r
        q = heap[child]
        if key[c] < key[q] or (key[c] == key[q] and c < q):
            break
        heap[s] = q
        where[q] = s
        s = child
    heap[s] = c
    where[c] = s
    return top


@nb.njit(cache=True, fastmath=False)
def _offsets(steps):  # pragma: no cover - numba
    """``steps`` (:data:`STEP_TABLE`) as int64 rows: di, dj, beside count, beside cells."""
    off = np.empty((steps.shape[0], 7), np.int64)
    for k in range(steps.shape[0]):
        off[k, 0] = int(steps[k, 0])
        off[k, 1] = int(steps[k, 1])
        off[k, 2] = int(steps[k, 7])
        for q in range(4):
            off[k, 3 + q] = int(steps[k, 3 + q])
    return off


BUCKETS_MAX = 1 << 20
"""Most buckets :func:`weighted_dijkstra` keeps; weights spread wider use the heap."""


@nb.njit(cache=True, fastmath=False)
def weighted_dijkstra(free, gi, gj, res, steps, weight, cost,
                      stop=-1):  # pragma: no cover - numba
    """Shortest path costs [m] to (gi, gj) over free cells into ``cost`` (inf-filled).

    A step costs its length times the mean ``weight`` of the two cells it joins (all ones:
    plain path length). Steps cost more than nothing, so every cell's cost is the least,
    over its neighbours of lower cost, of theirs plus the step: the answer does not depend
    on the order in which cells of equal cost are settled.

    The queue is Dial's bucket queue: buckets half the cheapest step wide, so a step always
    lands at least one bucket on (rounding included), every cell of the lowest bucket is final
    and may leave in any order, and a cell goes in and out in O(1). Weights that are not
    positive and finite, or spread over more than :data:`BUCKETS_MAX` buckets, use the
    indexed heap (:func:`_pop`) instead; both give the same costs.

    ``stop`` (a flat cell number ``i * n + j``, -1: none) ends the search once that cell is
    settled. Every cell cheaper than it is then final and every other cell holds inf or more
    than its final cost, at least the stop cell's: a greedy descent from the stop cell
    (:func:`mrnav_ros.sim.teacher.descend`) takes the same path as on the whole field.
    Returns whether the search ended there.
    """
    m, n = free.shape
    off = _offsets(steps)
    half = np.empty(off.shape[0])
    for k in range(off.shape[0]):
        half[k] = steps[k, 2] * res * 0.5
    ok = free.ravel()
    w = weight.ravel()
    flat = cost.reshape(m * n)
    done = np.zeros(m * n, np.bool_)
    # The bucket width: half the cheapest step between free cells.
    low, high = np.inf, 0.0
    for u in range(m * n):
        if ok[u]:
            low = min(low, w[u])
            high = max(high, w[u])
    step_low, step_high = np.inf, 0.0
    for k in range(off.shape[0]):
        step_low = min(step_low, 2.0 * half[k])
        step_high = max(step_high, 2.0 * half[k])
    width = 0.5 * step_low * low
    span = step_high * high / width if width > 0 else np.inf
    buckets = width > 0 and math.isfinite(width) and span < BUCKETS_MAX
    count = int(span) + 2 if buckets else 1
    head = np.full(count, -1, np.int64)  # bucket queue: a list of entries per bucket
    cell = np.empty(16 * m * n + 1 if buckets else 1, np.int64)
    after = np.empty(cell.shape[0], np.int64)
    heap = np.empty(1 if buckets else m * n, np.int64)  # or the indexed heap
    where = np.full(heap.shape[0], -1, np.int64)
    start = gi * n + gj
    flat[start] = 0.0
    cell[0], after[0], head[0] = start, -1, 0
    heap[0] = start
    if not buckets:
        where[start] = 0
    queued, used, bucket = 1, 1, 0
    while queued > 0:
        if buckets:
            entry = head[bucket % count]
            if entry < 0:
                bucket += 1
                continue
            head[bucket % count] = after[entry]
            queued -= 1
            u = cell[entry]
            if done[u]:  # an entry left behind when the cell moved to a lower bucket
                continue
        else:
            u = _pop(heap, where, flat, queued)
            queued -= 1
        done[u] = True
        if u == stop:
            return True
        i = u // n
        j = u - i * n
        c = flat[u]
        for k in range(off.shape[0]):
            a = i + off[k, 0]
            b = j + off[k, 1]
            if a < 0 or a >= m or b < 0 or b >= n:
                continue
            v = a * n + b
            if not ok[v] or done[v]:
                continue
            if off[k, 2] > 0:
                a1, b1 = i + off[k, 3], j + off[k, 4]
                a2, b2 = i + off[k, 5], j + off[k, 6]
                if not (0 <= a1 < m and 0 <= b1 < n and ok[a1 * n + b1]
                        and 0 <= a2 < m and 0 <= b2 < n and ok[a2 * n + b2]):
                    continue
            nc = c + half[k] * (w[u] + w[v])
            if nc < flat[v]:
                flat[v] = nc
                if buckets:
                    slot = int(nc / width) % count
                    cell[used], after[used], head[slot] = v, head[slot], used
                    used += 1
                    queued += 1
                elif where[v] < 0:
                    heap[queued] = v
                    queued += 1
                    _sift_up(heap, where, flat, queued - 1)
                else:
                    _sift_up(heap, where, flat, where[v])
    return False


@nb.njit(cache=True, fastmath=False)
def fill_unfree(free, res, steps, cost):  # pragma: no cover - numba
    """Give each non-free cell the cost of its nearest free cell plus the distance to it.

    Nearest by grid distance over the 16-neighbourhood, through non-free cells only, among
    the free cells of finite cost. A cell takes the nearest free cell's cost, not the
    cheapest, so the band in front of a gap that a robot cannot pass never takes its cost from
    the far side of the gap. Of free cells at the same distance the one reached first wins,
    cells leaving the search by distance, then row, then column.
    """
    source, dist = nearest_free(free, free & (cost < np.inf), res, steps)
    fill_from_nearest(source, dist, cost)


@nb.njit(cache=True, fastmath=False)
def fill_from_nearest(source, dist, cost):  # pragma: no cover - numba
    """``cost`` of each cell with a ``source`` (>= 0) = the source's cost plus ``dist``."""
    flat = cost.reshape(cost.size)
    for u in range(flat.shape[0]):
        if source[u] >= 0:
            flat[u] = flat[source[u]] + dist[u]


@nb.njit(cache=True, fastmath=False)
def nearest_free(free, seeds, res, steps):  # pragma: no cover - numba
    """The search of :func:`fill_unfree`: for each non-free cell its nearest ``seeds`` cell.

    Returns ``(source, dist)``, both flat ``(m * n,)``: the nearest seed's flat cell number
    (-1 for free cells and for cells no seed reaches) and the grid distance to it [m]. It
    depends on ``free`` and ``seeds`` only, so the fields of several goals over the same free
    and reachable cells share it (:func:`mrnav_ros.sim.teacher_fields.plan_fields`).
    """
    m, n = free.shape
    off = _offsets(steps)
    dist = np.full(m * n, np.inf)
    base = np.full(m * n, -1, np.int64)
    source = np.full(m * n, -1, np.int64)
    heap = np.empty(m * n, np.int64)
    where = np.full(m * n, -1, np.int64)
    size = 0
    for i in range(m):
        for j in range(n):
            if not seeds[i, j]:
                continue
            # Only free cells with a non-free neighbour can be a nearest free cell.
            for k in range(off.shape[0]):
                a = i + off[k, 0]
                b = j + off[k, 1]
                if 0 <= a < m and 0 <= b < n and not free[a, b]:
                    u = i * n + j
                    dist[u] = 0.0
                    base[u] = u
                    heap[size] = u
                    size += 1
                    _sift_up(heap, where, dist, size - 1)
                    break
    done = free.copy().reshape(m * n)
    while size > 0:
        u = _pop(heap, where, dist, size)
        size -= 1
        i = u // n
        j = u - i * n
        d = dist[u]
        if not free[i, j]:
            done[u] = True
            source[u] = base[u]
        for k in range(off.shape[0]):
            a = i + off[k, 0]
            b = j + off[k, 1]
            if a < 0 or a >= m or b < 0 or b >= n or done[a * n + b]:
                continue
            nd = d + steps[k, 2] * res
            v = a * n + b
            if nd < dist[v]:
                dist[v] = nd
                base[v] = base[u]
                if where[v] < 0:
                    heap[size] = v
                    size += 1
                    _sift_up(heap, where, dist, size - 1)
                else:
                    _sift_up(heap, where, dist, where[v])
    return source, dist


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
