"""Compiled geometry of the batched world: the sector lidar and the swept collisions.

These are the hot loops of :mod:`mrnav_ros.sim.world`, compiled with numba
(``cache=True``, ``fastmath=False``). They compute exactly what the float64 numpy reference
computes (``core.lidar.lidar_scan``, ``core.collision.swept_circle_hits_obstacles``,
``core.collision.swept_robots_collide``); ``test/test_sim_kernels.py`` checks the agreement
within 1e-5 m. The obstacles come as a :class:`~mrnav_ros.sim.packed_scenes.PackedScenes`
table.

Precision: the world's state and the kernels' outputs are float32 (robot positions,
headings, velocities, beam readings), the read-only obstacle table is float64, and the
arithmetic runs in float64 registers relative to the robot position. On this scalar, branchy
code float64 costs the same as float32 (measured: no slowdown, within noise), and it is what
makes the 1e-5 m agreement with the float64 reference hold everywhere: a segment seen at a
grazing angle amplifies input rounding ~10x, so float32 arithmetic or float32 obstacle
coordinates gave errors up to 8.5e-6 m in collision-free states and 6e-5 m in colliding ones,
while now the only error left is the final rounding of a reading to float32 (< 2.5e-7 m).
Collision decisions are made on float64 distances.

Every kernel comes in two flavours: a ``prange`` one for large batches and a serial one for
small batches, where waking numba's thread pool costs more than the work (the ROS sim node
steps B = 1). The wrappers pick the flavour from the batch size (:data:`SERIAL_BELOW`).

Sector lidar (contract "Beam reading"): beam k of a robot with heading h covers the closed
wedge of directions ``h + k*2pi/n_beams +- beam_half_width``. Its reading is the distance from
the robot centre to the nearest point of any obstacle segment or teammate disc inside the
wedge, capped at ``lidar_range``. For a segment, the part inside the wedge is a sub-segment
(clip against the wedge's half-planes) and its nearest point to the centre is a clamped
projection; for a disc it is ``|c| - R`` when the centre direction is in the wedge and the
first hit along one of the two boundary rays otherwise. The nearest point in a wedge is always
visible, so no occlusion test is needed. Culling, all conservative (the exact clip decides):
groups beyond ``lidar_range`` by their bounding circle; polygon edges facing away from a robot
outside the polygon (the nearest point in a wedge is a ray's first hit, which enters the
polygon through an edge facing the robot); beams outside a segment's angular extent; beams
whose reading is already below the segment's distance.

Swept collisions (contract "Dynamics"): a robot moving from p0 to p1 in one step sweeps a
capsule; its clearance is the distance between the motion segment and the nearest obstacle
segment (0 if p1 lies inside a polygon). A robot collides with obstacles when its clearance is
< R, two robots when their closest distance over the step (linear relative motion, closed form)
is < 2R. Thin walls cannot be tunnelled through because the whole motion segment is tested.
The rules are ``core.collision``'s: strict ``<``, and an end point inside a polygon or outside
the walled arena is a collision too.

The per-robot kernels :func:`robot_scan`, :func:`robot_clearance` and
:func:`env_pair_distance` are also the geometry of :mod:`mrnav_ros.sim.fused_step`, which
compiles them into its own cached code (see ``fused_step.GEOMETRY_KERNELS_SHA256``).
"""

from __future__ import annotations

import math
import os

import numba as nb
import numpy as np

from mrnav_ros.sim.packed_scenes import PackedScenes

__all__ = [
    "SERIAL_BELOW",
    "beam_table",
    "env_pair_distance",
    "robot_clearance",
    "robot_scan",
    "sector_lidar",
    "swept_clearance",
    "swept_pair_distance",
]

SERIAL_BELOW = 16
"""Batches with fewer robots (B*N) than this run the serial kernels (no thread-pool wake-up)."""

if "NUMBA_THREADING_LAYER" not in os.environ:
    # numba's own pthread pool, whose idle workers sleep. The default OpenMP layer spins its
    # idle workers (OMP_WAIT_POLICY=active); on a shared 2-core machine, or next to torch's
    # threads in the trainer, that made every parallel kernel 5-30x slower (measured with
    # mrnav-bench-sim: 16k instead of 160k team-steps/s at B = 512). Set
    # NUMBA_THREADING_LAYER to choose another layer.
    nb.config.THREADING_LAYER = "workqueue"

