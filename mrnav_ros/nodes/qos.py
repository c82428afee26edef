"""The QoS profiles of every mrnav_ros topic, defined once (see docs: ros-interfaces notes).

- Sensor streams (scan, odom, mocap poses) are *subscribed* with sensor-data QoS (best effort,
  volatile, keep last 5): a best-effort subscriber matches both reliable publishers (Slamtec
  ``rplidar_ros`` publishes its scan reliable) and best-effort ones (``vrpn_mocap`` publishes
  poses best effort; a reliable subscriber would never connect to it).
- The team goal must reach late joiners: it is published reliable + transient-local, depth 1,
  and subscribed twice (:func:`subscribe_goal`): transient-local for latched publishers and
  volatile for those with rclpy's default QoS (RViz's "2D Goal Pose", a script).
- Commands (cmd_vel), status and simulation outputs use the ROS default (reliable, volatile,
  depth 10) unless stated here.
"""

from __future__ import annotations

from typing import Any

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

__all__ = [
    "COMMAND_QOS",
    "GOAL_QOS",
    "GOAL_VOLATILE_QOS",
    "LATCHED_QOS",
    "MOCAP_PUBLISHER_QOS",
    "SCAN_PUBLISHER_QOS",
    "SENSOR_QOS",
    "STATUS_QOS",
    "scan_publisher_qos",
    "subscribe_goal",
]

SENSOR_QOS: QoSProfile = qos_profile_sensor_data
"""Subscriptions to scan, odom and mocap poses: best effort, volatile, keep last 5."""

GOAL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""The team goal, publisher and subscriber: late joiners get the last goal."""

GOAL_VOLATILE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""The second goal subscription: it matches publishers with rclpy's default QoS (reliable,
volatile), RViz's "2D Goal Pose" among them, which a transient-local subscription does not."""


def subscribe_goal(node: Any, msg_type: Any, topic: str, callback: Any) -> list[Any]:
    """Subscribe ``callback`` to the goal on ``topic`` from latched and volatile publishers.

    Two subscriptions: :data:`GOAL_QOS` (transient-local, so a late joiner gets the last goal
    of a latched publisher) and :data:`GOAL_VOLATILE_QOS` (which a volatile publisher also
    matches). A latched publisher's goal then arrives twice, which a goal can bear.
    """
    return [node.create_subscription(msg_type, topic, callback, GOAL_QOS),
            node.create_subscription(msg_type, topic, callback, GOAL_VOLATILE_QOS)]

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Slowly changing state a late subscriber needs (markers, simulator status, episode result)."""

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""cmd_vel, both ends (the ROS default; what Nav2 and ros2_controllers use)."""

STATUS_QOS = COMMAND_QOS
"""The policy node's status (DiagnosticArray)."""

SCAN_PUBLISHER_QOS = COMMAND_QOS
"""The simulated RPLIDAR's scan publisher: reliable depth 10, as ``rplidar_ros`` publishes."""

MOCAP_PUBLISHER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
"""The simulated mocap pose publisher: best effort, as ``vrpn_mocap`` publishes by default."""


def scan_publisher_qos(reliability: str) -> QoSProfile:
    """Scan publisher QoS for ``reliability`` ``reliable`` (the driver's) or ``best_effort``."""
    if reliability == "reliable":
        return SCAN_PUBLISHER_QOS
    if reliability == "best_effort":
        return MOCAP_PUBLISHER_QOS
    raise ValueError(f"scan reliability must be 'reliable' or 'best_effort', got {reliability!r}")
