"""ROS-free: whether a control tick should wait for a scan that is due but not yet here.

With ``tick_sync`` the policy node defers a tick while an input stream (the scan, each mocap
pose, odometry when it gives the velocity input) is **overdue**, here said of the scan: the
newest scan's age (tick time minus its stamp) exceeds the smallest age seen at recent ticks by half
the scan period (the median interval between scan stamps). The deferred tick runs when a
scan arrives that is no longer overdue, after ``tick_sync_timeout`` wall seconds, or at the
first watchdog check after the node's clock moved on, whichever comes first.

Why: the simulator sends each tick's sensor data before the tick's clock, but DDS does not
order different topics, and on a loaded machine the clock sometimes overtook the scan, so
the tick used the scan of 0.1-0.4 s before (docs/loop-evaluation.md). Ages are taken from
stamps, not arrival times, because a node that lags behind a fast clock marks arrivals late;
the smallest recent age is the stream's own latency (0 in the simulator unless its
``sensor_latency`` is set; a robot's lidar, not synchronised with the tick, gives ages spread
over one scan period, so its scans are rarely overdue).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["OVERDUE_FRACTION", "ScanFreshness"]

OVERDUE_FRACTION = 0.5
"""A scan is overdue when it is this fraction of a period older than the usual tick age."""


class ScanFreshness:
    """Stamps of a periodic stream and the ages seen at ticks: is the next one overdue."""

    def __init__(self, window: int = 10, usual_age: float | None = None) -> None:
        """Estimate the period and the usual age from the last ``window`` samples.

        ``usual_age``: the stream's known age at a tick, for a stream stamped with the tick
        it belongs to (the guide node's points with its ``tick_sync``: 0). Learnt from the
        ticks it would otherwise be, and a tick that ran on the previous message before the
        estimate was settled would teach it that age and never wait again.
        """
        self.newest = math.nan
        self._fixed_age = usual_age
        self._intervals: deque[float] = deque(maxlen=window)
        self._ages: deque[float] = deque(maxlen=window)

    def scan(self, stamp: float) -> None:
        """A message stamped ``stamp`` (seconds) arrived."""
        if math.isfinite(self.newest):
            if stamp <= self.newest:
                return
            self._intervals.append(stamp - self.newest)
        self.newest = float(stamp)

    def tick_age(self, age: float) -> None:
        """A tick used the newest message at this age (seconds).

        Not counted before the stream has shown two different stamps: a tick that overtook
        the first message of the episode read what came before it (the simulator's world
        before the start, all of one stamp), whose age would be taken as the stream's usual
        one and blind the next ticks to a late message.
        """
        if math.isfinite(age) and self._intervals:  # an interval: two stamps seen
            self._ages.append(float(age))

    @property
    def period(self) -> float:
        """The median interval between stamps (NaN until two intervals were seen)."""
        return float(np.median(self._intervals)) if len(self._intervals) >= 2 else math.nan

    @property
    def usual_age(self) -> float:
        """The smallest age of the recent ticks (0 before the first), or the one given."""
        if self._fixed_age is not None:
            return self._fixed_age
        return min(self._ages) if self._ages else 0.0

    def overdue(self, now: float) -> bool:
        """Whether a newer message should be here at ``now`` (False while unknown)."""
        period = self.period
        if not (math.isfinite(period) and math.isfinite(self.newest)):
            return False
        return now - self.newest >= self.usual_age + OVERDUE_FRACTION * period - 1e-9
