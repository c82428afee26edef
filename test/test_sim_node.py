"""The simulator node in-process: steps driven by the test, outputs checked against geometry.

The node's own loop timer is made too slow to fire (real_time_factor tiny); each test calls
``SimNode.step()`` itself, so simulated time is exact and no timing is asserted.
"""

from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray, PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from ros_testing import private_context, spin_until, write_scenario
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import MarkerArray

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.lidar import cast_rays
from mrnav_ros.core.scan import resample_scan
from mrnav_ros.core.scenarios import load_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes import qos
from mrnav_ros.nodes.fake_robots import Schedule
from mrnav_ros.nodes.policy_node import StartupError
from mrnav_ros.nodes.sim_node import SimNode, time_msg

SPEC = TeamSpec.load()


@pytest.fixture
def ctx() -> Iterator[Any]:
    with private_context() as context:
        yield context


def stamp(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class SimRig:
    """A SimNode (stepped by hand) and a probe node recording its outputs."""

    def __init__(self, ctx: Any, **params: Any) -> None:
        values = {"real_time_factor": 1e-4, "wait_for_robots": False, "start_delay": 0.0,
                  "seed": 3, **params}
        self.sim = SimNode(context=ctx,
                           parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        self.probe = Node("probe", context=ctx)
        self.got: dict[str, list[Any]] = {}
        subs = {
            "scan": (LaserScan, "/robot1/scan", qos.SENSOR_QOS),
            "odom": (Odometry, "/robot1/odom", qos.SENSOR_QOS),
            "pose": (PoseStamped, "/vrpn_mocap/robot1/pose", qos.SENSOR_QOS),
            "clock": (Clock, "/clock", qos.SENSOR_QOS),
            "truth": (PoseArray, "/sim/ground_truth", qos.COMMAND_QOS),
            "status": (DiagnosticArray, "/sim/status", qos.LATCHED_QOS),
            "markers": (MarkerArray, "/sim/markers", qos.LATCHED_QOS),
        }
        for key, (cls, topic, profile) in subs.items():
            self.got[key] = []
            self.probe.create_subscription(cls, topic, self.got[key].append, profile)
        self.cmd = self.probe.create_publisher(Twist, "/robot1/cmd_vel", qos.COMMAND_QOS)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.sim)
        self.executor.add_node(self.probe)
        assert spin_until(self.executor, lambda: self.sim.scan_pubs[0].get_subscription_count()
                          >= 1 and self.cmd.get_subscription_count() >= 1
                          and self.sim.truth_pub.get_subscription_count() >= 1)

    def steps(self, n: int, command: tuple[float, float] | None = None) -> None:
        for _ in range(n):
            if command is not None:
                msg = Twist()
                msg.linear.x, msg.linear.y = command
                self.cmd.publish(msg)
                spin_until(self.executor, lambda: self.sim.command_time[0] == self.sim.sim_time)
            self.sim.step()
            assert spin_until(self.executor, lambda: bool(self.got["truth"])
                              and stamp(self.got["truth"][-1]) == pytest.approx(
                                  self.sim.sim_time)), "ground truth lost"

    def wait_for(self, key: str, at: float | None = None) -> Any:
        """The latest ``key`` message; with ``at``, wait for one stamped at that time."""
        def ok() -> bool:
            got = self.got[key]
            return bool(got) and (at is None or stamp(got[-1]) == pytest.approx(at))

        assert spin_until(self.executor, ok), key
        return self.got[key][-1]

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=0.5)
        self.sim.destroy_node()
        self.probe.destroy_node()


@pytest.fixture
def rig(ctx: Any) -> Iterator[SimRig]:
    rigs: list[SimRig] = []

    def make(**params: Any) -> SimRig:
        rigs.append(SimRig(ctx, **params))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def test_schedule_rates_are_step_multiples() -> None:
    s = Schedule(0.05, {"scan": 10.0, "mocap": 20.0, "goal": 5.0, "off": 0.0, "status": 1.0})
    assert "off" not in s.every
    due = [s.due(k) for k in range(0, 41)]
    assert sum("scan" in d for d in due[1:]) == 20  # 2 s of sim at 10 Hz
    assert sum("mocap" in d for d in due[1:]) == 40
    assert sum("goal" in d for d in due[1:]) == 10
    assert [k for k, d in enumerate(due) if "status" in d] == [0, 20, 40]
    assert time_msg(12.345).sec == 12 and time_msg(12.345).nanosec == 345_000_000


