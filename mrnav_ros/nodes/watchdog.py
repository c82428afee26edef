"""ROS-free decision logic of the policy node: input freshness, safety decision, command guard.

Everything the policy node decides that is not message plumbing lives here as plain Python on
floats (seconds on the node's clock) and numpy arrays, so it is tested without a ROS graph:

- :class:`InputWatchdog` remembers when each input last arrived and whether it was usable,
  and lists what is missing, stale (older than its timeout) or invalid (NaN, ...);
- :func:`decide` turns those problems and the goal check into a :class:`Decision`: one of the
  :class:`PolicyState` values and whether the robot may drive;
- :class:`GoalLatch` holds "team goal reached" until a different goal arrives;
- :func:`safe_command` is the last guard before a velocity leaves the node: finite, norm
  <= v_max, zero unless driving;
- :func:`planar_pose`, :func:`scan_problem` and :func:`beams_from_scan` check and convert the
  contents of incoming messages (already unpacked to numbers and arrays), and
  :func:`stamp_seconds` reads a message's header stamp;
- :class:`Throttle` and :class:`LatencyWindow` serve the throttled warnings and the status
  topic's latency figures.

This module imports neither rclpy nor any message package (and no torch, no numba); its only
project imports are :mod:`mrnav_ros.core` modules (numpy).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from mrnav_ros.core.spec import TeamSpec

__all__ = [
    "COUNT_SLACK",
    "Decision",
    "GoalLatch",
    "InputProblem",
    "InputWatchdog",
    "LatencyWindow",
    "PolicyState",
    "Throttle",
    "beams_from_scan",
    "centroid_distance",
    "decide",
    "goal_point",
    "planar_pose",
    "safe_command",
    "scan_problem",
    "stamp_seconds",
    "take_pose",
    "yaw_from_quaternion",
]


class PolicyState(str, enum.Enum):
    """What the policy node is doing; the value is the text shown on the status topic."""

    WAITING = "waiting for inputs"
    """Some input has never arrived (typical at start-up); commanding zero."""
    DRIVING = "driving"
    """All inputs fresh and valid, goal not reached; commanding the policy's action."""
    STALE = "stale"
    """Some input stopped arriving or is invalid; commanding zero until it is fresh again."""
    GOAL_REACHED = "goal reached"
    """The team centroid is inside the goal zone; commanding zero."""


@dataclasses.dataclass(frozen=True)
class InputProblem:
    """Why one input cannot be used right now."""

    name: str
    """Input name, e.g. ``scan``, ``pose robot2``, ``goal``."""
    kind: str
    """``missing`` (never arrived), ``stale`` (older than its timeout) or ``invalid``."""
    age: float | None = None
    """Seconds since it last arrived (None when missing)."""
    detail: str = ""
    """Why it is invalid (e.g. ``contains NaN``)."""

    def describe(self) -> str:
        """One human-readable phrase, e.g. ``scan stale (0.73 s old)``."""
        if self.kind == "missing":
            return f"{self.name} never received"
        if self.kind == "stale":
            return f"{self.name} stale ({self.age:.2f} s old)"
        return f"{self.name} invalid ({self.detail or 'unusable'})"


@dataclasses.dataclass
class _InputRecord:
    timeout: float
    stamp: float | None = None
    valid: bool = True
    detail: str = ""


class InputWatchdog:
    """Freshness and validity of each named input.

    Args:
        timeouts: input name -> timeout [s]. An input older than its timeout is stale. A
            timeout <= 0 (or inf) means the input never goes stale once received (e.g. a
            latched goal published only once).
    """

    def __init__(self, timeouts: Mapping[str, float]) -> None:
        """Track the inputs named in ``timeouts``."""
        if not timeouts:
            raise ValueError("InputWatchdog: need at least one input")
        self._inputs: dict[str, _InputRecord] = {}
        for name, timeout in timeouts.items():
            timeout = float(timeout)
            if math.isnan(timeout):
                raise ValueError(f"InputWatchdog: timeout of {name!r} is NaN")
            self._inputs[name] = _InputRecord(timeout if timeout > 0 else math.inf)

    @property
    def names(self) -> tuple[str, ...]:
        """The tracked inputs, in construction order."""
        return tuple(self._inputs)

    def mark(self, name: str, now: float, valid: bool = True, detail: str = "") -> None:
        """Record that ``name`` arrived at time ``now`` (usable or not, with the reason)."""
        record = self._inputs[name]
        record.stamp = float(now)
        record.valid = bool(valid)
        record.detail = "" if valid else (detail or "unusable")

    def forget(self, name: str) -> None:
        """Treat ``name`` as never received (e.g. after a reconfiguration)."""
        record = self._inputs[name]
        record.stamp = None
        record.valid = True
        record.detail = ""

    def age(self, name: str, now: float) -> float | None:
        """Seconds since ``name`` last arrived, or None if it never did."""
        stamp = self._inputs[name].stamp
        return None if stamp is None else float(now) - stamp

    def problems(self, now: float) -> list[InputProblem]:
        """Every input that cannot be used at time ``now``, in construction order.

        An input is stale when its age is strictly greater than its timeout. A clock that went
        backwards (negative age, e.g. a restarted simulation) counts as stale too: the last
        message cannot be placed in time.
        """
        out: list[InputProblem] = []
        for name, record in self._inputs.items():
            if record.stamp is None:
                out.append(InputProblem(name, "missing"))
                continue
            age = float(now) - record.stamp
            if age > record.timeout or age < 0.0:
                out.append(InputProblem(name, "stale", age))
            elif not record.valid:
                out.append(InputProblem(name, "invalid", age, record.detail))
        return out


