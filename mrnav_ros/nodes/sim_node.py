"""Sim-in-the-loop fake robots: the batched world (B = 1) behind the real robots' ROS interfaces.

One process emulates the team of holonomic UGVs in any scenario file and owns simulated time::

    python -m mrnav_ros.nodes.sim_node --ros-args --params-file config/sim_node.yaml \
        -p scenario:=narrow_passageway -p real_time_factor:=4.0

Every ``physics_dt`` of simulated time (``real_time_factor`` times faster than the wall clock)
it steps :class:`mrnav_ros.sim.world.BatchedWorld` with each robot's latest ``cmd_vel`` (body
frame ``linear.x/linear.y``; a command older than ``cmd_timeout`` counts as zero) and
publishes ``/clock``, so every node started with ``use_sim_time:=true`` follows it. Per robot
(``team`` names, e.g. ``robot1``):

- ``/<name>/scan``: sensor_msgs/LaserScan shaped like Jazzy's ``rplidar_ros`` with an A2
  (full circle, ``scan_count`` beams from ``scan_angle_min`` to +pi, +inf = no return,
  range_min 0.15, range_max 12, frame ``laser``, reliable, ``scan_rate`` Hz, optional noise),
  rendered by :func:`mrnav_ros.core.scan.emulate_rplidar_scan` with the teammates as discs;
- ``/<name>/odom``: nav_msgs/Odometry (``odom`` -> ``base_link``, twist in ``base_link``);
- ``/vrpn_mocap/<name>/pose``: geometry_msgs/PoseStamped in ``world``, best effort (as
  ``vrpn_mocap``), ``mocap_rate`` Hz, optional noise.

Team-wide: ``/team/goal`` (PointStamped, reliable + transient-local, republished at
``goal_rate`` so the robots' watchdogs see it alive), ``/sim/ground_truth`` (PoseArray, every
step), ``/sim/markers`` (visualization_msgs/MarkerArray: obstacles, walls, goal, robots,
trajectories) and ``/sim/status`` (DiagnosticArray: state, collisions, achieved real-time
factor). On a collision the team freezes where it was before the colliding step and the
status names the robots.

Timing (``mrnav_ros.sim.lockstep``): free running at ``real_time_factor`` (a backlog after a
stall is dropped, not raced through), or with ``lockstep: true`` time stops at every control
tick (``control_period``) until each robot has sent a command after the tick's clock
(``lockstep_timeout`` wall seconds at most) and holds that command over the interval (a
second one before the next tick is counted, not applied), so results do not depend on the
machine's speed. A tick's clock follows its sensor data by ``tick_clock_delay`` wall seconds.
``start_on_tick`` (implied by lockstep) starts the episode at the first tick of the policy
nodes' timers (t = ``control_period``) and sends no ground truth while waiting, so that the
team moves from its first sample on, as in the batched evaluator. The fused kernels are
compiled (or loaded from numba's cache) before the robots are waited for.
Sensor faults (``mrnav_ros.sim.sensor_faults``): ``sensor_latency`` renders scans, mocap and
odometry from that many seconds ago, ``scan_dropout`` turns that fraction of returns into +inf.

The world runs the scenario as one episode without a time limit (``horizon=None``) and
without automatic resets (``auto_reset=False``), on the compiled ``backend="fused"`` (about
20 us per step instead of about 300 us). The time limit and the episode's result are the team
monitor's. A collision ends the world's episode (see above); so does the team's centroid
entering the goal zone (``eps_g``, checked every ``physics_dt``): the world then freezes the
team where it stands, as the robots' own goal latch stops them there, and the status reports
``goal_reached``. The published goal is the scenario's.

Team size: ``team`` lists the robots (2 to 6 names) and ``team_config`` the team spec, whose
``n_robots`` must be their number (a spec's connectivity rule sets the world's R_f); a named
scenario then starts the team on its starts for that N (``team_starts`` in the scene file).
``scripts/sim_demo.sh --robots N`` writes such a spec and gives it, with robot1..robotN, to
every node.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    PointStamped,
    Pose,
    PoseArray,
    PoseStamped,
    Twist,
    TwistStamped,
)
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import MarkerArray

from mrnav_ros.console import console_main
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.scan import emulate_rplidar_scan
from mrnav_ros.core.scenarios import ScenarioError, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.fake_robots import (
    Schedule,
    check_sim_parameters,
    collision_report,
    noisy_ranges,
    odometry,
)
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.parameters import declare_parameters, member_topics, team_names
from mrnav_ros.nodes.qos import (
    COMMAND_QOS,
    GOAL_QOS,
    LATCHED_QOS,
    MOCAP_PUBLISHER_QOS,
    scan_publisher_qos,
)
from mrnav_ros.nodes.sim_markers import scene_markers
from mrnav_ros.resources import ResourceNotFound
from mrnav_ros.sim.lockstep import CommandDelays, TickGate, is_tick, pace
from mrnav_ros.sim.sensor_faults import StateHistory, drop_beams

__all__ = ["SimNode", "main", "time_msg"]

NODE_NAME = "mrnav_sim"
MAX_CATCH_UP = 4
"""Physics steps one timer callback may run to catch up with the real-time factor."""


def time_msg(t: float) -> Any:
    """builtin_interfaces/Time of ``t`` seconds (t >= 0)."""
    from builtin_interfaces.msg import Time

    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _quaternion_z(yaw: float) -> tuple[float, float]:
    return math.sin(yaw / 2.0), math.cos(yaw / 2.0)


class SimNode(Node):
    """The simulator node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, build the world, publishers, subscriptions and the loop timer."""
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        try:
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        defaults: dict[str, Any] = {
            "scenario": "narrow_passageway",
            "team_config": "",
            "team": ["robot1", "robot2", "robot3"],
            "seed": 0,
            "real_time_factor": 1.0,
            "physics_dt": 0.05,
            "cmd_timeout": 1.0,
            "cmd_vel_stamped": False,
            "scan_rate": 10.0,
            "scan_count": 720,
            "scan_angle_min": -math.pi,
            "scan_range_min": 0.15,
            "scan_range_max": 12.0,
            "scan_noise_std": 0.0,
            "scan_reliability": "reliable",
            "lidar_mount_yaw": 0.0,
            "laser_frame": "laser",
            "mocap_rate": 20.0,
            "mocap_noise_std": 0.0,
            "odom_rate": 20.0,
            "goal_rate": 5.0,
            "marker_rate": 2.0,
            "status_rate": 1.0,
            "action_noise_std": 0.0,
            "wait_for_robots": True,
            "wait_for_monitor": False,
            "start_delay": 1.0,
            "lockstep": False,
            "lockstep_timeout": 5.0,
            "tick_clock_delay": 0.005,
            "control_period": 0.5,
            "start_on_tick": False,
            "sensor_latency": 0.0,
            "scan_dropout": 0.0,
            "publish_clock": True,
            "world_frame": "world",
            "cmd_vel_topic_format": "/{name}/cmd_vel",
            "scan_topic_format": "/{name}/scan",
            "odom_topic_format": "/{name}/odom",
            "pose_topic_format": "/vrpn_mocap/{name}/pose",
            "goal_topic": "/team/goal",
        }
        p = declare_parameters(self, defaults)
        self.params = p
        try:
            self.spec = TeamSpec.load(p["team_config"] or None)
            self.scenario = load_scenario(p["scenario"], self.spec)
        except (ConfigError, ResourceNotFound, ScenarioError) as exc:
            raise StartupError(str(exc)) from None
        self.team = team_names(p["team"], self.spec)
        topics = {kind: member_topics(p[f"{kind}_topic_format"], self.team,
                                      f"{kind}_topic_format", example)
                  for kind, example in (("cmd_vel", "/{name}/cmd_vel"),
                                        ("scan", "/{name}/scan"), ("odom", "/{name}/odom"),
                                        ("pose", "/vrpn_mocap/{name}/pose"))}
        check_sim_parameters(p)
        self.dt = float(p["physics_dt"])
        self.rng = np.random.default_rng(int(p["seed"]))
        self.world = self._make_world(p)
        # Compile (or load from numba's cache) the first step now: on a cold cache it takes
        # about 10 s, which used to pass after "simulation running" while time ran on.
        self.world.reset(seed=int(p["seed"]))
        self.world.step(np.zeros((1, self.spec.n_robots, 2), np.float32))
        self.world.reset(seed=int(p["seed"]))
        self.obstacles = ObstacleSet.from_polygons(list(self.scenario.obstacles), self.spec)
        self.positions = self.world.positions[0].astype(np.float64)
        self.headings = self.world.headings[0].astype(np.float64)
        self.velocities = np.zeros((self.spec.n_robots, 2))
        self.starts = self.positions.copy()
        self.start_headings = self.headings.copy()
        self.sim_time = 0.0
        self.steps = 0
        self.running = False
        self.frozen = False
        self.goal_reached = False
        self.collided: list[str] = []
        self.collision_time = math.nan
        self.collision_detail = ""
        self._ready_since: float | None = None
        self._wall_start = time.monotonic()
        self._wall_idle_publish = 0.0
        self._pace_origin = (self._wall_start, 0.0)
        self.lockstep = bool(p["lockstep"])
        self.start_on_tick = self.lockstep or bool(p["start_on_tick"])
        self.period = float(p["control_period"])
        self.gate = TickGate(self.spec.n_robots, float(p["lockstep_timeout"]))
        self._clock_due: float | None = None  # lockstep: wall time the tick's clock goes out
        self.delays = CommandDelays(self.period, self.dt)
        self.command_count = np.zeros(self.spec.n_robots, dtype=np.int64)
        self._answered = np.zeros(self.spec.n_robots, dtype=bool)  # since the gate opened
        self.commands_between_ticks = 0
        self.history = (StateHistory(float(p["sensor_latency"]))
                        if p["sensor_latency"] > 0 else None)
        if self.history is not None:
            self.history.add(0.0, self.positions, self.velocities)
        self.trails: list[list[tuple[float, float]]] = [[] for _ in self.team]
        self.schedule = Schedule(self.dt, {
            "scan": p["scan_rate"], "mocap": p["mocap_rate"], "odom": p["odom_rate"],
            "goal": p["goal_rate"], "markers": p["marker_rate"], "status": p["status_rate"]})

        self.commands = np.zeros((self.spec.n_robots, 2))
        self.command_time = np.full(self.spec.n_robots, -math.inf)
        cmd_type = TwistStamped if p["cmd_vel_stamped"] else Twist
        self.cmd_subs = []
        self.scan_pubs, self.odom_pubs, self.pose_pubs = [], [], []
        scan_qos = scan_publisher_qos(p["scan_reliability"])
        for i, name in enumerate(self.team):
            self.cmd_subs.append(self.create_subscription(
                cmd_type, topics["cmd_vel"][name], lambda msg, i=i: self._on_cmd(i, msg),
                COMMAND_QOS))
            self.scan_pubs.append(self.create_publisher(
                LaserScan, topics["scan"][name], scan_qos))
            self.odom_pubs.append(self.create_publisher(
                Odometry, topics["odom"][name], COMMAND_QOS))
            self.pose_pubs.append(self.create_publisher(
                PoseStamped, topics["pose"][name], MOCAP_PUBLISHER_QOS))
        self.clock_pub = self.create_publisher(Clock, "/clock", COMMAND_QOS)
        self.goal_pub = self.create_publisher(PointStamped, p["goal_topic"], GOAL_QOS)
        self.truth_pub = self.create_publisher(PoseArray, "/sim/ground_truth", COMMAND_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, "/sim/markers", LATCHED_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, "/sim/status", LATCHED_QOS)
        self.timer = self.create_timer(self.dt / float(p["real_time_factor"]), self._loop)
        self.get_logger().info(
            f"scenario {self.scenario.name} ({self.scenario.source}), team {self.team}, "
            f"physics {self.dt:g} s, real-time factor {p['real_time_factor']:g}, "
            f"{int(p['scan_count'])}-beam scans at {p['scan_rate']:g} Hz")

    def _make_world(self, p: dict[str, Any]) -> Any:
        """The batched world (B = 1) on this scenario, stepping ``physics_dt``.

        One episode: no time limit, no automatic reset (a finished episode stays frozen).
        """
        from mrnav_ros.sim.noise import SimNoise
        from mrnav_ros.sim.world import BatchedWorld

        try:
            noise = SimNoise(action_noise_std=float(p["action_noise_std"]))
        except ConfigError as exc:
            raise StartupError(str(exc)) from None
        return BatchedWorld(self.spec.replace(dt=self.dt), 1, [self.scenario], horizon=None,
                            noise=noise, lidar=False, seed=int(p["seed"]), backend="fused",
                            auto_reset=False)

    # ------------------------------------------------------------------ inputs
    def _on_cmd(self, i: int, msg: Twist | TwistStamped) -> None:
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        self.command_count[i] += 1
        if self.running:
            self.delays.add(self.sim_time)
        if self.lockstep and self.running and self._answered[i]:
            # Lockstep holds each tick's command over its interval, as the batched world
            # does; a second command before the next tick (a watchdog's zero when the node
            # fell behind the racing clock) is counted, not applied.
            self.commands_between_ticks += 1
            return
        self._answered[i] = True
        self.commands[i] = (twist.linear.x, twist.linear.y)
        self.command_time[i] = self.sim_time

    def active_commands(self) -> np.ndarray:
        """Body-frame commands ``(N, 2)``: the latest, or zero when older than cmd_timeout."""
        fresh = (self.sim_time - self.command_time) <= self.params["cmd_timeout"] + 1e-9
        return np.where(fresh[:, None], self.commands, 0.0)

    # ------------------------------------------------------------------ loop
    def _ready(self) -> bool:
        """Whether every robot (and the monitor, if asked) is connected."""
        p = self.params
        if p["wait_for_robots"]:
            if any(s.get_publisher_count() < 1 for s in self.cmd_subs):
                return False
            if any(pub.get_subscription_count() < 1 for pub in self.scan_pubs):
                return False
        if p["wait_for_monitor"] and self.truth_pub.get_subscription_count() < 1:
            return False
        return True

    def _loop(self) -> None:
        if not self.running:
            now = time.monotonic()
            if self._ready():
                if self._ready_since is None:
                    self._ready_since = now
                    self.get_logger().info("robots connected; starting in "
                                           f"{self.params['start_delay']:g} s")
                if now - self._ready_since >= self.params["start_delay"]:
                    self._start(now)
            else:
                self._ready_since = None
            if not self.running:
                # Waiting: time stands still, but everyone gets the current world (~10 Hz);
                # with start_on_tick no ground truth yet (the episode starts at the tick).
                if now - self._wall_idle_publish >= 0.1:
                    self._wall_idle_publish = now
                    self._publish(set(self.schedule.every) | {"clock"}
                                  | (set() if self.start_on_tick else {"truth"}))
                return
        now = time.monotonic()
        if self._clock_due is not None:
            # Lockstep: the tick's sensor data went out first; its clock follows a moment
            # later, so that the data is usually there when the policy ticks (a policy node
            # with tick_sync waits for data that is still late).
            if now < self._clock_due:
                return
            self._clock_due = None
            self.gate.open(self.command_count, now)
            self._answered[:] = False
            self._publish({"clock"})
            return
        if self.gate.waiting:
            if not self.gate.ready(self.command_count, now):
                return
            self._pace_origin = (now, self.sim_time)  # a held gate is no backlog
        # Keep up with real_time_factor when a timer callback came late (at most 4 steps).
        wall0, sim0 = self._pace_origin
        n, drop = pace(now - wall0, self.sim_time - sim0, float(self.params["real_time_factor"]),
                       self.dt, MAX_CATCH_UP)
        for _ in range(n):
            self.step()
            if self._clock_due is not None:
                break
        if drop:
            self._pace_origin = (time.monotonic(), self.sim_time)

    def _start(self, now: float) -> None:
        """Start the episode (p_0 goes out for the monitor), at the first tick if asked."""
        self.running = True
        self._wall_start = now
        self._wall_idle_publish = 0.0
        what = {"clock", "truth"}
        if self.start_on_tick:
            # The policy nodes' timers, created at t = 0, first fire at t = control_period.
            self.sim_time = self.period
            if self.history is not None:  # the team stood still while time jumped
                self.history.jump(self.sim_time)
            what |= set(self.schedule.every)
            if self.lockstep:
                what.discard("clock")
                self._clock_due = now + float(self.params["tick_clock_delay"])
        self._pace_origin = (now, self.sim_time)
        self._publish(what)
        self.get_logger().info(f"simulation running from t={self.sim_time:g} s"
                               + (" in lockstep with the policy ticks" if self.lockstep else ""))

    def step(self) -> None:
        """One physics step: move the team, advance time, publish what is due."""
        if not self.frozen:
            p0 = self.positions.copy()
            commands = self.active_commands()
            out = self.world.step(commands[None].astype(np.float32))
            if bool(out.collided[0]):
                # Name the culprits from the motion; the team stays at p0.
                self._collision(p0, commands)
            else:
                self.positions = out.terminal_positions[0].astype(np.float64)
                self.velocities = self.world.velocities[0].astype(np.float64)
                if bool(out.done[0]):  # success: the only other end without a horizon
                    self._goal_reached()
        self.sim_time = round(self.sim_time + self.dt, 9)
        self.steps += 1
        if self.history is not None:
            self.history.add(self.sim_time, self.positions, self.velocities)
        what = self.schedule.due(self.steps) | {"clock", "truth"}
        if self.lockstep and is_tick(self.sim_time, self.period):
            what.discard("clock")  # _loop sends it after tick_clock_delay and opens the gate
            self._clock_due = time.monotonic() + float(self.params["tick_clock_delay"])
        self._publish(what)

    def _collision(self, p0: np.ndarray, commands: np.ndarray) -> None:
        """Report a collision of the step from ``p0`` and freeze the team there.

        Who collided is recomputed for the report (:func:`collision_report`).
        """
        names, details = collision_report(p0, commands, self.headings, self.dt, self.spec,
                                          self.obstacles, self.team)
        self.collided = sorted(set(self.collided) | set(names))
        self.collision_time = round(self.sim_time + self.dt, 9)
        self.collision_detail = "; ".join(details)
        self.get_logger().error(f"collision at t={self.collision_time:.2f} s: "
                                f"{self.collision_detail}")
        self.velocities = np.zeros_like(self.velocities)
        self.frozen = True  # the episode is over (paper rules); the team stays where it was
        self._publish({"status"})

    def _goal_reached(self) -> None:
        """The centroid entered the goal zone: the world froze the team where it stands."""
        self.goal_reached = True
        self.frozen = True
        self.velocities = np.zeros_like(self.velocities)
        self.get_logger().info(f"goal reached at t={self.sim_time + self.dt:.2f} s; team stopped")
        self._publish({"status"})

    # ------------------------------------------------------------------ outputs
    def _publish(self, what: set[str]) -> None:
        """Publish the outputs named in ``what``, stamped now; ``/clock`` goes out last.

        Sensor readings of time t are sent before the clock reaches t, so a controller whose
        timer fires at t already holds them, as on a robot whose sensors run ahead of its
        control loop. With the clock first, a policy ticking at t could read the scan and
        poses of t - 1/scan_rate (0.1 s, up to 0.07 m behind at v_max).
        """
        stamp = sensor_stamp = time_msg(self.sim_time)
        live = self.positions, self.velocities
        if self.history is not None:  # sensors see the state of sensor_latency ago
            t_sensed, self.positions, self.velocities = self.history.at_latency()
            sensor_stamp = time_msg(t_sensed)
        try:
            # Poses and odometry of the whole team before the scans: a tick that waits for
            # its scan (policy node tick_sync) then finds the poses of the same time.
            for i in range(len(self.team)):
                if "mocap" in what:
                    self.pose_pubs[i].publish(self.mocap_pose(i, sensor_stamp))
                if "odom" in what:
                    self.odom_pubs[i].publish(self.odometry(i, sensor_stamp))
            for i in range(len(self.team)):
                if "scan" in what:
                    self.scan_pubs[i].publish(self.scan(i, sensor_stamp))
        finally:
            self.positions, self.velocities = live
        if "goal" in what:
            goal = PointStamped()
            goal.header.stamp = stamp
            goal.header.frame_id = self.params["world_frame"]
            goal.point.x, goal.point.y = (float(v) for v in self.scenario.goal)
            self.goal_pub.publish(goal)
        if "markers" in what:
            for i, trail in enumerate(self.trails):
                trail.append((float(self.positions[i, 0]), float(self.positions[i, 1])))
                del trail[:-2000]
            self.marker_pub.publish(scene_markers(
                stamp, self.params["world_frame"], self.scenario, self.spec, self.positions,
                self.trails, self.team, self.collided))
        if "status" in what:
            self.status_pub.publish(self.status(stamp))
        if "truth" in what:
            self.truth_pub.publish(self.ground_truth(stamp))
        if "clock" in what and self.params["publish_clock"]:
            self.clock_pub.publish(Clock(clock=stamp))

    def ground_truth(self, stamp: Any) -> PoseArray:
        """The true poses of the team (frame world), in team order."""
        msg = PoseArray()
        msg.header.stamp = stamp
        msg.header.frame_id = self.params["world_frame"]
        for i in range(len(self.team)):
            msg.poses.append(self._pose(self.positions[i], self.headings[i]))
        return msg

    @staticmethod
    def _pose(xy: np.ndarray, yaw: float) -> Pose:
        pose = Pose()
        pose.position.x, pose.position.y = float(xy[0]), float(xy[1])
        pose.orientation.z, pose.orientation.w = _quaternion_z(float(yaw))
        return pose

    def scan(self, i: int, stamp: Any) -> LaserScan:
        """Robot i's RPLIDAR-A2-like scan (teammates as discs of radius R)."""
        p = self.params
        others = [j for j in range(len(self.team)) if j != i]
        circles = np.column_stack([self.positions[others],
                                   np.full(len(others), self.spec.radius)])
        fields = emulate_rplidar_scan(
            self.positions[i], float(self.headings[i]), self.obstacles, circles=circles,
            n=int(p["scan_count"]), angle_min=float(p["scan_angle_min"]),
            mount_yaw=float(p["lidar_mount_yaw"]), range_min=float(p["scan_range_min"]),
            range_max=float(p["scan_range_max"]))
        ranges = fields["ranges"]
        if p["scan_noise_std"] > 0:
            ranges = noisy_ranges(ranges, p["scan_noise_std"], fields["range_min"],
                                  fields["range_max"], self.rng)
        if p["scan_dropout"] > 0:
            ranges = drop_beams(ranges, float(p["scan_dropout"]), self.rng)
        msg = LaserScan()
        msg.header.stamp = stamp
        msg.header.frame_id = p["laser_frame"]
        msg.angle_min = float(fields["angle_min"])
        msg.angle_max = float(fields["angle_max"])
        msg.angle_increment = float(fields["angle_increment"])
        msg.scan_time = 1.0 / float(p["scan_rate"])
        msg.time_increment = msg.scan_time / len(ranges)
        msg.range_min = float(fields["range_min"])
        msg.range_max = float(fields["range_max"])
        msg.ranges = ranges.astype(np.float32).tolist()
        return msg

    def mocap_pose(self, i: int, stamp: Any) -> PoseStamped:
        """Robot i's motion-capture pose (frame world), with optional position noise."""
        xy = self.positions[i]
        std = self.params["mocap_noise_std"]
        if std > 0:
            xy = xy + self.rng.normal(0.0, std, 2)
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.params["world_frame"]
        msg.pose = self._pose(xy, self.headings[i])
        return msg

    def odometry(self, i: int, stamp: Any) -> Odometry:
        """Robot i's odometry: pose from its start pose, twist in base_link (body frame)."""
        xy, yaw, (vx, vy) = odometry(self.positions[i], self.headings[i], self.starts[i],
                                     self.start_headings[i], self.velocities[i])
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = "odom"
        msg.child_frame_id = "base_link"
        msg.pose.pose = self._pose(xy, yaw)
        msg.twist.twist.linear.x = vx
        msg.twist.twist.linear.y = vy
        return msg

    def status(self, stamp: Any) -> DiagnosticArray:
        """The simulator's state; ``collided`` lists robots that collided (empty: none)."""
        wall = max(time.monotonic() - self._wall_start, 1e-9)
        st = DiagnosticStatus()
        st.name = f"{NODE_NAME}: simulator"
        st.hardware_id = self.scenario.name
        if self.collided:
            st.level = DiagnosticStatus.ERROR
            st.message = f"collision: {self.collision_detail}"
        else:
            st.level = DiagnosticStatus.OK
            st.message = ("goal reached: team stopped" if self.goal_reached
                          else "running" if self.running else "waiting for robots")
        values = {
            "scenario": self.scenario.name,
            "fingerprint": self.scenario.fingerprint(),
            "sim_time": f"{self.sim_time:.3f}",
            "steps": str(self.steps),
            "real_time_factor": f"{self.sim_time / wall:.2f}" if self.running else "0",
            "frozen": str(self.frozen).lower(),
            "goal_reached": str(self.goal_reached).lower(),
            "collided": ",".join(self.collided),
            "collision_time": f"{self.collision_time:.3f}",
            "lockstep": str(self.lockstep).lower(),
            "gate_timeouts": str(self.gate.timeouts),
            "gate_wait_ms_median": (f"{1e3 * float(np.median(self.gate.waits)):.2f}"
                                    if self.gate.waits else "nan"),
            "commands": ",".join(str(int(c)) for c in self.command_count),
            "command_delay_steps": self.delays.text(),
            "commands_between_ticks": str(self.commands_between_ticks),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        msg.status = [st]
        return msg


@console_main("mrnav-sim-node")
def main(args: list[str] | None = None) -> int:
    """Console entry point; runs until SIGINT/SIGTERM (exit code 2 if it cannot start)."""
    return run_node(NODE_NAME, SimNode, args)


if __name__ == "__main__":
    sys.exit(main())