# Arithmetic constants are float64: the kernels read float32 arrays and compute in float64
# registers (see the module docstring).
_ZERO = 0.0
_ONE = 1.0
_TWO_PI = 2.0 * math.pi
_PI = math.pi
_INF = math.inf
_SPAN_SLACK = 1e-3  # rad; angular culling is widened by this (the exact clip decides)
_NEAR_ORIGIN = 1e-4  # m; a segment this close to the centre is tested on all beams


def beam_table(n_beams: int, half_width: float) -> np.ndarray:
    """Body-frame wedge directions per beam ``(n_beams, 6)`` float64.

    Columns: ``cos, sin`` of ``k*2pi/n - half_width`` (lower boundary ray), of
    ``k*2pi/n + half_width`` (upper boundary ray) and of ``k*2pi/n`` (beam axis).
    """
    if n_beams < 1:
        raise ValueError(f"beam_table: n_beams must be >= 1, got {n_beams}")
    if not 0.0 <= half_width < math.pi / 2:
        raise ValueError(f"beam_table: half_width must be in [0, pi/2), got {half_width}")
    k = np.arange(n_beams, dtype=np.float64) * (2.0 * math.pi / n_beams)
    lo, hi = k - half_width, k + half_width
    return np.stack([np.cos(lo), np.sin(lo), np.cos(hi), np.sin(hi), np.cos(k), np.sin(k)],
                    axis=1)


# --------------------------------------------------------------------------- lidar helpers


@nb.njit(cache=True, fastmath=False)
def _beam_range(start, span, spacing, half_width, n_beams):  # pragma: no cover - numba
    """Conservative index range ``[k_lo, k_hi]`` of beams whose wedge meets an arc."""
    if span > _PI + _SPAN_SLACK:
        return 0, n_beams - 1
    k_lo = int(math.floor((start - half_width - _SPAN_SLACK) / spacing))
    k_hi = int(math.ceil((start + span + half_width + _SPAN_SLACK) / spacing))
    if k_hi - k_lo + 1 >= n_beams:
        return 0, n_beams - 1
    return k_lo, k_hi


@nb.njit(cache=True, fastmath=False)
def _coarse_atan2(y, x):  # pragma: no cover - numba
    """``atan2(y, x)`` within 1e-5 rad (a cubic in the octant), for conservative culling only.

    About 4x cheaper than ``math.atan2``; its error is far below the culling slack
    ``_SPAN_SLACK``, so it never drops a beam the exact clip would keep.
    """
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    if hi == 0.0:
        return 0.0
    a = min(ax, ay) / hi
    q = a * a
    r = ((-0.0464964749 * q + 0.15931422) * q - 0.327622764) * q * a + a
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    if y < 0.0:
        r = -r
    return r


@nb.njit(cache=True, fastmath=False)
def _clip(a, b, s0, s1):  # pragma: no cover - numba
    """Intersect ``[s0, s1]`` with ``{s : a + b s >= 0}``."""
    if b > _ZERO:
        s0 = max(s0, -a / b)
    elif b < _ZERO:
        s1 = min(s1, -a / b)
    elif a < _ZERO:
        s1 = -_ONE
    return s0, s1


