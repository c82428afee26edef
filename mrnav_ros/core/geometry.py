"""Exact 2-D geometry of the task: polygons, obstacle sets and the array helpers they share.

This is the float64 numpy reference of the world's geometry, in three modules:

- :mod:`mrnav_ros.core.geometry` (this one): polygon validation and measures, the point-in-polygon
  test, the arena walls and :class:`ObstacleSet`, which packs a scene's polygons and walls
  into segments;
- :mod:`mrnav_ros.core.lidar`: ray casting and the sector lidar;
- :mod:`mrnav_ros.core.collision`: distances and the (swept) collision tests.

The numba kernels in ``mrnav_ros.sim`` are checked against them. Every function is vectorised
over leading batch dimensions ``...``; large rows x segments products are processed in chunks
(:func:`row_chunks`) so memory stays bounded.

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
    "as_circles",
    "as_segments",
    "cross2d",
    "point_in_polygon",
    "polygon_area",
    "polygon_diameter",
    "polygon_edges",
    "polygon_signed_area",
    "rotate",
    "row_chunks",
    "segments_intersect",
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


def cross2d(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Return the z component of the cross product of 2-D vectors a and b."""
    return ax * by - ay * bx


def polygon_signed_area(vertices: np.ndarray) -> float:
    """Shoelace area of a (K,2) vertex ring: positive when counter-clockwise."""
    v = np.asarray(vertices, dtype=np.float64)
    rel = v - v[0]
    nxt = np.roll(rel, -1, axis=0)
    return 0.5 * float(np.sum(cross2d(rel[:, 0], rel[:, 1], nxt[:, 0], nxt[:, 1])))


def segments_intersect(
    p1: ArrayLike, p2: ArrayLike, q1: ArrayLike, q2: ArrayLike
) -> np.ndarray:
    """Whether closed segments p1-p2 and q1-q2 share a point (touching counts), broadcast.

    Arguments are arrays of shape (..., 2); the result has the broadcast shape (...).
    """
    p1, p2, q1, q2 = (np.asarray(a, dtype=np.float64) for a in (p1, p2, q1, q2))
    rx, ry = p2[..., 0] - p1[..., 0], p2[..., 1] - p1[..., 1]
    sx, sy = q2[..., 0] - q1[..., 0], q2[..., 1] - q1[..., 1]
    d1 = cross2d(sx, sy, p1[..., 0] - q1[..., 0], p1[..., 1] - q1[..., 1])
    d2 = cross2d(sx, sy, p2[..., 0] - q1[..., 0], p2[..., 1] - q1[..., 1])
    d3 = cross2d(rx, ry, q1[..., 0] - p1[..., 0], q1[..., 1] - p1[..., 1])
    d4 = cross2d(rx, ry, q2[..., 0] - p1[..., 0], q2[..., 1] - p1[..., 1])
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
    collinear = np.max(np.abs(cross2d(rel[1, 0], rel[1, 1], rel[:, 0], rel[:, 1]))) <= tiny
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
    fold = (cross2d(e[:, 0], e[:, 1], en[:, 0], en[:, 1]) == 0) & (np.sum(e * en, axis=1) < 0)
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
    for rows in row_chunks(len(flat), len(edges)):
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


def polygon_area(vertices: np.ndarray) -> float:
    """Area of a simple polygon (shoelace formula, orientation-free) [m^2]."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_diameter(vertices: np.ndarray) -> float:
    """Largest vertex-to-vertex distance [m] (the random generator's obstacle "size")."""
    v = np.asarray(vertices, dtype=np.float64)
    return float(np.max(np.linalg.norm(v[:, None, :] - v[None, :, :], axis=-1)))


def polygon_edges(poly: np.ndarray) -> np.ndarray:
    """(K, 4) edges [x1, y1, x2, y2] of a closed polygon (K, 2)."""
    return np.concatenate([poly, np.roll(poly, -1, axis=0)], axis=1)


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    """Rotate points (..., 2) about the origin by ``angle`` [rad] (counter-clockwise)."""
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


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
        for rows in row_chunks(len(flat), len(edges)):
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
# Array helpers shared by core.lidar and core.collision
# --------------------------------------------------------------------------------------------


def row_chunks(n_rows: int, n_cols: int) -> Iterator[slice]:
    """Slices of rows so that rows x cols stays under the chunk budget."""
    step = max(1, _CHUNK_ELEMENTS // max(1, n_cols))
    for start in range(0, n_rows, step):
        yield slice(start, min(n_rows, start + step))


def as_segments(segments: ArrayLike | None) -> np.ndarray:
    """Segments as (E, 4) float64 (None -> none)."""
    if segments is None:
        return _EMPTY_SEGMENTS
    seg = np.asarray(segments, dtype=np.float64)
    if seg.size == 0:
        return _EMPTY_SEGMENTS
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise GeometryError(f"segments must have shape (E, 4), got {seg.shape}")
    return seg


def as_circles(circles: ArrayLike | None) -> np.ndarray:
    """Circles as (C, 3) float64 (None -> none)."""
    if circles is None:
        return np.zeros((0, 3), dtype=np.float64)
    c = np.asarray(circles, dtype=np.float64)
    if c.size == 0:
        return np.zeros((0, 3), dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise GeometryError(f"circles must have shape (C, 3), got {c.shape}")
    return c
