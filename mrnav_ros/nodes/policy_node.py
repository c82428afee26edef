r"""The per-robot policy node: RPLIDAR scan + odometry + mocap poses + team goal -> cmd_vel.

Run one per robot, in the robot's namespace::

    python -m mrnav_ros.nodes.policy_node --ros-args -r __ns:=/robot1 --params-file \
        config/policy_node.yaml

Each control tick (``control_rate``, default 2 Hz = the trained dt) it

1. resamples the latest ``scan`` (sensor_msgs/LaserScan, as Jazzy's ``rplidar_ros`` publishes
   it) to the policy's beams, using the lidar's mounting yaw in ``base_link``;
2. builds the observation with :func:`mrnav_ros.core.observation.observe_robot` from the own
   and teammates' mocap poses (geometry_msgs/PoseStamped, ``vrpn_mocap`` topic names by
   default), the velocity from ``odom`` (nav_msgs/Odometry, twist in ``base_link``) and the
   team goal (PointStamped or PoseStamped, reliable + transient-local);
3. runs the ONNX policy (:class:`mrnav_ros.runtime.policy.OnnxPolicy`), then the lidar safety
   filter (:mod:`mrnav_ros.core.safety`; not in the paper) if the model was trained behind
   one, or as parameter ``safety_filter`` says (``model`` | ``off`` | a margin in metres);
   with ``safety_filter_age`` (on by default) the filter first takes off each clearance the
   way the robot has covered towards it, at the command it is driving, since the tick's scan
   and oldest pose were stamped.
   Before it, the map-free stall escape (:mod:`mrnav_ros.core.escape`; not in the paper), if
   the model's sidecar records one or parameter ``stall_escape`` (``model`` | ``on`` | ``off``)
   asks for it, aims the goal observation at a virtual goal while the team's progress stalls;
   each robot runs its own copy on the same mocap poses, so the team agrees without messages;
   the command gain the sidecar records for the team's size (:mod:`mrnav_ros.core.command_gain`;
   not in the paper) scales the network's output before the clip, unless parameter
   ``command_gain`` is ``off``;
4. publishes ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``cmd_vel_stamped``):
   holonomic ``linear.x``/``linear.y`` in ``base_link``, ``angular.z = 0``, norm <= v_max.

Safety (decided by :mod:`mrnav_ros.nodes.watchdog`, checked also between ticks at
``watchdog_rate``): an input that is older than its timeout or invalid (NaN, ...) makes the
node publish zero at once and at every tick, with a throttled warning naming the input, until
it is fresh again. Zero as well while waiting for the first inputs, once the team centroid is
in the goal zone, and on shutdown (SIGINT or SIGTERM). A missing, corrupt or mismatched model
stops the node at start-up with a clear message (exit code 2).

``status`` (diagnostic_msgs/DiagnosticArray) reports the state every tick with the inference and
processing latencies, and the age of the scan and of the oldest mocap pose that the tick's
observation used (``scan_age_ms``, ``pose_age_ms``: tick time minus the messages' stamps, in the
node's clock). With ``tick_sync`` a tick waits for a scan, mocap pose, (with
``velocity_source: odom``) odometry message or goal stream (the guide node's points with its
``tick_sync``; a latched goal never waits) that is overdue (:mod:`mrnav_ros.nodes.tick_sync`;
the sim-in-the-loop evaluation sets it; ``tick_sync_released`` in the status counts what
released the deferred ticks). Runtime
imports: rclpy, message packages, numpy, onnxruntime (via the runtime module) and the numpy-only
core; never torch or numba.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from mrnav_ros.console import console_main
from mrnav_ros.core.command_gain import CommandGainError, parse_gain_choice
from mrnav_ros.core.escape import EscapeConfigError, StallEscape, parse_escape_choice
from mrnav_ros.core.safety import SafetyFilterError, parse_safety_choice
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.memory import RESET_DISTANCE, RESET_JUMP, PolicyMemory
from mrnav_ros.nodes.parameters import (
    TEAM_PARAMETERS,
    declare_parameters,
    default_robot_name,
    load_team_spec,
    pose_topics,
    positive,
    team_names,
)
from mrnav_ros.nodes.policy_tick import policy_command, status_values
from mrnav_ros.nodes.qos import COMMAND_QOS, SENSOR_QOS, STATUS_QOS, subscribe_goal
from mrnav_ros.nodes.tick_sync import ScanFreshness
from mrnav_ros.nodes.watchdog import (
    Decision,
    GoalLatch,
    InputProblem,
    InputWatchdog,
    LatencyWindow,
    PolicyState,
    Throttle,
    decide,
    goal_point,
    safe_command,
    scan_problem,
    stamp_seconds,
    take_pose,
)
from mrnav_ros.resources import ResourceNotFound, model_path

__all__ = ["PolicyNode", "StartupError", "main"]

NODE_NAME = "mrnav_policy"


class PolicyNode(Node):
    """One robot's learned navigation policy as a ROS 2 node (see the module docstring).

    Args:
        policy: an already loaded policy (tests, benchmark); default: load ``model_path``.
        **kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
            ``cli_args``, ``namespace``).

    Raises:
        StartupError: bad parameters, or the model cannot be used with the team spec.
    """

    def __init__(self, policy: Any = None, **kwargs: Any) -> None:
        """Declare parameters, load spec and model, create subscriptions, publishers, timers."""
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        try:
            self._setup(policy)
        except BaseException:
            self.destroy_node()
            raise

    def _setup(self, policy: Any) -> None:
        p = self._declare_parameters()
        self.spec = load_team_spec(p["team_config"])
        self.robot_name = p["robot_name"] or default_robot_name(self.get_namespace())
        team = team_names(p["team"], self.spec)
        if self.robot_name not in team:
            raise StartupError(f"robot_name {self.robot_name!r} is not in team {team}")
        self.team = team
        self.teammates = [name for name in team if name != self.robot_name]
        self.control_period = 1.0 / positive(p, "control_rate")
        self.v_max = p["v_max"] if p["v_max"] > 0 else self.spec.v_max
        if not (math.isfinite(self.v_max) and self.v_max <= self.spec.v_max + 1e-9):
            raise StartupError(f"v_max {self.v_max} must be <= the team spec's v_max "
                               f"{self.spec.v_max} (the policy was trained with that limit)")
        self.mount_yaw = float(p["lidar_mount_yaw"])
        self.min_coverage = float(p["min_scan_coverage"])
        self.allow_nan = bool(p["allow_nan_ranges"])
        self.velocity_source = p["velocity_source"]
        if self.velocity_source not in ("odom", "command"):
            raise StartupError("velocity_source must be 'odom' or 'command', got "
                               f"{self.velocity_source!r}")
        goal_type = p["goal_type"]
        if goal_type not in ("point", "pose"):
            raise StartupError(f"goal_type must be 'point' or 'pose', got {goal_type!r}")
        self.stamped = bool(p["cmd_vel_stamped"])
        self.base_frame = p["base_frame"]
        self.world_frame = p["world_frame"]
        self.tick_on_scan = bool(p["tick_on_scan"])
        self.tick_sync = bool(p["tick_sync"])
        self.safety_age = bool(p["safety_filter_age"])
        self.freshness = {"scan": ScanFreshness(),
                          **{f"pose {name}": ScanFreshness() for name in team}}
        if self.velocity_source == "odom":  # o_v comes from odometry: a late one counts too
            self.freshness["odom"] = ScanFreshness()
        # A goal stream (the guide node's points, one per tick with its tick_sync, stamped
        # with the tick: age 0) counts too; a latched goal has one stamp and is never overdue.
        self.freshness["goal"] = ScanFreshness(usual_age=0.0)
        self._odom_stamp = math.nan
        self._goal_stamp = math.nan
        self._tick_pending = False
        self._pending_since = 0.0
        self._pending_clock = -math.inf
        self.deferred = {"scan": 0, "pose": 0, "odom": 0, "goal": 0, "clock": 0, "timeout": 0}
        self.tick_sync_timeout = float(p["tick_sync_timeout"])

        try:
            safety = parse_safety_choice(p["safety_filter"])
        except SafetyFilterError as exc:
            raise StartupError(f"parameter safety_filter: {exc}") from None
        try:
            escape_choice = parse_escape_choice(p["stall_escape"])
        except EscapeConfigError as exc:
            raise StartupError(f"parameter stall_escape: {exc}") from None
        try:
            gain_choice = parse_gain_choice(p["command_gain"])
        except CommandGainError as exc:
            raise StartupError(f"parameter command_gain: {exc}") from None
        self.policy = policy if policy is not None else \
            self._load_policy(p["model_path"], safety, escape_choice, gain_choice)
        escape = getattr(self.policy, "escape", None) if escape_choice == "model" \
            else escape_choice
        self.escape = None if escape is None else StallEscape(escape)
        """The stall escape's state (None: off); it advances once per driving tick."""
        self.memory = PolicyMemory(self.policy, positive(p, "memory_reset_distance"),
                                   positive(p, "memory_reset_jump"))
        """A recurrent model's state and its reset rule (nodes.memory)."""
        self.model_name = str(getattr(self.policy, "path", p["model_path"]))
        sf = getattr(self.policy, "safety", None)
        self.safety_name = "off" if sf is None else \
            f"margin {sf.margin:g} m, {sf.n_project} projections, teammates {sf.teammates}"

        # Inputs: watchdog names, latest values.
        timeout = positive(p, "input_timeout")
        timeouts = {"scan": timeout, "pose " + self.robot_name: timeout}
        timeouts.update({"pose " + name: timeout for name in self.teammates})
        timeouts["goal"] = float(p["goal_timeout"])
        if self.velocity_source == "odom":
            timeouts["odom"] = timeout
        self.watchdog = InputWatchdog(timeouts)
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._pose_stamps: dict[str, float] = {}
        self.observation_age = (math.nan, math.nan)  # (scan, oldest pose) at the last tick [s]
        self._goal: np.ndarray | None = None
        self._scan: LaserScan | None = None
        self.last_beams: np.ndarray | None = None
        self._odom_vel = np.zeros(2)
        self._last_command = (0.0, 0.0)
        self.goal_latch = GoalLatch(self.spec.goal_eps)
        self.decision = Decision(PolicyState.WAITING)
        self.ticks = 0
        self.inference = LatencyWindow()
        self.processing = LatencyWindow()
        self._warn = Throttle(float(p["warn_period"]))
        self._last_tick = -math.inf

        # Publishers.
        cmd_type = TwistStamped if self.stamped else Twist
        self.cmd_pub = self.create_publisher(cmd_type, p["cmd_vel_topic"], COMMAND_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, p["status_topic"], STATUS_QOS)

        # Subscriptions: sensor streams with sensor-data QoS (matches reliable and best effort).
        self.create_subscription(LaserScan, p["scan_topic"], self._on_scan, SENSOR_QOS)
        if self.velocity_source == "odom":
            self.create_subscription(Odometry, p["odom_topic"], self._on_odom, SENSOR_QOS)
        self.pose_topics = pose_topics(p["pose_topic_format"], team)
        for name, topic in self.pose_topics.items():
            self.create_subscription(PoseStamped, topic,
                                     lambda msg, name=name: self._on_pose(name, msg), SENSOR_QOS)
        goal_msg = PointStamped if goal_type == "point" else PoseStamped
        subscribe_goal(self, goal_msg, p["goal_topic"], self._on_goal)

        self.control_timer = None
        if not self.tick_on_scan:
            self.control_timer = self.create_timer(self.control_period, self.tick)
        self.watchdog_timer = self.create_timer(
            1.0 / positive(p, "watchdog_rate"), self.check_inputs)
        if self.tick_sync:  # a deferred tick waits tick_sync_timeout wall seconds at most
            from rclpy.clock import Clock, ClockType

            self.create_timer(0.005, self._release_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"{self.robot_name}: model {self.model_name}, team {team}, control "
            f"{1.0 / self.control_period:g} Hz, input timeout {timeout:g} s, v_max "
            f"{self.v_max:g} m/s, cmd_vel {'TwistStamped' if self.stamped else 'Twist'}, "
            f"safety filter {self.safety_name}, stall escape "
            f"{'off' if self.escape is None else self.escape.config.to_dict()}, command gain "
            f"{getattr(self.policy, 'gain', 1.0):g}")

    # ----------------------------------------------------------------------------- setup
    def _declare_parameters(self) -> dict[str, Any]:
        """Declare every parameter with its default; return their values."""
        defaults: dict[str, Any] = {
            "robot_name": "",
            **TEAM_PARAMETERS,
            "scan_topic": "scan",
            "odom_topic": "odom",
            "cmd_vel_topic": "cmd_vel",
            "status_topic": "status",
            "goal_type": "point",
            "model_path": "mrnav_policy.onnx",
            "control_rate": 2.0,
            "watchdog_rate": 20.0,
            "input_timeout": 0.5,
            "goal_timeout": 0.5,
            "velocity_source": "odom",
            "v_max": 0.0,
            "lidar_mount_yaw": 0.0,
            "min_scan_coverage": 1.0,
            "allow_nan_ranges": False,
            "cmd_vel_stamped": False,
            "base_frame": "base_link",
            "world_frame": "world",
            "tick_on_scan": False,
            "tick_sync": False,
            "tick_sync_timeout": 0.5,
            "warn_period": 2.0,
            "safety_filter": "model",
            "safety_filter_age": True,
            "stall_escape": "model",
            "command_gain": "model",
            "memory_reset_distance": RESET_DISTANCE,
            "memory_reset_jump": RESET_JUMP,
        }
        return declare_parameters(self, defaults, text_numbers=("safety_filter",))

    def _load_policy(self, name: str, safety: Any = "model", escape: Any = "model",
                     gain: Any = "model") -> Any:
        from mrnav_ros.runtime.policy import ModelError, OnnxPolicy

        try:
            path = model_path(name)
        except ResourceNotFound as exc:
            raise StartupError(f"model not found: {exc}. Train and export one "
                               "(models/mrnav_policy.onnx) or set model_path.") from None
        try:
            return OnnxPolicy.load(Path(path), self.spec, safety=safety, escape=escape,
                                   gain=gain)
        except ModelError as exc:
            raise StartupError(f"model {path} cannot be used: {exc}") from None

    # ------------------------------------------------------------------------- callbacks
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_scan(self, msg: LaserScan) -> None:
        now = self._now()
        ranges = np.asarray(msg.ranges, dtype=np.float32)
        problem = scan_problem(ranges, msg.angle_min, msg.angle_increment, self.allow_nan,
                               angle_max=msg.angle_max, range_min=msg.range_min,
                               range_max=msg.range_max)
        self._scan = msg
        self.watchdog.mark("scan", now, not problem, problem)
        if self._arrived("scan", stamp_seconds(msg), "scan"):
            return
        if self.tick_on_scan and now - self._last_tick >= self.control_period * 0.999:
            self.tick()

    def _on_odom(self, msg: Odometry) -> None:
        v = msg.twist.twist.linear
        ok = math.isfinite(v.x) and math.isfinite(v.y)
        if ok:
            self._odom_vel = np.array([v.x, v.y])
        self.watchdog.mark("odom", self._now(), ok, "" if ok else "twist contains NaN or inf")
        if ok and "odom" in self.freshness:
            self._odom_stamp = stamp_seconds(msg)
            self._arrived("odom", self._odom_stamp, "odom")

    def _on_pose(self, name: str, msg: PoseStamped) -> None:
        pose = take_pose(self.watchdog, "pose " + name, self._now(), msg)
        if pose is not None:
            self._poses[name] = pose
            self._pose_stamps[name] = stamp_seconds(msg)
            self._arrived("pose " + name, self._pose_stamps[name], "pose")

    def _arrived(self, stream: str, stamp: float, reason: str) -> bool:
        """A ``stream`` message stamped ``stamp`` came: whether a deferred tick then ran.

        The deferred tick runs (counted under ``reason``) once no input holds it back.
        """
        self.freshness[stream].scan(stamp)
        if self._tick_pending and not self._overdue(self._now()):
            self._run_deferred(reason)
            return True
        return False

    def _overdue(self, now: float) -> bool:
        """tick_sync: whether the scan, a mocap pose or odometry is overdue (nodes.tick_sync)."""
        return any(f.overdue(now) for f in self.freshness.values())

    def _on_goal(self, msg: PointStamped | PoseStamped) -> None:
        goal = goal_point(msg, self.world_frame)
        if isinstance(goal, str):
            self.watchdog.mark("goal", self._now(), False, goal)
            return
        self._goal = goal
        self.watchdog.mark("goal", self._now())
        self._goal_stamp = stamp_seconds(msg)
        self._arrived("goal", self._goal_stamp, "goal")

    # ---------------------------------------------------------------------------- control
    def _decide(self, now: float) -> Decision:
        """The watchdog's verdict at ``now`` including the goal check."""
        problems = self.watchdog.problems(now)
        reached = False
        if not problems:
            positions = np.array([self._poses[name][:2] for name in self.team])
            reached = self.goal_latch.update(positions, self._goal)
        return decide(problems, reached)

    def _compute_action(self, age: float = 0.0
                        ) -> tuple[np.ndarray | None, InputProblem | None]:
        """Resample, observe, infer (:func:`policy_command`): ``(action, problem)``.

        ``age``: how old the observation is [s], for the safety filter.
        """
        scan = self._scan
        velocity = self._odom_vel if self.velocity_source == "odom" else \
            np.asarray(self._last_command)
        mates = np.array([self._poses[name][:2] for name in self.teammates])
        goal = self._goal
        if self.escape is not None:  # the whole team's centroid, as every teammate sees it
            centroid = np.mean([self._poses[name][:2] for name in self.team], axis=0)
            try:
                goal = self.escape.target(centroid, goal)
            except ValueError as exc:  # a non-finite pose or goal: no command from it
                return None, InputProblem("observation", "invalid", None, str(exc))
        memory = self.memory.hidden_size > 0
        if memory:  # the team goal, not the escape's virtual one, marks an episode
            self.memory.before_tick(self._goal, np.asarray(self._poses[self.robot_name][:2]))
        out = policy_command(self.policy, self.spec, scan.ranges, scan.angle_min,
                             scan.angle_increment, scan.range_min, scan.range_max,
                             self.mount_yaw, self.min_coverage, self._poses[self.robot_name],
                             mates, velocity, goal, self.v_max,
                             self.memory.state if memory else None, age,
                             np.asarray(self._last_command, dtype=np.float64))
        if out.state is not None:  # only a tick that commands the policy's action advances h
            self.memory.commit(out.state)
        self.last_beams = out.beams
        if out.inference is not None:
            self.inference.add(out.inference)
        return out.action, out.problem

    def tick(self, force: bool = False) -> None:
        """One control step: decide, compute the action if driving, publish command + status.

        ``processing`` times steps 1-3 (resampling, observation, inference) of driving ticks.
        With ``tick_sync``, a tick (not ``force``) while an input is overdue waits for it.
        """
        now = self._now()
        if self.tick_sync and not force and self._overdue(now):
            self._tick_pending = True
            self._pending_since = time.monotonic()
            self._pending_clock = now
            return
        self._tick_pending = False
        self._last_tick = now
        self.ticks += 1
        decision = self._decide(now)
        action = None
        if decision.drive:
            scan_stamp = stamp_seconds(self._scan)
            self.observation_age = (now - scan_stamp, now - min(
                self._pose_stamps.get(name, math.nan) for name in self.team))
            # The filter allows for how far the robot has moved since its inputs were sensed.
            age = max((a for a in self.observation_age if math.isfinite(a) and a > 0),
                      default=0.0) if self.safety_age else 0.0
            start = time.perf_counter()
            action, problem = self._compute_action(age)
            self.processing.add(time.perf_counter() - start)
            self.freshness["scan"].tick_age(self.observation_age[0])
            for name in self.team:
                self.freshness["pose " + name].tick_age(
                    now - self._pose_stamps.get(name, math.nan))
            if "odom" in self.freshness:
                self.freshness["odom"].tick_age(now - self._odom_stamp)
            self.freshness["goal"].tick_age(now - self._goal_stamp)
            if problem is not None:
                decision = Decision(PolicyState.STALE, (problem,))
        self._set_decision(decision, now)
        self.publish_command(safe_command(action, self.v_max, decision.drive))
        self.publish_status()

    def _run_deferred(self, reason: str) -> None:
        """Run the deferred tick now; ``reason`` (a key of ``deferred``) is counted."""
        self.deferred[reason] += 1
        self.tick(force=True)

    def _release_tick(self) -> None:
        if self._tick_pending and \
                time.monotonic() - self._pending_since >= self.tick_sync_timeout:
            self._run_deferred("timeout")

    def check_inputs(self) -> None:
        """Between ticks: stop at once when an input goes stale (zero within the timeout).

        Not while a tick is deferred (``tick_sync``): that tick commands its interval, zero
        too if an input is still stale when it runs. A zero sent while it waits would reach
        a lockstep simulator's gate first and be taken as the tick's command.
        """
        if self._tick_pending:
            if self._now() > self._pending_clock:
                self._run_deferred("clock")  # a deferred tick waits until the clock moves on
            return
        if self.decision.state is not PolicyState.DRIVING:
            return
        decision = self._decide(self._now())
        if not decision.drive:
            self._set_decision(decision, self._now())
            self.publish_command((0.0, 0.0))
            self.publish_status()

    def _set_decision(self, decision: Decision, now: float) -> None:
        """Log state changes; a throttled warning while not driving for a bad input."""
        previous = self.decision
        self.decision = decision
        changed = (decision.state is not previous.state
                   or {p.name for p in decision.problems} != {p.name for p in previous.problems})
        log = self.get_logger()
        if decision.state is PolicyState.STALE:
            if changed:
                self._warn.reset()
            if self._warn.ready(now):
                log.warning(f"{self.robot_name}: commanding zero velocity: {decision.describe()}")
        elif changed:
            if decision.state is PolicyState.WAITING:
                log.info(f"{self.robot_name}: {decision.describe()}")
            else:
                log.info(f"{self.robot_name}: {decision.state.value}")

    def publish_command(self, command: tuple[float, float]) -> None:
        """Publish a body-frame velocity (already guarded by :func:`safe_command`)."""
        vx, vy = safe_command(command, self.v_max)
        self._last_command = (vx, vy)
        twist = Twist()
        twist.linear.x = vx
        twist.linear.y = vy
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = self.base_frame
            msg.twist = twist
            self.cmd_pub.publish(msg)
        else:
            self.cmd_pub.publish(twist)

    def publish_status(self) -> None:
        """Publish the DiagnosticArray describing the current state and latencies."""
        d = self.decision
        status = DiagnosticStatus()
        status.level = (DiagnosticStatus.OK if d.state in (PolicyState.DRIVING,
                                                           PolicyState.GOAL_REACHED)
                        else DiagnosticStatus.WARN)
        status.name = f"{self.get_fully_qualified_name()}: policy"
        status.message = d.describe()
        status.hardware_id = self.robot_name
        values = status_values(d, self._last_command, self.ticks, self.inference,
                               self.processing, self.observation_age, self.model_name,
                               self.safety_name)
        values["stall_escape"] = self._escape_status()
        values["memory_resets"] = self.memory.describe()
        values["tick_sync_released"] = (" ".join(f"{k}={v}" for k, v in self.deferred.items())
                                        if self.tick_sync else "off")
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self.status_pub.publish(msg)

    def _escape_status(self) -> str:
        """The ``stall_escape`` status value: off, or the escape's state."""
        esc = self.escape
        if esc is None:
            return "off"
        if esc.escaping[0]:
            x, y = esc.virtual[0]
            return (f"escaping to ({x:.2f}, {y:.2f}), {int(esc.remaining[0])} steps left, "
                    f"escape {int(esc.escapes[0])}")
        return f"heading for the goal, {int(esc.stalled[0])} steps without progress"

    def stop(self, timeout: float = 1.0) -> None:
        """Publish zero velocity and wait (up to ``timeout`` s) until subscribers have it."""
        self.decision = Decision(PolicyState.WAITING)
        try:
            self.publish_command((0.0, 0.0))
            self.cmd_pub.wait_for_all_acked(Duration(seconds=timeout))
        except Exception as exc:  # noqa: BLE001 - shutting down: report, never raise
            print(f"{NODE_NAME}: could not publish the final zero velocity: {exc}",
                  file=sys.stderr)


@console_main("mrnav-policy-node")
def main(args: list[str] | None = None) -> int:
    """Console entry point; returns 2 when the node cannot start."""
    return run_node(NODE_NAME, PolicyNode, args, on_stop=PolicyNode.stop)


if __name__ == "__main__":
    sys.exit(main())
