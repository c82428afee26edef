"""ROS-free sensor faults of the sim-in-the-loop: observation latency and lidar beam dropout.

- :class:`StateHistory` keeps the team's recent states so that the simulator node can render
  its scans, mocap poses and odometry from ``sensor_latency`` seconds ago (stamped with that
  older time, as a sensor stamps its measurement), while the ground truth stays current.
- :func:`drop_beams` turns a random fraction of a scan's returns into ``+inf`` (REP-117: no
  return), as a lidar loses returns on dark or glancing surfaces.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["StateHistory", "drop_beams"]


class StateHistory:
    """The last ``latency`` seconds of ``(time, positions, velocities)`` samples."""

    def __init__(self, latency: float) -> None:
        """Keep enough samples to look back ``latency`` >= 0 simulated seconds."""
        if not (math.isfinite(latency) and latency >= 0):
            raise ValueError(f"sensor latency must be finite and >= 0, got {latency!r}")
        self.latency = float(latency)
        self._samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()

    def add(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Record the state at simulated time ``t`` (times must not decrease)."""
        self._samples.append((float(t), np.array(positions, dtype=np.float64),
                              np.array(velocities, dtype=np.float64)))
        # Keep the newest sample at or before t - latency, and everything after it.
        while len(self._samples) >= 2 and self._samples[1][0] <= t - self.latency + 1e-9:
            self._samples.popleft()

    def jump(self, t: float) -> None:
        """Time jumped to ``t`` while the world stood still (the episode's start on a tick).

        The newest state held over the jump, so it is also the state of ``t - latency``:
        the sensors read it with that stamp, not with the stamp before the jump.
        """
        if not self._samples:
            raise RuntimeError("StateHistory: no sample yet")
        t_last, positions, velocities = self._samples[-1]
        self.add(max(t_last, t - self.latency), positions, velocities)
        self.add(t, positions, velocities)

    def at_latency(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The newest sample at or before ``now - latency`` (the oldest one early on)."""
        if not self._samples:
            raise RuntimeError("StateHistory: no sample yet")
        return self._samples[0]


def drop_beams(ranges: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """A copy of ``ranges`` with each beam replaced by ``+inf`` with probability ``fraction``."""
    if not (0.0 <= fraction <= 1.0):
        raise ValueError(f"beam dropout must be in [0, 1], got {fraction!r}")
    out = np.array(ranges, dtype=np.float64)
    if fraction > 0:
        out[rng.random(out.shape) < fraction] = np.inf
    return out
