"""What the team has sensed: per environment, the obstacle surface its lidars have hit.

The map-free teacher (:mod:`mrnav_ros.sim.sensed_teacher`) plans on this instead of the map, so
that its labels rest on what the student could have seen. Sensing is the lidar's: from every
robot centre ``rays`` rays (evenly spaced over the full circle) of ``lidar_range`` stop at their
first hit, on an obstacle edge, an arena wall or a teammate's disc. A hit on an edge or a wall
is *sensed*; a teammate hides what lies behind it and is never mapped. So an obstacle behind
another, or round a corner, stays unknown until a robot has a line of sight to it within
range. With the default 180 rays (2 deg) neighbouring hits at 2 m lie 7 cm apart, finer than
the policy's 30 sector beams, whose sector minimum reads the nearest of all these points.

Per environment the map keeps, on the teacher's grid (``resolution``, ``m x m`` cells over the
arena):

- ``seen (m2, m2)``: the half-resolution sub-cells holding at least one hit point (each hit is
  counted once per sub-cell, so a wall seen again and again costs nothing more);
- ``clearance (m, m)``: every cell centre's distance to the nearest sensed hit point, or to
  the arena border (the room's outline is known, as the goal is given in its frame), less R,
  capped at :data:`CLEARANCE_CAP`. Each new hit point lowers the cells within reach of it,
  so the grid is updated incrementally and equals the brute-force minimum over all hit points
  (``test/test_sensed_teacher.py``) to within the half sub-cell (3.5 cm at 0.1 m) by which a
  sub-cell's first hit stands for the others.

Unknown space counts as free: the optimistic assumption of planning in unknown terrain.

``memory=False`` forgets between calls (what the team senses now only, the paper's reactive
view). ``mode="own"`` keeps one map per robot, from its own rays only, instead of one per
team.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.mapping_kernels import _ray_circle, _ray_segment  # core.lidar's rules

__all__ = ["CLEARANCE_CAP", "MODES", "RAYS", "SensedMap"]

RAYS = 180
"""Rays per robot and sensing step (2 deg apart)."""
CLEARANCE_CAP = 0.6
"""Largest clearance the grid records [m beyond R]: above every bar the teacher reads
(``clearance_pref``, ``sight_clearance``, ``slot_clearance``)."""
MODES = ("team", "own")
"""One map per team (the robots' views pooled) or one per robot (its own view)."""


@nb.njit(cache=True, fastmath=False)
def _mark(g, hx, hy, res, radius, cap, seen, clear):  # pragma: no cover - numba
    """Record hit (hx, hy) in map g; returns 1 if its sub-cell was new, else 0."""
    m = clear.shape[1]
    m2 = seen.shape[1]
    si = min(max(int(math.floor(hx / (0.5 * res))), 0), m2 - 1)
    sj = min(max(int(math.floor(hy / (0.5 * res))), 0), m2 - 1)
    if seen[g, si, sj]:
        return 0
    seen[g, si, sj] = True
    reach = cap + radius
    w = int(math.ceil(reach / res)) + 1
    ci = int(math.floor(hx / res))
    cj = int(math.floor(hy / res))
    for a in range(max(ci - w, 0), min(ci + w + 1, m)):
        dx = (a + 0.5) * res - hx
        for c in range(max(cj - w, 0), min(cj + w + 1, m)):
            dy = (c + 0.5) * res - hy
            d = math.sqrt(dx * dx + dy * dy) - radius
            if d < clear[g, a, c]:
                clear[g, a, c] = d
    return 1


@nb.njit(cache=True, parallel=True, fastmath=False)
def _sense(positions, segments, n_segments, cos_r, sin_r, max_range, radius, res, cap,
           own, seen, clear, new):  # pragma: no cover - numba
    """Cast every robot's rays and record the hits (see the module docstring)."""
    b_count, n = positions.shape[0], positions.shape[1]
    for b in nb.prange(b_count):
        near = np.empty(segments.shape[1], np.int64)
        for i in range(n):
            px = positions[b, i, 0]
            py = positions[b, i, 1]
            g = np.int64(b) * n + i if own else np.int64(b)
            # The edges within range of this robot.
            count = 0
            for e in range(n_segments[b]):
                ax, ay = segments[b, e, 0] - px, segments[b, e, 1] - py
                ex = segments[b, e, 2] - segments[b, e, 0]
                ey = segments[b, e, 3] - segments[b, e, 1]
                ll = ex * ex + ey * ey
                t = 0.0 if ll < 1e-12 else min(max(-(ax * ex + ay * ey) / ll, 0.0), 1.0)
                if math.hypot(ax + t * ex, ay + t * ey) <= max_range:
                    near[count] = e
                    count += 1
            if count == 0:
                continue
            for k in range(cos_r.shape[0]):
                ux, uy = cos_r[k], sin_r[k]
                best = max_range
                hit = False
                for q in range(count):
                    e = near[q]
                    t = _ray_segment(px, py, ux, uy, segments[b, e, 0], segments[b, e, 1],
                                     segments[b, e, 2], segments[b, e, 3])
                    if t <= best:
                        best = t
                        hit = True
                if not hit:
                    continue
                for j in range(n):
                    if j != i and _ray_circle(positions[b, j, 0] - px, positions[b, j, 1] - py,
                                              radius, ux, uy) < best:
                        hit = False
                        break
                if hit:
                    new[b] += _mark(g, px + best * ux, py + best * uy, res, radius, cap,
                                    seen, clear)


class SensedMap:
    """The sensed surface and its clearance grid for ``n_envs`` environments."""

    def __init__(self, spec: TeamSpec, n_envs: int, resolution: float = 0.1,
                 rays: int = RAYS, memory: bool = True, mode: str = "team") -> None:
        """Maps for ``n_envs`` environments (see the module docstring for the options)."""
        if mode not in MODES:
            raise ValueError(f"SensedMap: mode must be one of {MODES}, got {mode!r}")
        if not (isinstance(rays, int) and rays >= 8):
            raise ValueError(f"SensedMap: rays must be an int >= 8, got {rays!r}")
        self.spec = spec
        self.n_envs = int(n_envs)
        self.resolution = float(resolution)
        self.memory = bool(memory)
        self.mode = mode
        self.m = int(math.ceil(spec.arena_size / self.resolution - 1e-9))
        per = spec.n_robots if mode == "own" else 1
        self.maps_per_env = per
        angles = np.arange(rays) * (2.0 * math.pi / rays)
        self._cos, self._sin = np.cos(angles), np.sin(angles)
        self.seen = np.zeros((self.n_envs * per, 2 * self.m, 2 * self.m), np.bool_)
        c = (np.arange(self.m) + 0.5) * self.resolution
        x, y = np.meshgrid(c, c, indexing="ij")
        border = np.minimum(np.minimum(x, spec.arena_size - x),
                            np.minimum(y, spec.arena_size - y)) - spec.radius
        self._border = np.minimum(border, CLEARANCE_CAP).astype(np.float32)
        self.clearance = np.repeat(self._border[None], self.n_envs * per, axis=0)
        """``(n_envs * maps_per_env, m, m)`` float32 clearance of the sensed surface [m]."""
        self._segments = np.zeros((self.n_envs, 8, 4), np.float64)
        self._n_segments = np.zeros(self.n_envs, np.int64)

    def assign(self, env: int, scenario: Scenario) -> None:
        """Start environment ``env`` on ``scenario``: nothing sensed yet."""
        segs = ObstacleSet.from_polygons(scenario.obstacles, self.spec).segments
        if len(segs) > self._segments.shape[1]:
            wider = np.zeros((self.n_envs, max(len(segs), 2 * self._segments.shape[1]), 4))
            wider[:, :self._segments.shape[1]] = self._segments
            self._segments = wider
        self._segments[env, :len(segs)] = segs
        self._n_segments[env] = len(segs)
        self.forget(np.array([env]))

    def forget(self, envs: np.ndarray) -> None:
        """Clear what environments ``envs`` have sensed."""
        per = self.maps_per_env
        for env in np.asarray(envs, dtype=np.int64).ravel():
            rows = slice(int(env) * per, (int(env) + 1) * per)
            self.seen[rows] = False
            self.clearance[rows] = self._border

    def sense(self, positions: np.ndarray) -> np.ndarray:
        """Sense from ``positions (n_envs, N, 2)``; the new hit sub-cells per environment."""
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        if pos.shape != (self.n_envs, self.spec.n_robots, 2):
            raise ValueError(f"SensedMap.sense: positions must be ({self.n_envs}, "
                             f"{self.spec.n_robots}, 2), got {pos.shape}")
        if not self.memory:
            self.forget(np.arange(self.n_envs))
        new = np.zeros(self.n_envs, np.int64)
        _sense(pos, self._segments, self._n_segments, self._cos, self._sin,
               float(self.spec.lidar_range), float(self.spec.radius), self.resolution,
               CLEARANCE_CAP, self.mode == "own", self.seen, self.clearance, new)
        return new
