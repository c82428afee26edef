"""The nodes' ROS-free helpers without a ROS graph: parameters, the policy tick, fake robots.

Oracles: hand-worked frames and collisions, and the core functions the helpers wrap.
"""

import math

import numpy as np
import pytest

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.observation import clip_action
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.fake_robots import (
    check_sim_parameters,
    collision_report,
    noisy_ranges,
    odometry,
)
from mrnav_ros.nodes.lifecycle import StartupError
from mrnav_ros.nodes.parameters import (
    default_robot_name,
    member_topics,
    pose_topics,
    positive,
    team_names,
)
from mrnav_ros.nodes.policy_tick import policy_command, status_values
from mrnav_ros.nodes.watchdog import Decision, LatencyWindow, PolicyState

SPEC = TeamSpec()
TEAM = ["robot1", "robot2", "robot3"]


def test_team_names_and_topics() -> None:
    assert team_names(TEAM, SPEC) == TEAM
    for bad in (TEAM[:2], ["a", "a", "b"]):
        with pytest.raises(StartupError, match="distinct"):
            team_names(bad, SPEC)
    assert pose_topics("/vrpn_mocap/{name}/pose", TEAM)["robot2"] == "/vrpn_mocap/robot2/pose"
    for fmt in ("/odom", "/{name}/{other}"):
        with pytest.raises(StartupError, match="odom_topic_format"):
            member_topics(fmt, TEAM, "odom_topic_format", "/{name}/odom")
    assert positive({"rate": 4}, "rate") == 4.0
    for value in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(StartupError, match="rate"):
            positive({"rate": value}, "rate")
    assert default_robot_name("/lab/robot2/") == "robot2" and default_robot_name("/") == "robot1"


class EchoPolicy:
    """Returns a fixed action; records the observation it saw."""

    def __init__(self, action) -> None:
        self.action = np.asarray(action, dtype=np.float32)
        self.obs = None

    def act(self, obs, age=0.0, moving=None):
        self.obs, self.age, self.moving = obs, age, moving
        return self.action


def scan_args(ranges):
    n = len(ranges)
    return (np.asarray(ranges, np.float32), -math.pi, 2 * math.pi / n, 0.15, 12.0)


def test_policy_command_observes_and_clips() -> None:
    policy = EchoPolicy([3.0, 4.0])
    ranges = np.full(720, 20.0)  # beyond range_max: no return, every beam reads lidar_range
    mates = np.array([[4.0, 3.0], [3.0, 4.5]])
    out = policy_command(policy, SPEC, *scan_args(ranges), 0.0, 1.0, (3.0, 3.0, 0.5), mates,
                         np.array([0.1, 0.0]), np.array([8.0, 8.0]), 0.5)
    assert out.problem is None and out.inference is not None and out.inference >= 0
    np.testing.assert_allclose(out.action, clip_action(np.array([3.0, 4.0]), 0.5))
    np.testing.assert_allclose(out.beams, SPEC.lidar_range)
    obs = policy.obs
    np.testing.assert_allclose(obs[:2], [0.1, 0.0], atol=1e-6)  # o_v is body frame
    assert obs.shape == (SPEC.obs_dim,)
    assert policy.age == 0.0 and policy.moving is None  # fresh unless told
    policy_command(policy, SPEC, *scan_args(ranges), 0.0, 1.0, (3.0, 3.0, 0.5), mates,
                   np.array([0.1, 0.0]), np.array([8.0, 8.0]), 0.5, age=0.2,
                   moving=np.array([0.3, 0.0]))
    assert policy.age == 0.2 and policy.moving.tolist() == [0.3, 0.0]  # for the filter


def test_policy_command_problems() -> None:
    policy = EchoPolicy([0.1, 0.0])
    args = (0.0, 1.0, (3.0, 3.0, 0.0), np.array([[4.0, 3.0], [3.0, 4.0]]), np.zeros(2))
    out = policy_command(policy, SPEC, *scan_args(np.full(720, np.nan)), *args,
                         np.array([8.0, 8.0]), 0.5)
    assert out.action is None and out.problem.name == "scan" and out.inference is None
    out = policy_command(EchoPolicy([np.nan, 0.0]), SPEC, *scan_args(np.full(720, 5.0)), *args,
                         np.array([8.0, 8.0]), 0.5)
    assert out.action is None and out.problem.name == "policy" and out.inference is not None
    values = status_values(Decision(PolicyState.WAITING), (0.0, 0.0), 3, LatencyWindow(),
                           LatencyWindow(), (0.01, 0.02), "m.onnx", "off")
    assert values["state"] == PolicyState.WAITING.value and values["scan_age_ms"] == "10.0"


def test_odometry_in_the_start_frame() -> None:
    # Start at (1, 1) facing +y; now at (1, 3) facing -x, moving along world +y.
    xy, yaw, twist = odometry(np.array([1.0, 3.0]), math.pi, np.array([1.0, 1.0]), math.pi / 2,
                              np.array([0.0, 0.5]))
    np.testing.assert_allclose(xy, [2.0, 0.0], atol=1e-12)  # 2 m ahead of the start pose
    assert yaw == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(twist, [0.0, -0.5], atol=1e-12)  # world +y is body -y


def test_collision_report_names_the_robots() -> None:
    box = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    obstacles = ObstacleSet.from_polygons([box], SPEC)
    p0 = np.array([[3.4, 5.0], [1.0, 1.0], [2.05, 1.0]])
    commands = np.array([[0.5, 0.0], [0.5, 0.0], [-0.5, 0.0]])  # headings 0: body = world
    names, details = collision_report(p0, commands, np.zeros(3), 0.5, SPEC, obstacles, TEAM)
    assert names == ["robot1", "robot2", "robot3"]
    assert details == ["robot1 hit an obstacle or wall", "robot2 and robot3 touched"]
    names, details = collision_report(p0, np.zeros((3, 2)), np.zeros(3), 0.5, SPEC,
                                      obstacles, TEAM)
    assert names == TEAM and details == ["contact during the step"]


def test_noisy_ranges_and_parameter_checks() -> None:
    ranges = np.array([1.0, np.inf, 11.99, 0.16])
    out = noisy_ranges(ranges.copy(), 0.5, 0.15, 12.0, np.random.default_rng(0))
    assert np.isinf(out[1]) and np.all((out[[0, 2, 3]] >= 0.15) & (out[[0, 2, 3]] <= 12.0))
    good = {"real_time_factor": 1.0, "physics_dt": 0.05, "cmd_timeout": 1.0,
            "control_period": 0.5, "lockstep_timeout": 5.0, "scan_count": 720,
            "scan_dropout": 0.0, "sensor_latency": 0.0}
    check_sim_parameters(good)
    for key, value in (("physics_dt", 0.0), ("scan_count", 1), ("scan_dropout", 1.5),
                       ("sensor_latency", -0.1)):
        with pytest.raises(StartupError, match=key):
            check_sim_parameters({**good, key: value})
