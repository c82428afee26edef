"""The in-the-loop evaluator (mrnav-eval-loop) and its ROS-free timing pieces.

- ROS-free: the lockstep gate, free-running pacing, command delays, the sensor latency
  history, beam dropout, the policy node's scan freshness rule, domain leases and process
  groups, and the evaluator's scene plan (the batched evaluator's headings).
- Processes (the CI run): one scene, two seeds through the sim node, three policy nodes and
  the monitor with a linear test policy: the results follow mrnav-eval's schema, the headings
  equal mrnav-eval's, no node is left running; Ctrl-C stops a run, exits 130 and leaves no
  node behind.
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

import numpy as np
import pytest
from ros_testing import (
    REPO,
    centroid_seeking_weight,
    wait_for,
    write_linear_policy,
    write_scenario,
)

from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import prepare_scenes
from mrnav_ros.evaluation.loop import (
    LoopConfig,
    await_end_status,
    parse_params,
    policy_node_params,
    scene_plan,
)
from mrnav_ros.evaluation.loop_report import agreement_markdown
from mrnav_ros.evaluation.processes import NodeGroup, domain_lease, ros_environment
from mrnav_ros.nodes.tick_sync import ScanFreshness
from mrnav_ros.sim.lockstep import CommandDelays, TickGate, is_tick, pace
from mrnav_ros.sim.sensor_faults import StateHistory, drop_beams

SPEC = TeamSpec.load()


# ------------------------------------------------------------------------------ ROS-free
def test_tick_gate_waits_for_every_robot_then_times_out() -> None:
    gate = TickGate(3, timeout=1.0)
    assert gate.ready([0, 0, 0], 0.0)  # no gate open: time may move
    gate.open([5, 5, 5], 10.0)
    assert gate.waiting
    assert not gate.ready([6, 6, 5], 10.5)  # robot3 has not answered
    assert gate.ready([6, 6, 6], 10.6) and not gate.waiting
    assert gate.timeouts == 0 and gate.waits == [pytest.approx(0.6)]
    gate.open([6, 6, 6], 20.0)
    assert not gate.ready([6, 6, 6], 20.9)
    assert gate.ready([6, 6, 6], 21.0)  # a dead node cannot stop the world for good
    assert gate.timeouts == 1
    with pytest.raises(ValueError):
        gate.open([1, 2], 0.0)


def test_ticks_and_pacing() -> None:
    assert is_tick(1.5, 0.5) and is_tick(0.5000000001, 0.5) and not is_tick(1.55, 0.5)
    assert pace(0.0, 0.0, 3.0, 0.05, 4) == (1, False)  # at least one step per callback
    assert pace(0.05, 0.0, 3.0, 0.05, 4) == (3, False)  # 0.15 s due
    # A 10 s stall (cold numba cache) at RTF 3: 600 steps due; run 4 and drop the rest.
    assert pace(10.0, 0.0, 3.0, 0.05, 4) == (4, True)


def test_command_delays_in_physics_steps() -> None:
    delays = CommandDelays(period=0.5, dt=0.05)
    assert delays.add(1.0) == 0 and delays.add(1.05) == 1 and delays.add(1.45) == 9
    assert delays.add(2.0) == 0
    assert delays.text() == "0:2,1:1,9:1"
    assert CommandDelays.parse(delays.text()) == {0: 2, 1: 1, 9: 1}
    assert CommandDelays.parse("") == {}


def test_state_history_looks_back_by_the_latency() -> None:
    history = StateHistory(0.2)
    for k in range(10):
        t = round(0.05 * k, 9)
        history.add(t, np.full((3, 2), t), np.zeros((3, 2)))
    t, pos, _ = history.at_latency()
    assert t == pytest.approx(0.45 - 0.2) and pos[0, 0] == pytest.approx(0.25)
    early = StateHistory(0.3)
    early.add(0.0, np.zeros((3, 2)), np.zeros((3, 2)))
    early.add(0.05, np.ones((3, 2)), np.zeros((3, 2)))
    assert early.at_latency()[0] == 0.0  # the oldest sample until enough time has passed
    # The start on a tick jumps time from 0 to 0.5 with the team standing still: the first
    # reading is of 0.4 (0.1 s latency), as every later one is latency old, not of 0.
    start = StateHistory(0.1)
    start.add(0.0, np.ones((3, 2)), np.zeros((3, 2)))
    start.jump(0.5)
    t, pos, _ = start.at_latency()
    assert t == pytest.approx(0.4) and (pos == 1.0).all()
    start.add(0.55, np.full((3, 2), 2.0), np.zeros((3, 2)))
    start.add(0.6, np.full((3, 2), 3.0), np.zeros((3, 2)))
    assert start.at_latency()[0] == pytest.approx(0.5) and (start.at_latency()[1] == 1.0).all()
    still = StateHistory(0.0)
    still.add(0.0, np.ones((3, 2)), np.zeros((3, 2)))
    still.jump(0.5)
    assert still.at_latency()[0] == pytest.approx(0.5)
    assert StateHistory(0.0).latency == 0.0
    with pytest.raises(ValueError):
        StateHistory(-0.1)


def test_drop_beams_fraction_and_inf() -> None:
    rng = np.random.default_rng(0)
    ranges = np.full(20000, 3.0)
    out = drop_beams(ranges, 0.1, rng)
    assert np.isinf(out).mean() == pytest.approx(0.1, abs=0.01)
    assert np.all(out[np.isfinite(out)] == 3.0) and np.all(ranges == 3.0)  # a copy
    assert np.array_equal(drop_beams(ranges, 0.0, rng), ranges)
    with pytest.raises(ValueError):
        drop_beams(ranges, 1.5, rng)


def test_scan_freshness_defers_only_a_late_scan() -> None:
    f = ScanFreshness()
    assert not f.overdue(0.5)  # nothing known yet
    for k in range(6):  # scans every 0.1 s, ticks see them at age 0
        f.scan(0.1 * k)
    f.tick_age(0.0)
    assert not f.overdue(0.5)  # the scan of 0.5 is here
    assert f.overdue(0.6)  # the scan of 0.6 is late (0.1 s > 0.05)
    f.scan(0.6)
    assert not f.overdue(0.6)
    # With a latency of 0.2 s (stamps 0.2 s behind the tick) the usual age is learnt.
    g = ScanFreshness()
    for k in range(6):
        g.scan(0.1 * k)
    g.tick_age(0.2)
    assert not g.overdue(0.7) and g.overdue(0.8)
    # A first tick that overtook the episode's first message read the world before the start
    # (one stamp, 0): its age (0.5) is not the usual one, so the next tick still sees that
    # the message of 1.0 is late.
    h = ScanFreshness()
    h.scan(0.0)
    h.tick_age(0.5)
    for k in range(5, 10):
        h.scan(0.1 * k)
    assert h.usual_age == 0.0 and h.overdue(1.0)
    h.scan(1.0)
    h.tick_age(0.0)
    assert not h.overdue(1.0) and h.usual_age == 0.0
    # A stream stamped with its tick (the guide points): a tick that ran on the previous
    # point does not teach it that age, and the next late point is still waited for.
    for fixed, waits in ((None, False), (0.0, True)):
        goal = ScanFreshness(usual_age=fixed)
        for k in range(1, 4):
            goal.scan(0.5 * k)  # points of the ticks 0.5 .. 1.5
        goal.tick_age(0.5)  # the tick of 2.0 ran on the point of 1.5
        goal.scan(2.0)
        assert goal.overdue(2.5) is waits


def test_lockstep_policy_nodes_sync_their_ticks_and_keep_the_goal() -> None:
    """Lockstep: tick_sync on and a goal that never expires (the racing clock would age it);
    free running: the nodes' own defaults; --policy-param still wins."""
    model = Path("model.onnx")
    lock = dict(policy_node_params(LoopConfig(model), "robot2"))
    assert lock["robot_name"] == "robot2" and lock["tick_sync"] is True
    assert lock["goal_timeout"] == 0.0 and lock["model_path"] == model.resolve()
    free = dict(policy_node_params(LoopConfig(model, lockstep=False), "robot1"))
    assert free["tick_sync"] is False and "goal_timeout" not in free
    mine = dict(policy_node_params(
        LoopConfig(model, policy_params=(("goal_timeout", "2.0"),)), "robot1"))
    assert mine["goal_timeout"] == "2.0"


