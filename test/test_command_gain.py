"""The command gain: settings, CLI items, the sidecar record, and what OnnxPolicy applies."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mrnav_ros.core.command_gain import (
    GAIN_MAX,
    CommandGain,
    CommandGainError,
    parse_gain_choice,
    parse_gain_options,
    resolve_gain,
)
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()


def test_a_team_runs_its_own_size_s_gain_or_the_base() -> None:
    gain = CommandGain(by_team_size={"5": 1.6, 2: 1.3})
    assert gain.by_team_size == {2: 1.3, 5: 1.6}
    assert [gain.for_team(n) for n in (2, 3, 5, 6)] == [1.3, 1.0, 1.6, 1.0]
    assert CommandGain(base=1.2, by_team_size={3: 1.0}).for_team(4) == 1.2
    assert CommandGain(base=1.2, by_team_size={3: 1.0}).for_team(3) == 1.0


def test_the_record_round_trips_and_is_absent_for_the_identity() -> None:
    gain = CommandGain(by_team_size={5: 1.6})
    record = gain.to_dict()
    assert record == {"base": 1.0, "by_team_size": {"5": 1.6}}
    assert json.loads(json.dumps(record)) == record
    assert CommandGain.from_dict(record) == gain
    assert CommandGain().to_dict() is None
    assert CommandGain(by_team_size={3: 1.0}).to_dict() is None
    assert CommandGain.from_dict(None) == CommandGain()
    assert CommandGain.from_dict({"base": 1.5}).for_team(4) == 1.5


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, GAIN_MAX + 0.1, True, "1.5"])
def test_unusable_gains_are_refused_by_name(bad) -> None:
    with pytest.raises(CommandGainError, match="base"):
        CommandGain(base=bad)
    with pytest.raises(CommandGainError, match=r"by_team_size\[4\]"):
        CommandGain(by_team_size={4: bad})


@pytest.mark.parametrize("record", [{"base": 1.0, "gain": 2.0}, [1.5], "1.5",
                                    {"by_team_size": {"x": 1.5}},
                                    {"by_team_size": {"0": 1.5}},
                                    {"by_team_size": [1.5]}])
def test_bad_records_are_refused(record) -> None:
    with pytest.raises(CommandGainError, match="command gain"):
        CommandGain.from_dict(record)


def test_cli_items_set_the_base_and_sizes() -> None:
    assert parse_gain_options(["2=1.3", "5=1.6"]) == CommandGain(by_team_size={2: 1.3, 5: 1.6})
    assert parse_gain_options(["1.2", "3=1"]) == CommandGain(base=1.2, by_team_size={3: 1.0})
    for bad, match in ((["x=1.2"], "N=K"), (["5=fast"], "N=K"), (["5=0"], r"by_team_size\[5\]"),
                       (["9"], "base"), (["-2=1.2"], "N=K")):
        with pytest.raises(CommandGainError, match=match) as info:
            parse_gain_options(bad, "--command-gain")
        assert "--command-gain" in str(info.value)
    assert parse_gain_choice("model") == "model"
    assert parse_gain_choice(" OFF ") == CommandGain()
    with pytest.raises(CommandGainError, match="'model' or 'off'"):
        parse_gain_choice("on")


def test_resolve_picks_the_recorded_or_the_given_gain() -> None:
    recorded = {"base": 1.0, "by_team_size": {"5": 1.6}}
    assert resolve_gain("model", recorded, 5) == 1.6
    assert resolve_gain("model", recorded, 3) == 1.0
    assert resolve_gain("model", None, 5) == 1.0
    assert resolve_gain(None, recorded, 5) == 1.0
    assert resolve_gain(CommandGain(base=1.3), recorded, 5) == 1.3
    with pytest.raises(CommandGainError):
        resolve_gain("fast", recorded, 5)


def _model(tmp_path, gain):
    torch = pytest.importorskip("torch")
    from mrnav_ros.train.export import export_policy
    from mrnav_ros.train.networks import make_policy

    torch.manual_seed(0)
    wide = SPEC.replace(n_robots=5)
    policy = make_policy(wide).eval()
    with torch.no_grad():
        policy.mean_head.weight.mul_(300.0)  # commands from near zero to past v_max
    return export_policy(policy, wide, tmp_path / "m.onnx", {"note": "test"}, team_sizes=(2, 5),
                         gain=gain)


def test_onnx_policy_scales_the_output_before_the_clip_and_the_filter(tmp_path) -> None:
    from mrnav_ros.core.observation import clip_action, pad_teammates
    from mrnav_ros.core.safety import SafetyFilter
    from mrnav_ros.runtime.policy import OnnxPolicy, sidecar_path

    path = _model(tmp_path, CommandGain(by_team_size={4: 1.6}))
    assert json.loads(sidecar_path(path).read_text())["command_gain"] == \
        {"base": 1.0, "by_team_size": {"4": 1.6}}
    four = SPEC.replace(n_robots=4, connectivity="mst")
    rng = np.random.default_rng(1)
    obs = rng.uniform(0.0, 1.0, (64, four.obs_dim)).astype(np.float32)
    obs[:, -four.n_beams:] *= four.lidar_range
    plain = OnnxPolicy.load(path, four, safety=None, gain="off")
    assert plain.gain == 1.0
    padded, mask = pad_teammates(obs, four, 4)
    raw = plain._session.run(["action"], {"obs": padded, "mate_mask": mask})[0]
    scaled = OnnxPolicy.load(path, four, safety=None)
    assert scaled.gain == 1.6
    want = clip_action(raw * np.float32(1.6), four.v_max)
    np.testing.assert_allclose(scaled.act(obs), want, atol=1e-6)
    speeds = np.linalg.norm(want, axis=1)
    assert (speeds < 0.99 * four.v_max).any() and np.isclose(speeds, four.v_max).any()
    assert (np.linalg.norm(scaled.act(obs), axis=1) <= four.v_max + 1e-6).all()
    np.testing.assert_allclose(plain.act(obs), clip_action(raw, four.v_max), atol=1e-6)
    # the filter limits the scaled command, not the raw one
    margin = SafetyFilter(margin=0.05)
    filtered = OnnxPolicy.load(path, four, safety=margin)
    np.testing.assert_allclose(filtered.act(obs), margin.apply(want, obs, four), atol=1e-6)
    # other sizes run the base; an explicit gain overrides the record
    three = OnnxPolicy.load(path, SPEC, safety=None)
    assert three.gain == 1.0
    assert OnnxPolicy.load(path, four, gain=CommandGain(base=1.2)).gain == 1.2


def test_a_model_without_a_gain_records_none_and_runs_at_one(tmp_path) -> None:
    from mrnav_ros.runtime.policy import OnnxPolicy, sidecar_path

    for gain in (None, CommandGain()):
        path = _model(tmp_path, gain)
        assert "command_gain" not in json.loads(sidecar_path(path).read_text())
        assert OnnxPolicy.load(path, SPEC).gain == 1.0


def test_a_bad_recorded_gain_refuses_the_model(tmp_path) -> None:
    from mrnav_ros.runtime.policy import ModelError, OnnxPolicy, sidecar_path
    from mrnav_ros.train.sidecar import stamp

    path = _model(tmp_path, None)
    side = json.loads(sidecar_path(path).read_text())
    side["command_gain"] = {"base": 1.0, "by_team_size": {"3": -2.0}}
    stamp(path, side)
    with pytest.raises(ModelError, match=r"command gain: by_team_size\[3\]"):
        OnnxPolicy.load(path, SPEC)


def test_mrnav_export_and_mrnav_eval_take_the_gain(tmp_path) -> None:
    pytest.importorskip("torch")
    from test_escape import _escape_trainer

    from mrnav_ros.evaluation.controllers import CheckpointController
    from mrnav_ros.evaluation.evaluate import main as evaluate
    from mrnav_ros.runtime.policy import OnnxPolicy
    from mrnav_ros.train.export import main as export

    trainer = _escape_trainer(tmp_path)
    trainer.save_checkpoint()
    run = tmp_path / "run"
    out = tmp_path / "g.onnx"
    assert export([str(run), "--out", str(out), "--command-gain", "1.3", "3=1.5"]) == 0
    assert OnnxPolicy.load(out, SPEC).gain == 1.5
    with pytest.raises(SystemExit):
        export([str(run), "--out", str(out), "--command-gain", "3=nine"])
    assert CheckpointController(run, SPEC).gain == 1.0
    assert CheckpointController(run, SPEC, gain=CommandGain(base=1.4)).gain == 1.4
    for items, want in ((["model"], 1.5), (["off"], 1.0), (["3=2"], 2.0)):
        res = tmp_path / f"eval_{items[0]}"
        assert evaluate(["--policy", str(out), "--scenes", "block", "--command-gain", *items,
                         "--no-figures", "--horizon", "20", "--out", str(res)]) == 0
        info = json.loads((res / "results.json").read_text())["methods"][0]
        assert info["command_gain"] == want
        assert f"command gain for this team size (not in the paper) {want}" in \
            (res / "results.md").read_text()
    with pytest.raises(SystemExit, match="command-gain"):
        evaluate(["--policy", str(out), "--scenes", "block", "--command-gain", "3=0",
                  "--no-figures", "--out", str(tmp_path / "bad")])
