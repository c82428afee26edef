"""Sim-in-the-loop for teams other than three: ``scripts/sim_demo.sh --robots N``.

The plumbing test runs N policy processes with a linear centroid-seeking test policy of that
team size (today's fixed layout, built for N) on an open field. The trained-policy tests run the
shipped model on a named scene sized for N; they are skipped, with the model's own refusal as
the reason, for as long as ``OnnxPolicy.load`` refuses that team size.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from ros_testing import REPO, centroid_seeking_weight, write_linear_policy, write_scenario

from mrnav_ros.core.spec import TeamSpec

TRAINED = REPO / "models" / "mrnav_policy.onnx"

# Open-field starts at least 1.3 m apart, every pair within d = 3.5 m.
OPEN_STARTS = {
    2: ((2.0, 5.0), (2.0, 3.6)),
    4: ((2.0, 5.6), (2.0, 4.3), (0.7, 5.6), (0.7, 4.3)),
}


def run_demo(tmp_path: Path, robots: int, scenario: str | Path, model: Path,
             timeout: float = 170.0) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "demo"
    env = dict(os.environ, MRNAV_PY=sys.executable)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        ["bash", str(REPO / "scripts" / "sim_demo.sh"), "--robots", str(robots), "--scenario",
         str(scenario), "--model", str(model), "--rtf", "3", "--out", str(out),
         "--wall-timeout", str(int(timeout - 20))],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    return proc, out


def demo_log(out: Path) -> str:
    logs = sorted((out / "logs").glob("*.log"))
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in logs)


@pytest.mark.parametrize("robots", [2, 4])
def test_demo_plumbing_for_other_team_sizes(tmp_path: Path, robots: int) -> None:
    spec = TeamSpec.load(n_robots=robots, connectivity="pairwise" if robots <= 3 else "mst")
    model = write_linear_policy(tmp_path, spec, centroid_seeking_weight(spec, 1.0),
                                name=f"centroid{robots}")
    scene = write_scenario(tmp_path / "open_field.yaml", goal=(6.0, 5.0),
                           starts=OPEN_STARTS[robots])
    proc, out = run_demo(tmp_path, robots, scene, model)
    assert proc.returncode == 0, proc.stdout + proc.stderr + demo_log(out)
    assert f"team of {robots} ({spec.connectivity} connectivity)" in proc.stdout
    assert f"robot1..{robots}" in proc.stdout
    result = json.loads((out / "open_field.json").read_text())
    assert result["status"] == "SUCCESS"
    assert result["team"] == [f"robot{i}" for i in range(1, robots + 1)]
    assert result["connectivity_rule"] == spec.connectivity
    assert TeamSpec.load(out / "team.yaml") == spec
    logs = sorted((out / "logs").glob("robot*.log"))
    assert [p.stem for p in logs] == result["team"]


def test_demo_refuses_a_team_size_outside_two_to_six(tmp_path: Path) -> None:
    proc, _ = run_demo(tmp_path, 7, "narrow_passageway", TRAINED, timeout=60)
    assert proc.returncode == 2 and "--robots must be a team size from 2 to 6" in proc.stdout


def shipped_model_refusal(robots: int) -> str | None:
    """Why ``OnnxPolicy.load`` refuses the shipped model for this team size (None: it loads)."""
    from mrnav_ros.runtime.policy import ModelError, OnnxPolicy

    if not TRAINED.is_file():
        return f"no trained policy at {TRAINED.relative_to(REPO)}"
    try:
        OnnxPolicy.load(TRAINED, TeamSpec.load(n_robots=robots))
    except ModelError as exc:
        return str(exc)
    return None


@pytest.mark.parametrize("robots", [2, 4])
def test_demo_reaches_goal_with_trained_policy_for_other_team_sizes(tmp_path: Path,
                                                                     robots: int) -> None:
    refusal = shipped_model_refusal(robots)
    if refusal is not None:
        pytest.skip(f"the shipped model does not serve a team of {robots} yet: {refusal}")
    proc, out = run_demo(tmp_path, robots, "block", TRAINED)
    assert proc.returncode == 0, proc.stdout + proc.stderr + demo_log(out)
    result = json.loads((out / "block.json").read_text())
    assert result["success"] and len(result["team"]) == robots


def test_robot_script_runs_a_member_of_a_larger_team(tmp_path: Path) -> None:
    from ros_testing import domain_lease, ros_env

    spec = TeamSpec.load(n_robots=5)
    model = write_linear_policy(tmp_path, spec, name="zero5")
    with domain_lease() as domain:
        env = dict(ros_env(domain), MRNAV_NO_VENV="1", MRNAV_PY=sys.executable,
                   TMPDIR=str(tmp_path))
        proc = subprocess.Popen(["bash", str(REPO / "scripts" / "robot.sh"), "4", "--robots",
                                 "5", "-p", f"model_path:={model}"], cwd=tmp_path, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:  # started and waiting for its inputs: the goal
            proc.terminate()
            out, _ = proc.communicate(timeout=20)
    assert "team=[robot1,robot2,robot3,robot4,robot5]" in out, out
    assert "waiting for inputs" in out and "cannot start" not in out, out
    assert TeamSpec.load(tmp_path / "mrnav_ros_team_5.yaml") == spec
    bad = subprocess.run(["bash", str(REPO / "scripts" / "robot.sh"), "1", "--robots", "9"],
                         env=env, capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "from 2 to 6" in bad.stderr
