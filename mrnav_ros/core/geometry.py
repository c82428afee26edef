"""Exact 2-D geometry of the task: polygons, ray casting, the sector lidar and collisions.

This is the float64 numpy reference (the numba kernels in ``mrnav_ros.sim.kernels`` are checked
against it). Every function is vectorised over leading batch dimensions ``...``; large
rays x segments products are processed in chunks so memory stays bounded.

Conventions (docs/architecture.md, "Geometry"):

- A segment is ``[x1, y1, x2, y2]``; obstacle sets pack all polygon edges, then the four arena
  walls, into one ``(E, 4)`` array.
- A circle is ``[cx, cy, r]``; teammates appear in the lidar as circles of radius R.
- Angles are world-frame radians, counter-clockwise from +x (REP-103).
- Touching exactly is not a collision: every collision test is a strict ``distance < radius``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike

from mrnav_ros.core.spec import TeamSpec

__all__ = [
    "GeometryError",
    "ObstacleSet",
    "arena_wall_segments",
    "cast_rays",
    "circle_hits_obstacles",
    "lidar_scan",
    "point_in_polygon",
    "point_segment_distance",
    "polygon_signed_area",
    "robots_collide",
    "sector_ranges",
    "segment_segment_distance",
    "segments_intersect",
    "swept_circle_hits_obstacles",
    "swept_robots_collide",
    "validate_polygon",
]

_CHUNK_ELEMENTS = 1 << 17
"""Rows x segments processed at once; bounds temporaries to a few MiB each."""

_EMPTY_SEGMENTS = np.zeros((0, 4), dtype=np.float64)


class GeometryError(ValueError):
    """A polygon or another geometric input is invalid; the message says what and where."""


# --------------------------------------------------------------------------------------------
# Polygons
# --------------------------------------------------------------------------------------------


def _cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Return the z component of the cross product of 2-D vectors a and b."""
    return ax * by - ay * bx


def polygon_signed_area(vertices: np.ndarray) -> float:
    """Shoelace area of a (K,2) vertex ring: positive when counter-clockwise."""
    v = np.asarray(vertices, dtype=np.float64)
    rel = v - v[0]
    nxt = np.roll(rel, -1, axis=0)
    return 0.5 * float(np.sum(_cross(rel[:, 0], rel[:, 1], nxt[:, 0], nxt[:, 1])))


def segments_intersect(
    p1: ArrayLike, p2: ArrayLike, q1: ArrayLike, q2: ArrayLike
) -> np.ndarray:
    """Whether closed segments p1-p2 and q1-q2 share a point (touching counts), broadcast.

    Arguments are arrays of shape (..., 2); the result has the broadcast shape (...).
    """
    p1, p2, q1, q2 = (np.asarray(a, dtype=np.float64) for a in (p1, p2, q1, q2))
    rx, ry = p2[..., 0] - p1[..., 0], p2[..., 1] - p1[..., 1]
    sx, sy = q2[..., 0] - q1[..., 0], q2[..., 1] - q1[..., 1]
    d1 = _cross(sx, sy, p1[..., 0] - q1[..., 0], p1[..., 1] - q1[..., 1])
    d2 = _cross(sx, sy, p2[..., 0] - q1[..., 0], p2[..., 1] - q1[..., 1])
    d3 = _cross(rx, ry, q1[..., 0] - p1[..., 0], q1[..., 1] - p1[..., 1])
    d4 = _cross(rx, ry, q2[..., 0] - p1[..., 0], q2[..., 1] - p1[..., 1])
    proper = (((d1 > 0) & (d2 < 0)) | ((d1 < 0) & (d2 > 0))) & (
        ((d3 > 0) & (d4 < 0)) | ((d3 < 0) & (d4 > 0))
    )
    touch = (
        ((d1 == 0) & _within_box(q1, q2, p1))
        | ((d2 == 0) & _within_box(q1, q2, p2))
        | ((d3 == 0) & _within_box(p1, p2, q1))
        | ((d4 == 0) & _within_box(p1, p2, q2))
    )
    return proper | touch


