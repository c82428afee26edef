"""The map-aware teacher: a team controller that can label any state of the batched world.

Not the paper's method. It is the privileged expert that the student (the paper's
``RobotPolicy``, which sees only its lidar and teammates) is distilled from
(:mod:`mrnav_ros.train.distill`), in the manner of "learning by cheating": the teacher knows the
map, the student does not, and DAgger relabels the student's own states with it. Unlike the
reference planner (:mod:`mrnav_ros.baselines.planner`), which times one plan from the start and
cannot re-plan, the teacher is a feedback law: its action is a function of the current
positions alone, so every state the student visits gets a label.

Per scene and goal it reads the fields of :mod:`mrnav_ros.sim.teacher_fields`: a clearance
grid, the robots' places around the goal and one cost-to-go grid per place.

Per step (:func:`teacher_actions`, one compiled call for the whole batch):

1. **Assignment.** Robot i heads for place i (plan), or for the place of the assignment with
   the least sum of squared costs (it balances the robots' remaining paths).
2. **Wish.** Each robot descends its field for ``lookahead`` metres; the carrot is the farthest
   point of that stretch whose chord from the robot keeps ``sight_clearance`` of air (or the
   place itself where the stretch reaches it). The wish is ``gain * (carrot - p)``, capped at
   v_max, plus equal and opposite spacing (closer than ``2R + spacing``) and cohesion (farther
   than ``cohesion``) terms.
3. **Yielding.** A robot within ``2R + yield_range`` of a teammate of higher priority whose
   wish heads its way adds a push away from it (``yield_gain``) to its own wish.
4. **Choice, by priority.** The priority key is the cost to go plus ``tie_weight`` times the
   lateral offset across the centroid's line to the places (a tie-break that the robots'
   relative positions show); the lowest key chooses first. Each robot takes, of its wish,
   standing still and a fan of 48 headings and speeds, the velocity with the best
   ``progress_weight * (decrease of its cost over the step) - wish_weight * |v - wish|^2``
   that (a) keeps ``2R + pair_margin`` over the whole step (swept) from each teammate that has
   chosen (moving by its choice) and from each that has not (standing where it is), or no
   less than the pair has now, and (b) keeps ``obstacle_margin`` of air along the step, or no
   less than it has now. Standing still always meets (b), and (a) against teammates that
   chose before it, since those kept clear of where it stands; so a label never drives into
   anything the grid shows.

The cost of a label is about 9 us per team-step in a batch of 64 (``mrnav-bench-sim --teacher``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numba as nb
import numpy as np

from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.sim.geodesic import RESOLUTION, STEP_TABLE

__all__ = ["TeacherConfig", "descend", "teacher_actions"]


@dataclasses.dataclass(frozen=True)
class TeacherConfig:
    """Settings of the teacher (ours; see the module docstring for what each one does)."""

    clearance_pref: float = 0.35
    """Air beyond R that the field's paths prefer [m]."""
    clearance_weight: float = 6.0
    """Extra cost per metre at zero air (quadratic ramp up to ``clearance_pref``)."""
    lookahead: float = 1.2
    """Path length from the robot to the carrot [m]."""
    sight_clearance: float = 0.15
    """Air beyond R that the chord from a robot to its carrot keeps [m]."""
    gain: float = 1.6
    """Proportional gain towards the carrot [1/s]."""
    spacing: float = 0.1
    """Gap beyond 2R below which teammates push apart [m]."""
    spacing_gain: float = 1.2
    """Push apart [m/s per m of missing gap]."""
    cohesion: float = 3.0
    """Pair distance above which teammates pull together [m] (below the range d)."""
    cohesion_gain: float = 0.0
    """Pull together [m/s per m beyond ``cohesion``] (0: off; on, it pulls robots on either
    side of an obstacle into it, and stalls them)."""
    pair_margin: float = 0.08
    """Gap beyond 2R that the safety cap keeps between teammates after a step [m]."""
    obstacle_margin: float = 0.03
    """Air beyond R that the safety cap keeps from obstacles after a step [m]."""
    route_weight: float = 1.0
    """Extra cost factor per metre away from the team's route (0: no route)."""
    route_width: float = 0.8
    """Distance from the route that costs nothing extra [m]."""
    route_cap: float = 3.0
    """Distance beyond ``route_width`` at which the route's extra cost stops growing [m]."""
    progress_weight: float = 1.0
    """Weight of a candidate step's progress along the robot's own field [per m]."""
    wish_weight: float = 0.3
    """Weight of a candidate velocity's squared distance from the wish [per (m/s)^2]."""
    yield_range: float = 0.5
    """Gap beyond 2R within which a robot backs away from a teammate of higher priority that
    heads its way [m]."""
    yield_gain: float = 1.5
    """Back away [m/s per m of gap inside ``yield_range``]."""
    tie_weight: float = 5.0
    """Weight of the lateral tie-break in the priority key [per m across the centroid's line
    to the goal]."""
    slot_sides: tuple[float, ...] = (1.3, 1.6, 2.0)
    """Sides of the goal placements tried, smallest first [m]."""
    slot_clearance: float = 0.2
    """Air beyond R that every place of the goal placement keeps [m]."""
    resolution: float = RESOLUTION
    """Grid cell [m]."""

    def __post_init__(self) -> None:
        """Reject non-finite or negative values with a message naming the field."""
        sides = self.slot_sides
        if isinstance(sides, list):
            object.__setattr__(self, "slot_sides", tuple(sides))
        if not isinstance(self.slot_sides, tuple) or not self.slot_sides or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                or x <= 0 for x in self.slot_sides):
            raise ConfigError(f"TeacherConfig.slot_sides: must be a non-empty list of "
                              f"positive numbers, got {sides!r}")
        for f in dataclasses.fields(self):
            if f.name == "slot_sides":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value < 0:
                raise ConfigError(f"TeacherConfig.{f.name}: must be a finite number >= 0, "
                                  f"got {value!r}")
        if not 0.02 <= self.resolution <= 0.5:
            raise ConfigError(f"TeacherConfig.resolution: must be in [0.02, 0.5] m, got "
                              f"{self.resolution!r}")
        for name in ("clearance_pref", "lookahead", "gain"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"TeacherConfig.{name}: must be > 0, got "
                                  f"{getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for results files and checkpoints)."""
        return dataclasses.asdict(self)


def teacher_actions(positions: np.ndarray, headings: np.ndarray, slots: np.ndarray,
                    cost: np.ndarray, clearance: np.ndarray, spec: TeamSpec,
                    config: TeacherConfig, fixed: np.ndarray | None = None) -> np.ndarray:
    """The teacher's body-frame commands ``(B, N, 2)`` float32 (see the module docstring).

    ``positions (B, N, 2)``, ``headings (B, N)``, ``slots (B, N, 2)`` world frame; ``cost
    (B, N, m, m)`` and ``clearance (B, m, m)`` from
    :func:`mrnav_ros.sim.teacher_fields.scene_fields`. Each robot heads for the slot of the
    assignment with the least sum of squared costs from the robots' positions (or slot i for
    robot i where ``fixed``).
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    head = np.ascontiguousarray(headings, dtype=np.float64)
    g = np.ascontiguousarray(slots, dtype=np.float64)
    b, n = pos.shape[:2]
    if pos.shape != (b, n, 2) or head.shape != (b, n) or g.shape != (b, n, 2) \
            or cost.shape[:2] != (b, n) or clearance.shape != (b, *cost.shape[2:]):
        raise ValueError(f"teacher_actions: shapes positions {pos.shape}, headings "
                         f"{head.shape}, slots {g.shape}, cost {cost.shape}, clearance "
                         f"{clearance.shape} do not agree")
    out = np.zeros((b, n, 2), np.float32)
    c = config
    params = np.array([spec.radius, spec.v_max, spec.dt, c.resolution, c.lookahead,
                       c.sight_clearance, c.gain, c.spacing, c.spacing_gain, c.cohesion,
                       c.cohesion_gain, c.pair_margin, c.obstacle_margin,
                       c.progress_weight, c.wish_weight, c.tie_weight, c.yield_range,
                       c.yield_gain],
                      np.float64)
    fix = np.zeros(b, np.bool_) if fixed is None else np.asarray(fixed, np.bool_).reshape(b)
    _actions(pos, head, g, cost, clearance, STEP_TABLE, _permutations(n), fix, _FAN, params,
             out)
    return out


_DIP = 0.02
"""[m] how far a chord's inner samples may dip below its bar (see ``_chord_clear``)."""

_FAN = np.array([(s * math.cos(a), s * math.sin(a)) for s in (1.0, 0.6, 0.3)
                 for a in np.arange(16) * math.pi / 8], np.float64)
"""Unit-speed candidate velocities of the last resort: 16 headings at 3 fractions of v_max."""

_PERMS: dict[int, np.ndarray] = {}


def _permutations(n: int) -> np.ndarray:
    """Every assignment of n robots to n slots ``(n!, n)`` (cached)."""
    if n not in _PERMS:
        _PERMS[n] = np.array(list(itertools.permutations(range(n))), np.int64).reshape(-1, n)
    return _PERMS[n]


# --------------------------------------------------------------------------- kernels


@nb.njit(cache=True, fastmath=False)
def _bilinear(grid, x, y, res):  # pragma: no cover - numba
    """Bilinear value of ``grid`` at world point (x, y) between cell centres (clamped)."""
    m = grid.shape[0]
    u = x / res - 0.5
    v = y / res - 0.5
    i0 = min(max(int(math.floor(u)), 0), m - 2)
    j0 = min(max(int(math.floor(v)), 0), m - 2)
    fu = min(max(u - i0, 0.0), 1.0)
    fv = min(max(v - j0, 0.0), 1.0)
    return ((1 - fu) * (1 - fv) * grid[i0, j0] + fu * (1 - fv) * grid[i0 + 1, j0]
            + (1 - fu) * fv * grid[i0, j0 + 1] + fu * fv * grid[i0 + 1, j0 + 1])


@nb.njit(cache=True, fastmath=False)
def _chord_clear(clear, x0, y0, x1, y1, res, need):  # pragma: no cover - numba
    """Whether the segment keeps ``need`` of air, or as much as its start has if that is less.

    The end must meet that bar; the samples between may dip ``_DIP`` below it (the grid's
    interpolation along a wall), so a robot may slide along a wall but never creep into it.
    """
    length = math.hypot(x1 - x0, y1 - y0)
    k = max(1, int(math.ceil(length / (0.5 * res))))
    bar = min(need, _bilinear(clear, x0, y0, res))
    for s in range(1, k):
        t = s / k
        if _bilinear(clear, x0 + t * (x1 - x0), y0 + t * (y1 - y0), res) < bar - _DIP:
            return False
    return _bilinear(clear, x1, y1, res) >= bar - 1e-4


@nb.njit(cache=True, fastmath=False)
def descend(cost, clear, steps, x, y, gx, gy, res, length_max, path):  # pragma: no cover
    """Greedy descent of ``cost`` from (x, y) for ``length_max`` metres into ``path (K, 2)``.

    Returns the number of cells written and whether the last is the goal's cell.
    """
    m = cost.shape[0]
    i = min(max(int(math.floor(x / res)), 0), m - 1)
    j = min(max(int(math.floor(y / res)), 0), m - 1)
    gi = min(max(int(math.floor(gx / res)), 0), m - 1)
    gj = min(max(int(math.floor(gy / res)), 0), m - 1)
    count = 0
    length = 0.0
    reached = i == gi and j == gj
    while not reached and length < length_max and count < path.shape[0]:
        best = cost[i, j]
        bi, bj, blen = -1, -1, 0.0
        for k in range(steps.shape[0]):
            a = i + int(steps[k, 0])
            b = j + int(steps[k, 1])
            if a < 0 or a >= m or b < 0 or b >= m:
                continue
            if steps[k, 7] > 0:
                a1 = i + int(steps[k, 3])
                b1 = j + int(steps[k, 4])
                a2 = i + int(steps[k, 5])
                b2 = j + int(steps[k, 6])
                if not (0 <= a1 < m and 0 <= b1 < m and 0 <= a2 < m and 0 <= b2 < m):
                    continue
                # No corner cutting among cells a robot centre may occupy.
                if clear[a, b] >= 0 and (clear[a1, b1] < 0 or clear[a2, b2] < 0):
                    continue
            if cost[a, b] < best:
                best = cost[a, b]
                bi, bj, blen = a, b, steps[k, 2] * res
        if bi < 0:
            break
        i, j = bi, bj
        length += blen
        path[count, 0] = (i + 0.5) * res
        path[count, 1] = (j + 0.5) * res
        count += 1
        reached = i == gi and j == gj
    if reached and count > 0:
        path[count - 1, 0] = gx
        path[count - 1, 1] = gy
    return count, reached


@nb.njit(cache=True, fastmath=False)
def _farthest_seen(clear, x, y, path, count, res, need):  # pragma: no cover - numba
    """Index of the last point of ``path[:count]`` whose chord from (x, y) is clear, or -1."""
    for s in range(count - 1, -1, -1):
        if _chord_clear(clear, x, y, path[s, 0], path[s, 1], res, need):
            return s
    return -1


@nb.njit(cache=True, fastmath=False)
def _swept_gap(ax, ay, avx, avy, bx, by, bvx, bvy, dt):  # pragma: no cover - numba
    """Least distance between two robots moving linearly for ``dt`` from a and b."""
    rx, ry = bx - ax, by - ay
    wx, wy = (bvx - avx) * dt, (bvy - avy) * dt
    ww = wx * wx + wy * wy
    t = 0.0 if ww < 1e-12 else min(max(-(rx * wx + ry * wy) / ww, 0.0), 1.0)
    return math.hypot(rx + t * wx, ry + t * wy)


@nb.njit(cache=True, parallel=False, fastmath=False)
def _actions(pos, head, slots, cost, clear, steps, perms, fixed, fan, params,
             out):  # pragma: no cover - numba
    radius, v_max, dt, res, lookahead, need, gain = params[0:7]
    spacing, spacing_gain, cohesion, cohesion_gain, pair_margin, obs_margin = params[7:13]
    progress_weight, wish_weight, tie_weight, yield_range, yield_gain = params[13:18]
    path = np.empty((int(math.ceil(lookahead / res)) + 2, 2))
    b_count, n = pos.shape[0], pos.shape[1]
    vel = np.zeros((n, 2))
    wish = np.zeros((n, 2))
    chosen = np.zeros((n, 2))
    decided = np.zeros(n, np.bool_)
    mine = np.zeros(n)
    here = np.zeros((n, n))
    for b in range(b_count):
        # The assignment of robots to slots with the least sum of squared costs from where
        # they are (it balances the robots' remaining paths).
        for r in range(n):
            for k in range(n):
                here[r, k] = _bilinear(cost[b, k], pos[b, r, 0], pos[b, r, 1], res)
        best, best_p = np.inf, 0
        for p in range(0 if fixed[b] else perms.shape[0]):
            total = 0.0
            for r in range(n):
                total += here[r, perms[p, r]] ** 2
            if total < best:
                best, best_p = total, p
        # Priority key: the cost to the robot's place, plus a lateral tie-break (across the
        # centroid's line to the goal) that a teammate can tell from where the robots stand.
        ccx, ccy, gcx, gcy = 0.0, 0.0, 0.0, 0.0
        for r in range(n):
            ccx += pos[b, r, 0] / n
            ccy += pos[b, r, 1] / n
            gcx += slots[b, r, 0] / n
            gcy += slots[b, r, 1] / n
        gl = math.hypot(gcx - ccx, gcy - ccy)
        ex, ey = (0.0, 0.0) if gl < 1e-9 else ((gcx - ccx) / gl, (gcy - ccy) / gl)
        for r in range(n):
            k = perms[best_p, r]
            mine[r] = here[r, k] + tie_weight * (ex * (pos[b, r, 1] - ccy)
                                                 - ey * (pos[b, r, 0] - ccx))
            gx, gy = slots[b, k, 0], slots[b, k, 1]
            x, y = pos[b, r, 0], pos[b, r, 1]
            count, _ = descend(cost[b, k], clear[b], steps, x, y, gx, gy, res, lookahead,
                                path)
            s = _farthest_seen(clear[b], x, y, path, count, res, need)
            if s >= 0:
                cx, cy = path[s, 0], path[s, 1]
            elif count > 0:
                cx, cy = path[0, 0], path[0, 1]
            else:
                cx, cy = gx, gy
            vx, vy = gain * (cx - x), gain * (cy - y)
            norm = math.hypot(vx, vy)
            if norm > v_max:
                vx, vy = vx * v_max / norm, vy * v_max / norm
            vel[r, 0], vel[r, 1] = vx, vy
            wish[r, 0], wish[r, 1] = vx, vy
        # Spacing and cohesion: equal and opposite along each pair's line.
        for r in range(n):
            for q in range(r + 1, n):
                dx = pos[b, q, 0] - pos[b, r, 0]
                dy = pos[b, q, 1] - pos[b, r, 1]
                d = math.hypot(dx, dy)
                if d < 1e-9:
                    continue
                ux, uy = dx / d, dy / d
                push = 0.0
                if d < 2 * radius + spacing:
                    push = -spacing_gain * (2 * radius + spacing - d)
                elif d > cohesion:
                    push = cohesion_gain * (d - cohesion)
                vel[r, 0] += push * ux
                vel[r, 1] += push * uy
                vel[q, 0] -= push * ux
                vel[q, 1] -= push * uy
        # Yielding: a robot backs away from a teammate of higher priority (nearer its place)
        # whose wish heads its way.
        for r in range(n):
            for q in range(n):
                if q == r or mine[q] >= mine[r]:
                    continue
                dx = pos[b, r, 0] - pos[b, q, 0]
                dy = pos[b, r, 1] - pos[b, q, 1]
                d = math.hypot(dx, dy)
                if 1e-9 < d < 2 * radius + yield_range \
                        and wish[q, 0] * dx + wish[q, 1] * dy > 0:
                    back = yield_gain * (2 * radius + yield_range - d) / d
                    vel[r, 0] += back * dx
                    vel[r, 1] += back * dy
        # Choose in order of priority, the robot nearest its place first. A robot's step
        # keeps 2R + pair_margin (swept) from the steps of those that chose before it and
        # from where the others stand now, so those that choose later can always stand.
        decided[:] = False
        for _ in range(n):
            r = -1
            for q in range(n):
                if not decided[q] and (r < 0 or mine[q] < mine[r]):
                    r = q
            wx, wy = vel[r, 0], vel[r, 1]
            norm = math.hypot(wx, wy)
            if norm > v_max:
                wx, wy = wx * v_max / norm, wy * v_max / norm
            x, y = pos[b, r, 0], pos[b, r, 1]
            k = perms[best_p, r]
            here_cost = here[r, k]
            best_x, best_y, best_s = 0.0, 0.0, -(wx * wx + wy * wy) * wish_weight
            for f in range(fan.shape[0] + 2):
                if f == 0:
                    cx, cy = 0.0, 0.0
                elif f == 1:
                    cx, cy = wx, wy
                else:
                    cx, cy = fan[f - 2, 0] * v_max, fan[f - 2, 1] * v_max
                score = (here_cost - _bilinear(cost[b, k], x + cx * dt, y + cy * dt, res)) \
                    * progress_weight - ((cx - wx) ** 2 + (cy - wy) ** 2) * wish_weight
                if f > 0 and score <= best_s:
                    continue
                ok = True
                for q in range(n):
                    if q == r:
                        continue
                    qx, qy = pos[b, q, 0], pos[b, q, 1]
                    d = math.hypot(qx - x, qy - y)
                    qvx, qvy = (chosen[q, 0], chosen[q, 1]) if decided[q] else (0.0, 0.0)
                    # Keep 2R + pair_margin over the whole step, or no less than now where
                    # the pair is already closer.
                    gap = _swept_gap(x, y, cx, cy, qx, qy, qvx, qvy, dt)
                    if gap < min(2 * radius + pair_margin, d) - 1e-9:
                        ok = False
                        break
                if not ok:
                    continue
                if f == 0 or _chord_clear(clear[b], x, y, x + cx * dt, y + cy * dt, res,
                                          obs_margin):
                    best_x, best_y, best_s = cx, cy, score
            chosen[r, 0], chosen[r, 1] = best_x, best_y
            decided[r] = True
            # World to body frame: R(-heading) v.
            ch, sh = math.cos(head[b, r]), math.sin(head[b, r])
            out[b, r, 0] = ch * best_x + sh * best_y
            out[b, r, 1] = -sh * best_x + ch * best_y
