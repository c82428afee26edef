"""The sim node's ``/sim/markers``: the scene and the team as visualization_msgs markers."""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = ["scene_markers"]


def scene_markers(stamp: Any, frame: str, scenario: Scenario, spec: TeamSpec,
                  positions: np.ndarray, trails: list[list[tuple[float, float]]],
                  team: list[str], collided: list[str]) -> MarkerArray:
    """Obstacles, arena walls, goal zone, robots and their trajectories (frame ``frame``).

    ``trails`` holds each robot's past positions; robots named in ``collided`` are red.
    """
    out = MarkerArray()

    def marker(ns: str, mid: int, kind: int, rgba: tuple[float, ...]) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = frame
        m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        return m

    for k, poly in enumerate(scenario.obstacles):
        m = marker("obstacles", k, Marker.LINE_STRIP, (0.6, 0.6, 0.6, 1.0))
        m.scale.x = 0.05
        m.points = [Point(x=float(x), y=float(y)) for x, y in [*poly, poly[0]]]
        out.markers.append(m)
    if spec.arena_walls:
        a = float(spec.arena_size)
        m = marker("walls", 0, Marker.LINE_STRIP, (0.3, 0.3, 0.3, 1.0))
        m.scale.x = 0.05
        m.points = [Point(x=x, y=y) for x, y in [(0, 0), (a, 0), (a, a), (0, a), (0, 0)]]
        out.markers.append(m)
    g = marker("goal", 0, Marker.CYLINDER, (0.55, 0.0, 0.0, 0.8))
    g.pose.position.x, g.pose.position.y = (float(v) for v in scenario.goal)
    g.scale.x = g.scale.y = 2 * spec.goal_eps
    g.scale.z = 0.05
    out.markers.append(g)
    colors = [(0.94, 0.43, 0.67, 0.9), (0.55, 0.35, 0.17, 0.9), (0.23, 0.44, 0.85, 0.9)]
    for i in range(len(team)):
        rgba = colors[i % len(colors)]
        if collided and team[i] in collided:
            rgba = (1.0, 0.0, 0.0, 1.0)
        r = marker("robots", i, Marker.CYLINDER, rgba)
        r.pose.position.x, r.pose.position.y = (float(v) for v in positions[i])
        r.scale.x = r.scale.y = 2 * spec.radius
        r.scale.z = 0.2
        out.markers.append(r)
        t = marker("trajectories", i, Marker.LINE_STRIP, rgba)
        t.scale.x = 0.03
        t.points = [Point(x=x, y=y) for x, y in trails[i]]
        if len(t.points) >= 2:
            out.markers.append(t)
    return out