@nb.njit(cache=True, fastmath=False)
def _scan_segment(ax, ay, bx, by, beams, spacing, half_width, max_range,
                  out):  # pragma: no cover - numba
    """Lower the readings ``out`` with one segment A-B given relative to the robot, body frame."""
    dx = bx - ax
    dy = by - ay
    dd = dx * dx + dy * dy
    # Nearest point of the whole segment: a cheap cull and the near-origin test.
    s = _ZERO
    if dd > _ZERO:
        s = min(max(-(ax * dx + ay * dy) / dd, _ZERO), _ONE)
    mx = ax + s * dx
    my = ay + s * dy
    dmin = math.sqrt(mx * mx + my * my)
    if dmin >= max_range:
        return
    n_beams = beams.shape[0]
    if dmin < _NEAR_ORIGIN:
        k_lo, k_hi = 0, n_beams - 1
    else:
        aa = _coarse_atan2(ay, ax)
        ab = _coarse_atan2(by, bx)
        if ax * by - ay * bx >= _ZERO:
            start = aa
            span = ab - aa
        else:
            start = ab
            span = aa - ab
        if span < _ZERO:
            span += _TWO_PI
        k_lo, k_hi = _beam_range(start, span, spacing, half_width, n_beams)
    for kk in range(k_lo, k_hi + 1):
        k = kk % n_beams
        if dmin >= out[k]:
            continue  # no point of this segment can lower the reading
        lc = beams[k, 0]
        ls = beams[k, 1]
        hc = beams[k, 2]
        hs = beams[k, 3]
        mc = beams[k, 4]
        ms = beams[k, 5]
        s0 = _ZERO
        s1 = _ONE
        s0, s1 = _clip(lc * ay - ls * ax, lc * dy - ls * dx, s0, s1)
        s0, s1 = _clip(ax * hs - ay * hc, dx * hs - dy * hc, s0, s1)
        s0, s1 = _clip(mc * ax + ms * ay, mc * dx + ms * dy, s0, s1)
        if s0 > s1:
            continue
        t = min(max(s, s0), s1)
        px = ax + t * dx
        py = ay + t * dy
        d = math.sqrt(px * px + py * py)
        if d < out[k]:
            out[k] = d


@nb.njit(cache=True, fastmath=False)
def _ray_circle(ux, uy, cx, cy, q):  # pragma: no cover - numba
    """First hit of the ray ``t*u`` (t >= 0) with a circle centred c (q = |c|^2 - r^2 > 0)."""
    b = ux * cx + uy * cy
    if b <= _ZERO:
        return _INF
    disc = b * b - q
    if disc < _ZERO:
        return _INF
    return q / (b + math.sqrt(disc))


@nb.njit(cache=True, fastmath=False)
def _scan_circle(cx, cy, r, beams, spacing, half_width, max_range,
                 out):  # pragma: no cover - numba
    """Lower the readings ``out`` with a disc centred c (relative, body frame) of radius r."""
    d2 = cx * cx + cy * cy
    d = math.sqrt(d2)
    if d - r >= max_range:
        return
    n_beams = beams.shape[0]
    if d <= r:
        for k in range(n_beams):
            out[k] = _ZERO
        return
    half = math.asin(min(r / d, _ONE))
    k_lo, k_hi = _beam_range(math.atan2(cy, cx) - half, half + half, spacing, half_width,
                             n_beams)
    q = d2 - r * r
    for kk in range(k_lo, k_hi + 1):
        k = kk % n_beams
        lc = beams[k, 0]
        ls = beams[k, 1]
        hc = beams[k, 2]
        hs = beams[k, 3]
        if (lc * cy - ls * cx >= _ZERO and cx * hs - cy * hc >= _ZERO
                and beams[k, 4] * cx + beams[k, 5] * cy >= _ZERO):
            hit = d - r
        else:
            hit = min(_ray_circle(lc, ls, cx, cy, q), _ray_circle(hc, hs, cx, cy, q))
        if hit < out[k]:
            out[k] = hit


