"""Benchmark of the policy node: per-tick processing time and scan-to-cmd_vel latency.

    python -m mrnav_ros.nodes.benchmark [--model PATH | --untrained] [--scan-count 720]

1. **Per tick, in-process** (no DDS in the timed path): a :class:`PolicyNode` gets an
   RPLIDAR-A2-like scan, mocap poses, odometry and the goal through its callbacks, then
   ``tick()`` runs ``--ticks`` times. Printed: median and p99 of resampling
   (``beams_from_scan``), observation (``observe_robot``), inference (``OnnxPolicy.act``),
   their sum as the node measures it (``processing``), and the whole tick including the
   decision and publishing cmd_vel and status.
2. **End to end, across processes**: the policy node runs as its own process with
   ``tick_on_scan`` (a control step on each scan arrival); this process publishes scans at
   ``--rate`` Hz (plus poses, odometry, goal) and records when each TwistStamped arrives.
   Latency = arrival of the command - publication of the scan it answers (the last scan
   published before the command's stamp; all times on this machine's system clock).

``--untrained`` exports a randomly initialised policy of the paper's architecture (needs torch,
in a subprocess; the node itself never imports it) when no trained model exists.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.console import console_main, one_line

TARGET_MS = 1.0
"""Target median processing time per tick [ms] (resampling + observation + inference)."""


def proc_usage(pid: int) -> tuple[float, float] | None:
    """``(resident memory [MB], CPU time [s])`` of process ``pid`` from /proc (Linux), or None."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    rss_kb = next((float(line.split()[1]) for line in status.splitlines()
                   if line.startswith("VmRSS:")), math.nan)
    ticks = float(fields[11]) + float(fields[12])  # utime + stime (fields 14, 15 of stat)
    return rss_kb / 1024.0, ticks / os.sysconf("SC_CLK_TCK")


