"""When a robot's recurrent policy forgets: the policy node's rule for its state ``h``.

A recurrent model (format 3 with a ``state``, :class:`mrnav_ros.runtime.policy.OnnxPolicy`)
was trained with ``h`` zeroed at the start of every episode. On a robot there are no episodes,
so the node decides when one begins (:class:`PolicyMemory`, ROS-free):

- **at start** (and so after the node restarts): ``h`` is zero;
- **on a goal change**: a goal farther than ``reset_distance`` from the one ``h`` was built
  under starts a new episode (a goal republished in place, or moved a little, does not);
- **on a jump**: the robot's own pose moving farther than ``reset_jump`` between two driving
  ticks (a simulator starting its next episode, a robot carried to a new start) does too.

Only a tick that publishes the policy's command advances ``h``: a tick that publishes zero
because an input is stale or invalid (or the goal is reached) leaves it as it was, so the
memory does not record steps the robot never took. The resets are counted per reason for the
node's status (``memory_resets``). A reactive model has no state; the rule then does nothing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["RESET_DISTANCE", "RESET_JUMP", "PolicyMemory"]

RESET_DISTANCE = 0.5
"""A goal moved farther than this [m] starts a new episode (the policy node's
``memory_reset_distance``)."""
RESET_JUMP = 1.0
"""The robot's pose jumping farther than this [m] between driving ticks starts a new episode
(``memory_reset_jump``; a robot at v_max moves 0.35 m in a tick)."""


class PolicyMemory:
    """The state one robot's policy carries, and the rule that resets it."""

    def __init__(self, policy: Any, reset_distance: float = RESET_DISTANCE,
                 reset_jump: float = RESET_JUMP) -> None:
        """Memory for ``policy`` (an ``OnnxPolicy``; a reactive one has ``hidden_size`` 0)."""
        for name, value in (("reset_distance", reset_distance), ("reset_jump", reset_jump)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"PolicyMemory: {name} must be a positive number, got "
                                 f"{value!r}")
        self.hidden_size = int(getattr(policy, "hidden_size", 0))
        self.reset_distance = float(reset_distance)
        self.reset_jump = float(reset_jump)
        self.state = np.zeros((1, self.hidden_size), np.float32)
        """``(1, hidden)`` the state the next driving tick starts from."""
        self.resets = {"start": 1, "goal": 0, "jump": 0}
        """Resets per reason (``start`` counts the node's own start)."""
        self._goal: np.ndarray | None = None
        self._position: np.ndarray | None = None

    def reset(self, reason: str) -> None:
        """Zero the state and count ``reason`` (one of :attr:`resets`' keys)."""
        self.state = np.zeros((1, self.hidden_size), np.float32)
        self.resets[reason] += 1

    def before_tick(self, goal: np.ndarray, position: np.ndarray) -> None:
        """Apply the rule for a driving tick towards ``goal`` from the robot's ``position``."""
        goal = np.asarray(goal, dtype=np.float64)
        position = np.asarray(position, dtype=np.float64)
        if self._goal is not None and np.hypot(*(goal - self._goal)) > self.reset_distance:
            self.reset("goal")
        elif self._position is not None and \
                np.hypot(*(position - self._position)) > self.reset_jump:
            self.reset("jump")
        self._goal = goal.copy()
        self._position = position.copy()

    def commit(self, state: np.ndarray) -> None:
        """The tick published the command computed from ``state``'s step: keep the new state."""
        self.state = np.asarray(state, dtype=np.float32).reshape(1, self.hidden_size)

    def describe(self) -> str:
        """The status text: ``off`` for a reactive model, else the resets per reason."""
        if not self.hidden_size:
            return "off (reactive model)"
        return " ".join(f"{k}={v}" for k, v in self.resets.items())