@nb.njit(cache=True, fastmath=False)
def robot_scan(b, i, positions, headings, scene_of, segments, groups, group_circle,
                group_poly, n_groups, beams, spacing, half_width, max_range, radius,
                see_mates, out):  # pragma: no cover - numba
    """Sector lidar of robot i of environment b into ``out[b, i]``."""
    row = out[b, i]
    for k in range(row.shape[0]):
        row[k] = max_range
    px = np.float64(positions[b, i, 0])
    py = np.float64(positions[b, i, 1])
    h = np.float64(headings[b, i])
    c = math.cos(h)
    s = math.sin(h)
    sc = scene_of[b]
    for g in range(n_groups[sc]):
        gx = group_circle[sc, g, 0] - px
        gy = group_circle[sc, g, 1] - py
        gr = group_circle[sc, g, 2]
        reach = max_range + gr
        g2 = gx * gx + gy * gy
        if g2 >= reach * reach:
            continue
        first = groups[sc, g, 0]
        stop = groups[sc, g, 1]
        # Back-face culling: seen from outside a polygon, the nearest point in any wedge lies
        # on an edge facing the robot (the first hit of the ray through it enters the polygon).
        orient = group_poly[sc, g]
        cull = orient != 0 and (g2 > gr * gr
                                or not _inside_group(px, py, segments, sc, first, stop))
        for e in range(first, stop):
            x1 = segments[sc, e, 0] - px
            y1 = segments[sc, e, 1] - py
            x2 = segments[sc, e, 2] - px
            y2 = segments[sc, e, 3] - py
            if cull and orient * (x1 * y2 - y1 * x2) > _ZERO:
                continue
            _scan_segment(c * x1 + s * y1, c * y1 - s * x1, c * x2 + s * y2, c * y2 - s * x2,
                          beams, spacing, half_width, max_range, row)
    if see_mates:
        for j in range(positions.shape[1]):
            if j == i:
                continue
            x = positions[b, j, 0] - px
            y = positions[b, j, 1] - py
            _scan_circle(c * x + s * y, c * y - s * x, radius, beams, spacing, half_width,
                         max_range, row)


@nb.njit(cache=True, parallel=True, fastmath=False)
def _sector_lidar_parallel(positions, headings, scene_of, segments, groups, group_circle,
                           group_poly, n_groups, beams, spacing, half_width, max_range, radius,
                           see_mates, out):  # pragma: no cover - numba
    """Sector lidar of every robot, ``prange`` over B*N robots."""
    n = positions.shape[1]
    for r in nb.prange(positions.shape[0] * n):
        robot_scan(r // n, r % n, positions, headings, scene_of, segments, groups,
                    group_circle, group_poly, n_groups, beams, spacing, half_width, max_range,
                    radius, see_mates, out)


@nb.njit(cache=True, fastmath=False)
def _sector_lidar_serial(positions, headings, scene_of, segments, groups, group_circle,
                         group_poly, n_groups, beams, spacing, half_width, max_range, radius,
                         see_mates, out):  # pragma: no cover - numba
    """Sector lidar of every robot, one thread."""
    n = positions.shape[1]
    for r in range(positions.shape[0] * n):
        robot_scan(r // n, r % n, positions, headings, scene_of, segments, groups,
                    group_circle, group_poly, n_groups, beams, spacing, half_width, max_range,
                    radius, see_mates, out)