def test_scan_is_rplidar_shaped_and_matches_ray_casting(rig: Any) -> None:
    r = rig(scan_count=1080, scan_angle_min=-3.1241)
    r.steps(2)  # scans at 10 Hz: step 2 = 0.1 s
    scan = r.wait_for("scan", at=0.1)
    n = len(scan.ranges)
    assert n == 1080 and scan.header.frame_id == "laser"
    assert scan.angle_min == pytest.approx(-3.1241) and scan.angle_max == pytest.approx(math.pi)
    assert scan.angle_increment == pytest.approx((math.pi + 3.1241) / 1079)
    assert (scan.range_min, scan.range_max) == pytest.approx((0.15, 12.0))
    assert scan.scan_time == pytest.approx(0.1)
    # Oracle: independent ray casting at the true pose with teammates as discs.
    sim = r.sim
    pos, heading = sim.positions[0], sim.headings[0]
    obstacles = ObstacleSet.from_polygons(list(sim.scenario.obstacles), SPEC)
    angles = heading + scan.angle_min + np.arange(n) * scan.angle_increment
    circles = np.column_stack([sim.positions[1:], np.full(2, SPEC.radius)])
    want = cast_rays(pos, angles, obstacles.segments, circles, max_range=12.0)
    got = np.asarray(scan.ranges)
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=1e-5)
    assert np.isinf(got[~np.isfinite(want)]).all()
    # The walled narrow passageway: the wall ahead at x = 3.5 is seen from robot1.
    assert np.nanmin(got) > 0.15


def test_scan_resamples_to_the_exact_sector_lidar(rig: Any) -> None:
    """resample(published scan) ~ the training lidar (dense sampling can only read longer)."""
    from mrnav_ros.core.lidar import lidar_scan

    r = rig(scan_count=1440)
    r.steps(2)
    scan = r.wait_for("scan", at=0.1)
    sim = r.sim
    beams = resample_scan(np.asarray(scan.ranges), scan.angle_min, scan.angle_increment,
                          scan.range_min, scan.range_max, SPEC).ranges
    obstacles = ObstacleSet.from_polygons(list(sim.scenario.obstacles), SPEC)
    exact = lidar_scan(sim.positions, sim.headings, obstacles, SPEC)[0]
    assert np.all(beams >= exact - 1e-4)
    np.testing.assert_allclose(beams, exact, atol=0.03)


def test_mount_yaw_turns_the_laser_frame(rig: Any) -> None:
    """Laser angle a of a lidar mounted with yaw pi looks along body angle a + pi."""
    r = rig(lidar_mount_yaw=math.pi, scan_count=720)
    r.steps(2)
    scan = r.wait_for("scan", at=0.1)
    sim = r.sim
    laser = scan.angle_min + np.arange(720) * scan.angle_increment
    obstacles = ObstacleSet.from_polygons(list(sim.scenario.obstacles), SPEC)
    circles = np.column_stack([sim.positions[1:], np.full(2, SPEC.radius)])
    want = cast_rays(sim.positions[0], sim.headings[0] + math.pi + laser, obstacles.segments,
                     circles, max_range=12.0)
    np.testing.assert_allclose(np.asarray(scan.ranges), want, rtol=1e-5)
    unturned = cast_rays(sim.positions[0], sim.headings[0] + laser, obstacles.segments,
                         circles, max_range=12.0)
    assert not np.allclose(unturned, want, rtol=1e-2)  # the yaw matters in this scene


def test_cmd_vel_moves_robot_in_its_body_frame_and_times_out(rig: Any) -> None:
    r = rig(cmd_timeout=0.5)
    sim = r.sim
    start = sim.positions.copy()
    h = sim.headings[0]
    r.steps(4, command=(0.2, 0.1))  # 0.2 s
    want = start[0] + 0.2 * np.array([0.2 * math.cos(h) - 0.1 * math.sin(h),
                                      0.2 * math.sin(h) + 0.1 * math.cos(h)])
    np.testing.assert_allclose(sim.positions[0], want, atol=1e-5)
    np.testing.assert_allclose(sim.positions[1:], start[1:], atol=1e-6)
    odom = r.wait_for("odom")
    assert odom.child_frame_id == "base_link" and odom.header.frame_id == "odom"
    r.steps(2)
    odom = r.wait_for("odom", at=0.3)
    assert (odom.twist.twist.linear.x, odom.twist.twist.linear.y) == pytest.approx(
        (0.2, 0.1), abs=1e-5)
    # No new command: it keeps going until the command is 0.5 s old, then stops.
    # Last command received at t = 0.15; steps at t = 0.3 .. 0.65 still use it (age <= 0.5).
    before = sim.positions[0].copy()
    r.steps(20)
    moved = np.hypot(*(sim.positions[0] - before))
    assert moved == pytest.approx(math.hypot(0.2, 0.1) * 8 * 0.05, abs=1e-5)
    still = sim.positions[0].copy()
    r.steps(5)
    np.testing.assert_array_equal(sim.positions[0], still)


