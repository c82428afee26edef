"""What one step of the batched world returns: :class:`StepOut`."""

from __future__ import annotations

import dataclasses

import numpy as np

from mrnav_ros.core.metrics import EpisodeRecord, EpisodeStatus

__all__ = ["StepOut"]


@dataclasses.dataclass
class StepOut:
    """Everything one ``BatchedWorld.step`` returns, arrays with leading dimension B.

    Episode statistics (``episode_*``, ``violation_sum``, ``start_centroid_dist``,
    ``connectivity``, ``efficiency``) are set for the environments whose episode ended on this
    step (``done`` and not ``frozen``) and NaN / 0 elsewhere.
    """

    obs: np.ndarray
    """``(B, N, obs_dim)`` float32, after the automatic reset of finished environments (with
    ``auto_reset=False``: the finished environment's last observation)."""
    reward: np.ndarray
    """``(B,)`` float32 team reward (``terms['total']``)."""
    terms: dict[str, np.ndarray]
    """``RewardTerms`` fields, each ``(B,)`` float32."""
    status: np.ndarray
    """``(B,)`` int8 :class:`EpisodeStatus` of the step."""
    done: np.ndarray
    """``(B,)`` bool, ``status != RUNNING`` (also true on every step of a frozen environment)."""
    truncated: np.ndarray
    """``(B,)`` bool, ``status == TIMEOUT``."""
    terminal_obs: np.ndarray
    """``(B, N, obs_dim)``: the last observation of the finished episode; equals ``obs`` where
    not done (it is the same array object when no environment finished, and always with
    ``auto_reset=False``)."""
    terminal_positions: np.ndarray
    """``(B, N, 2)`` float32 positions at the end of the step, before any automatic reset (a
    copy): the final positions of a finished episode; equal to :attr:`BatchedWorld.positions`
    where not done."""
    frozen: np.ndarray
    """``(B,)`` bool, the environment had finished on an earlier step and waits for
    :meth:`BatchedWorld.reset_envs` (``auto_reset=False`` only; see :mod:`mrnav_ros.sim.world`):
    nothing moved, reward 0, ``status`` repeats the episode's final one, no statistics."""
    collided: np.ndarray
    """``(B,)`` bool, the step had a collision (robot-obstacle, robot-wall or robot-robot)."""
    episode_return: np.ndarray
    """``(B,)`` float64 undiscounted team return of the finished episode."""
    episode_length: np.ndarray
    """``(B,)`` int32 steps T' of the finished episode (0 where not done)."""
    violation_sum: np.ndarray
    """``(B,)`` float64 ``sum_t c_t`` of the finished episode (core.metrics)."""
    start_centroid_dist: np.ndarray
    """``(B,)`` float64 ``|c_0 - g|`` of the finished episode."""
    connectivity: np.ndarray
    """``(B,)`` float64 ``core.metrics.episode_connectivity`` of the finished episode."""
    efficiency: np.ndarray
    """``(B,)`` float64 ``core.metrics.episode_efficiency`` (meaningful for successes)."""

    def records(self) -> list[tuple[int, EpisodeRecord]]:
        """``(env index, core.metrics.EpisodeRecord)`` for every episode that ended on this step.

        Frozen environments (``auto_reset=False``) are not listed again.
        """
        return [(int(b), EpisodeRecord(EpisodeStatus(int(self.status[b])),
                                       int(self.episode_length[b]),
                                       float(self.start_centroid_dist[b]),
                                       float(self.violation_sum[b])))
                for b in np.flatnonzero(self.done & ~self.frozen)]