@dataclasses.dataclass(frozen=True)
class Decision:
    """The outcome of one safety check."""

    state: PolicyState
    """What the node is doing."""
    problems: tuple[InputProblem, ...] = ()
    """The inputs that stop it (empty unless WAITING or STALE)."""

    @property
    def drive(self) -> bool:
        """Whether the policy's action may be sent (only while DRIVING)."""
        return self.state is PolicyState.DRIVING

    def describe(self) -> str:
        """State and reasons in one line, e.g. ``stale: scan stale (0.73 s old)``."""
        if not self.problems:
            return self.state.value
        return f"{self.state.value}: " + ", ".join(p.describe() for p in self.problems)


def decide(problems: Sequence[InputProblem], goal_reached: bool) -> Decision:
    """The safety decision of one tick.

    WAITING when every problem is a never-received input; STALE when any input is stale or
    invalid; otherwise GOAL_REACHED when the goal is reached, else DRIVING. The goal check
    only counts when every input is usable (it needs fresh poses and goal).
    """
    problems = tuple(problems)
    if problems:
        if all(p.kind == "missing" for p in problems):
            return Decision(PolicyState.WAITING, problems)
        return Decision(PolicyState.STALE, problems)
    if goal_reached:
        return Decision(PolicyState.GOAL_REACHED)
    return Decision(PolicyState.DRIVING)


def centroid_distance(positions: np.ndarray, goal: np.ndarray) -> float:
    """Distance from the centroid of ``positions (N, 2)`` to ``goal (2,)`` (NaN-propagating)."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    centroid = positions.mean(axis=0)
    return float(np.hypot(*(centroid - np.asarray(goal, dtype=np.float64).reshape(2))))


class GoalLatch:
    """"Team goal reached", held until a different goal arrives.

    Once the centroid has entered the goal zone the robots stop; small drift out of the zone
    afterwards does not restart them. A goal that moved by more than ``tolerance`` clears it.
    """

    def __init__(self, goal_eps: float, tolerance: float = 1e-3) -> None:
        """``goal_eps``: radius of the goal zone [m]; ``tolerance``: same-goal distance [m]."""
        if not (goal_eps > 0 and math.isfinite(goal_eps)):
            raise ValueError(f"GoalLatch: goal_eps must be positive, got {goal_eps}")
        self.goal_eps = float(goal_eps)
        self.tolerance = float(tolerance)
        self._goal: np.ndarray | None = None
        self.reached = False

    def update(self, positions: np.ndarray, goal: np.ndarray) -> bool:
        """Feed the team's positions ``(N, 2)`` and the goal ``(2,)``; return ``reached``."""
        goal = np.asarray(goal, dtype=np.float64).reshape(2)
        if self._goal is None or float(np.hypot(*(goal - self._goal))) > self.tolerance:
            self._goal = goal.copy()
            self.reached = False
        if not self.reached:
            self.reached = bool(centroid_distance(positions, goal) <= self.goal_eps)
        return self.reached


