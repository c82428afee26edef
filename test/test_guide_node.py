"""The guide-point node in-process: sim time from a harness, guide points checked against core."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterator

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_testing import TEAM, WorldHarness, private_context, spin_until

from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.scenarios import load_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.guide_node import GuideNode
from mrnav_ros.nodes.lifecycle import StartupError

SPEC = TeamSpec.load()
GROOVE = load_scenario("groove", SPEC)


@pytest.fixture
def ctx() -> Iterator[Any]:
    with private_context() as context:
        yield context


def make_node(ctx: Any, **extra: Any) -> GuideNode:
    values = {"use_sim_time": True, "map": "groove", **extra}
    return GuideNode(context=ctx, parameter_overrides=[Parameter(k, value=v)
                                                       for k, v in values.items()])


class GuideRig:
    def __init__(self, ctx: Any, **extra: Any) -> None:
        from geometry_msgs.msg import PointStamped

        from mrnav_ros.nodes.qos import GOAL_QOS

        self.harness = WorldHarness(ctx)
        self.harness.streams = {"clock", "goal", *(f"pose {n}" for n in TEAM)}
        self.harness.positions = dict(zip(TEAM, map(tuple, GROOVE.starts), strict=True))
        self.harness.goal = tuple(GROOVE.goal)
        self.node = make_node(ctx, **extra)
        self.received: list[Any] = []
        self.harness.node.create_subscription(PointStamped, "/team/guide", self.received.append,
                                              GOAL_QOS)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.harness.node)
        assert spin_until(self.executor, lambda: self.node.guide_pub.get_subscription_count() >= 1
                          and all(self.harness.pubs[s].get_subscription_count() >= 1
                                  for s in self.harness.streams)), "never matched"

    def step(self, dt: float = 0.1, streams: set[str] | None = None) -> None:
        h = self.harness
        h.t = round(h.t + dt, 9)
        h.publish({"clock"})
        assert spin_until(self.executor, lambda: self.node._now() >= h.t - 1e-9), "clock lost"
        sent = (h.streams if streams is None else streams) - {"clock"}
        h.publish(sent)
        watched = [name for name in sent if name in self.node.watchdog.names]

        def received() -> bool:
            ages = [self.node.watchdog.age(name, h.t) for name in watched]
            return all(age is not None and age <= 1e-9 for age in ages)

        assert spin_until(self.executor, received), "message lost"
        for _ in range(2):
            self.executor.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.harness.destroy()


def test_publishes_the_core_guide_point_and_stops_when_inputs_go_stale(ctx: Any) -> None:
    rig = GuideRig(ctx)
    try:
        rig.step()
        rig.node.tick()
        want = GuideField(GROOVE, SPEC).guide_point(GROOVE.starts.mean(axis=0))
        np.testing.assert_allclose(rig.node.last_guide, want, atol=1e-12)
        assert spin_until(rig.executor, lambda: len(rig.received) >= 1)
        msg = rig.received[-1]
        assert (msg.point.x, msg.point.y) == pytest.approx(tuple(want))
        assert msg.header.frame_id == "world"
        assert want[1] > 5.5  # round the groove, not into it (the goal is at y = 5)
        # The team moves: the guide point follows the centroid.
        moved = GROOVE.starts + np.array([3.0, 1.9])
        rig.harness.positions = dict(zip(TEAM, map(tuple, moved), strict=True))
        rig.step()
        rig.node.tick()
        np.testing.assert_allclose(rig.node.last_guide,
                                   GuideField(GROOVE, SPEC).guide_point(moved.mean(axis=0)))
        # robot2's mocap stops: after input_timeout (0.5 s) nothing more is published.
        count = rig.node.published
        rig.step(0.6, streams={"goal", "pose robot1", "pose robot3"})
        rig.node.tick()
        assert rig.node.published == count
        # It comes back: guide points again.
        rig.step()
        rig.node.tick()
        assert rig.node.published == count + 1
    finally:
        rig.close()


def test_new_goal_rebuilds_the_field_and_nan_goal_is_refused(ctx: Any) -> None:
    rig = GuideRig(ctx, lookahead=1.0)
    try:
        rig.step()
        first = rig.node.field
        rig.harness.goal = (8.5, 8.5)
        rig.step()
        assert rig.node.field is not first
        rig.node.tick()
        moved = dataclasses.replace(GROOVE, goal=np.array([8.5, 8.5]))
        want = GuideField(moved, SPEC, GuideConfig(lookahead=1.0)).guide_point(
            GROOVE.starts.mean(axis=0))
        np.testing.assert_allclose(rig.node.last_guide, want)
        count = rig.node.published
        rig.harness.goal = (math.nan, 1.0)
        rig.step()
        rig.node.tick()
        assert rig.node.published == count  # the goal is unusable: silence
        assert rig.node.field is not None and np.array_equal(rig.node._goal, [8.5, 8.5])
    finally:
        rig.close()


@pytest.mark.parametrize(("name", "value", "match"), [
    ("map", "no_such_scene", "no_such_scene"),
    ("lookahead", 0.0, "lookahead"),
    ("rate", 0.0, "rate"),
    ("team", ["a", "b"], "team"),
    ("pose_topic_format", "/{oops}/pose", "oops"),
    ("pose_topic_format", "/mocap/pose", "must contain"),
    ("margin", "wide", "margin"),
    ("line_of_sight", "yes", "line_of_sight"),
])
def test_bad_parameters_refuse_to_start(ctx: Any, name: str, value: Any, match: str) -> None:
    with pytest.raises(StartupError, match=match):
        make_node(ctx, **{name: value})


def _grid_msg(occ: Any, frame: str = "world") -> Any:
    from nav_msgs.msg import OccupancyGrid

    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.resolution = float(occ.resolution)
    msg.info.height, msg.info.width = (int(n) for n in occ.data.shape)
    msg.info.origin.orientation.w = 1.0
    msg.data = occ.data.reshape(-1).tolist()
    return msg


@pytest.mark.parametrize("frame", ["world", "map"])
def test_guide_points_from_an_occupancy_grid_on_a_topic(ctx: Any, frame: str) -> None:
    # A lab's map from map_server: nav_msgs/OccupancyGrid on /map, transient-local. Here it is
    # rendered from the groove scenario, and the guide points must match the file's within a
    # cell; a map in another frame is refused (no guide points at all).
    from mrnav_ros.core.occupancy import map_from_scenario
    from mrnav_ros.nodes.qos import LATCHED_QOS

    rig = GuideRig(ctx, map_topic="/map")
    try:
        from nav_msgs.msg import OccupancyGrid

        pub = rig.harness.node.create_publisher(OccupancyGrid, "/map", LATCHED_QOS)
        pub.publish(_grid_msg(map_from_scenario(GROOVE, SPEC, 0.05), frame))
        arrived = spin_until(rig.executor, lambda: rig.node.map_free is not None)
        assert arrived == (frame == "world")
        rig.step()
        rig.node.tick()
        if frame != "world":
            assert rig.node.map_free is None and rig.node.published == 0
            return
        want = GuideField(GROOVE, SPEC).guide_point(GROOVE.starts.mean(axis=0))
        assert rig.node.last_guide is not None
        assert np.linalg.norm(rig.node.last_guide - want) <= 0.1 * math.sqrt(2) + 1e-9
    finally:
        rig.close()


def test_no_guide_point_before_the_map_arrives(ctx: Any) -> None:
    rig = GuideRig(ctx, map_topic="/map")
    try:
        for _ in range(3):
            rig.step()
            rig.node.tick()
        assert rig.node.field is None and rig.node.published == 0
    finally:
        rig.close()
