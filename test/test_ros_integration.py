"""Integration over DDS: real node processes, each test on its own ROS domain (localhost only).

- A policy node process fed by this process (/clock, scan, odom, mocap, goal) stops its robot
  within the timeout when a stream dies, resumes when it returns, connects to a best-effort
  mocap and a reliable scan publisher, and turns malformed scans into safe commands.
- The process refuses a bad model with a clear message and sends zero on SIGTERM / SIGINT.
- The demo script (simulator, three policy nodes, monitor) runs faster than real time: with a
  plumbing policy it succeeds on an open scene and fails (non-zero) on a collision; Ctrl-C
  leaves no process behind; with the shipped model (models/mrnav_policy.onnx) it reaches the
  goal on block (skipped, with the reason, when no model is shipped; see the test's comment).

Times asserted are simulated times (stamps of TwistStamped commands), never wall time.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import ReliabilityPolicy
from ros_testing import (
    REPO,
    NodeProcess,
    WorldHarness,
    centroid_seeking_weight,
    domain_lease,
    goal_seeking_weight,
    lidar_sum_weight,
    private_context,
    ros_env,
    scan_msg,
    spin_until,
    wait_for,
    write_linear_policy,
    write_scenario,
)

from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec.load()
STEP = 0.05  # simulated seconds per harness step
WALL_PER_STEP = 0.012  # -> about 4x faster than real time
TRAINED = REPO / "models" / "mrnav_policy.onnx"


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    return {
        "goal": write_linear_policy(folder, SPEC, goal_seeking_weight(SPEC, 0.1), name="goal"),
        "lidar": write_linear_policy(folder, SPEC, lidar_sum_weight(SPEC, 5.0), name="lidar"),
        "centroid": write_linear_policy(folder, SPEC, centroid_seeking_weight(SPEC, 1.0),
                                        name="centroid"),
    }


class RemoteRig:
    """A policy node in a subprocess, and this process playing its world over DDS."""

    def __init__(self, domain: int, context: Any, model: Path, log_dir: Path,
                 harness: dict | None = None, **params: Any) -> None:
        values = {"use_sim_time": True, "model_path": str(model), "cmd_vel_stamped": True,
                  **params}
        args = ["--ros-args", "-r", "__ns:=/robot1", "--params-file",
                str(REPO / "config" / "policy_node.yaml")]
        for k, v in values.items():
            args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        self.proc = NodeProcess("mrnav_ros.nodes.policy_node", args, domain, log_dir,
                                name="policy_robot1")
        self.harness = WorldHarness(context, **(harness or {}))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.harness.node)
        ok = spin_until(self.executor, lambda: self.harness.matched() or not self.proc.alive(),
                        max_spins=3000)
        assert ok and self.proc.alive(), f"policy node never connected:\n{self.proc.log()}"

    def run(self, seconds: float) -> None:
        """Advance simulated time by ``seconds``, publishing the world every STEP."""
        for _ in range(int(round(seconds / STEP))):
            self.harness.t = round(self.harness.t + STEP, 9)
            self.harness.publish()
            deadline = time.monotonic() + WALL_PER_STEP
            while True:
                self.executor.spin_once(timeout_sec=0.002)
                if time.monotonic() >= deadline:
                    break

    def run_until_driving(self, max_seconds: float = 30.0) -> None:
        """Advance simulated time until the node commands a non-zero velocity.

        The node's start-up (discovery, first /clock, first tick) takes a varying amount of
        wall time on a loaded machine, so tests that start from a driving robot wait here
        instead of assuming a fixed delay.
        """
        for _ in range(int(round(max_seconds / STEP))):
            if self.harness.commands and speeds(self.harness.commands)[-1] > 0.0:
                return
            self.run(STEP)
        raise AssertionError(f"the policy node never started driving:\n{self.proc.log()}")

    def close(self) -> int:
        self.executor.shutdown(timeout_sec=0.5)
        code = self.proc.stop()
        self.harness.destroy()
        return code


@pytest.fixture
def remote(tmp_path: Path) -> Iterator[Any]:
    """Make a RemoteRig on a private domain; everything is torn down after the test."""
    rigs: list[RemoteRig] = []
    with domain_lease() as domain, private_context(domain) as context:
        def make(model: Path, **kw: Any) -> RemoteRig:
            rigs.append(RemoteRig(domain, context, model, tmp_path, **kw))
            return rigs[-1]

        yield make
        for rig in rigs:
            rig.close()


def speeds(commands: list[tuple[float, float, float]]) -> np.ndarray:
    return np.array([math.hypot(c[1], c[2]) for c in commands])


def test_best_effort_mocap_and_reliable_scan_both_connect(remote: Any,
                                                          models: dict[str, Path]) -> None:
    rig = remote(models["goal"])  # harness: scan reliable (rplidar_ros), poses best effort
    node = rig.harness.node
    assert rig.harness.scan_pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert rig.harness.pose_pubs["robot2"].qos_profile.reliability == \
        ReliabilityPolicy.BEST_EFFORT
    for topic in ["/robot1/scan", "/robot1/odom"] + [f"/vrpn_mocap/robot{i}/pose"
                                                     for i in (1, 2, 3)]:
        subs = node.get_subscriptions_info_by_topic(topic)
        assert subs and subs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT, topic
    goal_sub = node.get_subscriptions_info_by_topic("/team/goal")[0].qos_profile
    assert goal_sub.reliability == ReliabilityPolicy.RELIABLE
    rig.run_until_driving()
    rig.run(1.0)
    # Data flowed on both kinds of publisher: the node drives (0.1 * o_g = 0.6 m/s along +x).
    assert rig.harness.commands, rig.proc.log()
    last = rig.harness.commands[-1]
    assert (last[1], last[2]) == pytest.approx((0.6, 0.0), abs=1e-4)


@pytest.mark.parametrize("stream", ["goal", "scan", "pose robot2"])
def test_killed_stream_zeroes_cmd_vel_within_timeout(remote: Any, models: dict[str, Path],
                                                     stream: str) -> None:
    rig = remote(models["goal"])
    rig.run_until_driving()
    rig.run(1.0)
    assert speeds(rig.harness.commands)[-1] > 0.5, rig.proc.log()
    t_kill = rig.harness.t
    rig.harness.kill(stream)
    rig.run(1.5)
    after = rig.harness.commands_after(t_kill)
    zero = [c[0] for c in after if c[1] == 0.0 and c[2] == 0.0]
    assert zero, f"cmd_vel never went to zero after {stream} died:\n{rig.proc.log()}"
    # Stale strictly after the 0.5 s timeout, checked at 20 Hz: zero by t_kill + 0.5 + 0.05,
    # plus one harness step for the last message's receipt (all in simulated time).
    assert zero[0] <= t_kill + 0.5 + 0.05 + STEP + 1e-6, (zero[0], t_kill)
    assert all(c[1] == 0.0 and c[2] == 0.0 for c in after if c[0] >= zero[0])
    assert f"{stream} stale" in rig.proc.log()
    rig.harness.revive(stream)
    rig.run(1.5)
    assert speeds(rig.harness.commands)[-1] > 0.5, "did not resume when the stream returned"


MALFORMED = [
    ("wrong count", scan_msg(np.full(50, 1.0)), True),
    ("all inf", scan_msg(np.full(720, np.inf)), True),
    ("reversed angles", scan_msg(np.full(720, 1.0), angle_min=math.pi,
                                 angle_increment=-2 * math.pi / 719), True),
    ("NaN ranges", scan_msg(np.where(np.arange(720) % 5 == 0, np.nan, 1.0)), False),
    ("partial arc", scan_msg(np.full(100, 1.0), angle_min=-0.5, angle_increment=0.01), False),
    ("NaN angle_min", scan_msg(np.full(720, 1.0), angle_min=math.nan), False),
    ("empty", scan_msg(np.zeros(0)), False),
]


def test_malformed_scans_never_give_nan_or_overspeed(remote: Any,
                                                     models: dict[str, Path]) -> None:
    # action = 5 * sum(beams): far over v_max, and NaN if any NaN reached a beam.
    rig = remote(models["lidar"])
    rig.run_until_driving()
    for name, msg, drives in MALFORMED:
        rig.harness.scan_override = msg
        start = rig.harness.t
        rig.run(1.5)
        got = [c for c in rig.harness.commands_after(start + 0.6)]  # after the switch settled
        assert got, f"{name}: no commands\n{rig.proc.log()}"
        cmds = np.array([(c[1], c[2]) for c in got])
        assert np.isfinite(cmds).all(), name
        assert speeds(got).max() <= SPEC.v_max, name
        if drives:
            assert speeds(got)[-1] == pytest.approx(SPEC.v_max), name
        else:
            assert speeds(got).max() == 0.0, name
    all_cmds = np.array([(c[1], c[2]) for c in rig.harness.commands])
    assert np.isfinite(all_cmds).all() and speeds(rig.harness.commands).max() <= SPEC.v_max


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_sends_zero_then_exits(remote: Any, models: dict[str, Path], sig: int) -> None:
    rig = remote(models["goal"])
    rig.run_until_driving()
    rig.run(0.5)
    assert speeds(rig.harness.commands)[-1] > 0.5
    n = len(rig.harness.commands)
    os.kill(rig.proc.proc.pid, sig)
    ok = spin_until(rig.executor, lambda: not rig.proc.alive(), max_spins=2000,
                    timeout_sec=0.01)
    spin_until(rig.executor, lambda: False, max_spins=20, timeout_sec=0.01)  # drain
    assert ok, "node did not exit"
    assert rig.proc.proc.returncode == 128 + sig, rig.proc.log()  # as a shell reports it
    assert len(rig.harness.commands) > n and speeds(rig.harness.commands)[-1] == 0.0


def test_bad_model_refuses_to_start_with_a_message(tmp_path: Path) -> None:
    with domain_lease() as domain:
        env = ros_env(domain)
        missing = tmp_path / "nope.onnx"
        proc = subprocess.run(
            [sys.executable, "-m", "mrnav_ros.nodes.policy_node", "--ros-args",
             "-p", f"model_path:={missing}"], cwd=REPO, env=env, capture_output=True,
            text=True, timeout=60)
    assert proc.returncode == 2
    assert "cannot start" in proc.stderr and "nope.onnx" in proc.stderr
    assert "Traceback" not in proc.stderr


# ------------------------------------------------------------------------------ the demo
def run_demo(tmp_path: Path, scenario: str | Path, model: Path, rtf: float = 3.0,
             timeout: float = 150.0, extra: tuple[str, ...] = ()
             ) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "demo"
    env = dict(os.environ, MRNAV_PY=sys.executable)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        ["bash", str(REPO / "scripts" / "sim_demo.sh"), "--scenario", str(scenario),
         "--model", str(model), "--rtf", str(rtf), "--out", str(out),
         "--wall-timeout", str(int(timeout - 20)), *extra],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    return proc, out


def demo_log(out: Path) -> str:
    logs = sorted((out / "logs").glob("*.log"))
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in logs)


def test_demo_plumbing_succeeds_on_open_scene(tmp_path: Path, models: dict[str, Path]) -> None:
    """sim + 3 policy processes + monitor: the centroid-seeking test policy reaches the goal.

    The test policy avoids nothing, so the start formation leaves at least 0.4 m between any two
    bodies: with the default starts (0.13 m between robot1 and robot3) one CI run of about ten
    ended in a robot1-robot3 contact 0.15 s after the start, under load.
    """
    scene = write_scenario(tmp_path / "open_field.yaml", goal=(5.0, 5.0),
                           starts=((2.0, 5.0), (1.0, 6.0), (1.0, 4.0)))
    proc, out = run_demo(tmp_path, scene, models["centroid"])
    assert proc.returncode == 0, proc.stdout + proc.stderr + demo_log(out)
    json_path, png_path = out / "open_field.json", out / "open_field.png"
    assert f"result: {json_path}" in proc.stdout and f"figure: {png_path}" in proc.stdout
    result = json.loads(json_path.read_text())
    assert result["status"] == "SUCCESS" and result["final_centroid_dist"] <= SPEC.goal_eps
    assert 0.3 < result["efficiency"] <= 1.1
    assert png_path.read_bytes()[:4] == b"\x89PNG"
    assert "[monitor] t=" in proc.stdout  # progress was printed


def test_demo_exits_nonzero_on_collision(tmp_path: Path, models: dict[str, Path]) -> None:
    """The rigid formation (2.6 m wide) cannot pass the 1.6 m narrow passageway."""
    proc, out = run_demo(tmp_path, "narrow_passageway", models["centroid"])
    assert proc.returncode == 1, proc.stdout + proc.stderr + demo_log(out)
    result = json.loads((out / "narrow_passageway.json").read_text())
    assert result["status"] == "COLLISION" and "hit an obstacle or wall" in result["collision"]
    assert "FAILED" in proc.stdout


@pytest.mark.parametrize("sigint", ["default", "ignore"])
def test_demo_ctrl_c_leaves_no_process(tmp_path: Path, models: dict[str, Path],
                                       sigint: str) -> None:
    """Ctrl-C stops every node and the demo says so (130), from a terminal (bash runs its
    trap) and from a background job (SIGINT ignored at entry, which bash cannot trap: the
    nodes' own exit code 130 tells it)."""
    scene = write_scenario(tmp_path / "long.yaml", starts=((1.5, 1.5), (0.7, 2.3), (0.7, 0.7)),
                           goal=(8.5, 8.5))
    out = tmp_path / "demo"
    env = dict(os.environ, MRNAV_PY=sys.executable)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    log = (tmp_path / "demo.out").open("w")
    proc = subprocess.Popen(
        ["env", f"--{sigint}-signal=INT",
         "bash", str(REPO / "scripts" / "sim_demo.sh"), "--scenario", str(scene), "--model",
         str(models["centroid"]), "--rtf", "1", "--out", str(out)],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    pgid = proc.pid
    try:
        started = wait_for(lambda: "[monitor] t=" in (tmp_path / "demo.out").read_text(), 90)
        assert started, (tmp_path / "demo.out").read_text() + demo_log(out)
        children = _group_members(pgid)
        assert len(children) >= 5, children  # bash + sim + 3 robots + monitor
        os.killpg(pgid, signal.SIGINT)  # what Ctrl-C in a terminal does
        assert proc.wait(30) == 130
        assert wait_for(lambda: not _group_members(pgid), 10), _group_members(pgid)
    finally:
        if proc.poll() is None or _group_members(pgid):
            os.killpg(pgid, signal.SIGKILL)
        log.close()
    text = (tmp_path / "demo.out").read_text()
    assert "interrupted" in text
    for name in ("robot1", "robot2", "robot3"):
        assert "Traceback" not in (out / "logs" / f"{name}.log").read_text()


def _group_members(pgid: int) -> list[str]:
    """Live (non-zombie) processes in process group ``pgid``, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(text.split(")", 1)[0] + ")")
    return found


@pytest.mark.skipif(not TRAINED.is_file(), reason=(
    f"no trained policy at {TRAINED.relative_to(REPO)} yet: goal reaching needs the trained "
    "model (train, then export with mrnav-export into models/); the plumbing tests above use "
    "a fixed linear test policy instead"))
# The scenes the shipped policy passes in 20 of 20 heading draws in the batched world
# (models/README.md); it passes groove 18 and corridor_with_corners 12 times in 20.
@pytest.mark.parametrize("scene", ["narrow_passageway", "block", "gear"])
def test_demo_reaches_goal_with_trained_policy(tmp_path: Path, scene: str) -> None:
    proc, out = run_demo(tmp_path, scene, TRAINED, rtf=3.0, timeout=170.0)
    assert proc.returncode == 0, proc.stdout + proc.stderr + demo_log(out)
    result = json.loads((out / f"{scene}.json").read_text())
    assert result["success"] and result["final_centroid_dist"] <= SPEC.goal_eps


@pytest.mark.skipif(not TRAINED.is_file(), reason="no trained policy in models/ yet")
def test_demo_with_guide_points_passes_the_groove(tmp_path: Path) -> None:
    """The groove's dead end traps the shipped policy in 2 of 20 heading draws even with its
    stall escape (models/README.md); with the guide-point node the team goes round it."""
    proc, out = run_demo(tmp_path, "groove", TRAINED, rtf=3.0, timeout=170.0,
                         extra=("--guide",))
    assert proc.returncode == 0, proc.stdout + proc.stderr + demo_log(out)
    assert "guide points on /team/guide" in proc.stdout
    result = json.loads((out / "groove.json").read_text())
    assert result["success"] and result["final_centroid_dist"] <= SPEC.goal_eps
    assert "Traceback" not in (out / "logs" / "guide.log").read_text()


def test_benchmark_prints_processing_and_latency(models: dict[str, Path]) -> None:
    with domain_lease() as domain:
        proc = subprocess.run(
            [sys.executable, "-m", "mrnav_ros.nodes.benchmark", "--model", str(models["goal"]),
             "--ticks", "60", "--samples", "30", "--rate", "20"],
            cwd=REPO, env=ros_env(domain), capture_output=True, text=True, timeout=120)
    out = proc.stdout
    assert proc.returncode in (0, 1), out + proc.stderr  # 1 = over the target (a slow machine)
    for label in ("resample", "observation", "inference", "processing (node, 1+2+3)",
                  "scan published -> cmd received"):
        line = next((ln for ln in out.splitlines() if ln.strip().startswith(label)), None)
        assert line is not None, out
        median, p99 = (float(v) for v in line.split()[-2:])
        assert 0.0 < median <= p99, line
    assert "(30 samples at 20 Hz)" in out


def test_robot_script_runs_the_node_in_its_namespace(tmp_path: Path) -> None:
    with domain_lease() as domain:
        env = dict(ros_env(domain), MRNAV_NO_VENV="1", MRNAV_PY=sys.executable)
        proc = subprocess.run(["bash", str(REPO / "scripts" / "robot.sh"), "2", "-p",
                               f"model_path:={tmp_path / 'missing.onnx'}"],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "robot2" in proc.stderr and "missing.onnx" in proc.stderr
    assert f"ROS_DOMAIN_ID={domain}" in proc.stderr  # an explicit domain is kept
    usage = subprocess.run(["bash", str(REPO / "scripts" / "robot.sh")], capture_output=True,
                           text=True, timeout=30)
    assert usage.returncode == 2 and "robot.sh <id>" in usage.stdout


def test_robot_script_uses_the_active_venv_and_its_installed_node(tmp_path: Path) -> None:
    # A robot installed as the README says (an active venv with the package installed) must
    # run that install: no second .venv built from requirements/, and the installed console
    # script with the installed params file, never `python -m` on the checkout's source.
    venv = Path(sys.executable).parent.parent
    with domain_lease() as domain:
        env = dict(ros_env(domain), VIRTUAL_ENV=str(venv),
                   PATH=f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
        env.pop("MRNAV_NO_VENV", None)
        env.pop("MRNAV_PY", None)
        proc = subprocess.run(["bash", str(REPO / "scripts" / "robot.sh"), "1", "-p",
                               f"model_path:={tmp_path / 'missing.onnx'}"],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "[mrnav venv]" not in proc.stderr  # the active venv was used as it is
    assert f"node={venv / 'bin' / 'mrnav-policy-node'}" in proc.stderr
    assert "params=" in proc.stderr and "policy_node.yaml" in proc.stderr
    assert "missing.onnx" in proc.stderr


def test_sim_script_serves_a_scenario_until_sigterm(tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    from mrnav_ros.nodes import qos

    with domain_lease() as domain, private_context(domain) as context:
        env = dict(ros_env(domain), MRNAV_NO_VENV="1", MRNAV_PY=sys.executable)
        log = (tmp_path / "sim.log").open("w")
        proc = subprocess.Popen(["bash", str(REPO / "scripts" / "sim.sh"), "gear", "-p",
                                 "real_time_factor:=2"], cwd=REPO, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        from rclpy.node import Node

        node = Node("probe", context=context)
        got: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, "/sim/status", got.append, qos.LATCHED_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            assert spin_until(executor, lambda: bool(got) or proc.poll() is not None,
                              max_spins=3000), (tmp_path / "sim.log").read_text()
            values = {kv.key: kv.value for kv in got[-1].status[0].values}
            assert values["scenario"] == "gear"
            assert got[-1].status[0].message == "waiting for robots"
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(20) == 128 + signal.SIGTERM  # sim.sh execs the node: its code
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            executor.shutdown(timeout_sec=0.5)
            node.destroy_node()
            log.close()
