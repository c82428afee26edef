"""Every documented parameter value works as a user types it on the command line.

ROS parses ``-p name:=value`` as YAML: a bare ``off``, ``on``, ``yes``, ``true`` arrives as a
boolean, a bare ``0.05`` as a double. Each value documented in a node's config/*.yaml is given
here as ``--ros-args -p`` arguments of the context, exactly as ``bash scripts/robot.sh 1 -p
stall_escape:=off`` gives them, and the node must start with what the user meant.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

import pytest
from ros_testing import domain_lease

from mrnav_ros.nodes.parameters import text_of_boolean


@contextlib.contextmanager
def cli_context(*assignments: str) -> Iterator[Any]:
    import rclpy
    from rclpy.context import Context

    args = ["--ros-args"] + [a for item in assignments for a in ("-p", item)]
    with domain_lease() as domain:
        context = Context()
        rclpy.init(args=args, context=context, domain_id=domain)
        try:
            yield context
        finally:
            rclpy.try_shutdown(context=context)


def test_booleans_come_back_as_the_on_off_text() -> None:
    assert text_of_boolean(False) == "off" and text_of_boolean(True) == "on"
    assert text_of_boolean("model") == "model" and text_of_boolean(0.05) == 0.05


@pytest.mark.parametrize("typed, safety, escape", [
    (["safety_filter:=off"], "off", None),
    (["safety_filter:=model"], None, None),
    (["safety_filter:=0.05"], "margin 0.05 m", None),
    (["stall_escape:=off"], None, "off"),
    (["stall_escape:=on"], None, "on"),
    (["stall_escape:=model"], None, None),
    (["safety_filter:=off", "stall_escape:=on"], "off", "on"),
    (["safety_filter_age:=off"], None, None),
    (["safety_filter_age:=on"], None, None),
    (["command_gain:=off"], None, None),
    (["command_gain:=model"], None, None),
])
def test_policy_node_takes_its_documented_values(typed: list[str], safety: str | None,
                                                 escape: str | None) -> None:
    from mrnav_ros.nodes.policy_node import PolicyNode

    with cli_context(*typed) as ctx:
        node = PolicyNode(context=ctx, namespace="/robot1")
        try:
            if safety == "off":
                assert node.safety_name == "off"
            elif safety is not None:
                assert "0.05" in node.safety_name
            if escape == "off":
                assert node.escape is None
            elif escape == "on":
                assert node.escape is not None
            assert node.safety_age == ("safety_filter_age:=off" not in typed)
            assert node.policy.gain == 1.0  # a team of three runs the shipped model at 1
        finally:
            node.destroy_node()


def test_policy_node_still_refuses_a_value_it_does_not_know() -> None:
    from mrnav_ros.nodes.lifecycle import StartupError
    from mrnav_ros.nodes.policy_node import PolicyNode

    with cli_context("stall_escape:=sometimes") as ctx:
        with pytest.raises(StartupError, match="stall_escape"):
            PolicyNode(context=ctx, namespace="/robot1")


@pytest.mark.parametrize("typed, check", [
    (["map_source:=map"], lambda n: not n.sensing and n.map is not None),
    (["map_source:=scans"], lambda n: n.sensing and n.mapper is not None),
    (["map_source:=scans", "map_topic:=/map"], lambda n: n.sensing and n.mapper is None),
    (["map_unknown:=free", "map_topic:=/map"], lambda n: n.map_unknown == "free"),
    (["map_unknown:=occupied"], lambda n: n.map_unknown == "occupied"),
    (["map_source:=scans", "sensed_unknown:=occupied"],
     lambda n: n.mapper_config.unknown == "occupied"),
    (["line_of_sight:=false"], lambda n: n.config.line_of_sight is False),
    (["line_of_sight:=off"], lambda n: n.config.line_of_sight is False),
    (["map:=groove", "rate:=4"], lambda n: n.map.name == "groove"),
    (["team:=[a, b, c]"], lambda n: n.team == ["a", "b", "c"]),
    (["tick_sync:=true", "rate:=2.0"], lambda n: n.tick_sync and n.sync_period == 0.5),
    (["tick_sync:=on"], lambda n: n.tick_sync),
    (["tick_sync:=false"], lambda n: not n.tick_sync),
])
def test_guide_node_takes_its_documented_values(typed: list[str], check: Any) -> None:
    from mrnav_ros.nodes.guide_node import GuideNode

    with cli_context(*typed) as ctx:
        node = GuideNode(context=ctx)
        try:
            assert check(node)
        finally:
            node.destroy_node()


@pytest.mark.parametrize("typed, match", [
    (["map_source:=slam"], "map_source"),
    (["map_source:=off"], "map_source must be one of"),
    (["sensed_unknown:=maybe", "map_source:=scans"], "unknown"),
    (["scan_topic_format:=/scan", "map_source:=scans"], "scan_topic_format"),
])
def test_guide_node_refuses_bad_values_naming_them(typed: list[str], match: str) -> None:
    from mrnav_ros.nodes.guide_node import GuideNode
    from mrnav_ros.nodes.lifecycle import StartupError

    with cli_context(*typed) as ctx:
        with pytest.raises(StartupError, match=match):
            GuideNode(context=ctx)
