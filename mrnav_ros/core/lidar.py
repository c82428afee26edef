"""The sector lidar by exact geometry: ray casting and sector minima (float64 numpy reference).

:func:`cast_rays` gives each ray's first hit (the dense RPLIDAR emulation of
``core.scan.emulate_rplidar_scan``); :func:`sector_ranges` gives each beam's sector minimum
(docs/architecture.md, "Beam reading"); :func:`lidar_scan` is the training lidar, with
teammates seen as circles of radius R. ``sim``'s compiled lidar kernel is checked against
:func:`lidar_scan` within 1e-5 m. Segments, circles and angles follow
:mod:`mrnav_ros.core.geometry`'s conventions.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from mrnav_ros.core.geometry import (
    GeometryError,
    ObstacleSet,
    as_circles,
    as_segments,
    cross2d,
    row_chunks,
)
from mrnav_ros.core.spec import TeamSpec

__all__ = ["cast_rays", "lidar_scan", "sector_ranges"]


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
    denom = cross2d(dx, dy, ex, ey)
    num_t = cross2d(ax, ay, ex, ey)
    num_s = cross2d(ax, ay, dx, dy)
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
    seg = as_segments(segments)
    circ = as_circles(circles)
    o, a, shape = _flatten_rays(origins, angles)
    out = np.full(len(a), np.inf)
    dx_all, dy_all = np.cos(a), np.sin(a)
    n_cols = len(seg) + len(circ)
    for rows in row_chunks(len(a), n_cols):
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
        (cross2d(lox, loy, cx, cy) >= 0)
        & (cross2d(cx, cy, hix, hiy) >= 0)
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
    seg = as_segments(segments)
    circ = as_circles(circles)
    o, a, shape = _flatten_rays(origins, directions)
    cos_hw, sin_hw = math.cos(hw), math.sin(hw)
    ux_all, uy_all = np.cos(a), np.sin(a)
    out = np.full(len(a), np.inf)
    for rows in row_chunks(len(a), len(seg) + len(circ)):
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
