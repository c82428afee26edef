"""Every console script answers bad input with one line naming the file, not a traceback."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import pytest

BAD_YAML = "obstacles: [[[1, 1], [2, 1]\n"  # an unclosed list
GOAL_IN_OBSTACLE = """name: boxed
obstacles:
  - vertices: [[4, 4], [6, 4], [6, 6], [4, 6]]
starts: [[1, 1], [1, 2.5], [2.5, 1]]
goal: [5, 5]
"""
BAD_TEAM = "team:\n  n_robots: three\n"


def _files(tmp: Path) -> dict[str, str]:
    out = {}
    for name, text in (("bad.yaml", BAD_YAML), ("boxed.yaml", GOAL_IN_OBSTACLE),
                       ("team.yaml", BAD_TEAM)):
        (tmp / name).write_text(text)
        out[name] = str(tmp / name)
    return out


# (script, module, argv builder from the files and a scratch folder, what the line names)
CASES: list[tuple[str, str, Any, str]] = [
    ("mrnav-eval", "mrnav_ros.evaluation.evaluate",
     lambda f, t: ["--apf", "--scenes", f["bad.yaml"], "--out", t], "bad.yaml"),
    ("mrnav-eval", "mrnav_ros.evaluation.evaluate",
     lambda f, t: ["--apf", "--scenes", f["boxed.yaml"], "--out", t], "goal"),
    ("mrnav-eval", "mrnav_ros.evaluation.evaluate",
     lambda f, t: ["--apf", "--team-config", f["team.yaml"], "--out", t], "n_robots"),
    ("mrnav-eval-loop", "mrnav_ros.evaluation.loop",
     lambda f, t: ["--policy", "models/mrnav_policy.onnx", "--scenes", f["bad.yaml"],
                   "--out", t], "bad.yaml"),
    ("mrnav-bound", "mrnav_ros.evaluation.bound",
     lambda f, t: ["--scenes", f["boxed.yaml"]], "goal"),
    ("mrnav-gallery", "mrnav_ros.core.gallery",
     lambda f, t: ["--team", f["team.yaml"], "--out", t], "n_robots"),
    ("mrnav-bench-sim", "mrnav_ros.sim.benchmark",
     lambda f, t: ["--team", f["team.yaml"]], "n_robots"),
    ("mrnav-train", "mrnav_ros.train.cli",
     lambda f, t: ["--team", f["team.yaml"], "--run-dir", t + "/run"], "n_robots"),
    ("mrnav-distill", "mrnav_ros.train.distill",
     lambda f, t: ["--team", f["team.yaml"], "--run-dir", t + "/run"], "n_robots"),
    ("mrnav-export", "mrnav_ros.train.export",
     lambda f, t: [t + "/no_such_run"], "no_such_run"),
    ("mrnav-sweep", "mrnav_ros.sweep.run",
     lambda f, t: [f["bad.yaml"], "--sweep-dir", t + "/sweep"], "bad.yaml"),
    ("mrnav-sweep-report", "mrnav_ros.sweep.report",
     lambda f, t: [t + "/no_such_sweep", "--out", t + "/figs"], "no_such_sweep"),
    ("mrnav-bench-node", "mrnav_ros.nodes.benchmark",
     lambda f, t: ["--model", t + "/missing.onnx", "--no-e2e"], "missing.onnx"),
    ("mrnav-bench-soak", "mrnav_ros.nodes.soak",
     lambda f, t: ["--scenario", f["bad.yaml"], "--minutes", "0.01"], "bad.yaml"),
    ("mrnav-policy-node", "mrnav_ros.nodes.policy_node",
     lambda f, t: ["--ros-args", "-p", f"team_config:={f['team.yaml']}"], "n_robots"),
    ("mrnav-sim-node", "mrnav_ros.nodes.sim_node",
     lambda f, t: ["--ros-args", "-p", f"scenario:={f['boxed.yaml']}"], "goal"),
    ("mrnav-team-monitor", "mrnav_ros.nodes.team_monitor",
     lambda f, t: ["--ros-args", "-p", f"team_config:={f['team.yaml']}"], "n_robots"),
    ("mrnav-guide-node", "mrnav_ros.nodes.guide_node",
     lambda f, t: ["--ros-args", "-p", f"map:={f['bad.yaml']}"], "bad.yaml"),
]


@pytest.mark.parametrize("script, module, argv, names", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_bad_input_gets_one_line(script: str, module: str, argv: Any, names: str,
                                 tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    files = _files(tmp_path)
    main = importlib.import_module(module).main
    code = main(argv(files, str(tmp_path)))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert err and "Traceback" not in "\n".join(err)
    # A script names itself; a node, its node name before "cannot start".
    assert err[-1].startswith(script + ":") or ": cannot start: " in err[-1], err[-1]
    assert names in err[-1], err[-1]


def test_every_console_script_is_covered() -> None:
    import re

    setup = (Path(__file__).resolve().parents[1] / "setup.py").read_text()
    scripts = set(re.findall(r'"(mrnav-[a-z-]+) = ', setup))
    # mrnav-bench-learn reads no file: it times the trainer's update on generated data.
    assert scripts - {c[0] for c in CASES} == {"mrnav-bench-learn"}
