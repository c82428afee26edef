"""Smoke tests of the ROS 2 Jazzy stack the nodes run on (rclpy, Fast DDS, the message packages).

Written the way rclpy's own tests are (no launch_testing): a per-test Context, nodes built
in-process, one SingleThreadedExecutor and bounded ``spin_once`` loops.
"""

from __future__ import annotations

import math
import os
from typing import Callable

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

N_RANGES = 720
MAX_SPINS = 400  # spin_once calls of <= 0.05 s each: a bound, not a timing assertion


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
               between: Callable[[], None] | None = None) -> bool:
    """Spin ``executor`` until ``done()`` or MAX_SPINS iterations; ``between`` runs each turn."""
    for _ in range(MAX_SPINS):
        if done():
            return True
        if between is not None:
            between()
        executor.spin_once(timeout_sec=0.05)
    return done()


def rplidar_like_scan(node: Node) -> tuple[LaserScan, np.ndarray]:
    """A LaserScan shaped like an RPLIDAR A2 at 4 kHz (720 beams), with no-return (inf) bins."""
    rng = np.random.default_rng(7)
    ranges = rng.uniform(0.15, 12.0, N_RANGES).astype(np.float32)
    ranges[::7] = np.inf  # REP-117: +inf = no return
    ranges[3] = -np.inf  # too close
    ranges[5] = np.nan  # invalid
    msg = LaserScan()
    msg.header.frame_id = "laser"
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.angle_min = -math.pi
    msg.angle_max = math.pi
    msg.angle_increment = 2.0 * math.pi / (N_RANGES - 1)
    msg.scan_time = 0.1
    msg.time_increment = 0.1 / N_RANGES
    msg.range_min = 0.15
    msg.range_max = 12.0
    msg.ranges = ranges.tolist()
    msg.intensities = [47.0] * N_RANGES
    return msg, ranges


def test_ros_environment_is_isolated() -> None:
    # conftest (or scripts/test.sh) must have set these before rclpy was imported.
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 100
    assert os.path.isdir(os.environ["ROS_LOG_DIR"])


def test_laserscan_round_trip_in_one_executor(ros_context: object) -> None:
    """A driver-QoS publisher and a sensor-data-QoS subscriber exchange a 720-beam scan."""
    talker = Node("smoke_lidar", context=ros_context)
    listener = Node("smoke_policy", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        # rplidar_ros publishes reliable/volatile depth 10; consumers use sensor-data QoS.
        pub = talker.create_publisher(
            LaserScan, "scan", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        received: list[LaserScan] = []
        listener.create_subscription(LaserScan, "scan", received.append,
                                     qos_profile_sensor_data)
        executor.add_node(talker)
        executor.add_node(listener)

        assert spin_until(executor, lambda: pub.get_subscription_count() >= 1), \
            "subscriber never matched the publisher"
        sent, ranges = rplidar_like_scan(talker)
        # Volatile durability: resend until one arrives (a message sent before matching is lost).
        assert spin_until(executor, lambda: bool(received), lambda: pub.publish(sent)), \
            "no LaserScan arrived"

        got = received[0]
        assert got.header.frame_id == "laser"
        assert got.header.stamp == sent.header.stamp
        assert len(got.ranges) == N_RANGES and len(got.intensities) == N_RANGES
        got_ranges = np.asarray(got.ranges, dtype=np.float32)
        np.testing.assert_array_equal(np.isposinf(got_ranges), np.isposinf(ranges))
        np.testing.assert_array_equal(np.isneginf(got_ranges), np.isneginf(ranges))
        np.testing.assert_array_equal(np.isnan(got_ranges), np.isnan(ranges))
        finite = np.isfinite(ranges)
        assert finite.sum() == N_RANGES - len(range(0, N_RANGES, 7)) - 2
        np.testing.assert_array_equal(got_ranges[finite], ranges[finite])
        assert got.angle_min == pytest.approx(-math.pi)
        assert got.angle_increment == pytest.approx(2.0 * math.pi / (N_RANGES - 1))
        assert (got.range_min, got.range_max) == pytest.approx((0.15, 12.0))
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()


def test_namespace_remap_and_graph_introspection(ros_context: object) -> None:
    """`-r __ns:=/robot1` puts relative topics under the namespace; the graph reports them."""
    node = Node("policy", context=ros_context, cli_args=["--ros-args", "-r", "__ns:=/robot1"])
    try:
        node.create_publisher(LaserScan, "scan", 10)
        assert node.get_namespace() == "/robot1"
        topics = dict(node.get_topic_names_and_types())
        assert topics.get("/robot1/scan") == ["sensor_msgs/msg/LaserScan"]
        assert len(node.get_publishers_info_by_topic("/robot1/scan")) == 1
    finally:
        node.destroy_node()


def test_parameter_overrides_and_use_sim_time(ros_context: object) -> None:
    node = Node("params", context=ros_context,
                parameter_overrides=[Parameter("v_max", Parameter.Type.DOUBLE, 0.5)])
    try:
        assert node.declare_parameter("v_max", 0.7).value == 0.5
        assert node.declare_parameter("n_beams", 30).value == 30
        assert node.get_parameter("use_sim_time").value is False
    finally:
        node.destroy_node()


def test_message_packages_and_ament_index() -> None:
    """Every message package the nodes use imports, and the ament index finds it."""
    from ament_index_python.packages import get_package_share_directory
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32MultiArray
    from visualization_msgs.msg import MarkerArray

    for cls in (DiagnosticArray, PoseStamped, Twist, TwistStamped, Odometry, Clock,
                Float32MultiArray, MarkerArray, LaserScan):
        assert cls() is not None
    for pkg in ("sensor_msgs", "geometry_msgs", "nav_msgs", "std_msgs", "visualization_msgs",
                "diagnostic_msgs", "rosgraph_msgs"):
        share = get_package_share_directory(pkg)
        assert os.path.isfile(os.path.join(share, "package.xml")), share


def test_context_shutdown_is_clean() -> None:
    """A private context shuts down, and a second try_shutdown is a no-op."""
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    assert context.ok()
    node = Node("short_lived", context=context)
    node.destroy_node()
    rclpy.shutdown(context=context)
    assert not context.ok()
    assert rclpy.try_shutdown(context=context) is None  # idempotent
