"""Dense lidar scans and the scan mapper for many teams at once (numba).

The batched evaluator's sensed guide points (``mrnav-eval --guide-points sensed``) give every
team the guide node's map, built from the scans the sim node would publish: each robot's
RPLIDAR-A2-shaped scan (:func:`mrnav_ros.core.scan.emulate_rplidar_scan`: ``n`` beams over the
full circle, 12 m, teammates as discs of radius R) folded into a log-odds grid by the rule of
:class:`mrnav_ros.core.mapping.ScanMapper`. For 100 teams of 3 robots that is 216,000 rays and
some 30 million beam samples per step, which numpy does in seconds; these kernels do it in tens
of milliseconds.

- :func:`dense_scans` casts the rays exactly, with the formulas of ``core.lidar.cast_rays``
  (the tests hold it to that function).
- :func:`integrate_scans` applies :meth:`ScanMapper.integrate` to every robot's scan in
  robot order, then clears the team's discs, cell for cell as the numpy version does (the
  tests compare the grids exactly: both compute the same float64 expressions in the same
  order, from the same beam directions).

The numpy mapper in the core stays the definition and the guide node's code; this module is
its batched twin for the evaluator only.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from mrnav_ros.core.mapping import MapperConfig, ScanMapper
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.sensor_faults import drop_beams

__all__ = ["batch_mappers", "dense_scans", "integrate_scans", "pack_segments", "scan_faults"]

_INF = math.inf


def pack_segments(segment_sets: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate per-environment ``(E_b, 4)`` segments: ``(sum E_b, 4)`` and offsets."""
    start = np.zeros(len(segment_sets) + 1, np.int64)
    start[1:] = np.cumsum([len(s) for s in segment_sets])
    segs = np.concatenate([np.asarray(s, np.float64).reshape(-1, 4) for s in segment_sets]) \
        if segment_sets else np.zeros((0, 4))
    return np.ascontiguousarray(segs), start


@nb.njit(cache=True, fastmath=False)
def _ray_segment(ox, oy, dx, dy, x1, y1, x2, y2):  # pragma: no cover - numba
    """``core.lidar._ray_segment_t`` for one ray and one segment."""
    ax, ay = x1 - ox, y1 - oy
    ex, ey = x2 - x1, y2 - y1
    denom = dx * ey - dy * ex
    num_t = ax * ey - ay * ex
    num_s = ax * dy - ay * dx
    if denom != 0.0:
        t = num_t / denom
        s = num_s / denom
        if t >= 0.0 and s >= 0.0 and s <= 1.0:
            return t
        return _INF
    if num_s == 0.0:
        tp = ax * dx + ay * dy
        tq = (ax + ex) * dx + (ay + ey) * dy
        if max(tp, tq) >= 0.0:
            return max(min(tp, tq), 0.0)
    return _INF


@nb.njit(cache=True, fastmath=False)
def _ray_circle(cx, cy, r, dx, dy):  # pragma: no cover - numba
    """``core.lidar._ray_circle_t`` for one ray and one circle (centre relative to the ray)."""
    b = cx * dx + cy * dy
    cc = cx * cx + cy * cy - r * r
    if cc <= 0.0:
        return 0.0
    disc = b * b - cc
    if b > 0.0 and disc >= 0.0:
        return cc / (b + math.sqrt(max(disc, 0.0)))
    return _INF


@nb.njit(cache=True, parallel=True, fastmath=False)
def _dense_scans(origins, dirs, segs, seg_start, radius, range_min, range_max,
                 out):  # pragma: no cover - numba
    n_env, n = origins.shape[0], origins.shape[1]
    k_beams = dirs.shape[2]
    for r in nb.prange(n_env * n):
        b, i = r // n, r % n
        ox, oy = origins[b, i, 0], origins[b, i, 1]
        for k in range(k_beams):
            dx, dy = dirs[b, i, k, 0], dirs[b, i, k, 1]
            best = _INF
            for e in range(seg_start[b], seg_start[b + 1]):
                t = _ray_segment(ox, oy, dx, dy, segs[e, 0], segs[e, 1], segs[e, 2],
                                 segs[e, 3])
                if t < best:
                    best = t
            for j in range(n):
                if j != i:
                    t = _ray_circle(origins[b, j, 0] - ox, origins[b, j, 1] - oy, radius,
                                    dx, dy)
                    if t < best:
                        best = t
            if best > range_max or best < range_min:
                best = _INF
            out[b, i, k] = best


