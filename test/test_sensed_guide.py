"""mrnav-eval --guide-points sensed: guide points on the map the team's own scans build."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mrnav_ros.core.guide import GuideConfig
from mrnav_ros.core.mapping import MappedGuide, ScanMapper
from mrnav_ros.core.scenarios import load_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.evaluation.evaluate import main

SPEC = TeamSpec.load()
MODEL = Path(__file__).resolve().parents[1] / "models" / "mrnav_policy.onnx"


def test_sensed_guide_points_take_the_team_round_the_groove(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    assert main(["--policy", str(MODEL), "--scenes", "groove", "--guide-points", "sensed",
                 "--guide-scan-noise", "0.02", "--guide-scan-dropout", "0.1",
                 "--out", str(out)]) == 0
    assert (out / "figures" / "traj_policy_mrnav_policy_groove.png").is_file()
    result = json.loads((out / "results.json").read_text())
    method = result["methods"][0]
    info = method["guide_points"]
    assert info["source"] == "sensed" and info["scans"]["noise_std"] == 0.02
    episode = method["models"][0]["episodes"][0]
    assert episode["status"] == "SUCCESS"
    assert 0.5 < episode["sensed_fraction"] < 1.0 and episode["replans"] >= 1


@pytest.mark.parametrize("argv, match", [
    (["--guide-scan-noise", "0.02"], "need --guide-points sensed"),
    (["--guide-points", "sensed", "--guide-scan-dropout", "1.5"], "dropout"),
])
def test_sensed_options_are_checked(argv: list[str], match: str, tmp_path: Path,
                                    capsys: pytest.CaptureFixture) -> None:
    assert main(["--policy", str(MODEL), "--scenes", "groove", "--no-figures", "--out",
                 str(tmp_path), *argv]) == 2
    assert match in capsys.readouterr().err


def test_mapped_guide_replans_when_a_wall_appears_on_the_route() -> None:
    sc = load_scenario("groove", SPEC)
    mapper = ScanMapper(SPEC)
    guide = MappedGuide(mapper, GuideConfig(), replan_period=2.0)
    guide.set_goal(sc.goal)
    c = sc.start_centroid
    assert guide.refresh(c, 0.0) and guide.field.reachable and guide.replans == 1
    assert not guide.refresh(c, 0.1)  # nothing changed
    # A wall right across the route, seen now: the route must be re-planned round it.
    mid = guide.route[len(guide.route) // 2]
    rows = int(mid[1] / mapper.res)
    cols = slice(int((mid[0] - 1.5) / mapper.res), int((mid[0] + 1.5) / mapper.res))
    mapper.logodds[rows, cols] = mapper.config.clamp_max
    mapper.observed[rows, cols] = True
    assert guide.refresh(c, 0.2) and guide.replans == 2
    dist = np.abs(guide.route[:, 1] - (rows + 0.5) * mapper.res)
    inside = np.abs(guide.route[:, 0] - mid[0]) < 1.4
    assert dist[inside].min() >= SPEC.radius + 0.1 - 0.05
    # A wall off the route changes nothing; cells that open wait for the replan period.
    mapper.logodds[5, 5:10] = mapper.config.clamp_max
    mapper.observed[5, 5:10] = True
    assert not guide.refresh(c, 0.3)
    mapper.logodds[rows, cols] = mapper.config.clamp_min
    assert not guide.refresh(c, 0.4)
    assert guide.refresh(c, 2.5) and guide.replans == 3
