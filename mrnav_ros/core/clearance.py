"""The clearance grid (where a robot disc fits) and the generator's solvability test."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mrnav_ros.core.collision import point_polygon_distance
from mrnav_ros.core.formations import goal_formations
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = ["ClearanceGrid", "team_can_reach_goal"]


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


def team_can_reach_goal(scenario: Scenario, spec: TeamSpec, resolution: float = 0.1,
                        margin: float = 0.1) -> bool:
    """Solvability test used by the generator (grid clearance map, no policy involved).

    True iff, on a grid of ``resolution`` cells, every robot's start cell and every robot cell of
    at least one team placement centred at the goal (``formations.goal_formations``, side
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