def _stats(samples: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(samples, dtype=np.float64) * 1e3
    return float(np.median(a)), float(np.quantile(a, 0.99))


def _scan(node: Any, n: int, rng: np.random.Generator) -> Any:
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.frame_id = "laser"
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.angle_min = -math.pi
    msg.angle_max = math.pi
    msg.angle_increment = 2.0 * math.pi / (n - 1)
    msg.scan_time = 0.1
    msg.range_min = 0.15
    msg.range_max = 12.0
    ranges = rng.uniform(0.3, 6.0, n).astype(np.float32)
    ranges[rng.random(n) < 0.2] = np.inf
    msg.ranges = ranges.tolist()
    return msg


def _pose(x: float, y: float, yaw: float) -> Any:
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = "world"
    msg.pose.position.x, msg.pose.position.y = x, y
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return msg


def _goal(x: float, y: float) -> Any:
    from geometry_msgs.msg import PointStamped

    msg = PointStamped()
    msg.header.frame_id = "world"
    msg.point.x, msg.point.y = x, y
    return msg


TEAM_POSES = {"robot1": (2.0, 5.0, 0.3), "robot2": (1.2, 5.8, 0.3), "robot3": (1.2, 4.2, 0.3)}


def export_untrained(folder: Path, hidden: int = 0) -> Path:
    """Export a randomly initialised paper-architecture policy (torch, in a subprocess).

    ``hidden`` > 0: the recurrent policy with a state of that size.
    """
    path = folder / "untrained.onnx"
    code = ("import sys; from mrnav_ros.core.spec import TeamSpec; "
            "from mrnav_ros.train.networks import make_policy; "
            "from mrnav_ros.train.export import export_policy; import torch; "
            "torch.manual_seed(0); spec = TeamSpec.load(); "
            "export_policy(make_policy(spec, hidden=int(sys.argv[2])), spec, sys.argv[1], "
            "{'note': 'random initialisation, for benchmarking only'})")
    subprocess.run([sys.executable, "-c", code, str(path), str(int(hidden))], check=True)
    return path


def bench_tick(model: Path, scan_count: int, ticks: int) -> dict[str, tuple[float, float]]:
    """Part 1: time the policy node's tick in-process; returns name -> (median, p99) [ms]."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from mrnav_ros.core.observation import observe_robot
    from mrnav_ros.nodes.policy_node import PolicyNode
    from mrnav_ros.nodes.watchdog import beams_from_scan

    context = Context()
    rclpy.init(context=context)
    node = PolicyNode(context=context, namespace="/robot1", parameter_overrides=[
        Parameter("model_path", value=str(model)), Parameter("input_timeout", value=1e6),
        Parameter("goal_timeout", value=0.0)])
    rng = np.random.default_rng(0)
    try:
        for name, (x, y, yaw) in TEAM_POSES.items():
            node._on_pose(name, _pose(x, y, yaw))
        node._on_goal(_goal(8.0, 5.0))
        from nav_msgs.msg import Odometry

        node._on_odom(Odometry())
        scans = [_scan(node, scan_count, rng) for _ in range(16)]
        parts: dict[str, list[float]] = {"resample": [], "observation": [], "inference": [],
                                         "processing": [], "tick": []}
        spec = node.spec
        for i in range(ticks):
            scan = scans[i % len(scans)]
            node._on_scan(scan)
            t0 = time.perf_counter()
            node.tick()
            parts["tick"].append(time.perf_counter() - t0)
            parts["processing"].append(node.processing.last)
            # The same three stages, timed one by one on the same inputs.
            t0 = time.perf_counter()
            beams, _ = beams_from_scan(np.asarray(scan.ranges, dtype=np.float32),
                                       scan.angle_min, scan.angle_increment, scan.range_min,
                                       scan.range_max, spec, node.mount_yaw, node.min_coverage)
            t1 = time.perf_counter()
            x, y, yaw = node._poses["robot1"]
            mates = np.array([node._poses[n][:2] for n in node.teammates])
            obs = observe_robot(np.array([x, y]), yaw, np.zeros(2), mates, node._goal, beams,
                                spec=spec, require_finite=True)
            t2 = time.perf_counter()
            node.policy.act(obs)
            t3 = time.perf_counter()
            parts["resample"].append(t1 - t0)
            parts["observation"].append(t2 - t1)
            parts["inference"].append(t3 - t2)
        assert node.decision.drive, node.decision.describe()
        return {name: _stats(v) for name, v in parts.items()}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def bench_latency(model: Path, scan_count: int, samples: int, rate: float) -> dict[str, Any]:
    """Part 2: scan publication -> cmd_vel arrival across processes [ms]."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import LaserScan

    from mrnav_ros.nodes import qos

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    log = tempfile.NamedTemporaryFile(prefix="mrnav-bench-node-", suffix=".log", delete=False)
    proc = subprocess.Popen(
        [sys.executable, "-m", "mrnav_ros.nodes.policy_node", "--ros-args", "-r",
         "__ns:=/robot1", "-p", f"model_path:={model}", "-p", "tick_on_scan:=true",
         "-p", f"control_rate:={rate * 1.25}", "-p", "cmd_vel_stamped:=true",
         "-p", "input_timeout:=2.0", "-p", "goal_timeout:=0.0"],
        env=env, stdout=log, stderr=subprocess.STDOUT)
    context = Context()
    rclpy.init(context=context)
    node = Node("mrnav_benchmark", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    clock = node.get_clock()
    rng = np.random.default_rng(1)
    scan_times: list[int] = []
    latencies: list[float] = []
    inbound: list[float] = []

    def on_cmd(msg: TwistStamped) -> None:
        arrived = clock.now().nanoseconds
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        before = [t for t in scan_times if t <= stamp]
        if before and scan_times:
            latencies.append((arrived - before[-1]) * 1e-9)
            inbound.append((stamp - before[-1]) * 1e-9)

    node.create_subscription(TwistStamped, "/robot1/cmd_vel", on_cmd, qos.COMMAND_QOS)
    scan_pub = node.create_publisher(LaserScan, "/robot1/scan", qos.SCAN_PUBLISHER_QOS)
    odom_pub = node.create_publisher(Odometry, "/robot1/odom", qos.COMMAND_QOS)
    goal_pub = node.create_publisher(type(_goal(0, 0)), "/team/goal", qos.GOAL_QOS)
    pose_pubs = {name: node.create_publisher(type(_pose(0, 0, 0)), f"/vrpn_mocap/{name}/pose",
                                             qos.MOCAP_PUBLISHER_QOS) for name in TEAM_POSES}
    scans = [_scan(node, scan_count, rng) for _ in range(8)]

    def publish_state() -> None:
        for name, (x, y, yaw) in TEAM_POSES.items():
            pose_pubs[name].publish(_pose(x, y, yaw))
        odom_pub.publish(Odometry())

    try:
        goal_pub.publish(_goal(8.0, 5.0))
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None and (
                scan_pub.get_subscription_count() < 1 or node.count_publishers(
                    "/robot1/cmd_vel") < 1):
            executor.spin_once(timeout_sec=0.05)
        if proc.poll() is not None or scan_pub.get_subscription_count() < 1:
            raise RuntimeError("policy node did not start; see " + log.name)
        period = 1.0 / rate
        next_scan = time.monotonic() + 0.5
        warmup = 20
        sent = 0
        usage0: tuple[float, float] | None = None
        while len(latencies) < samples + warmup and sent < 3 * (samples + warmup) + 50:
            if usage0 is None and len(latencies) >= warmup:
                usage0, count0 = proc_usage(proc.pid), len(latencies)
            now = time.monotonic()
            if now >= next_scan:
                publish_state()
                msg = scans[sent % len(scans)]
                msg.header.stamp = clock.now().to_msg()
                scan_times.append(clock.now().nanoseconds)
                scan_pub.publish(msg)
                sent += 1
                next_scan += period
            executor.spin_once(timeout_sec=max(0.0, min(0.005, next_scan - time.monotonic())))
        end = latencies[warmup:]
        if not end:
            raise RuntimeError("no commands received; see " + log.name)
        usage1 = proc_usage(proc.pid)
        out = {"e2e": _stats(end), "inbound": _stats(inbound[warmup:]), "n": len(end),
               "sent": sent}
        if usage0 is not None and usage1 is not None and len(latencies) > count0:
            # The node's whole CPU time (ticks, callbacks, DDS threads) per command published.
            out["rss_mb"] = usage1[0]
            out["cpu_ms_per_tick"] = 1e3 * (usage1[1] - usage0[1]) / (len(latencies) - count0)
        return out
    finally:
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


@console_main("mrnav-bench-node")
def main(argv: list[str] | None = None) -> int:
    """Console entry point: print the tables; exit 1 if the median is over the target."""
    from mrnav_ros.resources import ResourceNotFound, model_path

    parser = argparse.ArgumentParser(prog="mrnav-bench-node", description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None, help="ONNX model (default: models/"
                        "mrnav_policy.onnx)")
    parser.add_argument("--untrained", action="store_true",
                        help="benchmark a randomly initialised paper-architecture network")
    parser.add_argument("--recurrent", type=int, default=0, metavar="H",
                        help="with --untrained: the recurrent policy with a state of H")
    parser.add_argument("--scan-count", type=int, default=720, help="dense beams per scan")
    parser.add_argument("--ticks", type=int, default=2000, help="in-process ticks to time")
    parser.add_argument("--samples", type=int, default=300, help="end-to-end samples")
    parser.add_argument("--rate", type=float, default=20.0, help="scan rate for end-to-end")
    parser.add_argument("--no-e2e", action="store_true", help="skip the cross-process part")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    with tempfile.TemporaryDirectory(prefix="mrnav-bench-") as tmp:
        if args.untrained:
            model = export_untrained(Path(tmp), args.recurrent)
        else:
            try:
                model = model_path(args.model or "mrnav_policy.onnx")
            except ResourceNotFound as exc:
                print(f"mrnav-bench-node: error: {one_line(exc)}; pass --model PATH or "
                      f"--untrained", file=sys.stderr)
                return 2
        print(f"model {model}, {args.scan_count}-beam scans, {args.ticks} ticks, "
              f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}")
        tick = bench_tick(Path(model), args.scan_count, args.ticks)
        print("\nper tick, in-process [ms]         median      p99")
        for name in ("resample", "observation", "inference", "processing", "tick"):
            label = {"processing": "processing (node, 1+2+3)",
                     "tick": "whole tick (+decide, publish)"}.get(name, name)
            med, p99 = tick[name]
            print(f"  {label:<30s} {med:8.3f} {p99:8.3f}")
        if not args.no_e2e:
            lat = bench_latency(Path(model), args.scan_count, args.samples, args.rate)
            print(f"\nscan -> cmd_vel across processes [ms] ({lat['n']} samples at "
                  f"{args.rate:g} Hz)  median      p99")
            for name, label in (("inbound", "scan published -> cmd stamped"),
                                ("e2e", "scan published -> cmd received")):
                med, p99 = lat[name]
                print(f"  {label:<46s} {med:8.3f} {p99:8.3f}")
            if "rss_mb" in lat:
                print(f"\npolicy node process: resident memory {lat['rss_mb']:.0f} MB, CPU "
                      f"{lat['cpu_ms_per_tick']:.2f} ms per tick (all its threads, ticks on "
                      f"each scan at {args.rate:g} Hz)")
        med = tick["processing"][0]
        verdict = "meets" if med <= TARGET_MS else "MISSES"
        print(f"\nmedian processing {med:.3f} ms per tick {verdict} the {TARGET_MS:g} ms target")
    return 0 if med <= TARGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
