"""Distances and collision tests (float64 numpy reference; contract "Dynamics").

Point- and segment-to-segment distances, the distance to a polygon region, and the collision
rules of the task: a disc (robot of radius R) overlaps an obstacle when its centre is inside a
polygon, closer than R to an edge or wall, or outside the walled arena; a moving disc is tested
along its whole motion segment (swept), so it cannot tunnel through a thin wall; two robots
collide when closer than 2R. Touching exactly is not a collision (strict ``<``). ``sim``'s
compiled collision kernels are checked against these functions.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from mrnav_ros.core.geometry import (
    GeometryError,
    ObstacleSet,
    as_segments,
    point_in_polygon,
    polygon_edges,
    row_chunks,
    segments_intersect,
)

__all__ = [
    "circle_hits_obstacles",
    "point_polygon_distance",
    "point_segment_distance",
    "robots_collide",
    "segment_segment_distance",
    "swept_circle_hits_obstacles",
    "swept_robots_collide",
]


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
    seg = as_segments(segments)
    flat = p.reshape(-1, 2)
    out = np.empty((len(flat), len(seg)))
    for rows in row_chunks(len(flat), len(seg)):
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
    seg = as_segments(segments)
    f0, f1 = a0.reshape(-1, 2), a1.reshape(-1, 2)
    out = np.empty((len(f0), len(seg)))
    for rows in row_chunks(len(f0), len(seg)):
        out[rows] = _segment_segment_dist_flat(f0[rows], f1[rows], seg)
    return out.reshape(a0.shape[:-1] + (len(seg),))


def point_polygon_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(M,) distance from each point (M, 2) to the polygon region (K, 2) (0 inside)."""
    dist = np.min(point_segment_distance(points, polygon_edges(poly)), axis=-1)
    return np.where(np.asarray(point_in_polygon(points, poly), dtype=bool), 0.0, dist)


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
        for rows in row_chunks(len(flat), len(seg)):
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
        for rows in row_chunks(len(f0), len(seg)):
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
