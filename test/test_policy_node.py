"""The policy node in-process: one SingleThreadedExecutor, a world harness, sim time.

The harness publishes /clock, so every time below is simulated time advanced by the test:
no wall-clock assertion anywhere. Models are tiny linear ONNX graphs built here.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_testing import (
    TEAM,
    WorldHarness,
    goal_seeking_weight,
    lidar_sum_weight,
    private_context,
    scan_msg,
    spin_until,
    write_linear_policy,
)

from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.policy_node import PolicyNode, StartupError
from mrnav_ros.nodes.watchdog import PolicyState

SPEC = TeamSpec.load()
STEP = 0.05  # simulated seconds per harness step (= the watchdog period at 20 Hz)


@pytest.fixture
def ctx() -> Iterator[Any]:
    with private_context() as context:
        yield context


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    return {
        "goal": write_linear_policy(folder, SPEC, goal_seeking_weight(SPEC, 0.1), name="goal"),
        "fast": write_linear_policy(folder, SPEC, goal_seeking_weight(SPEC, 10.0), name="fast"),
        "lidar": write_linear_policy(folder, SPEC, lidar_sum_weight(SPEC, 5.0), name="lidar"),
        "nan": write_linear_policy(folder, SPEC, bias=(math.nan, 0.0), name="nan"),
        "wrong": write_linear_policy(folder, SPEC.replace(n_beams=36), name="wrong"),
    }


def params(model: Path, **extra: Any) -> list[Parameter]:
    values = {"use_sim_time": True, "model_path": str(model), "cmd_vel_stamped": True,
              **extra}
    return [Parameter(k, value=v) for k, v in values.items()]


class Rig:
    """Policy node + harness in one executor."""

    def __init__(self, ctx: Any, model: Path, harness_kwargs: dict | None = None,
                 **extra: Any) -> None:
        self.harness = WorldHarness(ctx, **(harness_kwargs or {}))
        self.node = PolicyNode(context=ctx, namespace="/robot1",
                               parameter_overrides=params(model, **extra))
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.harness.node)
        # Wait for discovery: the cmd_vel recorder and the policy's inputs must be matched.
        ok = spin_until(self.executor, lambda: self.node.cmd_pub.get_subscription_count() >= 1
                        and self.harness.scan_pub.get_subscription_count() >= 1
                        and all(p.get_subscription_count() >= 1
                                for p in self.harness.pose_pubs.values()))
        assert ok, "harness and policy node never matched"

    def step(self) -> None:
        """Advance the clock one STEP, then publish the world; wait until the node has both."""
        h, node = self.harness, self.node
        h.t = round(h.t + STEP, 9)
        h.publish({"clock"} & h.streams)
        assert spin_until(self.executor, lambda: node._now() >= h.t - 1e-9), "clock lost"
        streams = h.streams - {"clock"}
        h.publish(streams)
        watched = [name for name in streams if name in node.watchdog.names]

        def received() -> bool:
            ages = [node.watchdog.age(name, h.t) for name in watched]
            return all(age is not None and age <= 1e-9 for age in ages)

        assert spin_until(self.executor, received), "message lost"
        for _ in range(2):  # let due timers run
            self.executor.spin_once(timeout_sec=0.001)

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / STEP))):
            self.step()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        self.harness.destroy()


@pytest.fixture
def rig_factory(ctx: Any) -> Iterator[Any]:
    rigs: list[Rig] = []

    def make(model: Path, **kw: Any) -> Rig:
        rigs.append(Rig(ctx, model, **kw))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def speeds(commands: list[tuple[float, float, float]]) -> np.ndarray:
    return np.array([math.hypot(c[1], c[2]) for c in commands])


def test_node_module_imports_neither_torch_nor_numba() -> None:
    code = ("import sys, mrnav_ros.nodes.policy_node, mrnav_ros.runtime.policy; "
            "bad = [m for m in ('torch', 'numba', 'matplotlib') if m in sys.modules]; "
            "print(bad); sys.exit(bool(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_drives_toward_goal_in_body_frame(rig_factory: Any, models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"])
    rig.run(1.6)
    assert rig.node.decision.state is PolicyState.DRIVING, rig.node.decision.describe()
    # robot1 at (2, 5), goal (8, 5): o_g = (6, 0); action = 0.1 * o_g = (0.6, 0), under v_max.
    last = rig.harness.commands[-1]
    assert (last[1], last[2]) == pytest.approx((0.6, 0.0), abs=1e-5)
    # Turn the robot by +90 deg: the goal is now on its right (-y in base_link).
    _set_yaw(rig.harness, math.pi / 2)
    rig.run(1.0)
    last = rig.harness.commands[-1]
    assert (last[1], last[2]) == pytest.approx((0.0, -0.6), abs=1e-5)
    status = rig.harness.statuses[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert values["state"] == "driving"
    assert float(values["inference_ms_median"]) > 0.0


def _set_yaw(harness: WorldHarness, yaw: float) -> None:
    """Make the harness publish robot1's pose with heading ``yaw``."""
    from ros_testing import pose_msg

    original = harness.pose_pubs["robot1"].publish

    def publish(msg: Any) -> None:
        turned = pose_msg(msg.pose.position.x, msg.pose.position.y, yaw)
        turned.header = msg.header
        original(turned)

    harness.pose_pubs["robot1"].publish = publish  # type: ignore[method-assign]


