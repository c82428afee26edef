"""Test helpers for the ROS nodes: private domains, tiny ONNX models, message builders, harness.

Not a conftest (pytest's conftest.py belongs to the infra); tests ``import ros_testing``.

- :func:`domain_lease` hands out a ROS_DOMAIN_ID nobody else on this machine holds (lock files
  under the temp dir), so every integration test runs on its own DDS domain.
- :func:`write_linear_policy` writes a small ONNX model ``action = obs @ W + b`` with the
  sidecar :class:`mrnav_ros.runtime.policy.OnnxPolicy` checks (onnx helper API, no torch).
- :class:`WorldHarness` is an rclpy node that plays the robot's world: it publishes /clock,
  scans, odometry, mocap poses and the team goal, and records cmd_vel and status.
- :class:`NodeProcess` runs a node module in a subprocess of its own process group, with its
  log in a file, and stops it with SIGTERM (SIGKILL as a last resort).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.spec import TeamSpec

REPO = Path(__file__).resolve().parent.parent
MAX_SPINS = 600


# ----------------------------------------------------------------------------- domains
def domain_lease(first: int = 1, last: int = 100) -> contextlib.AbstractContextManager[int]:
    """A ROS domain id in ``first..last`` not leased by any other test or loop run here.

    :func:`mrnav_ros.evaluation.processes.domain_lease`: an exclusive flock on a file in the
    shared lock folder, dropped when the block ends (or the process dies); the session's own
    ``ROS_DOMAIN_ID`` is skipped.
    """
    from mrnav_ros.evaluation.processes import domain_lease as lease

    return lease(first=first, last=last)


@contextlib.contextmanager
def private_context(domain: int | None = None) -> Iterator[Any]:
    """An initialised rclpy Context on ``domain`` (default: a leased private one)."""
    import rclpy
    from rclpy.context import Context

    with contextlib.ExitStack() as stack:
        if domain is None:
            domain = stack.enter_context(domain_lease())
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        try:
            yield context
        finally:
            rclpy.try_shutdown(context=context)


def ros_env(domain: int) -> dict[str, str]:
    """The environment for a node subprocess on ``domain`` (localhost-only discovery)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(REPO)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="mrnav-roslog-"))
    env["PYTHONUNBUFFERED"] = "1"
    return env