class _LateStatusProbe:
    """A probe whose simulator statuses arrive one per spin, after ``late`` empty spins."""

    def __init__(self, statuses: list[dict[str, str]], late: int) -> None:
        self.pending = [{}] * late + statuses
        self.sim: dict[str, str] = {}
        self.spins = 0

    def spin(self, seconds: float) -> None:
        self.spins += 1
        if self.pending:
            self.sim = self.pending.pop(0) or self.sim


def test_the_end_status_is_awaited_however_late_it_comes() -> None:
    """The status that covers the episode's end, not the first one nor a fixed few spins: a
    goal or collision waits for the frozen simulator, a timeout takes any status, and a
    status that never comes gives up at the bound."""
    running = {"frozen": "false", "gate_timeouts": "0"}
    frozen = {"frozen": "true", "gate_timeouts": "0"}
    probe = _LateStatusProbe([running, running, frozen], late=40)  # 2 s of spins late
    assert await_end_status(probe, ended_by_sim=True) and probe.sim is frozen
    assert probe.spins == 43
    probe = _LateStatusProbe([running, frozen], late=3)
    assert await_end_status(probe, ended_by_sim=False) and probe.sim is running
    t0 = time.monotonic()
    probe = _LateStatusProbe([running], late=0)
    assert not await_end_status(probe, ended_by_sim=True, bound_s=0.2)
    assert time.monotonic() - t0 >= 0.2 and probe.sim is running


