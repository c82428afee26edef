"""Team formations: the regular N-gon and the line, and their placements around a goal.

The random generator starts a team in a jittered N-gon (:func:`ngon_formation`); the
solvability test (:mod:`core.clearance`), the reference planner and the distillation teacher
place the team at its goal in one of :func:`goal_formations` (for N >= 4 also two files).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mrnav_ros.core.geometry import rotate
from mrnav_ros.core.spec import TeamSpec

__all__ = ["goal_formations", "ngon_formation", "two_files_formation"]


def ngon_formation(n: int, side: float) -> np.ndarray:
    """(n, 2) regular n-gon of side ``side`` centred at the origin (a segment for n=2)."""
    if n == 1:
        return np.zeros((1, 2))
    circum = side / (2.0 * math.sin(math.pi / n))
    angles = np.arange(n) * 2.0 * math.pi / n
    return circum * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def two_files_formation(n: int, side: float) -> np.ndarray:
    """(n, 2) two files of robots ``side`` apart (robot k in file k % 2, rank k // 2).

    A block of ``ceil(n/2)`` ranks along x, centred on its centroid (for odd n the last rank
    holds one robot). The compact formation of a larger team: every pair within
    ``side * hypot(1, ceil(n/2) - 1)``.
    """
    k = np.arange(n)
    block = np.stack([(k // 2) * side, (k % 2) * side], axis=1).astype(np.float64)
    return block - block.mean(axis=0)


def goal_formations(goal: Any, spec: TeamSpec, side: float) -> np.ndarray:
    """(C, N, 2) candidate team placements with centroid at ``goal``: polygon, line, block.

    The start-like N-gon of side ``side`` and the line of robots ``side`` apart, each in 12
    rotations 30 deg apart (C = 24); for N >= 4 also :func:`two_files_formation` in the same
    rotations (C = 36), which fits where a large N-gon or a long line does not. Used by the
    solvability test, the reference planner and the distillation teacher.
    """
    goal = np.asarray(goal, dtype=np.float64)
    n = spec.n_robots
    out = []
    for angle in np.arange(12) * math.pi / 6:
        out.append(rotate(ngon_formation(n, side), angle))
        line = (np.arange(n) - (n - 1) / 2.0)[:, None] * side
        out.append(line * np.array([math.cos(angle), math.sin(angle)]))
    if n >= 4:
        block = two_files_formation(n, side)
        out += [rotate(block, angle) for angle in np.arange(12) * math.pi / 6]
    return goal + np.stack(out)