def dense_scans(origins: np.ndarray, dirs: np.ndarray, segments: np.ndarray,
                seg_start: np.ndarray, radius: float, range_min: float,
                range_max: float) -> np.ndarray:
    """Every robot's dense scan ``(B, N, K)`` float64, as ``emulate_rplidar_scan`` renders it.

    ``origins (B, N, 2)``, world-frame unit ``dirs (B, N, K, 2)``
    (:func:`core.mapping.beam_directions` per robot), environment ``b``'s segments
    ``segments[seg_start[b]:seg_start[b + 1]]`` (:func:`pack_segments`); the other robots of
    the team are discs of ``radius``. No hit within ``range_max``, or one closer than
    ``range_min``, reads ``+inf``.
    """
    o = np.ascontiguousarray(origins, np.float64)
    d = np.ascontiguousarray(dirs, np.float64)
    out = np.empty(d.shape[:3])
    _dense_scans(o, d, np.ascontiguousarray(segments, np.float64),
                 np.ascontiguousarray(seg_start, np.int64), float(radius), float(range_min),
                 float(range_max), out)
    return out


@nb.njit(cache=True, parallel=True, fastmath=False)
def _integrate(logodds, observed, active, origins, dirs, ranges, range_min, range_max,
               no_return, step, res, hit_lo, miss_lo, cmin, cmax, radius,
               mate_tol):  # pragma: no cover - numba
    n_env, n = origins.shape[0], origins.shape[1]
    k_beams = dirs.shape[2]
    rows, cols = logodds.shape[1], logodds.shape[2]
    near2 = (radius + mate_tol) ** 2
    inner = radius - res * math.sqrt(0.5)
    for b in nb.prange(n_env):
        if not active[b]:
            continue
        mark = np.zeros((rows, cols), np.uint8)
        touched = np.empty(rows * cols, np.int64)
        for i in range(n):
            ox, oy = origins[b, i, 0], origins[b, i, 1]
            count = 0
            # Returns first: a cell holding one is occupied for this scan.
            for k in range(k_beams):
                r = ranges[b, i, k]
                if not (r >= range_min and r <= range_max):
                    continue
                ex = ox + r * dirs[b, i, k, 0]
                ey = oy + r * dirs[b, i, k, 1]
                mate = False
                for j in range(n):
                    if (ex - origins[b, j, 0]) ** 2 + (ey - origins[b, j, 1]) ** 2 <= near2:
                        mate = True
                if mate:
                    continue
                c = math.floor(ex / res)
                w = math.floor(ey / res)
                if w >= 0 and w < rows and c >= 0 and c < cols:
                    cw, cc = int(w), int(c)
                    if mark[cw, cc] == 0:
                        touched[count] = cw * cols + cc
                        count += 1
                    mark[cw, cc] = 2
            for k in range(k_beams):
                r = ranges[b, i, k]
                if r >= range_min and r <= range_max:
                    extent = r
                elif r > range_max:
                    extent = no_return
                else:
                    continue
                m_samples = int(math.floor(extent / step))
                dx, dy = dirs[b, i, k, 0], dirs[b, i, k, 1]
                for s in range(m_samples):
                    t = (s + 0.5) * step
                    c = math.floor((ox + t * dx) / res)
                    w = math.floor((oy + t * dy) / res)
                    if w >= 0 and w < rows and c >= 0 and c < cols:
                        cw, cc = int(w), int(c)
                        if mark[cw, cc] == 0:
                            mark[cw, cc] = 1
                            touched[count] = cw * cols + cc
                            count += 1
            for q in range(count):
                cw, cc = touched[q] // cols, touched[q] % cols
                if mark[cw, cc] == 2:
                    logodds[b, cw, cc] = min(logodds[b, cw, cc] + hit_lo, cmax)
                else:
                    logodds[b, cw, cc] = max(logodds[b, cw, cc] + miss_lo, cmin)
                observed[b, cw, cc] = True
                mark[cw, cc] = 0
            if inner > 0.0:
                for j in range(n):
                    cx, cy = origins[b, j, 0], origins[b, j, 1]
                    r0 = max(0, int(math.floor((cy - inner) / res)))
                    r1 = min(rows, int(math.ceil((cy + inner) / res)) + 1)
                    c0 = max(0, int(math.floor((cx - inner) / res)))
                    c1 = min(cols, int(math.ceil((cx + inner) / res)) + 1)
                    for w in range(r0, r1):
                        yy = (w + 0.5) * res
                        for c in range(c0, c1):
                            xx = (c + 0.5) * res
                            if (yy - cy) ** 2 + (xx - cx) ** 2 <= inner * inner:
                                logodds[b, w, c] = cmin
                                observed[b, w, c] = True