def safe_command(action: np.ndarray | Iterable[float] | None, v_max: float,
                 drive: bool = True) -> tuple[float, float]:
    """The velocity to publish: ``action`` norm-clipped to ``v_max``; zero if not ``drive``.

    Any non-finite or malformed action gives zero. The returned vector's Euclidean norm is
    never above ``v_max`` (also after float rounding), and both components are finite.
    """
    v_max = float(v_max)
    if not (math.isfinite(v_max) and v_max > 0):
        raise ValueError(f"safe_command: v_max must be positive and finite, got {v_max}")
    if not drive or action is None:
        return 0.0, 0.0
    try:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return 0.0, 0.0
    if a.shape != (2,) or not np.isfinite(a).all():
        return 0.0, 0.0
    x, y = float(a[0]), float(a[1])
    big = max(abs(x), abs(y))
    if big == 0.0:
        return 0.0, 0.0
    norm = math.hypot(x / big, y / big) * big
    if norm > v_max:
        scale = v_max / norm
        x, y = x * scale, y * scale
        # Rounding can leave the product one ulp above v_max: shrink until it is not.
        while math.hypot(x, y) > v_max:
            x, y = x * (1.0 - 1e-12), y * (1.0 - 1e-12)
    return x, y


class Throttle:
    """Lets an event through at most once per ``period`` seconds (of whatever clock you feed)."""

    def __init__(self, period: float) -> None:
        """``period`` [s] between two events let through."""
        self.period = float(period)
        self._last: float | None = None

    def ready(self, now: float) -> bool:
        """Whether an event at ``now`` may pass (and, if so, remember it)."""
        if self._last is None or now - self._last >= self.period or now < self._last:
            self._last = float(now)
            return True
        return False

    def reset(self) -> None:
        """Let the next event through regardless of time."""
        self._last = None


class LatencyWindow:
    """The last ``size`` durations [s]; median, p99 and max for the status topic."""

    def __init__(self, size: int = 200) -> None:
        """Keep at most ``size`` samples."""
        if size < 1:
            raise ValueError("LatencyWindow: size must be >= 1")
        self._samples: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        """Record one duration."""
        self._samples.append(float(seconds))

    def __len__(self) -> int:
        """Number of samples held."""
        return len(self._samples)

    @property
    def last(self) -> float:
        """Most recent sample (NaN if none)."""
        return self._samples[-1] if self._samples else math.nan

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (0..1, linear interpolation) of the samples (NaN if none)."""
        if not self._samples:
            return math.nan
        return float(np.quantile(np.fromiter(self._samples, dtype=np.float64), q))

    @property
    def median(self) -> float:
        """Median of the samples."""
        return self.quantile(0.5)

    @property
    def p99(self) -> float:
        """99th percentile of the samples."""
        return self.quantile(0.99)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] (rotation about +z, REP-103) of the quaternion ``(x, y, z, w)``.

    The quaternion need not be normalised. Returns NaN for a non-finite or zero quaternion.
    """
    q = (float(x), float(y), float(z), float(w))
    if not all(math.isfinite(c) for c in q):
        return math.nan
    norm2 = sum(c * c for c in q)
    if not norm2 > 1e-12:
        return math.nan
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), norm2 - 2.0 * (y * y + z * z))


def planar_pose(px: float, py: float, qx: float, qy: float, qz: float,
                qw: float) -> tuple[float, float, float] | str:
    """``(x, y, yaw)`` of a pose, or a string saying why it is unusable (NaN, bad quaternion)."""
    if not (math.isfinite(px) and math.isfinite(py)):
        return "position contains NaN or inf"
    yaw = yaw_from_quaternion(qx, qy, qz, qw)
    if math.isnan(yaw):
        return "orientation is not a valid quaternion"
    return float(px), float(py), yaw


