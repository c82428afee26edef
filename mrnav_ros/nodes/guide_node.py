"""The guide-point node: a planner that knows the map turns the team goal into guide points.

The paper's policy cannot see a dead end coming; its authors rely on "guide points from higher
level path planning" (Sec. V). This node is that planner for a team whose map is known (the
obstacles of a scenario file). Run it beside the policy nodes and point those at its output::

    python -m mrnav_ros.nodes.guide_node --ros-args --params-file config/guide_node.yaml \
        -p map:=groove
    # every policy node: -p goal_topic:=/team/guide

It subscribes to the team goal (``goal_topic``, ``geometry_msgs/PointStamped``, latched QoS, as
the policy nodes do) and to every team member's mocap pose. Every ``1 / rate`` seconds, while
every pose and the goal are fresh, it publishes on ``guide_topic`` the point
:meth:`mrnav_ros.core.guide.GuideField.guide_point` gives for the team centroid: ``lookahead``
metres down the grid path to the goal, or the goal itself within that distance (the one
definition the evaluator's ``--guide-points`` uses too). When a pose or the goal goes stale
or is unusable it publishes nothing, so each policy node's goal watchdog stops its robot. The
field is rebuilt when the goal moves (about 50 ms). The map's own goal and starts are unused.

The map is a scenario file (``map``) or, with ``map_topic`` set (e.g. ``/map``), a
nav_msgs/OccupancyGrid from map_server or slam_toolbox (transient-local): cells at or above
``map_occupied_threshold`` (percent) are obstacles, unknown cells count as ``map_unknown``
(``occupied``, the default, or ``free``), and the map is inflated by R + ``margin``
(:mod:`mrnav_ros.core.occupancy`). It must be in ``world_frame``. Until a map arrives no guide
point is published. A goal in another frame than ``world_frame`` is refused.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node

from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.occupancy import UNKNOWN_CHOICES, OccupancyMap, free_from_map
from mrnav_ros.core.scenarios import Scenario, ScenarioError, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.parameters import (
    TEAM_PARAMETERS,
    declare_parameters,
    pose_topics,
    team_names,
)
from mrnav_ros.nodes.qos import GOAL_QOS, LATCHED_QOS, SENSOR_QOS, subscribe_goal
from mrnav_ros.nodes.watchdog import InputWatchdog, Throttle, goal_point, take_pose
from mrnav_ros.resources import ResourceNotFound

__all__ = ["GuideNode", "main"]

NODE_NAME = "mrnav_guide"


class GuideNode(Node):
    """The guide-point node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, load the map, subscribe to goal and poses, start the timer."""
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        defaults: dict[str, Any] = {
            "map": "narrow_passageway",
            "map_topic": "",
            "map_unknown": "occupied",
            "map_occupied_threshold": 65,
            **TEAM_PARAMETERS,
            "guide_topic": "/team/guide",
            "world_frame": "world",
            "rate": 5.0,
            "input_timeout": 0.5,
            "goal_timeout": 0.0,
            "lookahead": GuideConfig.lookahead,
            "margin": GuideConfig.margin,
            "resolution": GuideConfig.resolution,
            "line_of_sight": GuideConfig.line_of_sight,
            "warn_period": 2.0,
        }
        try:
            p = declare_parameters(self, defaults)
            self.spec = TeamSpec.load(p["team_config"] or None)
            self.map_topic = str(p["map_topic"])
            self.map = None if self.map_topic else load_scenario(p["map"], self.spec)
            if p["map_unknown"] not in UNKNOWN_CHOICES:
                raise StartupError(f"map_unknown must be one of {UNKNOWN_CHOICES}, got "
                                   f"{p['map_unknown']!r}")
            self.map_unknown = p["map_unknown"]
            self.map_threshold = int(p["map_occupied_threshold"])
            if not 0 < self.map_threshold <= 100:
                raise StartupError(f"map_occupied_threshold must be in 1..100, got "
                                   f"{self.map_threshold!r}")
            self.config = GuideConfig(lookahead=p["lookahead"], margin=p["margin"],
                                      resolution=p["resolution"],
                                      line_of_sight=p["line_of_sight"])
            rate, timeout = float(p["rate"]), float(p["input_timeout"])
            if not (math.isfinite(rate) and rate > 0 and math.isfinite(timeout)
                    and timeout > 0 and math.isfinite(p["goal_timeout"])):
                raise StartupError(f"rate and input_timeout must be positive and goal_timeout "
                                   f"finite, got {rate!r}, {timeout!r}, {p['goal_timeout']!r}")
            self.team = team_names(p["team"], self.spec)
            topics = pose_topics(p["pose_topic_format"], self.team)
        except (ConfigError, ResourceNotFound, ScenarioError, StartupError) as exc:
            self.destroy_node()
            raise StartupError(str(exc)) from None
        self.frame = p["world_frame"]
        timeouts = {"pose " + name: timeout for name in self.team}
        timeouts["goal"] = float(p["goal_timeout"])
        self.watchdog = InputWatchdog(timeouts)
        self._positions: dict[str, np.ndarray] = {}
        self._goal: np.ndarray | None = None
        self.field: GuideField | None = None
        self.map_free: np.ndarray | None = None
        """Free cells from the map topic (None: none received yet, or a scenario map)."""
        self.last_guide: np.ndarray | None = None
        self.published = 0
        self._warn = Throttle(float(p["warn_period"]))
        self.guide_pub = self.create_publisher(PointStamped, p["guide_topic"], GOAL_QOS)
        subscribe_goal(self, PointStamped, p["goal_topic"], self._on_goal)
        for name, topic in topics.items():
            self.create_subscription(PoseStamped, topic,
                                     lambda msg, name=name: self._on_pose(name, msg), SENSOR_QOS)
        if self.map_topic:
            self.create_subscription(OccupancyGrid, self.map_topic, self._on_map, LATCHED_QOS)
        self.create_timer(1.0 / rate, self.tick)
        source = (f"occupancy map on {self.map_topic} (unknown cells {self.map_unknown})"
                  if self.map_topic else
                  f"map {self.map.name} ({len(self.map.obstacles)} obstacles)")
        self.get_logger().info(
            f"guide points on {p['guide_topic']} from {p['goal_topic']}: {source}, lookahead "
            f"{self.config.lookahead:g} m, margin {self.config.margin:g} m, {rate:g} Hz")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, name: str, msg: PoseStamped) -> None:
        pose = take_pose(self.watchdog, "pose " + name, self._now(), msg)
        if pose is not None:
            self._positions[name] = np.array(pose[:2])

    def _on_map(self, msg: OccupancyGrid) -> None:
        """Take a map_server / slam_toolbox map (inflated by R + margin) as the free cells."""
        info = msg.info
        frame = str(msg.header.frame_id)
        if self.frame and frame.lstrip("/") != self.frame.lstrip("/"):
            self.get_logger().error(f"map on {self.map_topic} is in frame {frame!r}, the poses "
                                    f"in {self.frame!r}: map ignored (no frame transforms)")
            return
        q = info.origin.orientation
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        try:
            occ = OccupancyMap.from_message_fields(
                int(info.width), int(info.height), float(info.resolution),
                float(info.origin.position.x), float(info.origin.position.y), yaw,
                np.asarray(msg.data, dtype=np.int16), frame)
            self.map_free = free_from_map(occ, self.spec, self.config.resolution,
                                          self.config.margin, self.map_threshold,
                                          self.map_unknown)
        except ConfigError as exc:
            self.get_logger().error(f"map on {self.map_topic} refused: {exc}")
            return
        self.get_logger().info(f"map {info.width} x {info.height} at {info.resolution:g} m: "
                               f"{int(self.map_free.sum())} free guide cells")
        if self._goal is not None:
            self._build(self._goal)

    def _build(self, goal: np.ndarray) -> None:
        """(Re)build the guide field towards ``goal`` on the current map."""
        if self.map is not None:
            self.field = GuideField(dataclasses.replace(self.map, goal=goal), self.spec,
                                    self.config)
        elif self.map_free is not None:
            here = Scenario("map", (), np.repeat(goal[None], self.spec.n_robots, axis=0), goal)
            self.field = GuideField(here, self.spec, self.config, free=self.map_free)
        else:
            return
        self.get_logger().info(f"goal ({goal[0]:.2f}, {goal[1]:.2f}): guide field built")

    def _on_goal(self, msg: PointStamped) -> None:
        goal = goal_point(msg, self.frame)
        if isinstance(goal, str):
            self.watchdog.mark("goal", self._now(), False, goal)
            return
        if self._goal is None or not np.allclose(goal, self._goal, atol=1e-9):
            self._goal = goal
            self._build(goal)
        self.watchdog.mark("goal", self._now())

    def tick(self) -> None:
        """Publish the guide point for the current centroid, if every input is usable."""
        now = self._now()
        problems = self.watchdog.problems(now)
        if problems or self.field is None:
            if self._warn.ready(now) and (problems or self.map_topic):
                why = "; ".join(pr.describe() for pr in problems) if problems \
                    else f"no map received on {self.map_topic}"
                self.get_logger().warning("no guide point: " + why)
            return
        positions = np.stack([self._positions[name] for name in self.team])
        centroid = positions.mean(axis=0)
        if not self.field.reaches(centroid) and self._warn.ready(now):
            self.get_logger().warning("the team's cell does not connect to the goal on the map: "
                                      "guiding straight to the goal")
        guide = self.field.guide_point(centroid)
        msg = PointStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame
        msg.point.x, msg.point.y = float(guide[0]), float(guide[1])
        self.guide_pub.publish(msg)
        self.last_guide = guide
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Console entry point (``mrnav-guide-node``)."""
    return run_node(NODE_NAME, GuideNode, args)


if __name__ == "__main__":
    sys.exit(main())