# ------------------------------------------------------------------------- ONNX models
def write_linear_policy(folder: Path, spec: TeamSpec, weight: np.ndarray | None = None,
                        bias: Sequence[float] = (0.0, 0.0), name: str = "linear") -> Path:
    """Write ``<folder>/<name>.onnx`` computing ``action = obs @ weight + bias`` + its sidecar.

    ``weight`` is ``(obs_dim, 2)`` (default zeros). Returns the .onnx path. The sidecar has
    the keys :meth:`OnnxPolicy.load` checks (format, version, sha256, team_spec, the
    observation and action descriptions) and is stamped (:func:`train.sidecar.stamp`).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from mrnav_ros.core.observation import action_description, observation_description
    from mrnav_ros.runtime.policy import (
        FORMAT_VERSION,
        INPUT_NAME,
        OUTPUT_NAME,
        SIDECAR_FORMAT,
    )
    from mrnav_ros.train.sidecar import stamp

    folder.mkdir(parents=True, exist_ok=True)
    if weight is None:
        weight = np.zeros((spec.obs_dim, 2))
    weight = np.asarray(weight, dtype=np.float32)
    assert weight.shape == (spec.obs_dim, 2), weight.shape
    graph = helper.make_graph(
        [helper.make_node("MatMul", [INPUT_NAME, "W"], ["xw"]),
         helper.make_node("Add", ["xw", "b"], [OUTPUT_NAME])],
        "linear_policy",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", spec.obs_dim])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", 2])],
        initializer=[numpy_helper.from_array(weight, "W"),
                     numpy_helper.from_array(np.asarray(bias, dtype=np.float32), "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path = folder / f"{name}.onnx"
    onnx.save(model, str(path))
    sidecar = {
        "format": SIDECAR_FORMAT,
        "format_version": FORMAT_VERSION,
        "onnx_file": path.name,
        "input": INPUT_NAME,
        "output": OUTPUT_NAME,
        "obs": observation_description(spec),
        "action": action_description(spec),
        "team_spec": spec.to_dict(),
        "training": {"note": "test model: a fixed linear map, not a trained policy"},
    }
    return stamp(path, sidecar)


def goal_seeking_weight(spec: TeamSpec, gain: float = 1.0) -> np.ndarray:
    """``(obs_dim, 2)`` weights making ``action = gain * o_g`` (drive toward the goal)."""
    from mrnav_ros.core.observation import obs_slices

    w = np.zeros((spec.obs_dim, 2))
    g = obs_slices(spec).goal
    w[g.start, 0] = gain
    w[g.start + 1, 1] = gain
    return w


def centroid_seeking_weight(spec: TeamSpec, gain: float = 1.0) -> np.ndarray:
    """``(obs_dim, 2)`` weights making ``action = gain * (goal - team centroid)``.

    ``goal - centroid = o_g - mean over teammates of o_m * (N-1)/N``, linear in the
    observation: every robot commands the same world velocity, so the formation translates
    rigidly toward the goal. A plumbing test policy for obstacle-free scenes, not a navigator.
    """
    from mrnav_ros.core.observation import obs_slices

    s = obs_slices(spec)
    w = np.zeros((spec.obs_dim, 2))
    w[s.goal.start, 0] = w[s.goal.start + 1, 1] = gain
    n = spec.n_robots
    for k in range(s.mates.start, s.mates.stop, 2):
        w[k, 0] = w[k + 1, 1] = -gain / n
    return w


def write_scenario(path: Path, obstacles: Sequence[Sequence[Sequence[float]]] = (),
                   starts: Sequence[Sequence[float]] = ((2.0, 5.0), (1.2, 5.8), (1.2, 4.2)),
                   goal: Sequence[float] = (6.0, 5.0), name: str | None = None) -> Path:
    """Write a scenario YAML (the ``core.scenarios`` schema) and return its path."""
    import yaml

    data = {"name": name or path.stem,
            "obstacles": [{"vertices": [list(map(float, v)) for v in poly]} for poly in obstacles],
            "starts": [list(map(float, p)) for p in starts], "goal": list(map(float, goal))}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def lidar_sum_weight(spec: TeamSpec, gain: float = 1.0) -> np.ndarray:
    """``(obs_dim, 2)`` weights making ``action = gain * (sum of beams, 0)``.

    A NaN anywhere in the beams would reach the action, which the node must never publish.
    """
    from mrnav_ros.core.observation import obs_slices

    w = np.zeros((spec.obs_dim, 2))
    w[obs_slices(spec).lidar, 0] = gain
    return w


# ---------------------------------------------------------------------- messages
def scan_msg(ranges: Sequence[float] | np.ndarray, angle_min: float = -math.pi,
             angle_increment: float | None = None, range_min: float = 0.15,
             range_max: float = 12.0, frame: str = "laser") -> Any:
    """A sensor_msgs/LaserScan; the default increment spreads the beams over the full circle."""
    from sensor_msgs.msg import LaserScan

    ranges = np.asarray(ranges, dtype=np.float32)
    n = ranges.size
    if angle_increment is None:
        angle_increment = 2.0 * math.pi / max(n - 1, 1)
    msg = LaserScan()
    msg.header.frame_id = frame
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min + angle_increment * max(n - 1, 0))
    msg.scan_time = 0.1
    msg.time_increment = 0.1 / max(n, 1)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = ranges.tolist()
    return msg


def pose_msg(x: float, y: float, yaw: float = 0.0, frame: str = "world") -> Any:
    """A geometry_msgs/PoseStamped at ``(x, y)`` with heading ``yaw``."""
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.orientation.z = math.sin(yaw / 2.0)
    msg.pose.orientation.w = math.cos(yaw / 2.0)
    return msg


def point_msg(x: float, y: float, frame: str = "world") -> Any:
    """A geometry_msgs/PointStamped."""
    from geometry_msgs.msg import PointStamped

    msg = PointStamped()
    msg.header.frame_id = frame
    msg.point.x = float(x)
    msg.point.y = float(y)
    return msg


def spin_until(executor: Any, done: Callable[[], bool], between: Callable[[], None] | None = None,
               max_spins: int = MAX_SPINS, timeout_sec: float = 0.02) -> bool:
    """Spin until ``done()`` or ``max_spins`` turns (a bound, not a timing assertion)."""
    for _ in range(max_spins):
        if done():
            return True
        if between is not None:
            between()
        executor.spin_once(timeout_sec=timeout_sec)
    return done()


# ---------------------------------------------------------------------- the harness
TEAM = ("robot1", "robot2", "robot3")
DEFAULT_POSITIONS = ((2.0, 5.0), (1.0, 5.8), (1.0, 4.2))


class WorldHarness:
    """The policy node's world as one rclpy node: /clock, scan, odom, poses, goal; cmd_vel in.

    Args:
        context: the rclpy context.
        robot: the robot whose scan/odom/cmd_vel are published/recorded.
        scan_reliable: publish the scan reliable (like rplidar_ros) or best effort.
        pose_best_effort: publish mocap poses best effort (like vrpn_mocap) or reliable.
        stamped: record ``cmd_vel`` as TwistStamped (else Twist).
        goal_qos: the goal publisher's QoS (default latched, ``qos.GOAL_QOS``; ``"default"``:
            rclpy's default, reliable and volatile, as RViz and most scripts publish).
        goal_pose: publish the goal as a PoseStamped on ``/goal_pose`` (RViz's "2D Goal Pose").
        goal_frame: the goal's ``header.frame_id``.
    """

    def __init__(self, context: Any, robot: str = "robot1", scan_reliable: bool = True,
                 pose_best_effort: bool = True, stamped: bool = True, goal_qos: Any = None,
                 goal_pose: bool = False, goal_frame: str = "world") -> None:
        """Create the publishers and the cmd_vel/status recorders."""
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, PoseStamped, Twist, TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import LaserScan

        from mrnav_ros.nodes import qos

        self.node = Node("world_harness", context=context)
        self.robot = robot
        self._types = {"clock": Clock, "scan": LaserScan, "odom": Odometry,
                       "goal": PoseStamped if goal_pose else PointStamped,
                       **{f"pose {n}": PoseStamped for n in TEAM}}
        self._topics = {"clock": "/clock", "scan": f"/{robot}/scan", "odom": f"/{robot}/odom",
                        "goal": "/goal_pose" if goal_pose else "/team/goal",
                        **{f"pose {n}": f"/vrpn_mocap/{n}/pose" for n in TEAM}}
        self.goal_pose = goal_pose
        self.goal_frame = goal_frame
        pose_qos = qos.MOCAP_PUBLISHER_QOS if pose_best_effort else qos.SCAN_PUBLISHER_QOS
        goal_qos = qos.GOAL_QOS if goal_qos is None else 10 if goal_qos == "default" else goal_qos
        self._qos = {"clock": qos.COMMAND_QOS, "odom": qos.COMMAND_QOS, "goal": goal_qos,
                     "scan": qos.SCAN_PUBLISHER_QOS if scan_reliable
                     else qos.MOCAP_PUBLISHER_QOS, **{f"pose {n}": pose_qos for n in TEAM}}
        self.pubs = {name: self._make_pub(name) for name in self._types}
        self.clock_pub = self.pubs["clock"]
        self.scan_pub = self.pubs["scan"]
        self.pose_pubs = {name: self.pubs[f"pose {name}"] for name in TEAM}
        self.commands: list[tuple[float, float, float]] = []
        self.statuses: list[Any] = []
        self.stamped = stamped
        if stamped:
            self.node.create_subscription(TwistStamped, f"/{robot}/cmd_vel", self._on_stamped,
                                          qos.COMMAND_QOS)
        else:
            self.node.create_subscription(Twist, f"/{robot}/cmd_vel", self._on_twist,
                                          qos.COMMAND_QOS)
        self.node.create_subscription(DiagnosticArray, f"/{robot}/status",
                                      self.statuses.append, 10)
        self.t = 0.0
        self.positions = {name: p for name, p in zip(TEAM, DEFAULT_POSITIONS, strict=True)}
        self.goal = (8.0, 5.0)
        self.ranges = np.full(720, np.inf, dtype=np.float32)
        self.streams = {"clock", "scan", "odom", "goal", *(f"pose {n}" for n in TEAM)}
        self.scan_override: Any = None

    def _make_pub(self, name: str) -> Any:
        return self.node.create_publisher(self._types[name], self._topics[name],
                                          self._qos[name])

    def kill(self, name: str) -> None:
        """Stop stream ``name`` the way a dying driver does: its publisher goes away."""
        self.streams = self.streams - {name}
        self.node.destroy_publisher(self.pubs.pop(name))

    def revive(self, name: str) -> None:
        """Start stream ``name`` again with a new publisher."""
        self.pubs[name] = self._make_pub(name)
        if name.startswith("pose "):
            self.pose_pubs[name[5:]] = self.pubs[name]
        self.streams = self.streams | {name}

    def matched(self) -> bool:
        """Whether every publisher has a subscriber and cmd_vel has a publisher."""
        return all(pub.get_subscription_count() >= 1 for pub in self.pubs.values()) and \
            self.node.count_publishers(f"/{self.robot}/cmd_vel") >= 1

    def _on_stamped(self, msg: Any) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.commands.append((stamp, msg.twist.linear.x, msg.twist.linear.y))
        self._check(msg.twist)

    def _on_twist(self, msg: Any) -> None:
        self.commands.append((math.nan, msg.linear.x, msg.linear.y))
        self._check(msg)

    @staticmethod
    def _check(twist: Any) -> None:
        assert twist.angular.z == 0.0 and twist.linear.z == 0.0

    def publish(self, streams: set[str] | None = None) -> None:
        """Publish the current world on ``streams`` (default: every enabled stream)."""
        from builtin_interfaces.msg import Time
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock

        streams = self.streams if streams is None else streams
        sec = int(math.floor(self.t))
        stamp = Time(sec=sec, nanosec=int(round((self.t - sec) * 1e9)) % 1_000_000_000)
        if "clock" in streams:
            self.pubs["clock"].publish(Clock(clock=stamp))
        if "scan" in streams:
            msg = self.scan_override if self.scan_override is not None else scan_msg(self.ranges)
            msg.header.stamp = stamp
            self.pubs["scan"].publish(msg)
        if "odom" in streams:
            odom = Odometry()
            odom.header.stamp = stamp
            odom.header.frame_id = "odom"
            odom.child_frame_id = "base_link"
            self.pubs["odom"].publish(odom)
        for name in TEAM:
            if f"pose {name}" in streams:
                msg = pose_msg(*self.positions[name])
                msg.header.stamp = stamp
                self.pose_pubs[name].publish(msg)
        if "goal" in streams:
            msg = pose_msg(*self.goal) if self.goal_pose else point_msg(*self.goal)
            msg.header.stamp = stamp
            msg.header.frame_id = self.goal_frame
            self.pubs["goal"].publish(msg)

    def advance(self, executor: Any, dt: float, spins: int = 3) -> None:
        """Move the clock by ``dt``, publish the world, spin ``executor`` a few times."""
        self.t += dt
        self.publish()
        for _ in range(spins):
            executor.spin_once(timeout_sec=0.005)

    def commands_after(self, t: float) -> list[tuple[float, float, float]]:
        """Recorded (stamp, vx, vy) with stamp >= t."""
        return [c for c in self.commands if c[0] >= t]

    def destroy(self) -> None:
        """Destroy the harness node."""
        self.node.destroy_node()


# ---------------------------------------------------------------------- subprocesses
class NodeProcess:
    """A node (``python -m module args...``) in its own process group on a given domain."""

    def __init__(self, module: str, args: Sequence[str], domain: int, log_dir: Path,
                 name: str | None = None, env: dict[str, str] | None = None) -> None:
        """Start the process; stdout+stderr go to ``log_dir/<name>.log``."""
        self.name = name or module.rsplit(".", 1)[-1]
        self.log_path = log_dir / f"{self.name}.log"
        self._log = self.log_path.open("wb")
        full_env = ros_env(domain)
        if env:
            full_env.update(env)
        self.proc = subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO,
                                     env=full_env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def log(self) -> str:
        """Everything the process has written so far."""
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Send ``sig``, wait up to ``timeout`` s (then SIGKILL the group); return the code."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5.0)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # anything it left in its group
        self._log.close()
        return self.proc.returncode

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the process to exit; its code or None."""
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None


def wait_for(predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``predicate`` until true or ``timeout`` wall seconds (a bound, not an assertion)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()
