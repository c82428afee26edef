"""Soak and load benchmark of the deployed loop (a benchmark, not a test): ``mrnav-bench-soak``.

    mrnav-bench-soak --minutes 10 --scan-count 1080 --mocap-rate 100

Starts the sim node (1080-beam scans at 10 Hz, mocap at 100 Hz, real time) and one policy node
per robot as their own processes, the way ``scripts/sim_demo.sh`` does, and listens on their
topics from this process for ``--minutes``. After a one-minute warm-up it prints:

- **ticks**: per robot, the cmd_vel messages received against the 2 Hz tick's expectation
  (missed), and the intervals between consecutive commands longer than 1.5 periods (late);
- **CPU**: each process's CPU time over the measured span, as a percentage of one core;
- **memory**: each process's resident memory at the start and the end of the span (growth);
- **DDS loss**: per topic, messages received here against what the publisher's rate gives
  (scans and mocap poses at their configured rates, cmd_vel at the tick rate).

The team reaches the goal or stops early in most scenes; the world then stays frozen (the sim
node keeps publishing sensors and the policy nodes keep ticking zero commands), so the load
stays what a robot sees. Linux only (/proc).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mrnav_ros.console import console_main

__all__ = ["main"]

TEAM = ("robot1", "robot2", "robot3")


def _start(name: str, args: list[str], logs: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = (logs / f"{name}.log").open("w")
    return subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


@console_main("mrnav-bench-soak")
def main(argv: list[str] | None = None) -> int:
    """Run the soak and print its table; 0 when every process lived to the end."""
    parser = argparse.ArgumentParser(prog="mrnav-bench-soak", description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="measured span [min]")
    parser.add_argument("--warmup", type=float, default=60.0, help="unmeasured start [s]")
    parser.add_argument("--scenario", default="gear")
    parser.add_argument("--scan-count", type=int, default=1080)
    parser.add_argument("--scan-rate", type=float, default=10.0)
    parser.add_argument("--mocap-rate", type=float, default=100.0)
    parser.add_argument("--model", default="mrnav_policy.onnx")
    parser.add_argument("--logs", type=Path, default=None, help="log folder (default: a temp dir)")
    args = parser.parse_args(argv)

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import LaserScan

    from mrnav_ros.core.scenarios import load_scenario
    from mrnav_ros.core.spec import TeamSpec
    from mrnav_ros.nodes import qos
    from mrnav_ros.nodes.benchmark import proc_usage
    from mrnav_ros.resources import config_path

    load_scenario(args.scenario, TeamSpec.load())  # a bad scene: one line, before any process
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    logs = args.logs or Path(tempfile.mkdtemp(prefix="mrnav-soak-"))
    logs.mkdir(parents=True, exist_ok=True)
    physics_dt = 1.0 / max(args.mocap_rate, args.scan_rate, 20.0)
    procs: dict[str, subprocess.Popen] = {
        "sim": _start("sim", [
            "mrnav_ros.nodes.sim_node", "--ros-args", "--params-file",
            str(config_path("sim_node.yaml")), "-p", f"scenario:={args.scenario}",
            "-p", f"physics_dt:={physics_dt}", "-p", f"scan_count:={args.scan_count}",
            "-p", f"scan_rate:={args.scan_rate}", "-p", f"mocap_rate:={args.mocap_rate}",
            "-p", "real_time_factor:=1.0"], logs)}
    for name in TEAM:
        procs[name] = _start(name, [
            "mrnav_ros.nodes.policy_node", "--ros-args", "-r", f"__ns:=/{name}",
            "--params-file", str(config_path("policy_node.yaml")), "-p", f"robot_name:={name}",
            "-p", f"model_path:={args.model}", "-p", "use_sim_time:=true"], logs)
    context = Context()
    rclpy.init(context=context)
    node = Node("mrnav_soak", context=context)
    counts: dict[str, int] = {}
    cmd_times: dict[str, list[float]] = {name: [] for name in TEAM}
    measuring = [False]

    def counter(topic: str, extra: Any = None) -> Any:
        def on_msg(msg: Any) -> None:
            if measuring[0]:
                counts[topic] = counts.get(topic, 0) + 1
                if extra is not None:
                    extra(msg)
        return on_msg

    for name in TEAM:
        node.create_subscription(LaserScan, f"/{name}/scan", counter(f"/{name}/scan"),
                                 qos.SENSOR_QOS)
        node.create_subscription(PoseStamped, f"/vrpn_mocap/{name}/pose",
                                 counter(f"/vrpn_mocap/{name}/pose"), qos.SENSOR_QOS)
        node.create_subscription(
            Twist, f"/{name}/cmd_vel",
            counter(f"/{name}/cmd_vel", lambda _m, n=name: cmd_times[n].append(time.monotonic())),
            qos.COMMAND_QOS)
        node.create_subscription(DiagnosticArray, f"/{name}/status", counter(f"/{name}/status"),
                                 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    code = 0
    try:
        print(f"soak: {args.scenario}, {args.scan_count}-beam scans at {args.scan_rate:g} Hz, "
              f"mocap at {args.mocap_rate:g} Hz, physics_dt {physics_dt:g} s; warm-up "
              f"{args.warmup:g} s, then {args.minutes:g} min measured; logs in {logs}",
              flush=True)
        end_warmup = time.monotonic() + args.warmup
        while time.monotonic() < end_warmup:
            executor.spin_once(timeout_sec=0.05)
        start = {k: proc_usage(p.pid) for k, p in procs.items()}
        t0 = time.monotonic()
        measuring[0] = True
        end = t0 + 60.0 * args.minutes
        next_report = t0 + 60.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_report:
                print(f"  {int((time.monotonic() - t0) / 60)} min: "
                      + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())
                                  if "cmd_vel" in k), flush=True)
                next_report += 60.0
        span = time.monotonic() - t0
        measuring[0] = False
        stop = {k: proc_usage(p.pid) for k, p in procs.items()}
        alive = {k: p.poll() is None for k, p in procs.items()}
        period = 1.0 / 2.0
        print(f"\nmeasured {span:.0f} s")
        print("\nticks (cmd_vel received)      expected  received  missed  late (> 1.5 periods)")
        for name in TEAM:
            got = cmd_times[name]
            gaps = [b - a for a, b in zip(got[:-1], got[1:])]
            late = sum(g > 1.5 * period for g in gaps)
            expected = int(span / period)
            print(f"  {name:<27s} {expected:8d} {len(got):9d} {max(0, expected - len(got)):7d}"
                  f" {late:6d}")
        print("\nprocess          CPU [% of a core]   RSS start [MB]   RSS end [MB]   alive")
        for k in procs:
            a, b = start[k], stop[k]
            if a is None or b is None:
                print(f"  {k:<14s} (exited)")
                continue
            print(f"  {k:<14s} {100.0 * (b[1] - a[1]) / span:14.1f} {a[0]:16.1f} "
                  f"{b[0]:14.1f}   {alive[k]}")
        print("\ntopic                          expected  received  loss")
        rates = {"scan": args.scan_rate, "pose": args.mocap_rate, "cmd_vel": 2.0,
                 "status": 2.0}
        for topic in sorted(counts):
            kind = topic.rsplit("/", 1)[1]
            expected = int(span * rates[kind])
            got = counts[topic]
            print(f"  {topic:<30s} {expected:8d} {got:9d} "
                  f"{100.0 * max(0, expected - got) / max(expected, 1):5.1f} %")
        if not all(alive.values()):
            code = 1
    finally:
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
