"""Team formations: the regular N-gon and the line, and their placements around a goal.

The random generator starts a team in a jittered N-gon (:func:`ngon_formation`); the
solvability test (:mod:`core.clearance`), the reference planner and the distillation teacher
place the team at its goal in one of :func:`goal_formations`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mrnav_ros.core.geometry import rotate
from mrnav_ros.core.spec import TeamSpec

__all__ = ["goal_formations", "ngon_formation"]


def ngon_formation(n: int, side: float) -> np.ndarray:
    """(n, 2) regular n-gon of side ``side`` centred at the origin (a segment for n=2)."""
    if n == 1:
        return np.zeros((1, 2))
    circum = side / (2.0 * math.sin(math.pi / n))
    angles = np.arange(n) * 2.0 * math.pi / n
    return circum * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def goal_formations(goal: Any, spec: TeamSpec, side: float) -> np.ndarray:
    """(C, N, 2) candidate team placements with centroid at ``goal``: polygon and line.

    The start-like N-gon of side ``side`` and the line of robots ``side`` apart, each in 12
    rotations 30 deg apart (C = 24). Used by the solvability test and the reference planner.
    """
    goal = np.asarray(goal, dtype=np.float64)
    n = spec.n_robots
    out = []
    for angle in np.arange(12) * math.pi / 6:
        out.append(rotate(ngon_formation(n, side), angle))
        line = (np.arange(n) - (n - 1) / 2.0)[:, None] * side
        out.append(line * np.array([math.cos(angle), math.sin(angle)]))
    return goal + np.stack(out)