def test_over_speed_and_nan_commands_are_clipped(rig: Any) -> None:
    r = rig()
    sim = r.sim
    start = sim.positions[0].copy()
    r.steps(1, command=(30.0, 40.0))
    assert np.hypot(*(sim.positions[0] - start)) == pytest.approx(SPEC.v_max * 0.05, rel=1e-4)
    start = sim.positions[0].copy()
    r.steps(1, command=(math.nan, 1.0))
    np.testing.assert_array_equal(sim.positions[0], start)


def test_qos_mocap_best_effort_scan_reliable_goal_latched(ctx: Any, rig: Any) -> None:
    r = rig()
    info = r.probe.get_publishers_info_by_topic("/vrpn_mocap/robot2/pose")
    assert info and info[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    info = r.probe.get_publishers_info_by_topic("/robot2/scan")
    assert info and info[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    r.steps(4)  # the goal went out at step 0 (waiting) or 4 (5 Hz)
    r.sim._publish({"goal"})
    late = Node("late_joiner", context=ctx)
    goals: list[PointStamped] = []
    late.create_subscription(PointStamped, "/team/goal", goals.append, qos.GOAL_QOS)
    r.executor.add_node(late)
    try:
        assert spin_until(r.executor, lambda: bool(goals)), "late joiner got no goal"
        assert (goals[0].point.x, goals[0].point.y) == pytest.approx(
            tuple(r.sim.scenario.goal))
        assert goals[0].header.frame_id == "world"
    finally:
        r.executor.remove_node(late)
        late.destroy_node()


def test_mocap_pose_ground_truth_and_markers(rig: Any) -> None:
    r = rig()
    r.steps(10)
    pose = r.wait_for("pose", at=0.5)
    truth = r.wait_for("truth", at=0.5)
    sim = r.sim
    assert pose.header.frame_id == "world" and truth.header.frame_id == "world"
    assert (pose.pose.position.x, pose.pose.position.y) == pytest.approx(tuple(sim.positions[0]))
    yaw = 2 * math.atan2(pose.pose.orientation.z, pose.pose.orientation.w)
    assert math.remainder(yaw - sim.headings[0], 2 * math.pi) == pytest.approx(0, abs=1e-6)
    assert len(truth.poses) == 3
    assert spin_until(r.executor, lambda: r.got["clock"][-1].clock.sec
                      + r.got["clock"][-1].clock.nanosec * 1e-9 == pytest.approx(0.5))
    markers = r.wait_for("markers").markers
    ns = [m.ns for m in markers]
    assert ns.count("obstacles") == len(sim.scenario.obstacles) and ns.count("robots") == 3
    assert "goal" in ns and "walls" in ns


def test_sensor_readings_go_out_before_the_clock(rig: Any) -> None:
    """At a step where scan, mocap and odom are due, /clock is the last message published."""
    r = rig()
    sim = r.sim
    order: list[str] = []

    def recorder(name: str, publish: Any) -> Any:
        def wrapped(msg: Any) -> None:
            order.append(name)
            publish(msg)
        return wrapped

    sim.clock_pub.publish = recorder("clock", sim.clock_pub.publish)
    sim.truth_pub.publish = recorder("truth", sim.truth_pub.publish)
    for i in range(len(sim.team)):
        for kind, pubs in (("scan", sim.scan_pubs), ("mocap", sim.pose_pubs),
                           ("odom", sim.odom_pubs)):
            pubs[i].publish = recorder(kind, pubs[i].publish)
    r.steps(2)  # 0.1 s: scan, mocap and odom (10 Hz) are due at the second step
    assert order.count("clock") == 2
    second = order[order.index("clock") + 1:]
    assert second[-1] == "clock"
    assert {"scan", "mocap", "odom", "truth"} <= set(second[:-1])
    assert second.count("scan") == second.count("mocap") == len(sim.team)


def test_collision_reported_and_team_frozen(rig: Any) -> None:
    # Drive robot1 straight at robot2 at v_max: the gap between their discs closes after
    # gap / (v_max * dt) steps, and the swept check catches the first step that crosses it.
    r = rig(cmd_timeout=5.0)
    sim = r.sim
    h = sim.headings[0]
    d = sim.positions[1] - sim.positions[0]
    gap = np.hypot(*d) - 2 * SPEC.radius
    world = SPEC.v_max * d / np.hypot(*d)
    body = (math.cos(h) * world[0] + math.sin(h) * world[1],
            -math.sin(h) * world[0] + math.cos(h) * world[1])
    expected = math.ceil(gap / (SPEC.v_max * 0.05))
    assert expected - gap / (SPEC.v_max * 0.05) > 0.05  # not a boundary case
    steps = 0
    while not sim.frozen and steps < 40:
        r.steps(1, command=body)
        steps += 1
    assert sim.frozen, "no collision"
    assert steps == expected
    assert sim.collided == ["robot1", "robot2"]
    assert "robot1 and robot2 touched" in sim.collision_detail
    assert np.hypot(*(sim.positions[1] - sim.positions[0])) > 2 * SPEC.radius
    frozen = sim.positions.copy()
    r.steps(5, command=body)
    np.testing.assert_array_equal(sim.positions, frozen)
    assert spin_until(r.executor, lambda: any(
        {kv.key: kv.value for kv in m.status[0].values}.get("collided") == "robot1,robot2"
        for m in r.got["status"]))
    status = r.got["status"][-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert float(values["collision_time"]) == pytest.approx(expected * 0.05)
    assert values["fingerprint"] == sim.scenario.fingerprint()
    assert status.level == status.ERROR


def _twist(x: float, y: float) -> Twist:
    msg = Twist()
    msg.linear.x, msg.linear.y = x, y
    return msg


def test_obstacle_collision_named(rig: Any, tmp_path: Any) -> None:
    # robot1 at (2, 5), a box from x = 4: driving along world +x at v_max, its disc reaches
    # the box after (4 - 0.5 - 2) / (0.7 * 0.05) = 42.9 steps.
    path = write_scenario(tmp_path / "box.yaml", obstacles=[[[4, 4], [5, 4], [5, 6], [4, 6]]],
                          starts=((2.0, 5.0), (1.2, 5.8), (1.2, 4.2)), goal=(8.0, 5.0))
    r = rig(scenario=str(path), cmd_timeout=100.0)
    sim = r.sim
    h = sim.headings[0]
    sim._on_cmd(0, _twist(0.7 * math.cos(h), -0.7 * math.sin(h)))  # world +x at v_max
    steps = 0
    while not sim.frozen and steps < 80:
        r.steps(1)
        steps += 1
    assert sim.frozen and sim.collided == ["robot1"]
    assert steps == 43
    assert "robot1 hit an obstacle or wall" in sim.collision_detail
    assert sim.positions[0, 0] == pytest.approx(2.0 + 42 * 0.035, abs=1e-4)


def test_goal_reached_stops_the_team_in_the_goal_zone(rig: Any, tmp_path: Any) -> None:
    # Centroid from x = 1.4667 along +x at 0.5 m/s (0.025 m per 0.05 s step) to within
    # eps_g = 0.15 of x = 3: (2.85 - 1.4667) / 0.025 = 55.3 -> the 56th step.
    path = write_scenario(tmp_path / "near.yaml", goal=(3.0, 5.0))
    r = rig(scenario=str(path), cmd_timeout=100.0)
    sim = r.sim
    assert (sim.world.backend, sim.world.auto_reset, sim.world.horizon) == ("fused", False, None)
    starts = sim.positions.copy()
    for i in range(3):
        h = sim.headings[i]
        sim._on_cmd(i, _twist(0.5 * math.cos(h), -0.5 * math.sin(h)))  # world +x
    steps = 0
    while not sim.frozen and steps < 80:
        r.steps(1)
        steps += 1
    assert sim.goal_reached and not sim.collided and steps == 56
    np.testing.assert_allclose(sim.positions, starts + [56 * 0.025, 0.0], atol=1e-4)
    assert np.hypot(*(sim.positions.mean(axis=0) - (3.0, 5.0))) <= SPEC.goal_eps
    frozen = sim.positions.copy()
    r.steps(3)
    np.testing.assert_array_equal(sim.positions, frozen)
    odom = r.wait_for("odom", at=sim.sim_time)
    assert (odom.twist.twist.linear.x, odom.twist.twist.linear.y) == (0.0, 0.0)
    sim._publish({"status"})
    assert spin_until(r.executor, lambda: any(
        {kv.key: kv.value for kv in m.status[0].values}.get("goal_reached") == "true"
        for m in r.got["status"]))
    status = r.got["status"][-1].status[0]
    assert status.level == status.OK and "goal reached" in status.message
    assert {kv.key: kv.value for kv in status.values}["collided"] == ""


def test_no_time_limit_in_the_simulator(rig: Any) -> None:
    # Far beyond the world's default horizon (256 steps): the team is never frozen.
    r = rig()
    for _ in range(300):
        r.sim.step()
    assert not r.sim.frozen and int(r.sim.world.t[0]) == 300


def test_any_scenario_file(tmp_path: Any, rig: Any) -> None:
    path = write_scenario(tmp_path / "tiny.yaml", obstacles=[[[5, 5], [6, 5], [6, 6], [5, 6]]],
                          goal=(7.0, 7.0))
    r = rig(scenario=str(path))
    assert r.sim.scenario == load_scenario(path, SPEC)
    r.steps(2)
    assert len(r.wait_for("scan").ranges) == 720


@pytest.mark.parametrize(("name", "value", "match"), [
    ("scenario", "no_such_scene", "no_such_scene"),
    ("team", ["a", "b"], "team"),
    ("physics_dt", 0.0, "physics_dt"),
    ("real_time_factor", -1.0, "real_time_factor"),
    ("scan_reliability", "sometimes", "reliab"),
    ("scan_count", 1, "scan_count"),
    ("scan_rate", "fast", "scan_rate"),
    ("team", ["a", "a", "b"], "distinct"),
    # A format without {name} would put all three robots on one topic; other braces cannot be
    # filled in.
    ("pose_topic_format", "/vrpn_mocap/pose", "pose_topic_format.*{name}"),
    ("scan_topic_format", "/{robot}/scan", "scan_topic_format.*{name}"),
    ("cmd_vel_topic_format", "/cmd_vel", "cmd_vel_topic_format"),
    ("odom_topic_format", "/{name}/odom/{0}", "odom_topic_format"),
])
def test_bad_parameters_refuse_to_start(ctx: Any, name: str, value: Any, match: str) -> None:
    with pytest.raises((StartupError, ValueError), match=match):
        SimNode(context=ctx, parameter_overrides=[Parameter(name, value=value)])


def test_waits_for_robots_before_time_moves(ctx: Any) -> None:
    sim = SimNode(context=ctx, parameter_overrides=[
        Parameter("real_time_factor", value=10.0), Parameter("start_delay", value=0.0)])
    robots = Node("robots", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(robots)
    try:
        for _ in range(30):
            executor.spin_once(timeout_sec=0.01)
        assert not sim.running and sim.sim_time == 0.0
        for name in sim.team:
            robots.create_publisher(Twist, f"/{name}/cmd_vel", 10)
            robots.create_subscription(LaserScan, f"/{name}/scan", lambda m: None,
                                       qos.SENSOR_QOS)
        assert spin_until(executor, lambda: sim.sim_time >= 0.5, max_spins=2000)
        assert sim.running
    finally:
        executor.shutdown(timeout_sec=0.5)
        sim.destroy_node()
        robots.destroy_node()


# ------------------------------------------------------------------------ team monitor
def test_episode_tracker_matches_the_batch_metrics() -> None:
    from mrnav_ros.core.metrics import EpisodeRecord, EpisodeStatus
    from mrnav_ros.nodes.team_monitor import EpisodeTracker

    goal = np.array([6.0, 5.0])
    starts = np.array([[2.0, 5.0], [1.2, 5.8], [1.2, 4.2]])
    tracker = EpisodeTracker(SPEC, goal, time_limit=128.0)
    assert not tracker.started and tracker.status == EpisodeStatus.RUNNING
    # Ground truth every 0.05 s; the team translates at 0.6 m/s along +x while robots 2 and
    # 3 spread apart along y (the centroid stays on y = 5; connectivity violations appear).
    samples = []
    t = 0.0
    while not tracker.done and t < 20.0:
        pos = starts + np.array([0.6 * t, 0.0])
        pos[1, 1] += 0.3 * t
        pos[2, 1] -= 0.3 * t
        if tracker.observe(t, pos):
            samples.append(pos)
        t = round(t + 0.05, 9)
    assert tracker.status == EpisodeStatus.SUCCESS
    # Oracle: the batch definition on p_0 and the positions at every multiple of dt.
    k = len(samples)
    grid = [starts + np.array([0.3 * i, 0.0]) + np.array([[0, 0], [0, 0.15 * i], [0, -0.15 * i]])
            for i in range(k + 1)]
    assert k == 15  # centroid x = 1.467 + 0.3 k reaches 6 - 0.15 at k = 14.6
    want = EpisodeRecord.from_trajectory(np.stack(grid), goal, EpisodeStatus.SUCCESS, SPEC)
    got = tracker.accumulator.record()
    assert got.steps == want.steps
    assert got.violation_sum == pytest.approx(want.violation_sum)
    assert got.violation_sum > 0
    result = tracker.result(load_scenario("narrow_passageway", SPEC))
    assert result["success"] and result["steps"] == want.steps
    assert result["efficiency"] == pytest.approx(want.efficiency(SPEC))
    assert result["connectivity"] == pytest.approx(want.connectivity)


def test_episode_tracker_collision_and_timeout() -> None:
    from mrnav_ros.core.metrics import EpisodeStatus
    from mrnav_ros.nodes.team_monitor import EpisodeTracker

    starts = np.array([[2.0, 5.0], [1.2, 5.8], [1.2, 4.2]])
    tracker = EpisodeTracker(SPEC, np.array([8.0, 5.0]), time_limit=2.0)
    tracker.observe(0.0, starts)
    tracker.observe(0.5, starts)
    tracker.collision(0.7, None, "robot1: hit")
    assert tracker.status == EpisodeStatus.COLLISION and tracker.accumulator.steps == 2
    assert not tracker.observe(1.0, starts)  # over: ignored
    tracker = EpisodeTracker(SPEC, np.array([8.0, 5.0]), time_limit=2.0)
    for i in range(5):
        tracker.observe(i * 0.5, starts)
    assert tracker.status == EpisodeStatus.TIMEOUT and tracker.accumulator.steps == 4
    nan = starts.copy()
    nan[0, 0] = math.nan
    tracker = EpisodeTracker(SPEC, np.array([8.0, 5.0]), time_limit=2.0)
    assert not tracker.observe(0.0, nan) and not tracker.started


def test_monitor_writes_result_and_figure(ctx: Any, rig: Any, tmp_path: Any) -> None:
    import json

    from mrnav_ros.nodes.team_monitor import EXIT_CODES, TeamMonitor

    path = write_scenario(tmp_path / "open.yaml", starts=((2.0, 5.0), (1.2, 5.8), (1.2, 4.2)),
                          goal=(3.0, 5.0))
    r = rig(scenario=str(path), cmd_timeout=100.0)
    monitor = TeamMonitor(context=ctx, parameter_overrides=[
        Parameter("scenario", value=str(path)), Parameter("result_dir", value=str(tmp_path)),
        Parameter("use_sim_time", value=True), Parameter("wall_timeout", value=0.0)])
    r.executor.add_node(monitor)
    try:
        assert spin_until(r.executor, lambda: r.sim.truth_pub.get_subscription_count() >= 2)
        sim = r.sim
        sim._publish({"clock", "truth"})  # the t = 0 state, as the waiting simulator sends it
        for i in range(3):  # the whole team along world +x at 0.5 m/s
            h = sim.headings[i]
            sim._on_cmd(i, _twist(0.5 * math.cos(h), -0.5 * math.sin(h)))
        steps = 0
        while monitor.exit_code is None and steps < 200:
            r.steps(1)
            for _ in range(3):
                r.executor.spin_once(timeout_sec=0.002)
            steps += 1
        assert monitor.exit_code == EXIT_CODES[1] == 0
        json_path, png_path = monitor.result_paths
        result = json.loads(json_path.read_text())
        assert result["status"] == "SUCCESS" and result["scenario"] == "open"
        # Centroid from x = 1.467 to 3 - 0.15 at 0.5 m/s = 2.77 s -> 6 steps of 0.5 s.
        assert result["steps"] == 6
        assert result["efficiency"] == pytest.approx((1.5333333 / 0.7) / 3.0, rel=1e-4)
        assert png_path.stat().st_size > 10_000 and png_path.read_bytes()[:4] == b"\x89PNG"
    finally:
        r.executor.remove_node(monitor)
        monitor.destroy_node()
