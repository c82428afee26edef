"""Dense laser scans (RPLIDAR A2, sensor_msgs/LaserScan-shaped) to the policy's sector beams.

``resample_scan`` turns one dense scan into the ``n_beams`` readings the policy was trained
on: each output beam is the minimum of the valid dense returns inside its sector
(docs/architecture.md, "Beam reading" and "Scan resampling"), which is the same conservative
measurement the simulated lidar (``core.lidar.lidar_scan``) computes exactly.

``emulate_rplidar_scan`` renders the dense scan an RPLIDAR A2 driver would publish in a known
scene (exact ray casting), for the ROS simulation node and for tests.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.lidar import cast_rays
from mrnav_ros.core.spec import TeamSpec

__all__ = ["ResampledScan", "ScanError", "emulate_rplidar_scan", "resample_scan"]

BOUNDARY_TOLERANCE = 1e-9
"""Angular slack [rad] when testing a dense beam against a sector boundary.

Sectors are closed (both boundaries belong to them). A dense beam that lies on a boundary in
exact arithmetic (e.g. 0.25 deg beams and 6 deg half-widths) lands a few ulps either side of it
in floating point; this slack keeps it in both neighbouring sectors, as intended.
"""

_TWO_PI = 2.0 * math.pi


class ScanError(ValueError):
    """A scan is structurally unusable (empty, not 1-D, not numeric, impossible angles)."""


class ResampledScan(NamedTuple):
    """The policy's beams from one dense scan."""

    ranges: np.ndarray
    """(n_beams,) float32 sector minima in [0, lidar_range]; never NaN."""
    covered: np.ndarray
    """(n_beams,) bool: at least one informative dense beam (a return, +inf "no return" or
    -inf "too close"; not an invalid NaN/zero/below-range_min value) fell in the sector."""


