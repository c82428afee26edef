"""Compiled kernels of the batched world: sector lidar, swept collisions, the fused step.

These are the hot loops of :mod:`mrnav_ros.sim.world`, compiled with numba
(``cache=True``, ``fastmath=False``). They compute exactly what the float64 numpy reference
in :mod:`mrnav_ros.core.geometry` computes (``lidar_scan``, ``swept_circle_hits_obstacles``,
``swept_robots_collide``); ``test/test_sim_kernels.py`` checks the agreement within 1e-5 m.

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

Obstacles are packed per scene in a :class:`PackedScenes` table: padded segments
``(S, Emax, 4)`` grouped into *groups* (one polygon, or one arena wall), each with a bounding
circle used to skip far-away geometry. Environment ``b`` of a batch uses scene
``scene_of[b]`` of the table, so a pool of scenes is packed once and shared.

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
The rules are ``core.geometry``'s: strict ``<``, and an end point inside a polygon or outside the
walled arena is a collision too.

Fused step (``_fused_env``, used by ``BatchedWorld(backend="fused")``): the whole world step of
one environment in one compiled call, for small batches where numpy's per-call overhead
dominates. It transcribes ``core.observation.clip_action``/``body_to_world``/``observe_team``,
``core.reward.team_reward`` and ``core.metrics.episode_status`` operation by operation in the
same float32 arithmetic (see :mod:`mrnav_ros.sim.world` for how it is held to them).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence

import numba as nb
import numpy as np

__all__ = [
    "PackedScenes",
    "SERIAL_BELOW",
    "beam_table",
    "pack_scenes",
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


@dataclasses.dataclass(frozen=True)
class PackedScenes:
    """Obstacle geometry of S scenes in padded float64 arrays (the kernels' input).

    Group g of scene s is either one polygon (its edges in ring order) or one arena wall.
    Padding entries are never read.
    """

    segments: np.ndarray
    """``(S, Emax, 4)`` float64 ``[x1, y1, x2, y2]`` (world frame)."""
    n_segments: np.ndarray
    """``(S,)`` int32, segments in use per scene."""
    groups: np.ndarray
    """``(S, Gmax, 2)`` int32 ``[first, stop)`` segment index range of each group."""
    group_circle: np.ndarray
    """``(S, Gmax, 3)`` float64 bounding circle ``(cx, cy, r)`` of each group."""
    group_poly: np.ndarray
    """``(S, Gmax)`` int8: +1 a polygon whose edge ring runs counter-clockwise, -1 one running
    clockwise (used by the inside test and the lidar's back-face culling), 0 a wall."""
    n_groups: np.ndarray
    """``(S,)`` int32, groups in use per scene."""

    @property
    def n_scenes(self) -> int:
        """Number of scenes S in the table."""
        return int(self.segments.shape[0])

    def take(self, index: np.ndarray) -> "PackedScenes":
        """A new table holding the scenes ``index`` (in that order)."""
        index = np.asarray(index, dtype=np.intp)
        return PackedScenes(*(np.ascontiguousarray(getattr(self, f.name)[index])
                              for f in dataclasses.fields(self)))

    def assign(self, slot: int, other: "PackedScenes", index: int = 0) -> None:
        """Overwrite scene ``slot`` with scene ``index`` of ``other`` (sizes must fit)."""
        e = int(other.n_segments[index])
        g = int(other.n_groups[index])
        if e > self.segments.shape[1] or g > self.groups.shape[1]:
            raise ValueError(f"PackedScenes.assign: scene with {e} segments / {g} groups does "
                             f"not fit a table of {self.segments.shape[1]} / "
                             f"{self.groups.shape[1]}")
        self.segments[slot, :e] = other.segments[index, :e]
        self.n_segments[slot] = e
        self.groups[slot, :g] = other.groups[index, :g]
        self.group_circle[slot, :g] = other.group_circle[index, :g]
        self.group_poly[slot, :g] = other.group_poly[index, :g]
        self.n_groups[slot] = g

    def widened(self, max_segments: int, max_groups: int) -> "PackedScenes":
        """A copy whose padded capacity is at least ``max_segments`` / ``max_groups``."""
        s = self.n_scenes
        e = max(max_segments, self.segments.shape[1])
        g = max(max_groups, self.groups.shape[1])
        out = _empty_table(s, e, g)
        out.segments[:, :self.segments.shape[1]] = self.segments
        out.groups[:, :self.groups.shape[1]] = self.groups
        out.group_circle[:, :self.groups.shape[1]] = self.group_circle
        out.group_poly[:, :self.groups.shape[1]] = self.group_poly
        out.n_segments[:] = self.n_segments
        out.n_groups[:] = self.n_groups
        return out


def _empty_table(n_scenes: int, max_segments: int, max_groups: int) -> PackedScenes:
    """A zero-filled table with room for the given sizes (at least 1 each, for numba)."""
    e = max(1, max_segments)
    g = max(1, max_groups)
    return PackedScenes(
        segments=np.zeros((n_scenes, e, 4), np.float64),
        n_segments=np.zeros(n_scenes, np.int32),
        groups=np.zeros((n_scenes, g, 2), np.int32),
        group_circle=np.zeros((n_scenes, g, 3), np.float64),
        group_poly=np.zeros((n_scenes, g), np.int8),
        n_groups=np.zeros(n_scenes, np.int32),
    )


def _scene_groups(segments: np.ndarray, seg_poly: np.ndarray) -> list[tuple[int, int, bool]]:
    """Split a scene's segment list into groups ``(first, stop, is_polygon)``.

    Consecutive segments with the same polygon index ``>= 0`` form one polygon group; every
    segment with index ``< 0`` (an arena wall) is a group of its own.
    """
    groups: list[tuple[int, int, bool]] = []
    e = 0
    n = len(segments)
    while e < n:
        p = int(seg_poly[e])
        stop = e + 1
        if p >= 0:
            while stop < n and int(seg_poly[stop]) == p:
                stop += 1
        groups.append((e, stop, p >= 0))
        e = stop
    return groups


def pack_scenes(scenes: Sequence[tuple[np.ndarray, np.ndarray]]) -> PackedScenes:
    """Pack scenes given as ``(segments (E,4), seg_poly (E,))`` pairs into one table.

    ``segments``/``seg_poly`` are those of :class:`mrnav_ros.core.geometry.ObstacleSet`
    (walls have ``seg_poly == -1``); a polygon's edges must be consecutive. Bounding circles
    are computed here (centre = mean of the group's endpoints, radius = farthest endpoint).
    """
    parsed = []
    for k, (segments, seg_poly) in enumerate(scenes):
        segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        seg_poly = np.asarray(seg_poly).reshape(-1)
        if len(seg_poly) != len(segments):
            raise ValueError(f"pack_scenes: scene {k}: {len(segments)} segments but "
                             f"{len(seg_poly)} seg_poly entries")
        if not np.isfinite(segments).all():
            raise ValueError(f"pack_scenes: scene {k}: non-finite segment coordinates")
        parsed.append((segments, _scene_groups(segments, seg_poly)))
    table = _empty_table(len(parsed), max((len(s) for s, _ in parsed), default=0),
                         max((len(g) for _, g in parsed), default=0))
    for k, (segments, groups) in enumerate(parsed):
        table.segments[k, :len(segments)] = segments
        table.n_segments[k] = len(segments)
        table.n_groups[k] = len(groups)
        for g, (first, stop, is_poly) in enumerate(groups):
            pts = segments[first:stop].reshape(-1, 2)
            centre = pts.mean(axis=0)
            radius = float(np.sqrt(((pts - centre) ** 2).sum(axis=1)).max())
            table.groups[k, g] = (first, stop)
            # Widen a little so rounding can never cull a real contact.
            table.group_circle[k, g] = (centre[0], centre[1], radius * (1 + 1e-9) + 1e-9)
            if is_poly:  # +1: counter-clockwise edge ring, -1: clockwise
                seg = segments[first:stop]
                area = float(np.sum(seg[:, 0] * seg[:, 3] - seg[:, 2] * seg[:, 1]))
                table.group_poly[k, g] = 1 if area > 0 else -1
    return table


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
def _scan_robot(b, i, positions, headings, scene_of, segments, groups, group_circle,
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
        _scan_robot(r // n, r % n, positions, headings, scene_of, segments, groups,
                    group_circle, group_poly, n_groups, beams, spacing, half_width, max_range,
                    radius, see_mates, out)


@nb.njit(cache=True, fastmath=False)
def _sector_lidar_serial(positions, headings, scene_of, segments, groups, group_circle,
                         group_poly, n_groups, beams, spacing, half_width, max_range, radius,
                         see_mates, out):  # pragma: no cover - numba
    """Sector lidar of every robot, one thread."""
    n = positions.shape[1]
    for r in range(positions.shape[0] * n):
        _scan_robot(r // n, r % n, positions, headings, scene_of, segments, groups,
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
def _clear_robot(b, i, p0, p1, scene_of, segments, groups, group_circle, group_poly,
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
        _clear_robot(r // n, r % n, p0, p1, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, reach, arena, out)


@nb.njit(cache=True, fastmath=False)
def _swept_clearance_serial(p0, p1, scene_of, segments, groups, group_circle, group_poly,
                            n_groups, reach, arena, out):  # pragma: no cover - numba
    """Swept obstacle clearance of every robot, one thread."""
    n = p0.shape[1]
    for r in range(p0.shape[0] * n):
        _clear_robot(r // n, r % n, p0, p1, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, reach, arena, out)


def swept_clearance(p0: np.ndarray, p1: np.ndarray, scene_of: np.ndarray,
                    scenes: PackedScenes, reach: float, arena: float = 0.0,
                    out: np.ndarray | None = None) -> np.ndarray:
    """Distance from each robot's motion segment p0->p1 to the obstacles: ``(B, N)`` float64.

    0 when the segment crosses an edge, an end point lies inside a polygon, or (with
    ``arena > 0``, a walled ``[0, arena]^2``) an end point lies outside the arena. Exact for
    every value below ``reach`` (groups farther than ``reach`` are skipped; ``inf`` if all
    are). A robot of radius R collides with the obstacles in the step iff the value is < R
    (as ``core.geometry.swept_circle_hits_obstacles``), so pass ``reach >= R``.
    """
    b, n = p0.shape[:2]
    if out is None:
        out = np.empty((b, n), np.float64)
    kernel = _swept_clearance_serial if b * n < SERIAL_BELOW else _swept_clearance_parallel
    kernel(p0, p1, scene_of, scenes.segments, scenes.groups, scenes.group_circle,
           scenes.group_poly, scenes.n_groups, float(reach), float(arena), out)
    return out


@nb.njit(cache=True, fastmath=False)
def _pair_env(b, p0, p1, out):  # pragma: no cover - numba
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
        _pair_env(b, p0, p1, out)


@nb.njit(cache=True, fastmath=False)
def _pair_serial(p0, p1, out):  # pragma: no cover - numba
    """Closest robot-robot distance of every env, one thread."""
    for b in range(p0.shape[0]):
        _pair_env(b, p0, p1, out)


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


# ----------------------------------------------------------------------- fused world step

FUSED_PARAMS = ("v_max", "dt", "radius", "lidar_range", "half_width", "spacing", "arena",
                "comm_range", "goal_eps", "r_goal", "r_collision", "r_e", "w_g", "w_c", "w_f",
                "w_p", "speed_eps")
"""Order of the scalar parameters in the ``params`` array of :func:`fused_step`."""

N_TERMS = 6
"""Rows of the fused step's ``terms (6, B)`` output: total, efficiency, goal, collision,
connectivity, smoothness (the order of ``core.reward.RewardTerms``)."""


@nb.njit(cache=True, fastmath=False)
def _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
               scene_of, segments, groups, group_circle, group_poly, n_groups, beams, params,
               do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos, new_vel,
               ranges, obs, terms, status, collided, acc_return, acc_violation, done,
               truncated, clear, pair):  # pragma: no cover - numba
    """One environment's whole step; mirrors the core functions operation by operation.

    The float32 arithmetic follows numpy's: Python-float constants become float32 before
    they meet float32 arrays (NEP 50), so they are cast here explicitly.
    """
    f32 = np.float32
    n = positions.shape[1]
    v_max = params[0]
    dt = f32(params[1])
    radius = params[2]
    lidar_range = params[3]
    # 1. core.observation.clip_action (float64 inside, float32 out), then body_to_world.
    for i in range(n):
        ax = np.float64(actions[b, i, 0])
        ay = np.float64(actions[b, i, 1])
        if not (math.isfinite(ax) and math.isfinite(ay)):
            ax = 0.0
            ay = 0.0
        big = max(max(abs(ax), abs(ay)), 1e-300)
        norm = math.hypot(ax / big, ay / big) * big
        scale = v_max / max(norm, 1e-300) if norm > v_max else 1.0
        cx = f32(ax * scale)
        cy = f32(ay * scale)
        c = cos_h[b, i]
        s = sin_h[b, i]
        vx = c * cx - s * cy
        vy = s * cx + c * cy
        new_vel[b, i, 0] = vx
        new_vel[b, i, 1] = vy
        if move_noise.shape[0]:
            vx = vx + move_noise[b, i, 0]
            vy = vy + move_noise[b, i, 1]
        new_pos[b, i, 0] = positions[b, i, 0] + dt * vx
        new_pos[b, i, 1] = positions[b, i, 1] + dt * vy
    # 2. Swept collisions (the same kernels as the batched path).
    hit = False
    for i in range(n):
        _clear_robot(b, i, positions, new_pos, scene_of, segments, groups, group_circle,
                     group_poly, n_groups, radius, params[6], clear)
        if clear[b, i] < radius:
            hit = True
    if n > 1:
        _pair_env(b, positions, new_pos, pair)
        if pair[b] < 2.0 * radius:
            hit = True
    collided[b] = hit
    # 3. core.reward.team_reward (float32).
    inv_n = f32(n)
    sx0 = f32(0.0)
    sy0 = f32(0.0)
    sx1 = f32(0.0)
    sy1 = f32(0.0)
    for i in range(n):
        sx0 += positions[b, i, 0]
        sy0 += positions[b, i, 1]
        sx1 += new_pos[b, i, 0]
        sy1 += new_pos[b, i, 1]
    dx = sx0 / inv_n - goal[b, 0]
    dy = sy0 / inv_n - goal[b, 1]
    dist_prev = math.sqrt(dx * dx + dy * dy)
    dx = sx1 / inv_n - goal[b, 0]
    dy = sy1 / inv_n - goal[b, 1]
    dist_next = math.sqrt(dx * dx + dy * dy)
    at_goal = dist_next <= f32(params[8])
    r_g = f32(params[9]) if at_goal else dist_prev - dist_next
    r_c = f32(params[10]) if hit else f32(0.0)
    viol = f32(0.0)
    n_pairs = 0
    comm = f32(params[7])
    for i in range(n):
        for j in range(i + 1, n):
            ex = new_pos[b, i, 0] - new_pos[b, j, 0]
            ey = new_pos[b, i, 1] - new_pos[b, j, 1]
            viol += max(math.sqrt(ex * ex + ey * ey) - comm, f32(0.0))
            n_pairs += 1
    if n_pairs:
        viol = viol / f32(n_pairs)
    acc_violation[b] += viol  # float64 += float32, as the world's numpy accumulation
    r_f = f32(0.0) - viol
    eps = f32(params[16])
    turn = f32(0.0)
    for i in range(n):
        ux = velocities[b, i, 0]
        uy = velocities[b, i, 1]
        wx = new_vel[b, i, 0]
        wy = new_vel[b, i, 1]
        s0 = math.sqrt(ux * ux + uy * uy)
        s1 = math.sqrt(wx * wx + wy * wy)
        m0 = s0 >= eps
        m1 = s1 >= eps
        if m0 != m1:
            angle = f32(math.pi / 2)
        elif m0:
            cosv = min(max((ux * wx + uy * wy) / (s0 * s1), f32(-1.0)), f32(1.0))
            angle = math.acos(cosv)
        else:
            angle = f32(0.0)
        turn += angle
    r_p = -(turn / f32(n))
    eff = f32(params[11])
    goal_term = f32(params[12]) * r_g
    coll_term = f32(params[13]) * r_c
    conn_term = f32(params[14]) * r_f
    smooth_term = f32(params[15]) * r_p
    total = eff + goal_term + coll_term + conn_term + smooth_term
    terms[0, b] = total
    acc_return[b] += total
    terms[1, b] = eff
    terms[2, b] = goal_term
    terms[3, b] = coll_term
    terms[4, b] = conn_term
    terms[5, b] = smooth_term
    # 4. core.metrics.episode_status: collision > success > timeout > running.
    t[b] += 1
    if hit:
        status[b] = 2
    elif at_goal:
        status[b] = 1
    elif t[b] >= horizon:
        status[b] = 3
    else:
        status[b] = 0
    done[b] = status[b] != 0
    truncated[b] = status[b] == 3
    # 5. Lidar, sensor noise, core.observation.observe_team.
    row = ranges[b]
    if do_lidar:
        for i in range(n):
            _scan_robot(b, i, new_pos, headings, scene_of, segments, groups, group_circle,
                        group_poly, n_groups, beams, params[5], params[4], lidar_range, radius,
                        True, ranges)
    else:
        for i in range(n):
            for k in range(row.shape[1]):
                row[i, k] = lidar_range
    lr32 = f32(lidar_range)
    if range_noise.shape[0]:
        for i in range(n):
            for k in range(row.shape[1]):
                row[i, k] = min(max(row[i, k] + range_noise[b, i, k], f32(0.0)), lr32)
    if dropped.shape[0]:
        for i in range(n):
            for k in range(row.shape[1]):
                if dropped[b, i, k]:
                    row[i, k] = lr32
    n_beams = row.shape[1]
    for i in range(n):
        px = new_pos[b, i, 0]
        py = new_pos[b, i, 1]
        if mocap_noise.shape[0]:
            px = px + mocap_noise[b, i, 0]
            py = py + mocap_noise[b, i, 1]
        c = cos_h[b, i]
        s = sin_h[b, i]
        o = obs[b, i]
        vx = new_vel[b, i, 0]
        vy = new_vel[b, i, 1]
        o[0] = c * vx + s * vy
        o[1] = c * vy - s * vx
        gx = goal[b, 0] - px
        gy = goal[b, 1] - py
        o[2] = c * gx + s * gy
        o[3] = c * gy - s * gx
        col = 4
        for j in range(n):
            if j == i:
                continue
            qx = new_pos[b, j, 0]
            qy = new_pos[b, j, 1]
            if mocap_noise.shape[0]:
                qx = qx + mocap_noise[b, j, 0]
                qy = qy + mocap_noise[b, j, 1]
            rx = qx - px
            ry = qy - py
            o[col] = c * rx + s * ry
            o[col + 1] = c * ry - s * rx
            col += 2
        for k in range(n_beams):
            o[col + k] = row[i, k]


@nb.njit(cache=True, parallel=True, fastmath=False)
def _fused_parallel(actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                    scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                    params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                    new_vel, ranges, obs, terms, status, collided, acc_return, acc_violation,
                    done, truncated, clear, pair):  # pragma: no cover - numba
    """The fused step of every environment, ``prange`` over B; returns how many finished."""
    for b in nb.prange(positions.shape[0]):
        _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                   scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                   params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                   new_vel, ranges, obs, terms, status, collided, acc_return,
                   acc_violation, done, truncated, clear, pair)
    n_done = 0
    for b in range(positions.shape[0]):
        n_done += done[b]
    return n_done


@nb.njit(cache=True, fastmath=False)
def _fused_serial(actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                  scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                  params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                  new_vel, ranges, obs, terms, status, collided, acc_return, acc_violation,
                  done, truncated, clear, pair):  # pragma: no cover - numba
    """The fused step of every environment, one thread; returns how many finished."""
    for b in range(positions.shape[0]):
        _fused_env(b, actions, positions, headings, cos_h, sin_h, velocities, goal, t, horizon,
                   scene_of, segments, groups, group_circle, group_poly, n_groups, beams,
                   params, do_lidar, move_noise, range_noise, dropped, mocap_noise, new_pos,
                   new_vel, ranges, obs, terms, status, collided, acc_return,
                   acc_violation, done, truncated, clear, pair)
    n_done = 0
    for b in range(positions.shape[0]):
        n_done += done[b]
    return n_done


def fused_kernel(n_robots_total: int):
    """The serial or the parallel fused-step kernel for a batch of ``B*N`` robots."""
    return _fused_serial if n_robots_total < SERIAL_BELOW else _fused_parallel
