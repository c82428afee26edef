"""The goal curriculum of training: goals pulled towards the team's start at reset.

With :attr:`BatchedWorld.goal_fraction <mrnav_ros.sim.world.BatchedWorld.goal_fraction>`
``f < 1`` (training only; 1.0 by default and in evaluation) every reset pulls the scene's goal
towards the start centroid ``c_0``, to ``c_0 + f' (g - c_0)`` for the ``f'`` of the grid
``0.05, 0.10, ..., 1`` nearest to ``f`` whose point keeps :data:`PULLED_GOAL_CLEARANCE` from
every obstacle and wall (room for the team around it); the scene's own goal (``f' = 1``) is the
fallback. The trainer raises ``f`` to 1 over the first part of its budget
(``PPOConfig.goal_curriculum``): a random policy reaches a goal 1-2 m away often enough to learn
that reaching pays, long before it could cross a cluttered arena.
"""

from __future__ import annotations

import numpy as np

from mrnav_ros.sim.geometry_kernels import swept_clearance
from mrnav_ros.sim.packed_scenes import PackedScenes

__all__ = ["GOAL_FRACTIONS", "PULLED_GOAL_CLEARANCE", "pulled_goals"]

PULLED_GOAL_CLEARANCE = 1.0
"""[m] clearance a pulled goal (goal curriculum) keeps from obstacles and walls: room for the
team's discs (R = 0.5) in a line or a tight triangle around it."""
GOAL_FRACTIONS = np.arange(1, 21, dtype=np.float32) / 20
"""The goal curriculum's grid of fractions (0.05 ... 1), tried nearest to the target first."""


def pulled_goals(positions: np.ndarray, goal: np.ndarray, scene_of: np.ndarray,
                 table: PackedScenes, fraction: float, arena: float) -> np.ndarray:
    """The pulled goals ``(k, 2)`` float32 of ``k`` environments at reset.

    ``positions (k, N, 2)`` are the start positions, ``goal (k, 2)`` the scenes' goals,
    ``scene_of (k,)`` the scenes in ``table``; ``arena`` is the walled arena's side (0: none).
    """
    order = np.argsort(np.abs(GOAL_FRACTIONS - fraction), kind="stable")
    fractions = GOAL_FRACTIONS[order]  # (K,), nearest first; 1.0 is among them
    c0 = positions.mean(axis=1)  # (k, 2)
    cand = np.ascontiguousarray(
        c0[:, None, :] + fractions[None, :, None] * (goal - c0)[:, None, :], dtype=np.float32)
    clear = swept_clearance(cand, cand, np.ascontiguousarray(scene_of), table,
                            PULLED_GOAL_CLEARANCE, arena)
    ok = clear >= PULLED_GOAL_CLEARANCE
    ok[:, fractions == 1.0] = True  # the scene's own goal
    return cand[np.arange(len(goal)), ok.argmax(axis=1)]
