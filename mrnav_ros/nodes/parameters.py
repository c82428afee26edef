"""Node parameters shared by the ROS 2 nodes: typed declaration and the team's names and topics.

:func:`declare_parameters` declares a node's parameters with their defaults and checks each
value's kind; the others check parameter values without a ROS graph (they raise
:class:`~mrnav_ros.nodes.lifecycle.StartupError`, which the nodes' ``main()`` turns into exit
code 2 and a message).
"""

from __future__ import annotations

import math
from typing import Any

from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError
from mrnav_ros.resources import ResourceNotFound

__all__ = [
    "TEAM_PARAMETERS",
    "declare_parameters",
    "default_robot_name",
    "load_team_spec",
    "member_topics",
    "pose_topics",
    "positive",
    "team_names",
    "text_of_boolean",
]

TEAM_PARAMETERS: dict[str, Any] = {
    "team": ["robot1", "robot2", "robot3"],
    "team_config": "",
    "pose_topic_format": "/vrpn_mocap/{name}/pose",
    "goal_topic": "/team/goal",
}
"""Parameters (and defaults) of every node that follows the team's mocap poses and goal."""


def declare_parameters(node: Any, defaults: dict[str, Any],
                       text_numbers: tuple[str, ...] = ()) -> dict[str, Any]:
    """Declare ``defaults`` on ``node`` and return the values, coerced to the defaults' types.

    Declared with dynamic typing so that ``-p rate:=4`` (an integer) sets a float parameter;
    a value of the wrong kind (a string for a number, ...) raises :class:`StartupError`.
    String parameters named in ``text_numbers`` also take a number (``-p safety_filter:=0.05``
    arrives as a double) and get its text. Every string parameter takes a boolean as ``"on"``
    or ``"off"``: ROS reads a bare ``on``, ``off``, ``yes``, ``no``, ``true`` or ``false`` on
    the command line or in a parameters file as YAML does, as a boolean, so
    ``-p stall_escape:=off`` arrives as ``False`` (see :func:`text_of_boolean`).
    """
    from rcl_interfaces.msg import ParameterDescriptor

    out: dict[str, Any] = {}
    for name, default in defaults.items():
        value = node.declare_parameter(
            name, default, ParameterDescriptor(dynamic_typing=True)).value
        kind = type(default)
        ok = True
        if kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif kind is bool:
            ok = isinstance(value, bool)
        elif kind is str:
            value = text_of_boolean(value)
            if name in text_numbers and isinstance(value, (int, float)) \
                    and not isinstance(value, bool):
                value = repr(value)
            ok = isinstance(value, str)
        elif kind is list:
            ok = isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
            value = list(value) if ok else value
        if not ok:
            raise StartupError(f"parameter {name} must be a {kind.__name__} like {default!r}, "
                               f"got {value!r}")
        out[name] = value
    return out


def text_of_boolean(value: Any) -> Any:
    """A boolean as the text of the on/off choices (``"on"``, ``"off"``); other values as given.

    The string parameters whose documented values include ``on`` and ``off``
    (``stall_escape``, ``safety_filter``) get what the user typed back. YAML also reads
    ``yes``/``true`` as True and ``no``/``false`` as False; those come back as ``"on"`` and
    ``"off"`` too, the one spelling the choices are documented with.
    """
    if isinstance(value, bool):
        return "on" if value else "off"
    return value


def positive(p: dict[str, Any], name: str) -> float:
    """Parameter ``name`` of ``p`` as a finite positive float (else StartupError)."""
    value = float(p[name])
    if not (math.isfinite(value) and value > 0):
        raise StartupError(f"parameter {name} must be positive, got {p[name]!r}")
    return value


def load_team_spec(team_config: str) -> TeamSpec:
    """The team spec of the ``team_config`` parameter (empty: ``config/team.yaml``)."""
    try:
        return TeamSpec.load(team_config or None)
    except (ConfigError, ResourceNotFound) as exc:
        raise StartupError(f"team spec: {exc}") from None


def team_names(team: Any, spec: TeamSpec) -> list[str]:
    """The ``team`` parameter as a list of ``spec.n_robots`` distinct names (else StartupError)."""
    names = list(team)
    if len(names) != spec.n_robots or len(set(names)) != len(names):
        raise StartupError(f"parameter team must list {spec.n_robots} distinct robot "
                           f"names (team spec n_robots), got {names}")
    return names


def member_topics(fmt: str, team: list[str], parameter: str,
                  example: str) -> dict[str, str]:
    """Each member's topic from a ``*_topic_format`` parameter (must contain ``{name}``).

    A format without ``{name}`` would put every robot on one topic, one with other braces
    cannot be filled: both refuse to start, naming ``parameter`` and an ``example``.
    """
    topics = {}
    for name in team:
        try:
            topic = fmt.format(name=name)
        except (KeyError, IndexError, ValueError):
            topic = fmt
        if topic == fmt:
            raise StartupError(f"{parameter} {fmt!r} must contain {{name}} and nothing else "
                               f"in braces, e.g. {example}")
        topics[name] = topic
    return topics


def pose_topics(fmt: str, team: list[str]) -> dict[str, str]:
    """Each member's mocap topic from ``pose_topic_format`` (see :func:`member_topics`)."""
    return member_topics(fmt, team, "pose_topic_format", "/vrpn_mocap/{name}/pose")


def default_robot_name(namespace: str) -> str:
    """The robot's name from its namespace (``/robot1`` -> ``robot1``); ``robot1`` at root."""
    last = namespace.rstrip("/").rsplit("/", 1)[-1]
    return last or "robot1"