def _within_box(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Whether p lies in the axis-aligned box spanned by a and b (p collinear with a-b)."""
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    return np.all((p >= lo) & (p <= hi), axis=-1)


def validate_polygon(vertices: ArrayLike, where: str = "") -> np.ndarray:
    """Check a polygon and return its vertices as a counter-clockwise (K,2) float64 array.

    A valid polygon has K >= 3 finite vertices, no two consecutive vertices equal, non-zero
    area and no self-intersection (no two non-adjacent edges touch, no adjacent edges fold
    back onto each other). A ring given closed (last vertex repeating the first) is accepted
    and returned open. Concave polygons are valid. Raises GeometryError naming ``where``.
    """
    prefix = f"{where}: " if where else ""
    if isinstance(vertices, (str, bytes)):
        raise GeometryError(f"{prefix}polygon vertices must be numbers, got a string")
    try:
        v = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(
            f"{prefix}polygon vertices are not a numeric (K, 2) array: {exc}"
        ) from None
    if v.ndim != 2 or v.shape[1] != 2:
        raise GeometryError(f"{prefix}polygon must have shape (K, 2), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
        raise GeometryError(f"{prefix}polygon vertex {bad} is not finite: {v[bad].tolist()}")
    if len(v) >= 2 and np.array_equal(v[0], v[-1]):
        v = v[:-1]
    k = len(v)
    if k < 3:
        raise GeometryError(f"{prefix}polygon needs at least 3 distinct vertices, got {k}")
    nxt = np.roll(v, -1, axis=0)
    same = np.all(v == nxt, axis=1)
    if np.any(same):
        i = int(np.flatnonzero(same)[0])
        raise GeometryError(
            f"{prefix}polygon vertices {i} and {(i + 1) % k} coincide at {v[i].tolist()}"
        )
    area = polygon_signed_area(v)
    scale = float(np.max(np.ptp(v, axis=0)))
    tiny = 1e-12 * scale * scale
    rel = v - v[0]
    collinear = np.max(np.abs(_cross(rel[1, 0], rel[1, 1], rel[:, 0], rel[:, 1]))) <= tiny
    if collinear:
        raise GeometryError(f"{prefix}polygon has zero area (its vertices are collinear)")
    _check_simple(v, prefix)
    if abs(area) <= tiny:
        raise GeometryError(f"{prefix}polygon has zero area")
    if area < 0:
        v = v[::-1].copy()
    return v


def _check_simple(v: np.ndarray, prefix: str) -> None:
    """Raise GeometryError if the closed ring v self-intersects."""
    k = len(v)
    a = v
    b = np.roll(v, -1, axis=0)
    e = b - a
    # Adjacent edges i, i+1 share vertex i+1; they overlap only if they fold back collinearly.
    en = np.roll(e, -1, axis=0)
    fold = (_cross(e[:, 0], e[:, 1], en[:, 0], en[:, 1]) == 0) & (np.sum(e * en, axis=1) < 0)
    if np.any(fold):
        i = int(np.flatnonzero(fold)[0])
        raise GeometryError(
            f"{prefix}polygon is not simple: edges {i} and {(i + 1) % k} fold back onto "
            f"each other at vertex {(i + 1) % k}"
        )
    ii, jj = np.triu_indices(k, 2)
    keep = ~((ii == 0) & (jj == k - 1))
    ii, jj = ii[keep], jj[keep]
    if len(ii) == 0:
        return
    hit = segments_intersect(a[ii], b[ii], a[jj], b[jj])
    if np.any(hit):
        n = int(np.flatnonzero(hit)[0])
        raise GeometryError(
            f"{prefix}polygon is not simple: edges {int(ii[n])} and {int(jj[n])} intersect"
        )


def point_in_polygon(points: ArrayLike, polygon: ArrayLike) -> np.ndarray:
    """Whether each point lies inside the polygon (even-odd crossing rule), bool (...).

    ``points`` is (..., 2), ``polygon`` a (K, 2) vertex ring (convex or concave). Points
    exactly on the boundary may fall either way.
    """
    p = np.asarray(points, dtype=np.float64)
    poly = np.asarray(polygon, dtype=np.float64)
    edges = np.concatenate([poly, np.roll(poly, -1, axis=0)], axis=1)
    flat = p.reshape(-1, 2)
    out = np.empty(len(flat), dtype=bool)
    for rows in _row_chunks(len(flat), len(edges)):
        crossings = _crossings(flat[rows], edges)
        out[rows] = (np.sum(crossings, axis=1) % 2) == 1
    return out.reshape(p.shape[:-1])


def _crossings(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(M, E) bool: the ray from each point towards +x crosses each edge (half-open rule)."""
    px = points[:, 0:1]
    py = points[:, 1:2]
    x1, y1, x2, y2 = (edges[None, :, c] for c in range(4))
    straddle = (y1 > py) != (y2 > py)
    dy = np.where(straddle, y2 - y1, 1.0)
    x_at = x1 + (py - y1) * (x2 - x1) / dy
    return straddle & (px < x_at)


# --------------------------------------------------------------------------------------------
# Obstacle sets
# --------------------------------------------------------------------------------------------


def arena_wall_segments(arena_size: float) -> np.ndarray:
    """Return the four sides of the arena [0, arena_size]^2 as (4, 4) segments, CCW."""
    s = float(arena_size)
    return np.array(
        [[0.0, 0.0, s, 0.0], [s, 0.0, s, s], [s, s, 0.0, s], [0.0, s, 0.0, 0.0]],
        dtype=np.float64,
    )


@dataclasses.dataclass(frozen=True, eq=False)
class ObstacleSet:
    """Polygon obstacles and arena walls packed as segments for ray casting and collisions."""

    segments: np.ndarray
    """(E, 4) float64 segments [x1, y1, x2, y2]: all polygon edges, then the arena walls."""
    seg_poly: np.ndarray
    """(E,) int32 index of the polygon each segment belongs to; -1 for an arena wall."""
    polygons: list[np.ndarray]
    """The validated polygons, each (K, 2) float64 counter-clockwise."""
    bounds: np.ndarray
    """(P, 3) bounding circle (cx, cy, r) of each polygon (bounding-box centre)."""
    arena_size: float | None = None
    """Side of the walled arena, or None when the arena has no walls."""

    @classmethod
    def from_polygons(
        cls, polygons: Sequence[ArrayLike], spec: TeamSpec, where: str = "obstacles"
    ) -> ObstacleSet:
        """Validate polygons and pack them with the arena walls (when ``spec.arena_walls``)."""
        polys = [validate_polygon(p, where=f"{where}[{i}]") for i, p in enumerate(polygons)]
        parts = [np.concatenate([p, np.roll(p, -1, axis=0)], axis=1) for p in polys]
        owners = [np.full(len(p), i, dtype=np.int32) for i, p in enumerate(polys)]
        arena = None
        if spec.arena_walls:
            arena = float(spec.arena_size)
            parts.append(arena_wall_segments(arena))
            owners.append(np.full(4, -1, dtype=np.int32))
        segments = np.concatenate(parts, axis=0) if parts else _EMPTY_SEGMENTS.copy()
        seg_poly = np.concatenate(owners) if owners else np.zeros(0, dtype=np.int32)
        bounds = np.zeros((len(polys), 3), dtype=np.float64)
        for i, p in enumerate(polys):
            centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
            bounds[i, :2] = centre
            bounds[i, 2] = float(np.max(np.hypot(*(p - centre).T)))
        for arr in (segments, seg_poly, bounds, *polys):
            arr.setflags(write=False)
        return cls(segments, seg_poly, polys, bounds, arena)

    @property
    def n_polygons(self) -> int:
        """Number of polygons (walls not counted)."""
        return len(self.polygons)

    def polygon_segments(self) -> np.ndarray:
        """(E_p, 4) the polygon edges only, without the arena walls."""
        return self.segments[self.seg_poly >= 0]

    def inside_any_polygon(self, points: ArrayLike) -> np.ndarray:
        """Whether each point (..., 2) lies inside any polygon, bool (...)."""
        p = np.asarray(points, dtype=np.float64)
        flat = p.reshape(-1, 2)
        out = np.zeros(len(flat), dtype=bool)
        mask = self.seg_poly >= 0
        edges = self.segments[mask]
        if len(edges) == 0:
            return out.reshape(p.shape[:-1])
        owner = self.seg_poly[mask]
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        for rows in _row_chunks(len(flat), len(edges)):
            counts = np.add.reduceat(_crossings(flat[rows], edges).astype(np.int32), starts, 1)
            out[rows] = np.any(counts % 2 == 1, axis=1)
        return out.reshape(p.shape[:-1])

    def outside_arena(self, points: ArrayLike) -> np.ndarray:
        """Whether each point (..., 2) lies strictly outside the walled arena, bool (...)."""
        p = np.asarray(points, dtype=np.float64)
        if self.arena_size is None:
            return np.zeros(p.shape[:-1], dtype=bool)
        return np.any((p < 0.0) | (p > self.arena_size), axis=-1)


# --------------------------------------------------------------------------------------------
# Ray casting and the sector lidar
# --------------------------------------------------------------------------------------------


def _row_chunks(n_rows: int, n_cols: int) -> Iterator[slice]:
    """Slices of rows so that rows x cols stays under the chunk budget."""
    step = max(1, _CHUNK_ELEMENTS // max(1, n_cols))
    for start in range(0, n_rows, step):
        yield slice(start, min(n_rows, start + step))


def _as_segments(segments: ArrayLike | None) -> np.ndarray:
    """Segments as (E, 4) float64 (None -> none)."""
    if segments is None:
        return _EMPTY_SEGMENTS
    seg = np.asarray(segments, dtype=np.float64)
    if seg.size == 0:
        return _EMPTY_SEGMENTS
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise GeometryError(f"segments must have shape (E, 4), got {seg.shape}")
    return seg


def _as_circles(circles: ArrayLike | None) -> np.ndarray:
    """Circles as (C, 3) float64 (None -> none)."""
    if circles is None:
        return np.zeros((0, 3), dtype=np.float64)
    c = np.asarray(circles, dtype=np.float64)
    if c.size == 0:
        return np.zeros((0, 3), dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise GeometryError(f"circles must have shape (C, 3), got {c.shape}")
    return c


def _flatten_rays(origins: ArrayLike, angles: ArrayLike) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Broadcast origins (..., 2) against angles (..., K); return flat (M, 2), (M,), shape."""
    o = np.asarray(origins, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if o.ndim < 1 or o.shape[-1] != 2:
        raise GeometryError(f"origins must have shape (..., 2), got {o.shape}")
    if a.ndim == 0:
        a = a[None]
    try:
        shape = np.broadcast_shapes(o.shape[:-1] + (1,), a.shape)
    except ValueError:
        raise GeometryError(
            f"origins {o.shape} and angles {a.shape} do not broadcast as (..., 2) and (..., K)"
        ) from None
    o_flat = np.broadcast_to(o[..., None, :], shape + (2,)).reshape(-1, 2)
    a_flat = np.broadcast_to(a, shape).reshape(-1)
    return o_flat, a_flat, shape


def _ray_segment_t(
    ox: np.ndarray, oy: np.ndarray, dx: np.ndarray, dy: np.ndarray, seg: np.ndarray
) -> np.ndarray:
    """Distance t >= 0 along unit rays (M,1) to their hit on each segment (E,), inf if none."""
    ax = seg[None, :, 0] - ox
    ay = seg[None, :, 1] - oy
    ex = seg[None, :, 2] - seg[None, :, 0]
    ey = seg[None, :, 3] - seg[None, :, 1]
    denom = _cross(dx, dy, ex, ey)
    num_t = _cross(ax, ay, ex, ey)
    num_s = _cross(ax, ay, dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(denom == 0, 1.0, denom)
        t = num_t / safe
        s = num_s / safe
    hit = (denom != 0) & (t >= 0) & (s >= 0) & (s <= 1)
    out = np.where(hit, t, np.inf)
    # A ray running along a collinear segment first meets the segment's nearest point.
    collinear = (denom == 0) & (num_s == 0)
    if np.any(collinear):
        tp = ax * dx + ay * dy
        tq = (ax + ex) * dx + (ay + ey) * dy
        t_col = np.maximum(np.minimum(tp, tq), 0.0)
        out = np.where(collinear & (np.maximum(tp, tq) >= 0), t_col, out)
    return out


def _ray_circle_t(
    cx: np.ndarray, cy: np.ndarray, r: np.ndarray, dx: np.ndarray, dy: np.ndarray
) -> np.ndarray:
    """Distance along unit rays d to a circle with centre c (relative to the ray origin).

    Broadcasts all arguments; 0 when the origin is inside or on the circle (the exit is not a
    return), inf when the ray misses.
    """
    b = cx * dx + cy * dy
    cc = cx * cx + cy * cy - r * r
    disc = b * b - cc
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.maximum(disc, 0.0))
        # Nearer root b - sqrt(disc), written stably as cc / (b + sqrt(disc)).
        t = cc / (b + root)
    hit = (b > 0) & (disc >= 0)
    return np.where(cc <= 0, 0.0, np.where(hit, t, np.inf))


def cast_rays(
    origins: ArrayLike,
    angles: ArrayLike,
    segments: ArrayLike | None,
    circles: ArrayLike | None = None,
    max_range: float = math.inf,
) -> np.ndarray:
    """Exact first-hit distance of each ray, (..., K) float64; inf when nothing within range.

    ``origins`` (..., 2) broadcast against world-frame ``angles`` (..., K); ``segments``
    (E, 4); ``circles`` (C, 3). An origin inside or on a circle reads 0 for every ray; an
    origin on a segment reads 0 for rays that meet it there.
    """
    seg = _as_segments(segments)
    circ = _as_circles(circles)
    o, a, shape = _flatten_rays(origins, angles)
    out = np.full(len(a), np.inf)
    dx_all, dy_all = np.cos(a), np.sin(a)
    n_cols = len(seg) + len(circ)
    for rows in _row_chunks(len(a), n_cols):
        ox, oy = o[rows, 0:1], o[rows, 1:2]
        dx, dy = dx_all[rows, None], dy_all[rows, None]
        best = np.full(rows.stop - rows.start, np.inf)
        if len(seg):
            best = np.minimum(best, np.min(_ray_segment_t(ox, oy, dx, dy, seg), axis=1))
        if len(circ):
            cx, cy = circ[None, :, 0] - ox, circ[None, :, 1] - oy
            t = _ray_circle_t(cx, cy, circ[None, :, 2], dx, dy)
            best = np.minimum(best, np.min(t, axis=1))
        out[rows] = best
    out[out > max_range] = np.inf
    return out.reshape(shape)


def _sector_segment_min(
    ox: np.ndarray,
    oy: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    cos_hw: float,
    sin_hw: float,
    seg: np.ndarray,
) -> np.ndarray:
    """(M, E) minimum distance from each origin to each segment's part inside the wedge.

    The wedge (half-angle < 90 deg) around unit direction u is the intersection of three
    half-planes through the origin: left of the lower edge ray, right of the upper edge ray,
    in front of the origin. Each segment is clipped to them (Liang-Barsky), then the closest
    point of the clipped piece to the origin is taken (|p| is convex along a segment).
    """
    ax = seg[None, :, 0] - ox
    ay = seg[None, :, 1] - oy
    ex = seg[None, :, 2] - seg[None, :, 0]
    ey = seg[None, :, 3] - seg[None, :, 1]
    # Lower edge direction u_lo = R(-hw) u, upper u_hi = R(+hw) u.
    lox, loy = ux * cos_hw + uy * sin_hw, uy * cos_hw - ux * sin_hw
    hix, hiy = ux * cos_hw - uy * sin_hw, uy * cos_hw + ux * sin_hw
    # Inward normals n with n . p >= 0 inside: cross(u_lo, p) >= 0, cross(p, u_hi) >= 0, u.p >= 0
    normals = ((-loy, lox), (hiy, -hix), (ux, uy))
    lo = np.zeros(np.broadcast_shapes(ax.shape, ux.shape))
    hi = np.ones_like(lo)
    empty = np.zeros(lo.shape, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for nx, ny in normals:
            ga = nx * ax + ny * ay
            ge = nx * ex + ny * ey
            s_cross = -ga / np.where(ge == 0, 1.0, ge)
            lo = np.where(ge > 0, np.maximum(lo, s_cross), lo)
            hi = np.where(ge < 0, np.minimum(hi, s_cross), hi)
            empty |= (ge == 0) & (ga < 0)
        ee = ex * ex + ey * ey
        s_star = -(ax * ex + ay * ey) / np.where(ee > 0, ee, 1.0)
    s = np.clip(s_star, lo, hi)
    dist = np.hypot(ax + s * ex, ay + s * ey)
    return np.where(empty | (lo > hi), np.inf, dist)


def _sector_circle_min(
    cx: np.ndarray,
    cy: np.ndarray,
    r: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    cos_hw: float,
    sin_hw: float,
) -> np.ndarray:
    """Minimum distance to the part of each disc (centre c relative to origin) in the wedge.

    Broadcasts all arguments. Origin inside or on the disc -> 0. Centre bearing inside the
    wedge -> |c| - r. Otherwise the minimum of the convex |p| over the convex disc-wedge
    intersection lies on a wedge edge: the nearer of the two edge rays' hits (inf if none).
    """
    lox, loy = ux * cos_hw + uy * sin_hw, uy * cos_hw - ux * sin_hw
    hix, hiy = ux * cos_hw - uy * sin_hw, uy * cos_hw + ux * sin_hw
    norm_c = np.hypot(cx, cy)
    centre_in = (
        (_cross(lox, loy, cx, cy) >= 0)
        & (_cross(cx, cy, hix, hiy) >= 0)
        & (ux * cx + uy * cy >= 0)
    )
    edge = np.minimum(_ray_circle_t(cx, cy, r, lox, loy), _ray_circle_t(cx, cy, r, hix, hiy))
    inside = cx * cx + cy * cy - r * r <= 0
    return np.where(inside, 0.0, np.where(centre_in, norm_c - r, edge))


def _check_half_width(half_width: float) -> float:
    """Validate a sector half-width in [0, pi/2)."""
    hw = float(half_width)
    if not (0.0 <= hw < math.pi / 2):
        raise GeometryError(f"half_width must be in [0, pi/2) rad, got {half_width!r}")
    return hw


def sector_ranges(
    origins: ArrayLike,
    directions: ArrayLike,
    half_width: float,
    segments: ArrayLike | None,
    circles: ArrayLike | None = None,
    max_range: float = math.inf,
) -> np.ndarray:
    """Exact sector minimum of each beam, (..., K) float64, capped at ``max_range``.

    For a beam with world-frame direction phi, the reading is the minimum distance from the
    origin to any obstacle point (segment or circle) whose bearing lies in the closed wedge
    [phi - half_width, phi + half_width]; ``max_range`` if there is none closer.
    ``half_width == 0`` is a plain ray cast. An origin inside a circle reads 0.
    """
    hw = _check_half_width(half_width)
    if hw == 0.0:
        return np.minimum(cast_rays(origins, directions, segments, circles, max_range), max_range)
    seg = _as_segments(segments)
    circ = _as_circles(circles)
    o, a, shape = _flatten_rays(origins, directions)
    cos_hw, sin_hw = math.cos(hw), math.sin(hw)
    ux_all, uy_all = np.cos(a), np.sin(a)
    out = np.full(len(a), np.inf)
    for rows in _row_chunks(len(a), len(seg) + len(circ)):
        ox, oy = o[rows, 0:1], o[rows, 1:2]
        ux, uy = ux_all[rows, None], uy_all[rows, None]
        best = np.full(rows.stop - rows.start, np.inf)
        if len(seg):
            d = _sector_segment_min(ox, oy, ux, uy, cos_hw, sin_hw, seg)
            best = np.minimum(best, np.min(d, axis=1))
        if len(circ):
            d = _sector_circle_min(
                circ[None, :, 0] - ox, circ[None, :, 1] - oy, circ[None, :, 2], ux, uy,
                cos_hw, sin_hw,
            )
            best = np.minimum(best, np.min(d, axis=1))
        out[rows] = best
    return np.minimum(out, max_range).reshape(shape)


def lidar_scan(
    positions: ArrayLike, headings: ArrayLike, obstacles: ObstacleSet, spec: TeamSpec
) -> np.ndarray:
    """Compute the simulated lidar of every robot, (..., N, n_beams) float64.

    Robot i's beam k points at world angle ``headings[i] + k * spec.beam_spacing`` and reads
    the exact sector minimum (half-width ``spec.beam_half_width``, range ``spec.lidar_range``)
    over the obstacle segments and the other robots as circles of radius ``spec.radius``
    (a robot does not see itself).
    """
    pos = np.asarray(positions, dtype=np.float64)
    head = np.asarray(headings, dtype=np.float64)
    if pos.ndim < 2 or pos.shape[-1] != 2:
        raise GeometryError(f"positions must have shape (..., N, 2), got {pos.shape}")
    if head.shape != pos.shape[:-1]:
        raise GeometryError(f"headings must have shape {pos.shape[:-1]}, got {head.shape}")
    directions = head[..., None] + spec.beam_angles()
    rng = float(spec.lidar_range)
    hw = float(spec.beam_half_width)
    ranges = sector_ranges(pos, directions, hw, obstacles.segments, None, rng)
    n = pos.shape[-2]
    if n > 1:
        # rel[..., i, j] = position of robot j relative to robot i.
        rel = pos[..., None, :, :] - pos[..., :, None, :]
        cx = rel[..., :, None, :, 0]  # (..., N_i, 1, N_j)
        cy = rel[..., :, None, :, 1]
        ux = np.cos(directions)[..., None]  # (..., N_i, K, 1)
        uy = np.sin(directions)[..., None]
        if hw == 0.0:
            d = _ray_circle_t(cx, cy, spec.radius, ux, uy)
        else:
            d = _sector_circle_min(cx, cy, spec.radius, ux, uy, math.cos(hw), math.sin(hw))
        d = np.where(np.eye(n, dtype=bool)[:, None, :], np.inf, d)
        ranges = np.minimum(ranges, np.min(d, axis=-1))
    return np.minimum(ranges, rng)


# --------------------------------------------------------------------------------------------
# Distances and collisions
# --------------------------------------------------------------------------------------------


def _point_segment_dist_flat(px: np.ndarray, py: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(M, E) distance of points (M,1) coordinates to segments (E, 4)."""
    x1, y1 = seg[None, :, 0], seg[None, :, 1]
    ex, ey = seg[None, :, 2] - x1, seg[None, :, 3] - y1
    ee = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((px - x1) * ex + (py - y1) * ey) / np.where(ee > 0, ee, 1.0)
    s = np.clip(s, 0.0, 1.0)
    return np.hypot(x1 + s * ex - px, y1 + s * ey - py)


def point_segment_distance(points: ArrayLike, segments: ArrayLike) -> np.ndarray:
    """Distance from each point (..., 2) to each segment (E, 4), (..., E) float64."""
    p = np.asarray(points, dtype=np.float64)
    seg = _as_segments(segments)
    flat = p.reshape(-1, 2)
    out = np.empty((len(flat), len(seg)))
    for rows in _row_chunks(len(flat), len(seg)):
        out[rows] = _point_segment_dist_flat(flat[rows, 0:1], flat[rows, 1:2], seg)
    return out.reshape(p.shape[:-1] + (len(seg),))


def _segment_segment_dist_flat(a0: np.ndarray, a1: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(M, E) distance between segments a0-a1 (M, 2) and segments (E, 4).

    Zero when they intersect; otherwise the smallest of the four end-point-to-segment
    distances (the minimum distance of two disjoint segments is attained at an end point).
    """
    cross = segments_intersect(
        a0[:, None, :], a1[:, None, :], seg[None, :, 0:2], seg[None, :, 2:4]
    )
    d = np.minimum(
        _point_segment_dist_flat(a0[:, 0:1], a0[:, 1:2], seg),
        _point_segment_dist_flat(a1[:, 0:1], a1[:, 1:2], seg),
    )
    d = np.minimum(d, _point_to_paths(seg[:, 0:2], a0, a1))
    d = np.minimum(d, _point_to_paths(seg[:, 2:4], a0, a1))
    return np.where(cross, 0.0, d)


def _point_to_paths(q: np.ndarray, a0: np.ndarray, a1: np.ndarray) -> np.ndarray:
    """(M, E) distance of points q (E, 2) to the segments a0[m]-a1[m]."""
    x1, y1 = a0[:, 0:1], a0[:, 1:2]
    ex, ey = a1[:, 0:1] - x1, a1[:, 1:2] - y1
    qx, qy = q[None, :, 0], q[None, :, 1]
    ee = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((qx - x1) * ex + (qy - y1) * ey) / np.where(ee > 0, ee, 1.0)
    s = np.clip(s, 0.0, 1.0)
    return np.hypot(x1 + s * ex - qx, y1 + s * ey - qy)


def segment_segment_distance(p0: ArrayLike, p1: ArrayLike, segments: ArrayLike) -> np.ndarray:
    """Distance between each path segment p0-p1 (..., 2) and each segment (E, 4), (..., E)."""
    a0 = np.asarray(p0, dtype=np.float64)
    a1 = np.asarray(p1, dtype=np.float64)
    a0, a1 = np.broadcast_arrays(a0, a1)
    seg = _as_segments(segments)
    f0, f1 = a0.reshape(-1, 2), a1.reshape(-1, 2)
    out = np.empty((len(f0), len(seg)))
    for rows in _row_chunks(len(f0), len(seg)):
        out[rows] = _segment_segment_dist_flat(f0[rows], f1[rows], seg)
    return out.reshape(a0.shape[:-1] + (len(seg),))


def _check_radius(radius: float) -> float:
    """Validate a non-negative finite radius."""
    r = float(radius)
    if not (math.isfinite(r) and r >= 0):
        raise GeometryError(f"radius must be finite and >= 0, got {radius!r}")
    return r


def circle_hits_obstacles(
    centers: ArrayLike, radius: float, obstacles: ObstacleSet
) -> np.ndarray:
    """Whether a disc at each centre (..., 2) overlaps an obstacle, bool (...).

    Overlap means: the centre is inside a polygon, or closer than ``radius`` to any polygon
    edge or arena wall (strict: touching is not a collision), or outside the walled arena.
    """
    r = _check_radius(radius)
    c = np.asarray(centers, dtype=np.float64)
    flat = c.reshape(-1, 2)
    hit = np.zeros(len(flat), dtype=bool)
    seg = obstacles.segments
    if len(seg):
        for rows in _row_chunks(len(flat), len(seg)):
            d = _point_segment_dist_flat(flat[rows, 0:1], flat[rows, 1:2], seg)
            hit[rows] = np.any(d < r, axis=1)
    hit |= obstacles.inside_any_polygon(flat) | obstacles.outside_arena(flat)
    return hit.reshape(c.shape[:-1])


def swept_circle_hits_obstacles(
    p0: ArrayLike, p1: ArrayLike, radius: float, obstacles: ObstacleSet
) -> np.ndarray:
    """Whether a disc moving linearly from p0 to p1 (..., 2) touches an obstacle, bool (...).

    True if the motion path comes closer than ``radius`` to any polygon edge or wall, or an
    end point lies inside a polygon or outside the walled arena. A path through a polygon's
    interior crosses its edges and is caught by the distance test.
    """
    r = _check_radius(radius)
    a0, a1 = np.broadcast_arrays(np.asarray(p0, np.float64), np.asarray(p1, np.float64))
    f0, f1 = a0.reshape(-1, 2), a1.reshape(-1, 2)
    hit = np.zeros(len(f0), dtype=bool)
    seg = obstacles.segments
    if len(seg):
        for rows in _row_chunks(len(f0), len(seg)):
            d = _segment_segment_dist_flat(f0[rows], f1[rows], seg)
            hit[rows] = np.any(d < r, axis=1)
    for ends in (f0, f1):
        hit |= obstacles.inside_any_polygon(ends) | obstacles.outside_arena(ends)
    return hit.reshape(a0.shape[:-1])


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays (i, j) of the unordered pairs i < j of n robots."""
    return np.triu_indices(n, 1)


def robots_collide(positions: ArrayLike, radius: float) -> np.ndarray:
    """Whether any two robots (..., N, 2) are closer than 2 * radius, bool (...)."""
    r = _check_radius(radius)
    p = np.asarray(positions, dtype=np.float64)
    i, j = _pairs(p.shape[-2])
    d = np.hypot(*np.moveaxis(p[..., i, :] - p[..., j, :], -1, 0))
    return np.any(d < 2.0 * r, axis=-1)


def swept_robots_collide(p0: ArrayLike, p1: ArrayLike, radius: float) -> np.ndarray:
    """Whether two robots moving linearly p0 -> p1 (..., N, 2) come closer than 2 * radius.

    The pair distance |d0 + t (d1 - d0)| is minimised in closed form over t in [0, 1].
    """
    r = _check_radius(radius)
    a0, a1 = np.broadcast_arrays(np.asarray(p0, np.float64), np.asarray(p1, np.float64))
    i, j = _pairs(a0.shape[-2])
    d0 = a0[..., i, :] - a0[..., j, :]
    dv = (a1[..., i, :] - a1[..., j, :]) - d0
    vv = np.sum(dv * dv, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -np.sum(d0 * dv, axis=-1) / np.where(vv > 0, vv, 1.0)
    t = np.clip(np.where(vv > 0, t, 0.0), 0.0, 1.0)
    closest = d0 + t[..., None] * dv
    dmin = np.hypot(closest[..., 0], closest[..., 1])
    return np.any(dmin < 2.0 * r, axis=-1)