def integrate_scans(logodds: np.ndarray, observed: np.ndarray, origins: np.ndarray,
                    dirs: np.ndarray, ranges: np.ndarray, range_min: float, range_max: float,
                    config: MapperConfig, radius: float,
                    active: np.ndarray | None = None) -> None:
    """:meth:`ScanMapper.integrate` of every robot's scan into each team's grid, in place.

    ``logodds (B, rows, cols)`` float64 and ``observed`` bool are the teams' grids (the
    layout of :class:`ScanMapper`); ``origins (B, N, 2)``, ``dirs (B, N, K, 2)`` and
    ``ranges (B, N, K)`` the scans; each robot's scan is integrated with the whole team's
    positions (``origins[b]``) as the known teammates, in robot order. ``active (B,)``
    picks the teams to update (default all).
    """
    if logodds.dtype != np.float64 or observed.dtype != np.bool_ \
            or not (logodds.flags.c_contiguous and observed.flags.c_contiguous):
        raise ValueError("integrate_scans: logodds must be C-contiguous float64 and observed "
                         "C-contiguous bool")
    b = logodds.shape[0]
    act = np.ones(b, np.bool_) if active is None else np.ascontiguousarray(active, np.bool_)
    cfg = config
    _integrate(logodds, observed, act, np.ascontiguousarray(origins, np.float64),
               np.ascontiguousarray(dirs, np.float64), np.ascontiguousarray(ranges, np.float64),
               float(range_min), float(range_max), float(cfg.no_return_range), cfg.step,
               float(cfg.resolution), float(cfg.hit), float(cfg.miss), float(cfg.clamp_min),
               float(cfg.clamp_max), float(radius), float(cfg.mate_tolerance))


def batch_mappers(spec: TeamSpec, config: MapperConfig, count: int) -> tuple[
        list[ScanMapper], np.ndarray, np.ndarray]:
    """``count`` core mappers whose grids are views into two batched arrays (for the kernel)."""
    mappers = [ScanMapper(spec, config) for _ in range(count)]
    shape = mappers[0].shape if mappers else (0, 0)
    logodds = np.zeros((count, *shape))
    observed = np.zeros((count, *shape), np.bool_)
    for k, mp in enumerate(mappers):
        mp.logodds = logodds[k]
        mp.observed = observed[k]
    return mappers, logodds, observed


def scan_faults(ranges: np.ndarray, noise_std: float, dropout: float, range_min: float,
                range_max: float, rng: np.random.Generator) -> np.ndarray:
    """The sim node's scan faults on rendered ``ranges``: a new array.

    Gaussian noise of ``noise_std`` on every return, clipped to ``[range_min, range_max]``
    (no-return readings stay +inf; the sim node's ``scan_noise_std``), then each beam
    replaced by +inf with probability ``dropout`` (:func:`sim.sensor_faults.drop_beams`, the
    sim node's ``scan_dropout``).
    """
    out = np.array(ranges, dtype=np.float64)
    if noise_std > 0:
        finite = np.isfinite(out)
        out[finite] = np.clip(out[finite] + rng.normal(0.0, noise_std, int(finite.sum())),
                              range_min, range_max)
    if dropout > 0:
        out = drop_beams(out, float(dropout), rng)
    return out
