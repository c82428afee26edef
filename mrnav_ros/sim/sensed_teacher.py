"""The map-free teacher: the teacher's control law, planned on what the team has sensed.

The map-aware teacher (:mod:`mrnav_ros.sim.teacher`) knows every obstacle; a student that
sees 2 m of lidar cannot explain its choices (the "imitation gap"). This one plans only on
:class:`~mrnav_ros.sim.sensed_map.SensedMap`, the obstacle surface that the team's lidar rays
have hit this episode, so an obstacle that no robot has sensed cannot change its label.
Unknown space counts as free.

Per step (:meth:`SensedTeacherFields.actions`, the same interface as
:class:`~mrnav_ros.sim.teacher_fields.TeacherFields`):

1. **Sense** from the current positions (one compiled call for the batch).
2. **Re-plan only where the new surface matters.** An environment re-plans
   (:func:`mrnav_ros.sim.teacher_fields.plan_fields` on the sensed clearance, from the team's
   current centroid) at its first step, and afterwards only when what was sensed since the
   last plan *cuts* it (:func:`_plan_is_cut`): a cell of the route, or of a robot's descent of
   its field over ``lookahead + CUT_LOOKAHEAD``, that the plan took as free is no longer
   free, or a goal place lost its air (then the placement is chosen anew); at most once per
   ``PLAN_GAP`` steps. New surface elsewhere changes nothing the team is about to use, and the
   safety checks of the control law read the current clearance at every step anyway. (A rule
   that also re-planned when a route cell merely lost clearance fired about every fifth step
   and bought nothing measurable.)
3. **Act**: :func:`mrnav_ros.sim.teacher.teacher_actions` on the current clearance and the
   last plan's fields.

``sensing="seen"`` remembers the episode's surface; ``"visible"`` forgets it at every step
(what the team senses now, the paper's reactive view; it re-plans much more often);
``"own"`` gives each robot its own map, from its own rays only, and its own plan: robot i's
label is what the team teacher would command robot i on robot i's map (the team's positions
are known to every robot, as the observation's teammate part is). It is closer to what one
robot's memory can hold, and costs N plans where the team's costs one.

Cost: ``mrnav-bench-sim --teacher`` prints the label cost per team-step over whole episodes at
B = 64, every sensing step and re-plan included.
"""

from __future__ import annotations

import dataclasses
import math

import numba as nb
import numpy as np

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.geodesic import STEP_TABLE
from mrnav_ros.sim.sensed_map import RAYS, SensedMap
from mrnav_ros.sim.teacher import TeacherConfig, descend, teacher_actions
from mrnav_ros.sim.teacher_fields import plan_fields

__all__ = ["COARSEN", "CUT_LOOKAHEAD", "PLAN_GAP", "SENSING", "SensedTeacherFields",
           "coarsened", "refined"]

SENSING = ("seen", "visible", "own")
"""What the sensed teacher plans on: the surface the team has sensed this episode, what it
senses now, or (``own``) what each robot has sensed itself this episode."""
CUT_LOOKAHEAD = 0.6
"""How far [m] beyond the carrot's ``lookahead`` each robot's descent is checked for cuts."""
MAX_ROUTE = 4096
"""Longest route stored per environment [cells]."""
PLAN_GAP = 4
"""Steps an environment keeps a plan before a cut may replace it (a plan cut by new surface
at every step would otherwise cost a plan per step)."""
COARSEN = 1
"""The plans' cell in teacher cells. With 2 (0.2 m) a plan's Dijkstra passes cost a quarter:
a coarse cell is free where any of its fine cells is (its clearance is their greatest), so
every gap the fine grid passes stays open, the fields are interpolated back onto the fine
grid, and the control law's safety checks read the fine clearance. Measured on random100
(options ``yield_gain=3.0 wish_weight=0.8``): 0.86-0.89 success with 2-3 % collisions
against 0.93 and none at 1, so 1."""


