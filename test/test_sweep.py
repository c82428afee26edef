"""mrnav-sweep and mrnav-sweep-report: the grid, a two-trial sweep on local Ray, resume after a
kill, a Ray head started with `ray start` (--address), and the report on a small fixture.

The Ray tests start every Ray process in a process group of their own (start_new_session) and
check that the group is empty afterwards; the `ray start` head is stopped by its process group
(SIGTERM, then SIGKILL), not by `ray stop`, which would stop every Ray on the machine.
"""

from __future__ import annotations

import csv
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from mrnav_ros.core.spec import ConfigError
from mrnav_ros.sweep import report, trial
from mrnav_ros.sweep.grid import Grid, console_script, train_option_flags
from mrnav_ros.sweep.progress import summarize_trials

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent

# Three iterations of W=2 x T=8 per trial; evaluation on the five named scenes, 16 steps.
TINY_TRAIN = {"num_envs": 2, "num_steps": 8, "checkpoint_every": 1, "tensorboard": False,
              "export_at_end": False}
TINY_EVAL = {"select": "named", "suites": ["named"], "horizon": 16, "references": ["apf"]}


def grid_dict(**changes) -> dict:
    sweep = {"name": "t", "methods": ["joint", "ippo"], "seeds": [1],
             "budgets": [{"total_steps": 48}], "train": dict(TINY_TRAIN), "eval": TINY_EVAL}
    sweep.update(changes)
    return {"sweep": sweep}


def write_grid(path: Path, **changes) -> Path:
    path.write_text(yaml.safe_dump(grid_dict(**changes)))
    return path


# --------------------------------------------------------------------------- grid (no Ray)


def test_grid_trials_and_their_mrnav_train_arguments() -> None:
    grid = Grid.from_dict(grid_dict(methods=["joint", "mappo"], seeds=[1, 2],
                                    method_train={"mappo": {"learning_rate": 1e-4}}))
    trials = grid.trials()
    assert [t.name for t in trials] == ["joint_s1", "joint_s2", "mappo_s1", "mappo_s2"]
    fresh = trials[2].train_argv("R", resume=False)
    assert fresh[:6] == ["--mode", "mappo", "--seed", "1", "--run-dir", "R"]
    assert "--no-tensorboard" in fresh and "--no-progress-bar" in fresh
    assert fresh[fresh.index("--torch-threads") + 1] == "1"
    assert fresh[fresh.index("--total-steps") + 1] == "48"
    assert fresh[fresh.index("--learning-rate") + 1] == "0.0001"
    assert "--learning-rate" not in trials[0].train_argv("R", resume=False)
    resumed = trials[2].train_argv("R", resume=True)
    assert resumed[:2] == ["--resume", "R"] and "--mode" not in resumed
    assert Grid.from_dict(grid.to_dict()) == grid
    two = Grid.from_dict(grid_dict(budgets=[{"time_budget": 60}, {"total_steps": 4096}]))
    assert [t.name for t in two.trials()] == ["joint_s1_t60s", "joint_s1_n4096",
                                              "ippo_s1_t60s", "ippo_s1_n4096"]
    assert two.trials()[0].group(True) == "joint t60s"