def test_domain_lease_is_exclusive(tmp_path: Path) -> None:
    with domain_lease(start=50) as a:
        with domain_lease(start=a) as b:
            assert a != b
    env = ros_environment(7, tmp_path, base={"AMENT_PREFIX_PATH": "/x"}, prefix="/venv")
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["AMENT_PREFIX_PATH"] == os.pathsep.join(["/venv", "/x"])


def test_node_group_stops_every_process(tmp_path: Path) -> None:
    group = NodeGroup(dict(os.environ), tmp_path)
    stubborn = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('up', flush=True); time.sleep(60)")
    a = group.start("polite", [sys.executable, "-c", "import time; time.sleep(60)"])
    b = group.start("stubborn", [sys.executable, "-c", stubborn])
    assert wait_for(lambda: "up" in group.log("stubborn"), 20)
    assert group.dead() == {}
    t0 = time.monotonic()
    codes = group.stop(grace=1.0)
    assert time.monotonic() - t0 < 10
    assert codes["polite"] == -signal.SIGTERM and codes["stubborn"] == -signal.SIGKILL
    assert a.poll() is not None and b.poll() is not None


def test_scene_plan_uses_the_batched_headings() -> None:
    plan = scene_plan(SPEC, ["all"], [3, 4])
    assert [s for s, _ in plan] == [3, 4]
    for seed, scenes in plan:
        ref = prepare_scenes(SPEC, [], ["all"], seed)
        assert [sc.name for _, sc in scenes] == [sc.name for _, sc in ref]
        for (_, a), (_, b) in zip(scenes, ref):
            np.testing.assert_array_equal(a.headings, b.headings)
    assert parse_params(["a_b=1", "c="], "--x") == (("a_b", "1"), ("c", ""))
    with pytest.raises(ValueError, match="--x"):
        parse_params(["nokey"], "--x")