def stamp_seconds(msg: Any) -> float:
    """A stamped message's ``header.stamp`` in seconds (duck-typed)."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def goal_point(msg: Any, world_frame: str) -> np.ndarray | str:
    """The goal ``(2,)`` of a ``PointStamped`` or ``PoseStamped`` (duck-typed), or why not.

    The goal must be finite and stated in ``world_frame``, the motion-capture frame the
    robots' poses are in. An empty ``header.frame_id`` counts as that frame (scripts often
    leave it unset); any other frame is refused rather than read as if it were the world's:
    the node has no tf2 to transform it. ``world_frame`` empty accepts every frame.
    """
    point = msg.pose.position if hasattr(msg, "pose") else msg.point
    frame = str(msg.header.frame_id)
    if world_frame and frame and frame.lstrip("/") != world_frame.lstrip("/"):
        return (f"goal is in frame {frame!r}, the poses are in {world_frame!r}: publish it in "
                f"{world_frame!r} (the node does not transform frames)")
    if not (math.isfinite(point.x) and math.isfinite(point.y)):
        return "contains NaN or inf"
    return np.array([float(point.x), float(point.y)])


def take_pose(watchdog: InputWatchdog, name: str, now: float,
              msg: Any) -> tuple[float, float, float] | None:
    """Read a ``geometry_msgs/PoseStamped`` (duck-typed) into ``(x, y, yaw)``, or None.

    Marks the watchdog input ``name`` at ``now``: usable, or not with the reason
    (:func:`planar_pose`). Every node that follows mocap poses reads them through this.
    """
    pos, q = msg.pose.position, msg.pose.orientation
    pose = planar_pose(pos.x, pos.y, q.x, q.y, q.z, q.w)
    if isinstance(pose, str):
        watchdog.mark(name, now, False, pose)
        return None
    watchdog.mark(name, now)
    return pose


COUNT_SLACK = 1.5
"""How far ``len(ranges)`` may be from the header's ``(angle_max - angle_min) /
angle_increment + 1`` [beams]. rplidar_ros and sllidar_ros set ``angle_increment = (angle_max -
angle_min) / (count - 1)``, which agrees exactly up to float32 rounding; other drivers publish
one beam more or less than that formula (an ``angle_max`` at the end of the last beam's bin
rather than at its centre). Anything farther off means the header does not describe the
ranges, and laying them out by it would put obstacles at the wrong bearings."""


def scan_problem(ranges: np.ndarray, angle_min: float, angle_increment: float,
                 allow_nan: bool = False, angle_max: float | None = None,
                 range_min: float | None = None, range_max: float | None = None) -> str:
    """Why a LaserScan cannot be used at all ("" if it can); cheap, run on every message.

    Unusable: no ranges, a non-finite ``angle_min``/``angle_increment``, a zero increment, or
    (unless ``allow_nan``) any NaN range. REP-117 calls a NaN range an invalid measurement;
    by default the node refuses such a scan rather than guess what the beam would have seen.
    Given the rest of the header, also: a non-finite ``angle_max``, a beam count that
    disagrees with the header by more than :data:`COUNT_SLACK`, and range limits that are not
    finite or not ``0 <= range_min < range_max`` (with them every return would be misread).
    """
    if ranges.size == 0:
        return "no ranges"
    if not (math.isfinite(angle_min) and math.isfinite(angle_increment)):
        return "angle_min or angle_increment is not finite"
    if angle_increment == 0.0:
        return "angle_increment is zero"
    if angle_max is not None:
        if not math.isfinite(angle_max):
            return "angle_max is not finite"
        expected = (angle_max - angle_min) / angle_increment + 1.0
        if abs(ranges.size - expected) > COUNT_SLACK:
            return (f"{ranges.size} ranges, but the header's angles give {expected:.1f} "
                    f"(angle_min {angle_min:.4f}, angle_max {angle_max:.4f}, "
                    f"angle_increment {angle_increment:.6f})")
    if range_min is not None or range_max is not None:
        lo = 0.0 if range_min is None else range_min
        hi = math.inf if range_max is None else range_max
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return f"range limits are not finite (range_min {lo}, range_max {hi})"
        if not 0.0 <= lo < hi:
            return f"range limits make no sense (range_min {lo}, range_max {hi})"
    if not allow_nan and bool(np.isnan(ranges).any()):
        return "contains NaN ranges"
    return ""


def beams_from_scan(ranges: np.ndarray, angle_min: float, angle_increment: float,
                    range_min: float, range_max: float, spec: TeamSpec, mount_yaw: float,
                    min_coverage: float = 1.0) -> tuple[np.ndarray | None, str]:
    """Resample a dense scan to the policy's ``spec.n_beams`` beams, or say why not.

    Returns ``(beams (n_beams,) float32, "")`` or ``(None, reason)``. Besides the structural
    errors of :func:`mrnav_ros.core.scan.resample_scan`, a scan is refused when fewer than
    ``min_coverage`` (a fraction) of the policy's sectors hold any dense beam: an uncovered
    sector would read "free up to lidar_range" although nothing was measured there.
    """
    from mrnav_ros.core.scan import ScanError, resample_scan

    try:
        out = resample_scan(ranges, angle_min, angle_increment, range_min, range_max, spec,
                            mount_yaw=mount_yaw)
    except ScanError as exc:
        return None, str(exc)
    beams = np.asarray(out.ranges, dtype=np.float32)
    covered = np.asarray(out.covered, dtype=bool)
    n_covered = int(covered.sum())
    if n_covered < min_coverage * spec.n_beams - 1e-9:
        return None, f"covers only {n_covered}/{spec.n_beams} policy beams"
    if beams.shape != (spec.n_beams,) or not np.isfinite(beams).all():
        return None, "resampled beams are not finite"
    return beams, ""