@pytest.mark.parametrize(("data", "message"), [
    ({"sweep": {}, "extra": 1}, "unknown key(s) ['extra']"),
    (grid_dict(seed=[1]), "unknown key(s) ['seed']"),
    (grid_dict(budgets=[{"time": 60}]), "budgets[0]: unknown key(s) ['time']"),
    (grid_dict(budgets=[{}]), "time_budget"),
    (grid_dict(eval={"suite": "named"}), "eval: unknown key(s) ['suite']"),
    (grid_dict(eval={"select": "random100", "suites": ["named"]}), "eval.select"),
    (grid_dict(eval={"suites": ["nowhere"], "select": "nowhere"}), "unknown suite"),
    (grid_dict(resources={"gpus": 1}), "resources: unknown key(s) ['gpus']"),
    (grid_dict(train={"seed": 3}), "train.seed: set by the sweep"),
    (grid_dict(train={"run_dir": "x"}), "set by the sweep"),
    (grid_dict(method_train={"mappo": {}}), "method_train: unknown key(s) ['mappo']"),
    (grid_dict(methods=["joint", "qmix"]), "unknown method 'qmix'"),
    (grid_dict(seeds=[1, 1]), "repeated"),
    (grid_dict(train={"num_envs": [2, 4]}), "expected one value"),
    (grid_dict(eval={"checkpoint": "first"}), "eval.checkpoint"),
])
def test_grid_rejects_bad_keys_and_values(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        Grid.from_dict(data, source="g.yaml")
    assert message in str(err.value) and "g.yaml" in str(err.value)


@pytest.mark.parametrize("name", ["sweep_smoke.yaml", "sweep_paper.yaml"])
def test_shipped_grids_load(name: str) -> None:
    grid = Grid.load(REPO / "config" / name)
    assert grid.methods == ("joint", "mappo", "ippo")
    assert grid.eval.select == "validation200" and grid.eval.references == ("apf", "planner")
    assert grid.resources.torch_threads == 1


def test_train_options_are_checked_against_mrnav_train_help(tmp_path: Path) -> None:
    flags = train_option_flags()
    assert {"sim_config", "num_envs", "tensorboard", "checkpoint_every"} <= flags
    Grid.from_dict(grid_dict()).check_train_options(flags)
    bad = Grid.from_dict(grid_dict(train={"num_envz": 2}))
    with pytest.raises(ConfigError, match=r"\['num_envz'\] are not mrnav-train options"):
        bad.check_train_options(flags)
    # The CLI refuses it before Ray starts; --dry-run prints the commands.
    grid = write_grid(tmp_path / "bad.yaml", train={"num_envz": 2})
    proc = subprocess.run([*console_script("mrnav-sweep"), str(grid), "--sweep-dir",
                           str(tmp_path / "s")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "num_envz" in proc.stderr
    assert not (tmp_path / "s").exists()
    proc = subprocess.run([*console_script("mrnav-sweep"), str(write_grid(tmp_path / "g.yaml")),
                           "--sweep-dir", str(tmp_path / "s"), "--dry-run"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("--mode") == 2 and "ippo_s1: " in proc.stdout


def test_progress_summary_counts_and_best() -> None:
    rows = [
        {"name": "a", "status": "TERMINATED",
         "result": {"phase": "done", "select_success_rate": 0.5, "select_efficiency": 0.4}},
        {"name": "b", "status": "TERMINATED",
         "result": {"phase": "done", "select_success_rate": 0.5, "select_efficiency": 0.6}},
        {"name": "c", "status": "RUNNING", "result": {"phase": "train", "val_success": 0.7}},
        {"name": "d", "status": "PENDING", "result": {}},
        {"name": "e", "status": "ERROR", "result": {}},
    ]
    s = summarize_trials(rows)
    assert (s["done"], s["running"], s["pending"], s["errored"], s["total"]) == (2, 1, 1, 1, 5)
    assert s["best"] == {"trial": "b", "success_rate": 0.5, "efficiency": 0.6}
    assert s["best_in_training"] == {"trial": "c", "val_success": 0.7}
    later = summarize_trials(rows, total=7)  # two trials not created by Tune yet
    assert (later["pending"], later["total"]) == (3, 7)


def test_last_progress_reads_the_last_complete_row(tmp_path: Path) -> None:
    assert trial.last_progress(tmp_path) == {}
    (tmp_path / "progress.csv").write_text(
        "iteration,global_step,time/elapsed,charts/success_rate,val_success\n"
        "1,16,0.5,nan,0.25\n2,32,1.0,0.5,\n3,48,1.5,0.75,0.5\n4,")
    row = trial.last_progress(tmp_path)
    assert row == {"iteration": 3.0, "global_step": 48.0, "train_time_s": 1.5,
                   "train_success": 0.75, "val_success": 0.5}


def test_eval_checkpoint_chooses_best_or_last(tmp_path: Path) -> None:
    assert trial.selected_checkpoint(tmp_path) is None
    (tmp_path / "checkpoint.pt").write_bytes(b"last")
    assert trial.selected_checkpoint(tmp_path).name == "checkpoint.pt"
    (tmp_path / "best.pt").write_bytes(b"best")
    assert trial.selected_checkpoint(tmp_path, "best").name == "best.pt"
    assert trial.selected_checkpoint(tmp_path, "last").name == "checkpoint.pt"
    grid = Grid.from_dict(grid_dict(eval={"checkpoint": "last"}), source="g.yaml")
    args, key = trial.eval_request(tmp_path, "validation200", grid.eval)
    assert args[:2] == ["--checkpoint", str((tmp_path / "checkpoint.pt").resolve())]
    assert key["checkpoint"] == "checkpoint.pt" and grid.eval.to_dict()["checkpoint"] == "last"


# --------------------------------------------------------------------------- report (fixture)


def fake_results(suite: str, name: str, success: float, efficiency: float) -> dict:
    """The part of an mrnav-eval results.json that the sweep reads."""
    metrics = {"n_total": 4, "success_rate": success, "collision_rate": 1.0 - success,
               "timeout_rate": 0.0, "connectivity": -0.01 if success else None,
               "efficiency": efficiency if success else None}
    return {"methods": [{"name": name, "models": [{"name": name,
                                                    "metrics": {suite: metrics}}]}]}


def cache(out: Path, key: dict, doc: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(doc))
    (out / "key.json").write_text(json.dumps(key))


def make_fixture_sweep(root: Path) -> tuple[Path, Grid]:
    """A sweep directory as mrnav-sweep leaves it, with every evaluation already cached."""
    grid = Grid.from_dict(grid_dict(seeds=[1, 2], eval={
        "select": "validation200", "suites": ["validation200", "random100"],
        "references": ["apf", "planner"]}))
    sweep = root / "sweep"
    (sweep / "runs").mkdir(parents=True)
    (sweep / "sweep.yaml").write_text(yaml.safe_dump(grid.to_dict()))
    (sweep / "sweep.json").write_text(json.dumps({"workdir": str(REPO),
                                                  "command": ["mrnav-sweep", "g.yaml"]}))
    for k, t in enumerate(grid.trials()):
        run = sweep / "runs" / t.name
        run.mkdir()
        (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
        with (run / "progress.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration", "global_step", "time/elapsed", "charts/episode_return",
                        "charts/success_rate"])
            for i in range(1, 11):
                w.writerow([i, 16 * i, 0.1 * i, -100 + 5 * i + k, 0.05 * i + 0.01 * k])
        for s, suite in enumerate(grid.eval.suites):
            args, key = trial.eval_request(run, suite, grid.eval, t.name)
            cache(run / "eval" / suite, key,
                  fake_results(suite, t.name, 0.5 + 0.1 * k - 0.05 * s, 0.6))
    for kind in grid.eval.references:
        for suite in grid.eval.suites:
            args, key = trial.reference_request(kind, suite, grid.eval)
            cache(sweep / "references" / f"{kind}_{suite}", key,
                  fake_results(suite, kind, 0.4 if kind == "apf" else 0.95, 0.7))
    return sweep, grid


def test_report_from_cached_evaluations(tmp_path: Path) -> None:
    sweep, grid = make_fixture_sweep(tmp_path)
    lines: list[str] = []
    doc = report.make_report(sweep, tmp_path / "fig", log=lines.append)
    assert all("(cached)" in line for line in lines[:-1]), lines  # mrnav-eval never ran
    fig = tmp_path / "fig"
    for name in ("convergence.png", "metrics_validation200.png", "metrics_random100.png"):
        assert (fig / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    joint = doc["methods"]["joint"]["suites"]["validation200"]["success_rate"]
    assert joint["n"] == 2 and joint["min"] == pytest.approx(0.5)
    assert joint["max"] == pytest.approx(0.6) and joint["std"] == pytest.approx(0.05)
    md = (fig / "report.md").read_text()
    assert "| joint | 2 | 0.550 ± 0.050 [0.500, 0.600] |" in md
    assert "| planner (reference) | - | 0.950 |" in md
    assert "| ippo_s2 | checkpoint.pt | 10 | 160 | 1 | 0.800 | 0.750 |" in md
    assert json.loads((fig / "report.json").read_text())["figures"] == [
        "convergence.png", "metrics_validation200.png", "metrics_random100.png"]
    # A changed checkpoint is evaluated again: its cache key no longer matches.
    run = sweep / "runs" / "joint_s1"
    os.utime(run / "checkpoint.pt", ns=(1, 1))
    _, key = trial.eval_request(run, "validation200", grid.eval, "joint_s1")
    assert key != json.loads((run / "eval" / "validation200" / "key.json").read_text())


def test_a_trained_trial_run_again_goes_straight_to_its_cached_evaluation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # What a restored sweep does with a trial that finished after Tune last saved its state.
    ray_tune = pytest.importorskip("ray.tune")
    sweep, grid = make_fixture_sweep(tmp_path)
    t = grid.trials()[0]
    run = sweep / "runs" / t.name
    (run / trial.TRAINED_NAME).write_text(json.dumps({"budget": t.budget.to_dict()}))
    reports: list[dict] = []
    monkeypatch.setattr(ray_tune, "report", reports.append)
    from mrnav_ros.sweep.run import trial_configs

    config = next(c for c in trial_configs(grid, sweep, REPO) if c["trial"]["name"] == t.name)
    trial.run_trial({"run": config})
    assert not (run / trial.LOG_NAME).exists()  # mrnav-train did not run
    assert reports == [{"iteration": 10.0, "global_step": 160.0, "train_time_s": 1.0,
                        "train_success": 0.5, "train_return": -50.0, "phase": "done",
                        "resumed": 1, "checkpoint": "checkpoint.pt", "eval_cached": 1,
                        "select_success_rate": 0.5, "select_collision_rate": 0.5,
                        "select_timeout_rate": 0.0, "select_connectivity": -0.01,
                        "select_efficiency": 0.6}]


def test_report_cli_on_a_directory_without_a_sweep(tmp_path: Path) -> None:
    assert report.main([str(tmp_path), "--out", str(tmp_path / "fig")]) == 2


# --------------------------------------------------------------------------- Ray


def group_pids(pgid: int) -> list[int]:
    """Live (non-zombie) processes of process group ``pgid``."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text.rsplit(")", 1)[1].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(stat.parent.name))
    return pids


def stop_group(pgid: int, grace_s: float = 10.0) -> list[int]:
    """SIGTERM the group, SIGKILL what is left after ``grace_s``; return the pids killed."""
    left = group_pids(pgid)
    if left:
        try:
            os.killpg(pgid, signal.SIGTERM)
        except ProcessLookupError:
            return []
    deadline = time.monotonic() + grace_s
    while group_pids(pgid) and time.monotonic() < deadline:
        time.sleep(0.2)
    if group_pids(pgid):
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + 10.0
        while group_pids(pgid) and time.monotonic() < deadline:
            time.sleep(0.2)
    return left


def wait_group_empty(pgid: int, timeout_s: float = 30.0) -> list[int]:
    """Wait until group ``pgid`` has no process; return what was still there (then stopped)."""
    deadline = time.monotonic() + timeout_s
    while group_pids(pgid) and time.monotonic() < deadline:
        time.sleep(0.2)
    return stop_group(pgid)


@pytest.fixture
def ray_tmp():
    """A short private Ray temp dir (Ray's socket paths must stay under 107 characters)."""
    pytest.importorskip("ray")
    path = tempfile.mkdtemp(prefix="mrnav-ray-", dir="/tmp")
    yield path
    shutil.rmtree(path, ignore_errors=True)


RAY_TOKEN = secrets.token_hex(32)
"""This test run's Ray auth token (Ray 2.60 enables token auth; a driver that connects with
--address needs RAY_AUTH_MODE=token and the cluster's token). Nothing is read from or written
to ~/.ray."""


def sweep_env() -> dict[str, str]:
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1",
               RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=RAY_TOKEN)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    env.pop("RAY_ADDRESS", None)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def run_sweep_cli(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """``mrnav-sweep ARGS`` in its own process group; fails if a process of it outlives it."""
    proc = subprocess.Popen([*console_script("mrnav-sweep"), *args], cwd=REPO, env=sweep_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        left = wait_group_empty(proc.pid)
    assert not left, f"processes left running after mrnav-sweep: {left}"
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


def progress_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "progress.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_two_trial_sweep_on_local_ray_then_report(tmp_path: Path, ray_tmp: str) -> None:
    grid = write_grid(tmp_path / "grid.yaml")
    sweep = tmp_path / "sweep"
    proc = run_sweep_cli([str(grid), "--sweep-dir", str(sweep), "--num-cpus", "2", "--poll",
                          "1", "--progress-interval", "5", "--ray-temp-dir", ray_tmp])
    assert proc.returncode == 0, proc.stdout
    assert "Ray local: 2 CPUs" in proc.stdout
    assert "mrnav-sweep: 2/2 done, 0 running, 0 pending, 0 errored; best named" in proc.stdout
    for name in ("joint_s1", "ippo_s1"):
        run = sweep / "runs" / name
        assert (run / "checkpoint.pt").is_file() and (run / "config.yaml").is_file()
        assert [r["iteration"] for r in progress_rows(run)] == ["1", "2", "3"]
        assert "--torch-threads 1" in (run / "train.log").read_text()
        assert json.loads((run / "eval" / "named" / "key.json").read_text())["checkpoint"] \
            == "checkpoint.pt"
    status = json.loads((sweep / "status.json").read_text())
    assert (status["done"], status["total"]) == (2, 2)
    assert status["best"]["trial"] in ("joint_s1", "ippo_s1")
    assert {t["result"]["phase"] for t in status["trials"]} == {"done"}
    lines: list[str] = []
    doc = report.make_report(sweep, tmp_path / "fig", log=lines.append)
    assert sum("(cached)" in line for line in lines) == 2  # the trials' own evaluations
    assert set(doc["methods"]) == {"joint", "ippo"} and set(doc["references"]) == {"apf"}
    assert (tmp_path / "fig" / "metrics_named.png").is_file()
    assert (tmp_path / "fig" / "convergence.png").is_file()


@pytest.mark.slow
def test_killed_sweep_resumes_where_it_stopped(tmp_path: Path, ray_tmp: str) -> None:
    # One trial of 30 iterations, a checkpoint every iteration; kill the whole sweep (driver,
    # Ray, mrnav-train) with SIGKILL once Tune has saved its state and a few iterations ran.
    grid = write_grid(tmp_path / "grid.yaml", methods=["joint"],
                      budgets=[{"total_steps": 16 * 30}])
    sweep = tmp_path / "sweep"
    run = sweep / "runs" / "joint_s1"
    proc = subprocess.Popen([*console_script("mrnav-sweep"), str(grid), "--sweep-dir",
                             str(sweep), "--num-cpus", "1", "--poll", "1",
                             "--ray-temp-dir", ray_tmp], cwd=REPO, env=sweep_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            state = list((sweep / "tune" / "t").glob("experiment_state*.json"))
            if state and (run / "progress.csv").is_file() and len(progress_rows(run)) >= 3:
                break
            assert proc.poll() is None, proc.communicate()[0]
            time.sleep(0.5)
        else:
            pytest.fail("the sweep did not get to three iterations in time")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        stop_group(proc.pid, grace_s=0.0)
    assert not group_pids(proc.pid)
    before = len(progress_rows(run))
    assert before < 30, "the trial finished before it was killed"
    resumed = run_sweep_cli(["--resume", str(sweep), "--num-cpus", "1", "--poll", "1",
                             "--ray-temp-dir", ray_tmp])
    assert resumed.returncode == 0, resumed.stdout
    assert "restoring" in resumed.stdout and "1/1 done" in resumed.stdout
    log = (run / "train.log").read_text()
    assert log.count("$ ") == 2 and f"--resume {run}" in log
    # The resumed run continued from its last checkpoint: iteration 1 ran once, and at most
    # the one iteration after the last checkpoint ran twice.
    starts = [int(m) for m in re.findall(r"iterations=(\d+)/30", log)]
    assert starts[0] == 0 and starts[1] >= 2
    iterations = [int(r["iteration"]) for r in progress_rows(run)]
    assert sorted(set(iterations)) == list(range(1, 31)) and iterations.count(1) == 1
    assert len(iterations) - 30 <= 1
    assert json.loads((sweep / "status.json").read_text())["done"] == 1


def free_ports(k: int) -> list[int]:
    """``k`` distinct ports free now (all held open until each is chosen)."""
    socks = [socket.socket() for _ in range(k)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@pytest.mark.slow
def test_sweep_on_a_cluster_started_with_ray_start(tmp_path: Path, ray_tmp: str) -> None:
    # Every port Ray would otherwise take from a fixed default is set: a random port drawn for
    # one component can be another's default (the dashboard agent's 52365 is in the
    # ephemeral range), which `ray start` refuses.
    port, client, dash, agent = free_ports(4)
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--port",
         str(port), "--ray-client-server-port", str(client), "--dashboard-port", str(dash),
         "--dashboard-agent-listen-port", str(agent),
         "--num-cpus", "1", "--temp-dir", ray_tmp, "--include-dashboard=false",
         "--disable-usage-stats"], env=sweep_env(), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = head.communicate(timeout=120)
        assert head.returncode == 0, out
        grid = write_grid(tmp_path / "grid.yaml", methods=["mappo"])
        sweep = tmp_path / "sweep"
        proc = run_sweep_cli([str(grid), "--sweep-dir", str(sweep), "--address",
                              f"127.0.0.1:{port}", "--poll", "1"])
        assert proc.returncode == 0, proc.stdout
        assert f"Ray at 127.0.0.1:{port}: 1 CPUs on 1 node(s)" in proc.stdout
        assert "1/1 done" in proc.stdout
        assert (sweep / "runs" / "mappo_s1" / "eval" / "named" / "results.json").is_file()
    finally:
        stop_group(head.pid)
    assert not group_pids(head.pid)
