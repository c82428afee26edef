"""Guide points from a higher-level planner: where the team heads when it follows a global path.

The paper's policy fails where local observations cannot reveal a dead end (Sec. V, Fig.
"failure"), and the authors write that their method "currently relies on guide points from
higher level path planning algorithm to avoid such failures". This module is that planner, in
the form the evaluator (``mrnav-eval --guide-points``) and any node that knows the map can use:

1. :class:`GuideField` rasterises one scenario's obstacles on the generator's clearance grid
   (:class:`core.clearance.ClearanceGrid`: cells whose centre is at least R + ``margin`` from
   every obstacle and from the arena border) and computes the cost-to-go to the goal over the
   8-connected free cells (Dijkstra by wavefront relaxation; a diagonal step needs both of the
   cells it cuts past to be free). The goal's own cell always counts as free.
2. :meth:`GuideField.guide_point` starts from the free cell nearest the team centroid and
   descends the cost-to-go for ``lookahead`` metres of path; of that stretch it takes the
   farthest point seen from the start cell in a straight line over free cells
   (``line_of_sight``), so heading for it does not cut corners. Where the path reaches the goal
   within that length, the guide point is the goal itself, so the last metres and the goal
   test are the paper's. Where that cell does not connect to the goal on the grid, the guide
   point is the goal too (the policy alone). Every random100 and named scene connects from
   its start (the generator's solvability check uses the same grid).
3. :func:`with_goal` replaces the goal part o_g of observations by a guide point, in each
   robot's body frame, exactly as ``core.observation.observe_robot`` lays it out.

The robots still see only their own lidar and teammates; the planner alone has the map (like the
APF baseline, the paper's other user of global knowledge). It is not part of the learned
method: results with guide points are reported as such.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.observation import obs_slices, world_to_body
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec

__all__ = ["NEIGHBOURHOODS", "STEPS", "STRETCH", "GuideConfig", "GuideField", "GuidePlanner",
           "cost_to_go", "descend", "with_goal"]

_SQRT2 = math.sqrt(2.0)
_SQRT5 = math.sqrt(5.0)
STEPS = ((1, 0, 1.0, ()), (-1, 0, 1.0, ()), (0, 1, 1.0, ()), (0, -1, 1.0, ()),
         *((a, b, _SQRT2, ((a, 0), (0, b))) for a in (1, -1) for b in (1, -1)),
         *((2 * a, b, _SQRT5, ((a, 0), (a, b))) for a in (1, -1) for b in (1, -1)),
         *((a, 2 * b, _SQRT5, ((0, b), (a, b))) for a in (1, -1) for b in (1, -1)))
"""The neighbour steps ``(di, dj, length in cells, the cells (di, dj) the step passes beside or
through)``: 8 king moves, then the 8 knight moves that make the 16-neighbourhood. A step is
allowed only where those cells are free (no corner cutting)."""
NEIGHBOURHOODS: tuple[int, ...] = (8, 16)
"""Neighbourhoods :func:`cost_to_go` accepts."""
STRETCH: dict[int, float] = {8: 1.0 / math.cos(math.pi / 8.0),
                             16: 1.0 / math.cos(math.atan(0.5) / 2.0)}
"""Worst ratio of a neighbourhood's grid path to the straight line in open space (8: 1.082, the
octile metric at 22.5 deg; 16: 1.028, at 13.3 deg)."""


@dataclasses.dataclass(frozen=True)
class GuideConfig:
    """Settings of the guide-point planner (ours; the paper gives none)."""

    lookahead: float = 2.0
    """Path length from the centroid to the guide point [m] (the lidar's range by default)."""
    margin: float = 0.1
    """Clearance beyond R that the centroid's path keeps from obstacles and the border [m]
    (the random-scene generator's solvability margin)."""
    resolution: float = 0.1
    """Grid cell size [m]."""
    line_of_sight: bool = True
    """Take the farthest point of the lookahead stretch that the start cell sees in a straight
    line over free cells (False: the point at the full lookahead, which may cut corners)."""

    def __post_init__(self) -> None:
        """Reject non-finite or meaningless values with a message naming the field."""
        for name in ("lookahead", "margin", "resolution"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ConfigError(f"guide points: {name} must be a finite number, got "
                                  f"{value!r}")
        if self.resolution <= 0 or self.resolution > 1.0:
            raise ConfigError(f"guide points: resolution must be in (0, 1] m, got "
                              f"{self.resolution!r}")
        if self.lookahead < self.resolution:
            raise ConfigError(f"guide points: lookahead must be >= resolution "
                              f"({self.resolution}), got {self.lookahead!r}")
        if self.margin < 0:
            raise ConfigError(f"guide points: margin must be >= 0, got {self.margin!r}")
        if not isinstance(self.line_of_sight, bool):
            raise ConfigError(f"guide points: line_of_sight must be true or false, got "
                              f"{self.line_of_sight!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for results files)."""
        return dataclasses.asdict(self)


def _shift(a: np.ndarray, di: int, dj: int, fill: Any) -> np.ndarray:
    """``out[i, j] = a[i + di, j + dj]`` (``fill`` outside the grid)."""
    out = np.full_like(a, fill)
    m, n = a.shape
    out[max(0, -di):m - max(0, di), max(0, -dj):n - max(0, dj)] = \
        a[max(0, di):m - max(0, -di), max(0, dj):n - max(0, -dj)]
    return out


def cost_to_go(free: np.ndarray, goal_cell: tuple[int, int], resolution: float,
               neighbours: int = 8) -> np.ndarray:
    """Shortest grid path length [m] from every free cell to ``goal_cell`` (inf: none).

    ``neighbours`` is 8 (king moves) or 16 (also knight moves, closer to straight lines: see
    :data:`STRETCH`). A diagonal step is allowed only when both orthogonal cells beside it are
    free (no corner cutting), a knight move only when the two cells its line crosses are.
    ``goal_cell`` itself always counts as free: a goal or a robot's start stands somewhere even
    where the clearance grid marks its cell blocked. Wavefront relaxation: exact on the grid
    graph, about path-length-in-cells sweeps.
    """
    if neighbours not in NEIGHBOURHOODS:
        raise ValueError(f"cost_to_go: neighbours must be one of {NEIGHBOURHOODS}, got "
                         f"{neighbours!r}")
    free = np.array(free, dtype=bool)
    free[goal_cell] = True
    cost = np.full(free.shape, np.inf)
    cost[goal_cell] = 0.0
    allowed = []
    for di, dj, length, beside in STEPS[:neighbours]:
        ok = free & _shift(free, di, dj, False)
        for bi, bj in beside:
            ok &= _shift(free, bi, bj, False)
        allowed.append((di, dj, length * resolution, ok))
    while True:
        best = cost.copy()
        for di, dj, step, ok in allowed:
            via = _shift(cost, di, dj, np.inf) + step
            np.minimum(best, np.where(ok, via, np.inf), out=best)
        if np.array_equal(best, cost):
            return cost
        cost = best


def descend(cost: np.ndarray, resolution: float, cell: tuple[int, int],
            root: tuple[int, int], neighbours: int = 8,
            length: float = math.inf) -> list[tuple[int, int]]:
    """Cells of the shortest grid path from ``cell`` down ``cost``, ``cell`` first.

    ``cost`` is a :func:`cost_to_go` field rooted at ``root``. Each step is one the field used,
    the cost dropping by exactly the step's length; of those, the one to the lowest cost. It
    stops at ``root``, after ``length`` metres of path, or where no step descends (a cell cut
    off from the root, or a field of another neighbourhood).
    """
    m, n = cost.shape
    cells = [cell]
    cur = cell
    travelled = 0.0
    while cur != root and travelled < length:
        best, best_cost, best_step = None, cost[cur], 0.0
        for di, dj, step, _ in STEPS[:neighbours]:
            i, j = cur[0] + di, cur[1] + dj
            if 0 <= i < m and 0 <= j < n and cost[i, j] < best_cost - 1e-12 \
                    and abs(cost[cur] - cost[i, j] - step * resolution) < 1e-9:
                best, best_cost, best_step = (i, j), cost[i, j], step
        if best is None:
            break
        cur = best
        travelled += best_step * resolution
        cells.append(cur)
    return cells


class GuideField:
    """The cost-to-go field of one scenario and its guide points."""

    def __init__(self, scenario: Scenario, spec: TeamSpec,
                 config: GuideConfig | None = None, free: np.ndarray | None = None) -> None:
        """The field of ``scenario``'s obstacles and goal.

        ``free``: the planner's free cells given directly (for example a lab's map,
        :func:`core.occupancy.free_from_map`) instead of the scenario's obstacles; the
        scenario then gives only the goal and the start.
        """
        self.config = config or GuideConfig()
        self.spec = spec
        self.goal = np.asarray(scenario.goal, dtype=np.float64).copy()
        self.res = float(self.config.resolution)
        m = int(math.ceil(spec.arena_size / self.res - 1e-9))
        if free is None:
            free = ClearanceGrid(scenario.obstacles, spec, self.res, self.config.margin).free
        elif np.shape(free) != (m, m):
            raise ValueError(f"GuideField: free cells must have shape ({m}, {m}), got "
                             f"{np.shape(free)}")
        gi, gj = np.clip(np.floor(self.goal / self.res).astype(int), 0, m - 1)
        self.goal_cell = (int(gi), int(gj))
        free = np.array(free, dtype=bool)
        self.goal_clear = bool(free[self.goal_cell])
        """Whether the goal's cell is free on the map (the field counts it free regardless)."""
        free[self.goal_cell] = True
        self.free = free
        """The clearance grid's free cells (and the goal's)."""
        self.cost = cost_to_go(free, self.goal_cell, self.res)
        """Path length [m] from each cell to the goal cell (inf: blocked or cut off)."""
        cells = np.argwhere(free)
        self._free_cells = cells
        self._free_centres = (cells + 0.5) * self.res
        self.reachable = self.reaches(scenario.start_centroid)
        """Whether the scenario's start centroid connects to the goal on the grid."""

    def _start_cell(self, point: np.ndarray) -> tuple[int, int]:
        """The free cell nearest to ``point`` (its own cell if that is free)."""
        i, j = (np.clip(np.floor(point / self.res).astype(int), 0, self.cost.shape[0] - 1))
        if self.free[i, j]:
            return int(i), int(j)
        d2 = ((self._free_centres - point) ** 2).sum(axis=1)
        k = int(np.argmin(d2))
        return int(self._free_cells[k, 0]), int(self._free_cells[k, 1])

    def reaches(self, point: Any) -> bool:
        """Whether the free cell nearest ``point`` connects to the goal."""
        return bool(np.isfinite(self.cost[self._start_cell(self._point(point))]))

    @staticmethod
    def _point(point: Any) -> np.ndarray:
        p = np.asarray(point, dtype=np.float64)
        if p.shape != (2,) or not np.isfinite(p).all():
            raise ValueError(f"GuideField: point must be a finite (2,) position, got {p!r}")
        return p

    def path_from(self, point: Any, length: float | None = None) -> np.ndarray:
        """Cell centres ``(K, 2)`` of the descent from ``point`` (its start cell first).

        Stops after ``length`` metres of path (default: the lookahead) or at the goal cell,
        whose entry is then the goal itself. From a cell cut off from the goal the "path" is
        the goal alone.
        """
        p = self._point(point)
        budget = self.config.lookahead if length is None else float(length)
        cur = self._start_cell(p)
        if not np.isfinite(self.cost[cur]):
            return self.goal[None, :].copy()
        cells = descend(self.cost, self.res, cur, self.goal_cell, length=budget)
        cur = cells[-1]
        out = (np.asarray(cells, dtype=np.float64) + 0.5) * self.res
        if cur == self.goal_cell:
            out[-1] = self.goal
        return out

    def visible(self, a: Any, b: Any) -> bool:
        """Whether the segment ``a -> b`` crosses free cells only (sampled every res / 4)."""
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / (self.res / 4))) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        idx = np.clip(np.floor(pts / self.res).astype(int), 0, self.free.shape[0] - 1)
        return bool(self.free[idx[:, 0], idx[:, 1]].all())

    def guide_point(self, centroid: Any) -> np.ndarray:
        """Where the team should head now: down the path from its centroid, or the goal.

        The point ``lookahead`` metres down the path; with ``line_of_sight`` the farthest
        point of that stretch whose straight segment from the start cell crosses free cells
        only, so that heading for it never cuts a corner of the clearance map. A point other
        than the goal is at least ``2 goal_eps`` from the centroid (further down the path if
        need be), so it cannot look like a reached goal.
        """
        c = self._point(centroid)
        path = self.path_from(c)
        k = len(path) - 1
        if self.config.line_of_sight:
            while k > 1 and not self.visible(path[0], path[k]):
                k -= 1
        # Never a point (other than the goal) inside the goal zone of the centroid: a policy
        # node would take it for a reached goal, stop, and the point would never move on.
        near = 2.0 * self.spec.goal_eps
        while k < len(path) - 1 and np.linalg.norm(path[k] - c) < near:
            k += 1
        return path[k]


class GuidePlanner:
    """Guide fields for a batch of scenarios (one per environment)."""

    def __init__(self, scenarios: Sequence[Scenario], spec: TeamSpec,
                 config: GuideConfig | None = None) -> None:
        self.config = config or GuideConfig()
        self.fields = [GuideField(sc, spec, self.config) for sc in scenarios]

    def guide_points(self, positions: Any) -> np.ndarray:
        """Guide points ``(B, 2)`` for team positions ``(B, N, 2)`` (their centroids)."""
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[0] != len(self.fields) or pos.shape[-1] != 2:
            raise ValueError(f"GuidePlanner: positions must have shape ({len(self.fields)}, "
                             f"N, 2), got {pos.shape}")
        centroids = pos.mean(axis=1)
        return np.stack([f.guide_point(c) for f, c in zip(self.fields, centroids)])


def with_goal(observations: Any, positions: Any, headings: Any, goal: Any,
              spec: TeamSpec) -> np.ndarray:
    """Observations ``(..., N, obs_dim)`` with o_g pointing at ``goal (..., 2)`` instead.

    ``positions (..., N, 2)`` and ``headings (..., N)`` are the robots' world poses. The goal
    part becomes ``world_to_body(goal - p_i, heading_i)``, as in ``observe_robot``; the rest of
    each row is unchanged. Returns a new float32 array.
    """
    obs = np.array(observations, dtype=np.float32)
    pos = np.asarray(positions, dtype=np.float64)
    head = np.asarray(headings, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    if obs.shape[-1] != spec.obs_dim or obs.shape[:-1] != pos.shape[:-1] \
            or head.shape != pos.shape[:-1] or g.shape != pos.shape[:-2] + (2,):
        raise ValueError(f"with_goal: need observations (..., N, {spec.obs_dim}), positions "
                         f"(..., N, 2), headings (..., N) and goal (..., 2) of one batch "
                         f"shape; got {obs.shape}, {pos.shape}, {head.shape}, {g.shape}")
    obs[..., obs_slices(spec).goal] = world_to_body(g[..., None, :] - pos, head)
    return obs
