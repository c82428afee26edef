"""ROS-free parts of the sim node's fake robots (:mod:`mrnav_ros.nodes.sim_node`).

The output schedule, the checks of the node's numeric parameters, the scan's range noise, the
odometry a robot reports from its start pose, and who collided in a step. The node is the ROS
adapter around them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mrnav_ros.core.collision import swept_circle_hits_obstacles, swept_robots_collide
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.observation import body_to_world, clip_action
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError

__all__ = ["Schedule", "check_sim_parameters", "collision_report", "noisy_ranges",
           "odometry"]


class Schedule:
    """Which periodic outputs are due at a simulated time (no float drift)."""

    def __init__(self, step: float, rates: dict[str, float]) -> None:
        """``step``: physics step [s]; ``rates``: output name -> rate [Hz] (<= 0: never)."""
        self.step = float(step)
        self.every: dict[str, int] = {}
        for name, rate in rates.items():
            if rate > 0:
                self.every[name] = max(1, int(round(1.0 / (rate * self.step))))

    def due(self, step_index: int) -> set[str]:
        """The outputs due at physics step ``step_index`` (0 = the start: everything)."""
        return {name for name, k in self.every.items() if step_index % k == 0}


def check_sim_parameters(p: dict[str, Any]) -> None:
    """Raise :class:`StartupError` for a numeric sim-node parameter out of its range."""
    for name in ("real_time_factor", "physics_dt", "cmd_timeout", "control_period",
                 "lockstep_timeout"):
        if not (math.isfinite(p[name]) and p[name] > 0):
            raise StartupError(f"parameter {name} must be positive, got {p[name]!r}")
    if int(p["scan_count"]) < 2:
        raise StartupError(f"scan_count must be >= 2, got {p['scan_count']}")
    if not (0.0 <= p["scan_dropout"] <= 1.0):
        raise StartupError(f"scan_dropout must be in [0, 1], got {p['scan_dropout']!r}")
    if not (math.isfinite(p["sensor_latency"]) and p["sensor_latency"] >= 0):
        raise StartupError(f"sensor_latency must be >= 0, got {p['sensor_latency']!r}")


def noisy_ranges(ranges: np.ndarray, std: float, range_min: float, range_max: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``std`` on the returns of a scan (in place), clipped to its limits.

    No-return readings (+inf) stay as they are.
    """
    finite = np.isfinite(ranges)
    noisy = ranges[finite] + rng.normal(0.0, std, finite.sum())
    ranges[finite] = np.clip(noisy, range_min, range_max)
    return ranges


def odometry(position: np.ndarray, heading: float, start: np.ndarray, start_heading: float,
             velocity: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
    """A robot's odometry: ``(xy, yaw)`` in the ``odom`` frame and its body-frame twist.

    The ``odom`` frame is the robot's start pose; ``velocity`` is world-frame, the twist is in
    ``base_link`` (the body frame at ``heading``).
    """
    c, s = math.cos(start_heading), math.sin(start_heading)
    d = position - start
    xy = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    c, s = math.cos(heading), math.sin(heading)
    twist = (float(c * velocity[0] + s * velocity[1]), float(-s * velocity[0] + c * velocity[1]))
    return xy, heading - start_heading, twist


def collision_report(p0: np.ndarray, commands: np.ndarray, headings: np.ndarray, dt: float,
                     spec: TeamSpec, obstacles: ObstacleSet,
                     team: list[str]) -> tuple[list[str], list[str]]:
    """Who collided in the step from ``p0`` under ``commands``, and how: ``(names, details)``.

    Recomputed with the core's swept checks along the commanded motion (the core's clip and
    frame change; action noise is not replayed). When they find none, every robot is named and
    the detail reads "contact during the step".
    """
    r = spec.radius
    v = body_to_world(clip_action(commands, spec.v_max), headings)
    p1 = p0 + dt * v
    names: list[str] = []
    details: list[str] = []
    hit = swept_circle_hits_obstacles(p0, p1, r, obstacles)
    for i, name in enumerate(team):
        if hit[i]:
            names.append(name)
            details.append(f"{name} hit an obstacle or wall")
    for i in range(len(team)):
        for j in range(i + 1, len(team)):
            pair = [i, j]
            if bool(swept_robots_collide(p0[pair], p1[pair], r)):
                names += [team[i], team[j]]
                details.append(f"{team[i]} and {team[j]} touched")
    if not names:
        names = list(team)
        details.append("contact during the step")
    return names, details
