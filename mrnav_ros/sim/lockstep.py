"""ROS-free timing of the sim-in-the-loop: the lockstep gate, pacing and command delays.

The simulator node (``nodes.sim_node``) owns simulated time. Two ways to advance it:

- **Free running** (``lockstep: false``): ``real_time_factor`` simulated seconds per wall
  second, as a robot's world would run. :func:`pace` says how many physics steps a timer
  callback runs; after a stall (a cold numba cache compiling the first step for about 10 s,
  the machine's load) it drops the backlog instead of bursting through it, so the achieved
  factor sags for a moment rather than racing ahead of the policy nodes.
- **Lockstep** (``lockstep: true``): time stops at every control tick ``k * control_period``
  until every robot has sent a command after the clock reached the tick
  (:class:`TickGate`), so each command acts on the interval it was computed for, whatever
  the wall-clock speed of the machine: the loop then takes the batched evaluator's timing
  (observation at t, action over [t, t + dt]). ``real_time_factor`` only caps the speed.

:class:`CommandDelays` records, per received command, how many physics steps after the last
tick it arrived: the transport part of the observation-to-command latency in simulated time.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

__all__ = ["CommandDelays", "TickGate", "is_tick", "pace"]


def is_tick(t: float, period: float, tol: float = 1e-6) -> bool:
    """Whether simulated time ``t`` is a multiple of ``period`` (``period`` > 0)."""
    k = round(t / period)
    return abs(t - k * period) <= tol


def pace(wall_elapsed: float, sim_elapsed: float, rtf: float, dt: float,
         max_steps: int) -> tuple[int, bool]:
    """Free-running pacing: ``(steps to run now, drop the backlog)``.

    ``wall_elapsed`` wall seconds and ``sim_elapsed`` simulated seconds since the pacing
    origin. The simulation is due at ``wall_elapsed * rtf``; one callback runs at least one
    step and at most ``max_steps``. When more than ``max_steps`` are due, the second value is
    True: the caller moves its origin so that the remaining backlog is forgotten.
    """
    if not (rtf > 0 and dt > 0 and max_steps >= 1):
        raise ValueError("pace: rtf, dt and max_steps must be positive")
    due = wall_elapsed * rtf - sim_elapsed
    n = max(1, int(math.ceil(due / dt - 1e-9)))
    if n > max_steps:
        return max_steps, True
    return n, False


class TickGate:
    """Lockstep: hold simulated time at a tick until every robot has answered it.

    The simulator calls :meth:`open` when it publishes the clock of a tick (with each robot's
    count of commands received so far) and asks :meth:`ready` before every further step. The
    gate is passed when each robot's count has grown since :meth:`open`, or, so that a dead or
    restarted node cannot stop the world for good, after ``timeout`` wall seconds (counted in
    :attr:`timeouts`).
    """

    def __init__(self, n_robots: int, timeout: float) -> None:
        """A gate for ``n_robots`` that gives up waiting after ``timeout`` wall seconds."""
        if n_robots < 1:
            raise ValueError("TickGate: n_robots must be >= 1")
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"TickGate: timeout must be positive, got {timeout!r}")
        self.n_robots = int(n_robots)
        self.timeout = float(timeout)
        self._counts: tuple[int, ...] | None = None
        self._opened = math.nan
        self.waits: list[float] = []
        """Wall seconds each passed gate was held."""
        self.timeouts = 0
        """Gates passed because ``timeout`` ran out (a robot did not answer)."""

    @property
    def waiting(self) -> bool:
        """Whether a gate is open (time must not move)."""
        return self._counts is not None

    def open(self, counts: Sequence[int], wall_now: float) -> None:
        """A tick's clock goes out now; ``counts``: commands received so far, per robot."""
        if len(counts) != self.n_robots:
            raise ValueError(f"TickGate: {len(counts)} counts for {self.n_robots} robots")
        self._counts = tuple(int(c) for c in counts)
        self._opened = float(wall_now)

    def ready(self, counts: Sequence[int], wall_now: float) -> bool:
        """Whether time may move on (and if so, close the gate)."""
        if self._counts is None:
            return True
        answered = all(int(c) > c0 for c, c0 in zip(counts, self._counts))
        timed_out = wall_now - self._opened >= self.timeout
        if not (answered or timed_out):
            return False
        if not answered:
            self.timeouts += 1
        self.waits.append(wall_now - self._opened)
        self._counts = None
        return True


class CommandDelays:
    """How many physics steps after the last control tick each command arrived."""

    def __init__(self, period: float, dt: float) -> None:
        """Ticks every ``period`` simulated seconds, physics steps of ``dt``."""
        if not (period > 0 and dt > 0):
            raise ValueError("CommandDelays: period and dt must be positive")
        self.period = float(period)
        self.dt = float(dt)
        self.histogram: Counter[int] = Counter()

    def add(self, sim_time: float) -> int:
        """A command arrived while the simulation stood at ``sim_time``; return its delay."""
        since = sim_time - math.floor(sim_time / self.period + 1e-6) * self.period
        steps = max(0, int(round(since / self.dt)))
        self.histogram[steps] += 1
        return steps

    def text(self) -> str:
        """``steps:count`` pairs, e.g. ``0:740,1:12`` (the /sim/status value)."""
        return ",".join(f"{k}:{v}" for k, v in sorted(self.histogram.items()))

    @staticmethod
    def parse(text: str) -> dict[int, int]:
        """The histogram back from :meth:`text` (empty text: empty histogram)."""
        out: dict[int, int] = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            k, _, v = item.partition(":")
            out[int(k)] = int(v)
        return out
