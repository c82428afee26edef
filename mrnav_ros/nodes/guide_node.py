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
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped, PoseStamped
from rclpy.node import Node

from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.scenarios import ScenarioError, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.policy_node import (
    TEAM_PARAMETERS,
    declare_parameters,
    pose_topics,
    team_names,
)
from mrnav_ros.nodes.qos import GOAL_QOS, SENSOR_QOS, subscribe_goal
from mrnav_ros.nodes.watchdog import InputWatchdog, Throttle, take_pose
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
            self.map = load_scenario(p["map"], self.spec)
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
        self.last_guide: np.ndarray | None = None
        self.published = 0
        self._warn = Throttle(float(p["warn_period"]))
        self.guide_pub = self.create_publisher(PointStamped, p["guide_topic"], GOAL_QOS)
        subscribe_goal(self, PointStamped, p["goal_topic"], self._on_goal)
        for name, topic in topics.items():
            self.create_subscription(PoseStamped, topic,
                                     lambda msg, name=name: self._on_pose(name, msg), SENSOR_QOS)
        self.create_timer(1.0 / rate, self.tick)
        self.get_logger().info(
            f"guide points on {p['guide_topic']} from {p['goal_topic']}: map {self.map.name} "
            f"({len(self.map.obstacles)} obstacles), lookahead {self.config.lookahead:g} m, "
            f"margin {self.config.margin:g} m, {rate:g} Hz")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, name: str, msg: PoseStamped) -> None:
        pose = take_pose(self.watchdog, "pose " + name, self._now(), msg)
        if pose is not None:
            self._positions[name] = np.array(pose[:2])

    def _on_goal(self, msg: PointStamped) -> None:
        goal = np.array([msg.point.x, msg.point.y], dtype=np.float64)
        ok = bool(np.isfinite(goal).all())
        if ok and (self._goal is None or not np.allclose(goal, self._goal, atol=1e-9)):
            self._goal = goal
            self.field = GuideField(dataclasses.replace(self.map, goal=goal), self.spec,
                                    self.config)
            self.get_logger().info(f"goal ({goal[0]:.2f}, {goal[1]:.2f}): guide field built")
        self.watchdog.mark("goal", self._now(), ok, "" if ok else "contains NaN or inf")

    def tick(self) -> None:
        """Publish the guide point for the current centroid, if every input is usable."""
        now = self._now()
        problems = self.watchdog.problems(now)
        if problems or self.field is None:
            if problems and self._warn.ready(now):
                self.get_logger().warning("no guide point: " + "; ".join(
                    pr.describe() for pr in problems))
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