def _real(value: Any, name: str) -> float:
    """Convert a real scalar (not a string or bool) to float or raise ScanError naming it."""
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise ScanError(f"{name} must be a real number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ScanError(f"{name} must be a real number, got {value!r}") from None


def _finite_float(value: Any, name: str) -> float:
    """Convert a scalar to a finite float or raise ScanError naming it."""
    out = _real(value, name)
    if not math.isfinite(out):
        raise ScanError(f"{name} must be finite, got {value!r}")
    return out


def _float_or(value: Any, name: str, fallback: float, lower: float | None = None) -> float:
    """Convert a scalar to float; NaN (or below ``lower``) becomes ``fallback``."""
    out = _real(value, name)
    if math.isnan(out) or (lower is not None and out < lower):
        return fallback
    return out


def _as_ranges(ranges: ArrayLike) -> np.ndarray:
    """Dense ranges as a 1-D float64 array, or ScanError."""
    if isinstance(ranges, (str, bytes)):
        raise ScanError("ranges must be a sequence of numbers, got a string")
    try:
        arr = np.asarray(ranges)
    except (TypeError, ValueError) as exc:
        raise ScanError(f"ranges are not a numeric array: {exc}") from None
    if arr.dtype.kind not in "iuf":
        raise ScanError(f"ranges must be numeric (int or float), got dtype {arr.dtype}")
    if arr.ndim != 1:
        raise ScanError(f"ranges must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ScanError("ranges is empty")
    return arr.astype(np.float64, copy=False)


def resample_scan(
    ranges: ArrayLike,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    spec: TeamSpec,
    mount_yaw: float = 0.0,
) -> ResampledScan:
    """Resample a dense LaserScan to the policy's ``spec.n_beams`` sector-minimum beams.

    Dense beam i has body angle ``angle_min + i * angle_increment + mount_yaw`` (the laser
    frame turned by ``mount_yaw`` about z is the body frame). Values follow REP-117: +inf or
    above ``range_max`` is "no return"; NaN, zero, negative or below ``range_min`` is invalid
    and ignored; -inf is "too close" and reads ``range_min``. Output beam k (body angle
    ``k * spec.beam_spacing``) is the minimum over the dense returns within
    ``+-spec.beam_half_width`` of it (closed sector, angles wrap around), capped at
    ``spec.lidar_range``; a sector with no informative dense beam reads ``lidar_range`` and is
    ``covered=False``. Any count, either sign of increment and partial arcs are accepted.

    A NaN ``range_min`` or a negative one is read as 0 and a NaN ``range_max`` as +inf.
    Raises ScanError for empty, non-1-D or non-numeric ranges, non-finite ``angle_min``,
    ``angle_increment`` or ``mount_yaw``, and a zero increment.
    """
    r = _as_ranges(ranges)
    a0 = _finite_float(angle_min, "angle_min")
    inc = _finite_float(angle_increment, "angle_increment")
    yaw = _finite_float(mount_yaw, "mount_yaw")
    if inc == 0.0:
        raise ScanError("angle_increment must be non-zero")
    rmin = _float_or(range_min, "range_min", 0.0, lower=0.0)
    rmax = _float_or(range_max, "range_max", math.inf)

    too_close = r == -np.inf
    no_return = r > rmax  # includes +inf
    valid = (r > 0.0) & (r >= rmin) & ~no_return  # NaN compares False
    informative = valid | no_return | too_close

    with np.errstate(over="ignore", invalid="ignore"):
        theta = (a0 + yaw) + np.arange(r.size, dtype=np.float64) * inc
    informative &= np.isfinite(theta)
    idx = np.flatnonzero(informative)
    theta = np.mod(theta[idx], _TWO_PI)
    value = np.where(valid[idx], r[idx], np.where(too_close[idx], rmin, np.inf))

    n = spec.n_beams
    spacing = spec.beam_spacing
    hw = spec.beam_half_width + BOUNDARY_TOLERANCE
    # Sector k contains theta iff |theta - k * spacing| <= hw (k taken modulo n).
    k_lo = np.ceil((theta - hw) / spacing).astype(np.int64)
    k_hi = np.floor((theta + hw) / spacing).astype(np.int64)
    n_max = int(math.floor(2.0 * hw / spacing)) + 2
    k = k_lo[:, None] + np.arange(n_max, dtype=np.int64)[None, :]
    member = k <= k_hi[:, None]
    sectors = np.mod(k[member], n)
    values = np.broadcast_to(value[:, None], k.shape)[member]

    best = np.full(n, np.inf)
    np.minimum.at(best, sectors, values)
    covered = np.zeros(n, dtype=bool)
    covered[sectors] = True
    out = np.minimum(best, spec.lidar_range).astype(np.float32)
    return ResampledScan(out, covered)


def emulate_rplidar_scan(
    position: ArrayLike,
    heading: float,
    obstacles: ObstacleSet,
    circles: ArrayLike | None = None,
    n: int = 1080,
    angle_min: float = -math.pi,
    mount_yaw: float = 0.0,
    range_min: float = 0.15,
    range_max: float = 12.0,
    angle_max: float = math.pi,
) -> dict[str, Any]:
    """Render the LaserScan an RPLIDAR A2 at ``position`` would publish, by exact ray casting.

    ``n`` beams from ``angle_min`` to ``angle_max`` (both included, increment
    ``(angle_max - angle_min) / (n - 1)``, as the rplidar_ros driver does with angle
    compensation) in the laser frame; world angle = heading + mount_yaw + laser angle.
    ``circles`` (C, 3) are extra round obstacles (teammates). Beams with no hit within
    ``range_max`` read +inf; hits closer than ``range_min`` also read +inf (the driver
    publishes +inf for samples the device reports as 0). Returns a dict with the LaserScan
    fields ``angle_min, angle_max, angle_increment, range_min, range_max, ranges`` (float32).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ScanError(f"n must be an integer >= 2, got {n!r}")
    a0 = _finite_float(angle_min, "angle_min")
    a1 = _finite_float(angle_max, "angle_max")
    if a1 <= a0:
        raise ScanError(f"angle_max ({a1}) must be greater than angle_min ({a0})")
    inc = (a1 - a0) / (int(n) - 1)
    laser = a0 + np.arange(int(n), dtype=np.float64) * inc
    world = float(heading) + _finite_float(mount_yaw, "mount_yaw") + laser
    d = cast_rays(np.asarray(position, dtype=np.float64), world, obstacles.segments, circles,
                  max_range=float(range_max))
    d[d < float(range_min)] = np.inf
    return {
        "angle_min": a0,
        "angle_max": a1,
        "angle_increment": inc,
        "range_min": float(range_min),
        "range_max": float(range_max),
        "ranges": d.astype(np.float32),
    }