def test_speed_clamped_to_v_max_and_lower_param(rig_factory: Any,
                                                models: dict[str, Path]) -> None:
    rig = rig_factory(models["fast"], v_max=0.4)
    rig.run(1.6)
    assert rig.harness.commands
    assert speeds(rig.harness.commands).max() <= 0.4
    assert speeds(rig.harness.commands)[-1] == pytest.approx(0.4)


def test_v_max_above_spec_refused(ctx: Any, models: dict[str, Path]) -> None:
    with pytest.raises(StartupError, match="v_max"):
        PolicyNode(context=ctx, parameter_overrides=params(models["goal"], v_max=2.0))


def test_waiting_until_every_input_arrived(rig_factory: Any, models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"])
    rig.harness.streams = {"clock", "scan", "odom", "pose robot1", "pose robot2"}
    rig.run(1.6)
    assert rig.node.decision.state is PolicyState.WAITING
    described = rig.node.decision.describe()
    assert "pose robot3 never received" in described and "goal never received" in described
    assert rig.harness.commands and speeds(rig.harness.commands).max() == 0.0
    rig.harness.streams = rig.harness.streams | {"pose robot3", "goal"}
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.DRIVING
    assert speeds(rig.harness.commands)[-1] > 0.5


@pytest.mark.parametrize("stream", ["scan", "pose robot1", "pose robot3", "goal", "odom"])
def test_stale_stream_zeroes_command_within_timeout(rig_factory: Any, models: dict[str, Path],
                                                    stream: str) -> None:
    rig = rig_factory(models["goal"], input_timeout=0.5, goal_timeout=0.5)
    rig.run(1.5)
    assert rig.node.decision.state is PolicyState.DRIVING
    t_kill = rig.harness.t
    rig.harness.streams = rig.harness.streams - {stream}
    rig.run(1.5)
    after = rig.harness.commands_after(t_kill)
    zero_at = [c[0] for c in after if c[1] == 0.0 and c[2] == 0.0]
    assert zero_at, f"no zero command after {stream} stopped"
    # Last message at t_kill (its receipt at most one step earlier); stale strictly after
    # 0.5 s; the watchdog runs every step. So zero by t_kill + 0.5 + 2 steps.
    assert zero_at[0] <= t_kill + 0.5 + 2 * STEP + 1e-6, (zero_at[0], t_kill)
    assert zero_at[0] > t_kill + 0.5 - 2 * STEP  # and not before it was stale
    assert all(c[1] == 0.0 and c[2] == 0.0 for c in after if c[0] > zero_at[0])
    assert rig.node.decision.state is PolicyState.STALE
    assert f"{stream} stale" in rig.node.decision.describe()
    # Fresh again: it resumes.
    rig.harness.streams = rig.harness.streams | {stream}
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.DRIVING
    assert speeds(rig.harness.commands)[-1] > 0.5


def test_recurrent_state_resets_on_a_goal_change_and_holds_on_a_stale_tick(
        rig_factory: Any, tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from mrnav_ros.train.export import export_policy
    from mrnav_ros.train.networks import RecurrentRobotPolicy

    torch.manual_seed(0)
    model = export_policy(RecurrentRobotPolicy(SPEC, hidden=8).eval(), SPEC,
                          tmp_path / "recurrent.onnx", {})
    rig = rig_factory(model, input_timeout=0.5, safety_filter="off", stall_escape="off")
    rig.run(1.6)
    memory = rig.node.memory
    assert rig.node.decision.state is PolicyState.DRIVING
    assert memory.hidden_size == 8 and np.abs(memory.state).max() > 0  # h advanced
    assert memory.resets == {"start": 1, "goal": 0, "jump": 0}
    # A stale scan: the ticks publish zero and h stays as the last driving tick left it.
    rig.harness.streams = rig.harness.streams - {"scan"}
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.STALE
    held = memory.state.copy()
    rig.run(1.5)
    np.testing.assert_array_equal(memory.state, held)
    rig.harness.streams = rig.harness.streams | {"scan"}
    rig.run(1.0)
    assert not np.array_equal(memory.state, held)  # driving again: h moves on
    # The goal nudged in place: no reset; moved across the arena: a new episode.
    rig.harness.goal = (8.2, 5.0)
    rig.run(1.0)
    assert memory.resets["goal"] == 0
    rig.harness.goal = (2.0, 2.0)
    rig.run(1.0)
    assert memory.resets["goal"] == 1
    values = {kv.key: kv.value for kv in rig.harness.statuses[-1].status[0].values}
    assert values["memory_resets"] == "start=1 goal=1 jump=0"


def test_goal_reached_stops(rig_factory: Any, models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"])
    rig.run(1.0)
    assert speeds(rig.harness.commands)[-1] > 0.0
    rig.harness.goal = tuple(np.mean([rig.harness.positions[n] for n in TEAM], axis=0) + 0.1)
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.GOAL_REACHED
    assert speeds(rig.harness.commands)[-1] == 0.0
    status = rig.harness.statuses[-1].status[0]
    assert status.message == "goal reached"


@pytest.mark.parametrize("case", ["nan_goal", "nan_pose", "zero_quaternion"])
def test_nan_inputs_zero_command(rig_factory: Any, models: dict[str, Path], case: str) -> None:
    rig = rig_factory(models["goal"])
    rig.run(1.0)
    assert speeds(rig.harness.commands)[-1] > 0.0
    if case == "nan_goal":
        rig.harness.goal = (math.nan, 5.0)
        expected = "goal invalid"
    elif case == "nan_pose":
        rig.harness.positions = {**rig.harness.positions, "robot2": (math.nan, 1.0)}
        expected = "pose robot2 invalid"
    else:
        _zero_quaternion(rig.harness)
        expected = "pose robot1 invalid"
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.STALE
    assert expected in rig.node.decision.describe()
    assert speeds(rig.harness.commands)[-1] == 0.0


@pytest.mark.parametrize("how", ["latched", "rclpy_default", "rviz_goal_pose"])
def test_goal_from_latched_and_volatile_publishers(rig_factory: Any, models: dict[str, Path],
                                                   how: str) -> None:
    # rclpy's default publisher QoS (reliable, volatile) and RViz's "2D Goal Pose"
    # (PoseStamped on /goal_pose, reliable, volatile) never matched a transient-local-only
    # subscription: the node reported "goal never received".
    kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    if how == "rclpy_default":
        kwargs = {"goal_qos": "default"}
    elif how == "rviz_goal_pose":
        kwargs = {"goal_qos": "default", "goal_pose": True}
        extra = {"goal_topic": "/goal_pose", "goal_type": "pose"}
    rig = rig_factory(models["goal"], harness_kwargs=kwargs, **extra)
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.DRIVING, rig.node.decision.describe()
    assert speeds(rig.harness.commands)[-1] > 0.0


@pytest.mark.parametrize("frame", ["map", "odom"])
def test_goal_in_another_frame_is_refused(rig_factory: Any, models: dict[str, Path],
                                          frame: str) -> None:
    rig = rig_factory(models["goal"], harness_kwargs={"goal_frame": frame})
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.STALE
    assert f"goal is in frame '{frame}'" in rig.node.decision.describe()
    assert speeds(rig.harness.commands).max() == 0.0


def test_goal_without_a_frame_counts_as_the_world_frame(rig_factory: Any,
                                                        models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"], harness_kwargs={"goal_frame": ""})
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.DRIVING, rig.node.decision.describe()


def _zero_quaternion(harness: WorldHarness) -> None:
    original = harness.pose_pubs["robot1"].publish

    def publish(msg: Any) -> None:
        msg.pose.orientation.w = 0.0
        msg.pose.orientation.z = 0.0
        original(msg)

    harness.pose_pubs["robot1"].publish = publish  # type: ignore[method-assign]


def _malformed(case: str) -> Any:
    n = 720
    if case == "wrong_count":
        return scan_msg(np.full(45, 1.0))  # 45 beams, still covering the circle
    if case == "all_inf":
        return scan_msg(np.full(n, np.inf))
    if case == "nan":
        r = np.full(n, 1.0)
        r[::3] = np.nan
        return scan_msg(r)
    if case == "all_nan":
        return scan_msg(np.full(n, np.nan))
    if case == "reversed":
        return scan_msg(np.full(n, 1.0), angle_min=math.pi, angle_increment=-2 * math.pi / (n - 1))
    if case == "partial_arc":
        return scan_msg(np.full(180, 1.0), angle_min=-math.pi / 4,
                        angle_increment=(math.pi / 2) / 179)
    if case == "nan_angles":
        msg = scan_msg(np.full(n, 1.0))
        msg.angle_increment = math.nan
        return msg
    if case == "zero_increment":
        return scan_msg(np.full(n, 1.0), angle_increment=0.0)
    if case == "empty":
        return scan_msg(np.zeros(0))
    if case == "count_disagrees":  # 1081 ranges under a 720-beam header
        msg = scan_msg(np.full(n, 1.0))
        msg.ranges = np.full(1081, 1.0, np.float32).tolist()
        return msg
    if case == "one_beam_more":  # what some drivers publish: still the header's circle
        msg = scan_msg(np.full(n, 1.0))
        msg.ranges = np.full(n + 1, 1.0, np.float32).tolist()
        return msg
    if case == "range_limits_swapped":
        return scan_msg(np.full(n, 1.0), range_min=12.0, range_max=0.15)
    if case == "nan_range_max":
        return scan_msg(np.full(n, 1.0), range_max=math.nan)
    if case == "negative_and_tiny":
        r = np.full(n, 1.0)
        r[::2] = -1.0
        r[1::4] = 0.01
        r[3::8] = -np.inf
        return scan_msg(r)
    raise AssertionError(case)


MALFORMED = {  # case -> whether the node may still drive on it
    "wrong_count": True, "all_inf": True, "reversed": True, "negative_and_tiny": True,
    "nan": False, "all_nan": False, "partial_arc": False, "nan_angles": False,
    "zero_increment": False, "empty": False, "one_beam_more": True,
    "count_disagrees": False, "range_limits_swapped": False, "nan_range_max": False,
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_scans_never_give_nan_or_overspeed(rig_factory: Any, models: dict[str, Path],
                                                     case: str) -> None:
    # lidar model: action = 5 * sum(beams): any NaN beam would reach the command.
    rig = rig_factory(models["lidar"])
    rig.harness.scan_override = _malformed(case)
    rig.run(1.6)
    cmds = np.array([(c[1], c[2]) for c in rig.harness.commands])
    assert cmds.size and np.isfinite(cmds).all()
    assert speeds(rig.harness.commands).max() <= SPEC.v_max
    if MALFORMED[case]:
        assert rig.node.decision.state is PolicyState.DRIVING, rig.node.decision.describe()
        assert speeds(rig.harness.commands)[-1] == pytest.approx(SPEC.v_max)
    else:
        assert rig.node.decision.state is PolicyState.STALE
        assert "scan invalid" in rig.node.decision.describe()
        assert speeds(rig.harness.commands).max() == 0.0


def test_nan_from_network_gives_zero(rig_factory: Any, models: dict[str, Path]) -> None:
    rig = rig_factory(models["nan"])
    rig.run(1.6)
    assert rig.harness.commands and speeds(rig.harness.commands).max() == 0.0
    assert "policy invalid (non-finite action)" in rig.node.decision.describe()


def test_allow_nan_ranges_and_coverage_params(rig_factory: Any,
                                              models: dict[str, Path]) -> None:
    rig = rig_factory(models["lidar"], allow_nan_ranges=True, min_scan_coverage=0.2)
    rig.harness.scan_override = _malformed("nan")
    rig.run(1.1)
    assert rig.node.decision.state is PolicyState.DRIVING
    rig.harness.scan_override = _malformed("partial_arc")  # 90 deg = 8 of 30 sectors
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.DRIVING
    rig.harness.scan_override = scan_msg(np.full(20, 1.0), angle_min=0.0,
                                         angle_increment=math.radians(1.0))
    rig.run(1.0)
    assert rig.node.decision.state is PolicyState.STALE
    assert "covers only" in rig.node.decision.describe()


def test_mount_yaw_rotates_the_scan(ctx: Any, models: dict[str, Path]) -> None:
    """An obstacle seen at laser angle 0 is at body angle pi with a mount yaw of pi."""
    node = PolicyNode(context=ctx, parameter_overrides=params(models["goal"],
                                                              lidar_mount_yaw=math.pi))
    try:
        ranges = np.full(720, np.inf)
        angles = -math.pi + np.arange(720) * (2 * math.pi / 719)
        ranges[np.abs(angles) < math.radians(3)] = 1.0
        node._scan = scan_msg(ranges)
        node._poses = {n: (float(i), 0.0, 0.0) for i, n in enumerate(TEAM)}
        node._goal = np.array([5.0, 5.0])
        action, problem = node._compute_action()
        assert problem is None
        beams = node.last_beams
        assert beams[15] == pytest.approx(1.0) and beams[0] == pytest.approx(SPEC.lidar_range)
    finally:
        node.destroy_node()


@pytest.mark.parametrize(("choice", "expected"), [("model", 0.5), ("off", 0.5), ("0.05", 0.3),
                                                  (0.05, 0.3)])
def test_safety_filter_parameter_caps_the_approach(ctx: Any, models: dict[str, Path],
                                                   choice: str, expected: float) -> None:
    """Obstacle 0.7 m ahead: (0.7 - R - 0.05) / dt = 0.3 m/s with the filter; the test model
    records no filter, so ``model`` leaves the policy's 0.5 m/s (0.1 * goal offset)."""
    node = PolicyNode(context=ctx, parameter_overrides=params(models["goal"],
                                                              safety_filter=choice))
    try:
        ranges = np.full(720, np.inf)
        angles = -math.pi + np.arange(720) * (2 * math.pi / 719)
        ranges[np.abs(angles) < math.radians(3)] = 0.7
        node._scan = scan_msg(ranges)
        node._poses = {"robot1": (0.0, 0.0, 0.0), "robot2": (0.0, 3.0, 0.0),
                       "robot3": (-3.0, 0.0, 0.0)}
        node._goal = np.array([5.0, 0.0])
        action, problem = node._compute_action()
        assert problem is None
        assert action == pytest.approx((expected, 0.0), abs=1e-5)
        assert (node.safety_name == "off") == (choice in ("model", "off"))
    finally:
        node.destroy_node()


def test_stall_escape_parameter_turns_a_stalled_team_aside(ctx: Any,
                                                          models: dict[str, Path]) -> None:
    """A team that does not move: stall_steps ticks after the first the goal observation points
    at the virtual goal 4 m left of the goal direction (the test model drives 0.1 * o_g)."""
    from mrnav_ros.core.escape import EscapeConfig

    cfg = EscapeConfig()
    assert PolicyNode(context=ctx, parameter_overrides=params(models["goal"])).escape is None
    node = PolicyNode(context=ctx, parameter_overrides=params(models["goal"],
                                                              stall_escape="on"))
    try:
        assert node.escape is not None and node.escape.config == cfg
        node._scan = scan_msg(np.full(720, np.inf))
        node._poses = {"robot1": (0.0, 0.0, 0.0), "robot2": (0.0, 3.0, 0.0),
                       "robot3": (-3.0, 0.0, 0.0)}
        node._goal = np.array([5.0, -1.0])
        centroid = np.array([-1.0, 1.0])  # goal direction (6, -2) / |.|; left = (2, 6) / |.|
        for _ in range(cfg.stall_steps):  # the first tick sets the best distance
            action, _ = node._compute_action()
        assert action == pytest.approx((0.5, -0.1), abs=1e-5)
        assert node._escape_status().startswith("heading for the goal")
        action, problem = node._compute_action()
        assert problem is None and node._escape_status().startswith("escaping to")
        virtual = centroid + cfg.distance * np.array([2.0, 6.0]) / math.hypot(2.0, 6.0)
        assert action == pytest.approx(tuple(0.1 * virtual), abs=1e-5)
        # a pose that slipped past the watchdog as NaN gives no command, not an exception
        node._poses["robot3"] = (math.nan, 0.0, 0.0)
        action, problem = node._compute_action()
        assert action is None and problem is not None and "finite" in problem.detail
    finally:
        node.destroy_node()


def test_twist_mode_and_velocity_from_command(rig_factory: Any,
                                              models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"], harness_kwargs={"stamped": False}, cmd_vel_stamped=False,
                      velocity_source="command")
    rig.harness.streams = rig.harness.streams - {"odom"}  # not needed with velocity=command
    rig.run(1.6)
    assert rig.node.decision.state is PolicyState.DRIVING
    assert rig.harness.commands[-1][1:] == pytest.approx((0.6, 0.0), abs=1e-5)


def test_tick_on_scan_runs_one_step_per_period(rig_factory: Any,
                                               models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"], tick_on_scan=True)
    rig.run(2.0)
    # scans every 0.05 s, control period 0.5 s: at most one tick per period.
    stamps = np.array([c[0] for c in rig.harness.commands])
    assert 2 <= len(stamps) <= 5
    assert np.diff(stamps).min() >= 0.5 - 1e-6


def test_tick_sync_defers_a_tick_for_a_late_scan_and_counts_each_release(
        rig_factory: Any, models: dict[str, Path]) -> None:
    """tick_sync: the clock of a tick that overtook its data defers the tick; the data (the
    scan, poses and, for o_v, odometry) or the wall-clock tick_sync_timeout releases it, and
    the status counts how."""
    rig = rig_factory(models["goal"], tick_sync=True, tick_sync_timeout=0.3)
    rig.run(1.45)  # scans and poses every STEP, stamped with the clock (each after it)
    h, node = rig.harness, rig.node
    before = dict(node.deferred)

    def tick_without_data() -> int:
        h.t = round(h.t + STEP, 9)  # a control tick (period 0.5 s), its data not yet here
        assert abs(h.t / 0.5 - round(h.t / 0.5)) < 1e-9
        n = len(h.commands)
        h.publish({"clock"})
        assert spin_until(rig.executor, lambda: node._now() >= h.t - 1e-9)
        assert spin_until(rig.executor, lambda: node._tick_pending, max_spins=50)
        return n

    n = tick_without_data()
    h.publish(h.streams - {"clock"})  # the tick's data arrives: the tick runs with it
    assert spin_until(rig.executor, lambda: len(h.commands) > n)
    assert not node._tick_pending and node.observation_age[0] == pytest.approx(0.0, abs=1e-6)
    data = ("scan", "pose", "odom", "goal")  # released by whichever of the tick's data came last
    assert sum(node.deferred[k] for k in data) == sum(before[k] for k in data) + 1
    # All but the velocity input, or all but a goal that comes as a stream (the guide node's
    # points, one per tick): still waiting, until that one comes.
    for last in ("odom", "goal"):
        rig.run(0.45)
        before = dict(node.deferred)
        n = tick_without_data()
        h.publish(h.streams - {"clock", last})
        for _ in range(20):
            rig.executor.spin_once(timeout_sec=0.005)
        assert node._tick_pending and len(h.commands) == n
        h.publish({last})
        assert spin_until(rig.executor, lambda n=n: len(h.commands) > n)
        assert node.deferred == {**before, last: before[last] + 1}
    rig.run(0.45)
    before = dict(node.deferred)
    n = tick_without_data()  # this time the data never comes: the timeout releases the tick
    assert spin_until(rig.executor, lambda: len(h.commands) > n, max_spins=2000)
    assert node.deferred == {**before, "timeout": before["timeout"] + 1}
    assert node.observation_age[0] == pytest.approx(STEP, abs=1e-6)  # the older scan
    m = len(h.statuses)
    node.publish_status()
    assert spin_until(rig.executor, lambda: len(h.statuses) > m)
    values = {kv.key: kv.value for kv in h.statuses[-1].status[0].values}
    assert values["tick_sync_released"] == " ".join(f"{k}={v}" for k, v in node.deferred.items())
    assert values["tick_sync_released"].endswith(f"timeout={before['timeout'] + 1}")


def test_a_deferred_tick_alone_commands_its_interval(rig_factory: Any,
                                                     models: dict[str, Path]) -> None:
    """While a tick waits for its data, the between-ticks check sends nothing, even when it
    finds an input stale: a lockstep simulator takes the first command after a tick's clock
    as that tick's. The released tick then commands, zero if an input is still stale."""
    rig = rig_factory(models["goal"], tick_sync=True, tick_sync_timeout=5.0)
    rig.run(1.45)
    h, node = rig.harness, rig.node
    h.t = round(h.t + STEP, 9)  # a control tick whose data is late
    h.publish({"clock"})
    assert spin_until(rig.executor, lambda: node._tick_pending, max_spins=200)
    n = len(h.commands)
    node.watchdog.mark("scan", node._now() - 1.0)  # as if the scan had not come for 1 s
    assert [p.name for p in node.watchdog.problems(node._now())] == ["scan"]
    for _ in range(5):
        node.check_inputs()
        rig.executor.spin_once(timeout_sec=0.005)
    assert node._tick_pending and len(h.commands) == n  # nothing sent while it waits
    h.publish(h.streams - {"clock"})  # the tick's data: the tick runs with it
    assert spin_until(rig.executor, lambda: len(h.commands) > n)
    assert not node._tick_pending and speeds(h.commands)[-1] > 0.0
    # A tick released by the clock with its scan still stale commands zero.
    rig.run(0.45)
    h.t = round(h.t + STEP, 9)
    h.publish({"clock"})
    assert spin_until(rig.executor, lambda: node._tick_pending, max_spins=200)
    n = len(h.commands)
    node.watchdog.mark("scan", node._now() - 1.0)
    node.check_inputs()
    assert len(h.commands) == n
    h.t = round(h.t + STEP, 9)
    h.publish({"clock"})  # the clock moves on: the deferred tick runs, on a stale scan
    assert spin_until(rig.executor, lambda: len(h.commands) > n)
    assert speeds(h.commands)[n] == 0.0


def test_stop_publishes_zero(rig_factory: Any, models: dict[str, Path]) -> None:
    rig = rig_factory(models["goal"])
    rig.run(1.1)
    assert speeds(rig.harness.commands)[-1] > 0.0
    n = len(rig.harness.commands)
    rig.node.stop(timeout=0.5)
    assert spin_until(rig.executor, lambda: len(rig.harness.commands) > n)
    assert speeds(rig.harness.commands)[-1] == 0.0


@pytest.mark.parametrize("kind", ["missing", "corrupt", "mismatched", "no_sidecar"])
def test_bad_model_refuses_to_start(ctx: Any, models: dict[str, Path], tmp_path: Path,
                                    kind: str) -> None:
    if kind == "missing":
        path, match = tmp_path / "nothing.onnx", "not found"
    elif kind == "mismatched":
        path, match = models["wrong"], "n_beams"
    else:
        path = tmp_path / "m.onnx"
        path.write_bytes(models["goal"].read_bytes())
        side = models["goal"].with_suffix(".json").read_text()
        if kind == "corrupt":
            path.write_bytes(path.read_bytes()[:-7] + b"garbage")
            path.with_suffix(".json").write_text(side)
            match = "sha256"
        else:
            match = "sidecar"
    with pytest.raises(StartupError, match=match):
        PolicyNode(context=ctx, parameter_overrides=params(path))


@pytest.mark.parametrize(("name", "value", "match"), [
    ("control_rate", 0.0, "control_rate"),
    ("input_timeout", -1.0, "input_timeout"),
    ("robot_name", "robot9", "not in team"),
    ("team", ["a", "b"], "team"),
    ("velocity_source", "imu", "velocity_source"),
    ("goal_type", "polygon", "goal_type"),
    ("pose_topic_format", "/mocap/pose", "name"),
    ("pose_topic_format", "/mocap/{robot}/pose", "name"),
    ("safety_filter", "sometimes", "safety_filter"),
    ("safety_filter", "-0.2", "safety_filter"),
    ("stall_escape", "sometimes", "stall_escape"),
    ("command_gain", "fast", "command_gain"),
])
def test_bad_parameters_refuse_to_start(ctx: Any, models: dict[str, Path], name: str,
                                        value: Any, match: str) -> None:
    with pytest.raises(StartupError, match=match):
        PolicyNode(context=ctx, parameter_overrides=params(models["goal"], **{name: value}))