def coarsened(clear: np.ndarray, k: int) -> np.ndarray:
    """``(m / k, m / k)`` the greatest of each ``k x k`` block of ``clear (m, m)``."""
    if k == 1:
        return clear
    m = clear.shape[0]
    mc = -(-m // k)
    pad = np.full((mc * k, mc * k), -np.inf, np.float32)
    pad[:m, :m] = clear
    return pad.reshape(mc, k, mc, k).max(axis=(1, 3))


def refined(cost: np.ndarray, k: int) -> np.ndarray:
    """``(N, m, m)`` fields ``cost (N, m / k, m / k)`` read bilinearly at the fine centres.

    Where a coarse neighbour is not finite the nearest coarse cell's value is taken.
    """
    if k == 1:
        return cost
    out = np.empty((cost.shape[0], cost.shape[1] * k, cost.shape[2] * k), np.float32)
    _refine(np.ascontiguousarray(cost, np.float32), k, out)
    return out


@nb.njit(cache=True, fastmath=False)
def _refine(cost, k, out):  # pragma: no cover - numba
    mc = cost.shape[1]
    for n in range(cost.shape[0]):
        for p in range(out.shape[1]):
            u = (p + 0.5) / k - 0.5
            i0 = min(max(int(math.floor(u)), 0), mc - 2)
            fu = min(max(u - i0, 0.0), 1.0)
            ni = min(max(int(math.floor(u + 0.5)), 0), mc - 1)
            for q in range(out.shape[2]):
                v = (q + 0.5) / k - 0.5
                j0 = min(max(int(math.floor(v)), 0), mc - 2)
                fv = min(max(v - j0, 0.0), 1.0)
                a = cost[n, i0, j0]
                b = cost[n, i0 + 1, j0]
                c = cost[n, i0, j0 + 1]
                d = cost[n, i0 + 1, j0 + 1]
                if math.isfinite(a) and math.isfinite(b) and math.isfinite(c) \
                        and math.isfinite(d):
                    out[n, p, q] = ((1 - fu) * (1 - fv) * a + fu * (1 - fv) * b
                                    + (1 - fu) * fv * c + fu * fv * d)
                else:
                    out[n, p, q] = cost[n, ni, min(max(int(math.floor(v + 0.5)), 0), mc - 1)]


@nb.njit(cache=True, fastmath=False)
def _plan_is_cut(b, positions, cost, clear, plan_free, route, route_n, slots, steps, res,
                 lookahead, path):  # pragma: no cover - numba
    """1: the route or a descent is cut, 2: a goal place lost its air, 0: the plan stands."""
    n = positions.shape[1]
    m = clear.shape[1]
    for k in range(n):
        i = min(max(int(math.floor(slots[b, k, 0] / res)), 0), m - 1)
        j = min(max(int(math.floor(slots[b, k, 1] / res)), 0), m - 1)
        if clear[b, i, j] < 0.02:
            return 2
    for s in range(route_n[b]):
        i, j = route[b, s, 0], route[b, s, 1]
        if plan_free[b, i, j] and clear[b, i, j] < 0.0:
            return 1
    for r in range(n):
        for k in range(n):
            count, _ = descend(cost[b, k], clear[b], steps, positions[b, r, 0],
                               positions[b, r, 1], slots[b, k, 0], slots[b, k, 1], res,
                               lookahead, path)
            for s in range(count):
                i = min(max(int(math.floor(path[s, 0] / res)), 0), m - 1)
                j = min(max(int(math.floor(path[s, 1] / res)), 0), m - 1)
                if plan_free[b, i, j] and clear[b, i, j] < 0.0:
                    return 1
    return 0


class SensedTeacherFields:
    """The teacher's grids for a batch, planned on what each team has sensed."""

    def __init__(self, spec: TeamSpec, n_envs: int, config: TeacherConfig | None = None,
                 sensing: str = "seen", rays: int = RAYS, coarsen: int = COARSEN) -> None:
        """Fields for ``n_envs`` environments; ``sensing`` one of :data:`SENSING`.

        ``coarsen``: the plans' grid cell is this many of the teacher's cells (see
        :data:`COARSEN`; 1 plans on the teacher's own grid).
        """
        if sensing not in SENSING:
            raise ValueError(f"SensedTeacherFields: sensing must be one of {SENSING}, got "
                             f"{sensing!r}")
        self.spec = spec
        self.config = config or TeacherConfig()
        self.sensing = sensing
        if not (isinstance(coarsen, int) and coarsen >= 1):
            raise ValueError(f"SensedTeacherFields: coarsen must be an int >= 1, got "
                             f"{coarsen!r}")
        self.coarsen = coarsen
        self._plan_config = dataclasses.replace(
            self.config, resolution=self.config.resolution * coarsen)
        n = spec.n_robots
        self._per = n if sensing == "own" else 1
        b = int(n_envs) * self._per  # one view per environment, or per robot ("own")
        self.map = SensedMap(spec, int(n_envs), self.config.resolution, rays,
                             memory=sensing != "visible",
                             mode="own" if sensing == "own" else "team")
        self.m = self.map.m
        self.cost = np.full((b, n, self.m, self.m), np.inf, np.float32)
        self.slots = np.zeros((b, n, 2), np.float64)
        self.fixed = np.zeros(b, np.bool_)
        self.goal = np.zeros((b, 2), np.float64)
        self.plan_free = np.zeros((b, self.m, self.m), np.bool_)
        self.route = np.zeros((b, MAX_ROUTE, 2), np.int64)
        self.route_n = np.zeros(b, np.int64)
        self._planned = np.zeros(b, np.bool_)
        self._plan_age = np.zeros(b, np.int64)
        self._path = np.empty((int(math.ceil((self.config.lookahead + CUT_LOOKAHEAD)
                                             / self.config.resolution)) + 2, 2))
        self.replans = np.zeros(b, np.int64)
        """Plans made per view (environment, or robot with ``own``) since its :meth:`assign`."""
        self.computed = 0
        """Plans made in all (each about 20 ms)."""

    @property
    def n_envs(self) -> int:
        """Environments of the batch (views over robots, with ``own``, not counted)."""
        return int(self.cost.shape[0]) // self._per

    @property
    def clearance(self) -> np.ndarray:
        """``(V, m, m)`` the sensed clearance per view (environment, or robot with ``own``)."""
        return self.map.clearance

    def assign(self, env: int, scenario: Scenario, goal: np.ndarray | None = None,
               key: int | None = None, plan: np.ndarray | None = None) -> None:
        """Start environment ``env`` on ``scenario`` with nothing sensed (``key`` unused).

        A reference plan needs the map, so ``plan`` is refused.
        """
        if plan is not None:
            raise ValueError("SensedTeacherFields: a reference plan needs the map")
        self.map.assign(int(env), scenario)
        views = slice(int(env) * self._per, (int(env) + 1) * self._per)
        self.goal[views] = np.asarray(scenario.goal if goal is None else goal, np.float64)
        self._planned[views] = False
        self.replans[views] = 0

    def actions(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Sense, re-plan where cut, and return the body-frame labels ``(B, N, 2)`` float32."""
        pos = np.ascontiguousarray(positions, dtype=np.float64)
        self.map.sense(pos)
        cfg = self.config
        head = np.asarray(headings, dtype=np.float64)
        if self._per > 1:  # every robot's view sees the whole team where it stands
            pos = np.repeat(pos, self._per, axis=0)
            head = np.repeat(head, self._per, axis=0)
        self._plan_age += 1
        for env in range(pos.shape[0]):
            if not self._planned[env]:
                self._plan(env, pos[env], place=True)
                continue
            if self._plan_age[env] < PLAN_GAP:
                continue
            cut = _plan_is_cut(env, pos, self.cost, self.map.clearance, self.plan_free,
                               self.route, self.route_n, self.slots,
                               STEP_TABLE, cfg.resolution, cfg.lookahead + CUT_LOOKAHEAD,
                               self._path)
            if cut:
                self._plan(env, pos[env], place=cut == 2)
        out = teacher_actions(pos, head, self.slots, self.cost, self.map.clearance, self.spec,
                              cfg, self.fixed)
        if self._per > 1:  # robot i of environment b acts on its own view, b * N + i
            n = self.spec.n_robots
            out = out.reshape(-1, n, n, 2)[:, np.arange(n), np.arange(n)]
        return np.ascontiguousarray(out)

    def _plan(self, env: int, positions: np.ndarray, place: bool) -> None:
        """Plan view ``env``'s fields on its sensed clearance, the team at ``positions``."""
        clear = self.map.clearance[env]
        fields = plan_fields(coarsened(clear, self.coarsen), self.goal[env],
                             positions.mean(axis=0), self.spec, self._plan_config,
                             slots=None if place else self.slots[env])
        self.cost[env] = refined(fields.cost, self.coarsen)[:, :self.m, :self.m]
        self.slots[env] = fields.slots
        self.plan_free[env] = clear >= 0.0
        route = fields.route
        res = self.config.resolution
        cells = np.clip(np.floor(route / res).astype(np.int64), 0, self.m - 1)[:MAX_ROUTE]
        self.route[env, :len(cells)] = cells
        self.route_n[env] = len(cells)
        self._planned[env] = True
        self._plan_age[env] = 0
        self.replans[env] += 1
        self.computed += 1