def sector_lidar(positions: np.ndarray, headings: np.ndarray, scene_of: np.ndarray,
                 scenes: PackedScenes, beams: np.ndarray, half_width: float,
                 max_range: float, radius: float, see_mates: bool = True,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Sector-minimum lidar of every robot: ``(B, N, n_beams)`` float32.

    Args:
        positions: ``(B, N, 2)`` float32 robot centres, world frame.
        headings: ``(B, N)`` float32 headings [rad].
        scene_of: ``(B,)`` int32 scene index of each environment into ``scenes``.
        scenes: the packed obstacle table.
        beams: :func:`beam_table` for ``(n_beams, half_width)``.
        half_width: the beam half-width [rad] (used for the angular culling).
        max_range: ``lidar_range`` [m]; no return reads this value.
        radius: teammate disc radius R [m].
        see_mates: whether teammates appear in the scan (contract: yes).
        out: optional ``(B, N, n_beams)`` float32 output array.
    """
    b, n = positions.shape[:2]
    if out is None:
        out = np.empty((b, n, beams.shape[0]), np.float32)
    kernel = _sector_lidar_serial if b * n < SERIAL_BELOW else _sector_lidar_parallel
    kernel(positions, headings, scene_of, scenes.segments, scenes.groups, scenes.group_circle,
           scenes.group_poly, scenes.n_groups, beams, float(2.0 * math.pi / beams.shape[0]),
           float(half_width), float(max_range), float(radius), bool(see_mates), out)
    return out


# ---------------------------------------------------------------------- collision helpers


@nb.njit(cache=True, fastmath=False)
def _point_segment(px, py, ax, ay, bx, by):  # pragma: no cover - numba
    """Distance from point P to segment A-B."""
    dx = bx - ax
    dy = by - ay
    dd = dx * dx + dy * dy
    t = _ZERO
    if dd > _ZERO:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / dd, _ZERO), _ONE)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return math.sqrt(ex * ex + ey * ey)


@nb.njit(cache=True, fastmath=False)
def _segment_segment(ax, ay, bx, by, cx, cy, dx, dy):  # pragma: no cover - numba
    """Distance between segments A-B and C-D (0 if they cross)."""
    ux = bx - ax
    uy = by - ay
    vx = dx - cx
    vy = dy - cy
    o1 = ux * (cy - ay) - uy * (cx - ax)
    o2 = ux * (dy - ay) - uy * (dx - ax)
    o3 = vx * (ay - cy) - vy * (ax - cx)
    o4 = vx * (by - cy) - vy * (bx - cx)
    if ((o1 > _ZERO > o2) or (o1 < _ZERO < o2)) and ((o3 > _ZERO > o4) or (o3 < _ZERO < o4)):
        return _ZERO
    return min(min(_point_segment(ax, ay, cx, cy, dx, dy), _point_segment(bx, by, cx, cy, dx, dy)),
               min(_point_segment(cx, cy, ax, ay, bx, by), _point_segment(dx, dy, ax, ay, bx, by)))


@nb.njit(cache=True, fastmath=False)
def _inside_group(px, py, segments, sc, first, stop):  # pragma: no cover - numba
    """Crossing-number test (half-open rule) of point P, world frame, against a polygon group."""
    inside = False
    for e in range(first, stop):
        x1 = segments[sc, e, 0]
        y1 = segments[sc, e, 1]
        x2 = segments[sc, e, 2]
        y2 = segments[sc, e, 3]
        if (y1 > py) != (y2 > py):
            if px < x1 + (py - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
    return inside


@nb.njit(cache=True, fastmath=False)
def robot_clearance(b, i, p0, p1, scene_of, segments, groups, group_circle, group_poly,
                 n_groups, reach, arena, out):  # pragma: no cover - numba
    """Clearance of robot i of env b moving p0 -> p1 into ``out[b, i]``."""
    ox = np.float64(p0[b, i, 0])
    oy = np.float64(p0[b, i, 1])
    ex = p1[b, i, 0] - ox
    ey = p1[b, i, 1] - oy
    sc = scene_of[b]
    best = _INF
    for g in range(n_groups[sc]):
        gr = group_circle[sc, g, 2] + reach
        if (_point_segment(group_circle[sc, g, 0] - ox, group_circle[sc, g, 1] - oy,
                           _ZERO, _ZERO, ex, ey) >= gr):
            continue
        for e in range(groups[sc, g, 0], groups[sc, g, 1]):
            d = _segment_segment(_ZERO, _ZERO, ex, ey, segments[sc, e, 0] - ox,
                                 segments[sc, e, 1] - oy, segments[sc, e, 2] - ox,
                                 segments[sc, e, 3] - oy)
            if d < best:
                best = d
        if group_poly[sc, g] and best > _ZERO:
            first = groups[sc, g, 0]
            stop = groups[sc, g, 1]
            if (_inside_group(np.float64(p1[b, i, 0]), np.float64(p1[b, i, 1]), segments, sc,
                              first, stop)
                    or _inside_group(ox, oy, segments, sc, first, stop)):
                best = _ZERO
    if arena > _ZERO:
        for q in range(2):
            x = p0[b, i, 0] if q == 0 else p1[b, i, 0]
            y = p0[b, i, 1] if q == 0 else p1[b, i, 1]
            if x < _ZERO or y < _ZERO or x > arena or y > arena:
                best = _ZERO
    out[b, i] = best


@nb.njit(cache=True, parallel=True, fastmath=False)
def _swept_clearance_parallel(p0, p1, scene_of, segments, groups, group_circle, group_poly,
                              n_groups, reach, arena, out):  # pragma: no cover - numba
    """Swept obstacle clearance of every robot, ``prange`` over B*N."""
    n = p0.shape[1]
    for r in nb.prange(p0.shape[0] * n):
        robot_clearance(r // n, r % n, p0, p1, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, reach, arena, out)


@nb.njit(cache=True, fastmath=False)
def _swept_clearance_serial(p0, p1, scene_of, segments, groups, group_circle, group_poly,
                            n_groups, reach, arena, out):  # pragma: no cover - numba
    """Swept obstacle clearance of every robot, one thread."""
    n = p0.shape[1]
    for r in range(p0.shape[0] * n):
        robot_clearance(r // n, r % n, p0, p1, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, reach, arena, out)


def swept_clearance(p0: np.ndarray, p1: np.ndarray, scene_of: np.ndarray,
                    scenes: PackedScenes, reach: float, arena: float = 0.0,
                    out: np.ndarray | None = None) -> np.ndarray:
    """Distance from each robot's motion segment p0->p1 to the obstacles: ``(B, N)`` float64.

    0 when the segment crosses an edge, an end point lies inside a polygon, or (with
    ``arena > 0``, a walled ``[0, arena]^2``) an end point lies outside the arena. Exact for
    every value below ``reach`` (groups farther than ``reach`` are skipped; ``inf`` if all
    are). A robot of radius R collides with the obstacles in the step iff the value is < R
    (as ``core.collision.swept_circle_hits_obstacles``), so pass ``reach >= R``.
    """
    b, n = p0.shape[:2]
    if out is None:
        out = np.empty((b, n), np.float64)
    kernel = _swept_clearance_serial if b * n < SERIAL_BELOW else _swept_clearance_parallel
    kernel(p0, p1, scene_of, scenes.segments, scenes.groups, scenes.group_circle,
           scenes.group_poly, scenes.n_groups, float(reach), float(arena), out)
    return out


@nb.njit(cache=True, fastmath=False)
def env_pair_distance(b, p0, p1, out):  # pragma: no cover - numba
    """Smallest centre distance over the step between any two robots of env b."""
    n = p0.shape[1]
    best = _INF
    for i in range(n):
        for j in range(i + 1, n):
            xi = np.float64(p0[b, i, 0])
            yi = np.float64(p0[b, i, 1])
            xj = np.float64(p0[b, j, 0])
            yj = np.float64(p0[b, j, 1])
            rx = xi - xj
            ry = yi - yj
            vx = (p1[b, i, 0] - xi) - (p1[b, j, 0] - xj)
            vy = (p1[b, i, 1] - yi) - (p1[b, j, 1] - yj)
            vv = vx * vx + vy * vy
            t = _ZERO
            if vv > _ZERO:
                t = min(max(-(rx * vx + ry * vy) / vv, _ZERO), _ONE)
            x = rx + t * vx
            y = ry + t * vy
            d = math.sqrt(x * x + y * y)
            if d < best:
                best = d
    out[b] = best


@nb.njit(cache=True, parallel=True, fastmath=False)
def _pair_parallel(p0, p1, out):  # pragma: no cover - numba
    """Closest robot-robot distance of every env, ``prange`` over B."""
    for b in nb.prange(p0.shape[0]):
        env_pair_distance(b, p0, p1, out)


@nb.njit(cache=True, fastmath=False)
def _pair_serial(p0, p1, out):  # pragma: no cover - numba
    """Closest robot-robot distance of every env, one thread."""
    for b in range(p0.shape[0]):
        env_pair_distance(b, p0, p1, out)


def swept_pair_distance(p0: np.ndarray, p1: np.ndarray,
                        out: np.ndarray | None = None) -> np.ndarray:
    """Closest centre distance between any two robots over the step: ``(B,)`` float64.

    Both robots move linearly from p0 to p1 during the step; robots of radius R collide iff
    the value is < 2R. ``inf`` for a single robot.
    """
    b, n = p0.shape[:2]
    if out is None:
        out = np.empty(b, np.float64)
    kernel = _pair_serial if b * n < SERIAL_BELOW else _pair_parallel
    kernel(p0, p1, out)
    return out