# ------------------------------------------------------------------------------ processes
def _children(pid: int) -> list[int]:
    """Live (non-zombie) processes whose parent is ``pid``."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def _alive(pids: list[int]) -> list[int]:
    out = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.append(pid)
    return out


@pytest.fixture(scope="module")
def plumbing_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_linear_policy(tmp_path_factory.mktemp("loop_models"), SPEC,
                               centroid_seeking_weight(SPEC, 1.0), name="centroid")


def _loop_cmd(model: Path, scene: Path, out: Path, episodes: int) -> list[str]:
    return [sys.executable, "-m", "mrnav_ros.evaluation.loop", "--policy", str(model),
            "--scenes", str(scene), "--seed", "0", "--episodes", str(episodes), "--out",
            str(out), "--rtf", "10", "--horizon", "60", "--episode-timeout", "120"]


def test_short_loop_run_matches_the_schema_and_leaves_nothing(
        tmp_path: Path, plumbing_model: Path) -> None:
    """The CI run: one scene, two seeds, through the real processes."""
    scene = write_scenario(tmp_path / "open_field.yaml", goal=(5.0, 5.0),
                           starts=((2.0, 5.0), (1.0, 6.0), (1.0, 4.0)))
    out = tmp_path / "loop"
    proc = subprocess.Popen(_loop_cmd(plumbing_model, scene, out, 2), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: set[int] = set()
    while proc.poll() is None:
        seen.update(_children(proc.pid))
        time.sleep(0.2)
    text = proc.stdout.read()
    assert proc.returncode == 0, text
    assert len(seen) >= 5, seen  # sim, three robots, monitor
    assert not _alive(sorted(seen)), "nodes left running"
    assert text.count("[loop] ") == 2 and "observation-to-command latency" in text
    doc = json.loads((out / "results.json").read_text())
    assert doc["tool"] == "mrnav-eval" and [m["name"] for m in doc["methods"]] == \
        ["loop", "batched"]
    for method in doc["methods"]:
        eps = method["models"][0]["episodes"]
        assert [(e["scene"], e["seed"]) for e in eps] == [("open_field", 0), ("open_field", 1)]
        assert all(e["status"] == "SUCCESS" for e in eps), eps
        assert set(method["aggregate"]["named"]) >= {"success_rate", "efficiency"}
    # The same schema keys as mrnav-eval's episodes (plus the seed).
    keys = set(doc["methods"][1]["models"][0]["episodes"][0])
    assert set(doc["methods"][0]["models"][0]["episodes"][0]) == keys
    assert doc["loop"]["mode"] == "lockstep" and doc["loop"]["complete"]
    assert doc["loop"]["latency"]["total_s"]["n"] > 0
    for ep in doc["loop"]["episodes"]:
        assert ep["gate_timeouts"] == "0"
    # Same headings as the batched evaluator's for each seed.
    for seed in (0, 1):
        from mrnav_ros.core.scenarios import load_scenario

        used = load_scenario(out / "episodes" / f"open_field_s{seed}" / "scenario.yaml", SPEC)
        ref = prepare_scenes(SPEC, [], [str(scene)], seed)[0][1]
        np.testing.assert_array_equal(used.headings, ref.headings)
    assert (out / "results.md").read_text().startswith("# mrnav-eval results")
    assert "loop against batched" in (out / "agreement.md").read_text()


def test_ctrl_c_stops_the_loop_and_every_node(tmp_path: Path, plumbing_model: Path) -> None:
    scene = write_scenario(tmp_path / "long.yaml", starts=((1.5, 1.5), (0.7, 2.3), (0.7, 0.7)),
                           goal=(8.5, 8.5))
    out = tmp_path / "loop"
    cmd = _loop_cmd(plumbing_model, scene, out, 3)
    cmd[cmd.index("--rtf") + 1] = "0.5"  # slow: the episode is still running at Ctrl-C
    log = (tmp_path / "loop.out").open("w")
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    try:
        assert wait_for(lambda: len(_children(proc.pid)) >= 5, 90), \
            (tmp_path / "loop.out").read_text()
        assert wait_for(lambda: "simulation running" in
                        (out / "episodes" / "long_s0" / "logs" / "sim.log").read_text(), 60)
        nodes = _children(proc.pid)
        proc.send_signal(signal.SIGINT)  # what Ctrl-C in a terminal sends the evaluator
        assert proc.wait(60) == 130
        assert wait_for(lambda: not _alive(nodes), 10), _alive(nodes)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    text = (tmp_path / "loop.out").read_text()
    assert "interrupted" in text and "Traceback" not in text
    for name in ("robot1", "robot2", "robot3"):
        assert "Traceback" not in (out / "episodes" / "long_s0" / "logs" / f"{name}.log"
                                   ).read_text()


def test_agreement_table_counts_matching_outcomes() -> None:
    from mrnav_ros.core.metrics import EpisodeRecord, EpisodeStatus
    from mrnav_ros.evaluation.results import EpisodeResult

    def ep(status: EpisodeStatus, steps: int, seed: int) -> EpisodeResult:
        rec = EpisodeRecord(status, steps, 5.0, 0.0)
        return EpisodeResult("block", "named", rec, np.zeros((steps + 1, 3, 2)), math.nan,
                             np.zeros(2), seed=seed)

    loop = [ep(EpisodeStatus.SUCCESS, 40, 0), ep(EpisodeStatus.COLLISION, 10, 1)]
    batched = [ep(EpisodeStatus.SUCCESS, 42, 0), ep(EpisodeStatus.SUCCESS, 50, 1)]
    text, rows = agreement_markdown(loop, batched, SPEC)
    assert rows[0]["loop_success"] == 0.5 and rows[0]["batched_success"] == 1.0
    assert rows[0]["same_status"] == 1 and rows[0]["steps_diff_mean"] == -2.0
    assert "| block | 2 |" in text
