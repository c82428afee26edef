"""ONNX export + robot-side loader: parity with torch, clipping, NaN safety, refusals, imports."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from mrnav_ros.core.observation import clip_action, obs_slices, observation_description
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.runtime.policy import (
    FORMAT_VERSION,
    ModelError,
    OnnxPolicy,
    file_sha256,
    sidecar_path,
)
from mrnav_ros.train.export import export_policy
from mrnav_ros.train.networks import RobotPolicy

SPEC = TeamSpec()


def make_policy(spec=SPEC, seed=0, gain=300.0):
    torch.manual_seed(seed)
    policy = RobotPolicy(spec)
    with torch.no_grad():  # large outputs, so that clipping to v_max is exercised
        policy.mean_head.weight.mul_(gain)
    return policy.eval()


def random_obs(n, spec=SPEC, seed=1):
    rng = np.random.default_rng(seed)
    obs = rng.normal(scale=3.0, size=(n, spec.obs_dim)).astype(np.float32)
    obs[:, obs_slices(spec).lidar] = rng.uniform(0.3, spec.lidar_range,
                                                 size=(n, spec.n_beams))
    return obs


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "policy.onnx"
    policy = make_policy()
    export_policy(policy, SPEC, path, {"command": ["mrnav-train", "--mode", "joint"],
                                       "git_revision": "abc", "team_steps": 7})
    return policy, path


def copy_model(src, dst_dir):
    dst = dst_dir / "policy.onnx"
    dst.write_bytes(src.read_bytes())
    sidecar_path(dst).write_text(sidecar_path(src).read_text())
    return dst


def test_parity_with_torch(exported):
    policy, path = exported
    loaded = OnnxPolicy.load(path, SPEC)
    obs = random_obs(64)
    with torch.no_grad():
        ref = policy(torch.as_tensor(obs)).numpy()
    raw = loaded._session.run(["action"], {"obs": obs,
                                           "mate_mask": np.ones((64, 2), np.float32)})[0]
    assert np.abs(raw - ref).max() <= 1e-5 * max(1.0, np.abs(ref).max())
    assert (np.linalg.norm(ref, axis=1) > SPEC.v_max).mean() > 0.2  # clipping is exercised
    act = loaded.act(obs)
    assert act.dtype == np.float32 and act.shape == (64, 2)
    assert np.abs(act - clip_action(ref, SPEC.v_max)).max() <= 1e-5
    assert (np.linalg.norm(act, axis=1) <= SPEC.v_max * (1 + 1e-6)).all()
    single = loaded.act(obs[3])
    assert single.shape == (2,) and np.allclose(single, act[3], atol=1e-6)
    assert not loaded.last_nonfinite.any()


def test_nonfinite_output_becomes_zero_and_is_flagged(exported):
    loaded = OnnxPolicy.load(exported[1], SPEC)
    obs = random_obs(4)
    obs[1, 0] = np.nan
    obs[2, obs_slices(SPEC).goal.start] = np.inf
    act = loaded.act(obs)
    assert np.isfinite(act).all()
    assert loaded.last_nonfinite.tolist() == [False, True, True, False]
    assert (act[1:3] == 0).all()
    assert np.allclose(act[[0, 3]], loaded.act(obs[[0, 3]]), atol=1e-6)


def test_act_rejects_bad_shapes(exported):
    loaded = OnnxPolicy.load(exported[1], SPEC)
    for bad in (np.zeros(SPEC.obs_dim - 1), np.zeros((2, 3, SPEC.obs_dim)),
                np.array(["a"] * SPEC.obs_dim)):
        with pytest.raises(ValueError, match="obs must be"):
            loaded.act(bad)
    assert loaded.act(np.zeros((0, SPEC.obs_dim))).shape == (0, 2)


def test_sidecar_contents(exported):
    _, path = exported
    side = json.loads(sidecar_path(path).read_text())
    assert side["format_version"] == FORMAT_VERSION
    assert side["onnx_sha256"] == file_sha256(path)
    assert side["onnx_opset"] == 17
    assert side["obs"]["obs_dim"] == SPEC.obs_dim == 38
    assert side["obs"]["layout"] == {"vel": [0, 2], "goal": [2, 4], "mates": [4, 8],
                                     "lidar": [8, 38]}
    assert np.allclose(side["obs"]["beam_angles_rad"], SPEC.beam_angles())
    assert side["obs"]["beam_half_width_deg"] == 6.0
    assert side["action"]["v_max"] == SPEC.v_max and side["action"]["units"] == "m/s"
    assert side["team_spec"] == SPEC.to_dict()
    assert side["training"]["command"][0] == "mrnav-train"
    import onnx

    model = onnx.load(str(path))
    assert model.opset_import[0].version == 17
    dims = model.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param and dims[1].dim_value == SPEC.obs_dim


def test_corrupt_models_are_refused(exported, tmp_path):
    _, src = exported
    (tmp_path / "a").mkdir()
    flipped = copy_model(src, tmp_path / "a")
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0xFF
    flipped.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="sha256"):
        OnnxPolicy.load(flipped, SPEC)

    (tmp_path / "b").mkdir()
    garbage = copy_model(src, tmp_path / "b")
    garbage.write_bytes(b"not an onnx model" * 10)
    with pytest.raises(ModelError, match="sha256"):
        OnnxPolicy.load(garbage, SPEC)
    side = json.loads(sidecar_path(garbage).read_text())
    side["onnx_sha256"] = file_sha256(garbage)  # a consistent but broken pair
    sidecar_path(garbage).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="onnxruntime cannot load"):
        OnnxPolicy.load(garbage, SPEC)

    (tmp_path / "c").mkdir()
    lonely = copy_model(src, tmp_path / "c")
    sidecar_path(lonely).unlink()
    with pytest.raises(ModelError, match="sidecar policy.json not found"):
        OnnxPolicy.load(lonely, SPEC)
    sidecar_path(lonely).write_text("{not json")
    with pytest.raises(ModelError, match="not a readable JSON sidecar"):
        OnnxPolicy.load(lonely, SPEC)
    with pytest.raises(ModelError, match="not found"):
        OnnxPolicy.load(tmp_path / "missing.onnx", SPEC)

    (tmp_path / "d").mkdir()
    future = copy_model(src, tmp_path / "d")
    side = json.loads(sidecar_path(future).read_text())
    side["format_version"] = FORMAT_VERSION + 1
    sidecar_path(future).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="format_version"):
        OnnxPolicy.load(future, SPEC)


def test_mismatched_spec_is_refused_with_what_differs(exported):
    _, path = exported
    with pytest.raises(ModelError, match=r"n_beams: model=30, robot=24"):
        OnnxPolicy.load(path, SPEC.replace(n_beams=24))
    with pytest.raises(ModelError, match=r"v_max: model=0.7, robot=1.0.*radius"):
        OnnxPolicy.load(path, SPEC.replace(v_max=1.0, radius=0.3))
    with pytest.raises(ModelError,
                       match=r"serves teams of 3 to 3 robots \(team_sizes\), this team has 4"):
        OnnxPolicy.load(path, SPEC.replace(n_robots=4))
    # Fields that only shaped training are reported, not refused.
    loaded = OnnxPolicy.load(path, SPEC.replace(dt=0.25, w_c=2.0))
    assert loaded.spec_differences_ignored == ["dt: model=0.5, robot=0.25",
                                               "w_c: model=1.0, robot=2.0"]


def test_onnx_input_width_must_match_obs_dim(tmp_path):
    """A sidecar that claims the right spec for a graph of another width is refused."""
    small = SPEC.replace(n_beams=24)
    path = tmp_path / "policy.onnx"
    export_policy(make_policy(small), small, path, {})
    side = json.loads(sidecar_path(path).read_text())
    side["team_spec"] = SPEC.to_dict()
    side["obs"] = observation_description(SPEC)
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match=r"ONNX input 'obs' shape \['batch', 32\], expected"):
        OnnxPolicy.load(path, SPEC)
    side["obs"]["obs_dim"] = 32
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="obs_dim 32, robot spec gives 38"):
        OnnxPolicy.load(path, SPEC)


def test_runtime_imports_neither_torch_nor_numba():
    code = ("import sys, mrnav_ros.runtime.policy; "
            "print(sorted(m for m in ('torch', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "[]"


def test_safety_filter_recorded_in_the_sidecar_is_applied_by_default(tmp_path):
    from mrnav_ros.core.safety import SafetyFilter

    policy = make_policy(gain=1.0)
    with torch.no_grad():  # a constant 0.6 m/s towards +x
        policy.mean_head.weight.zero_()
        policy.mean_head.bias.copy_(torch.tensor([0.6 / SPEC.v_max, 0.0]))
    sf = SafetyFilter(margin=0.05, teammates=True)
    path = export_policy(policy, SPEC, tmp_path / "sf.onnx", {"note": "test"}, safety=sf)
    assert json.loads(sidecar_path(path).read_text())["safety_filter"] == sf.to_dict()
    obs = np.zeros(SPEC.obs_dim, np.float32)
    obs[obs_slices(SPEC).lidar] = SPEC.lidar_range
    obs[obs_slices(SPEC).lidar][0] = 0.7  # wall ahead: at most 0.3 m/s towards +x
    obs[obs_slices(SPEC).mates] = [0.0, 3.0, 0.0, -3.0]
    obs[obs_slices(SPEC).goal] = [5.0, 0.0]  # goal frame = body frame here
    raw = OnnxPolicy.load(path, SPEC, safety=None).act(obs)
    np.testing.assert_array_equal(OnnxPolicy.load(path, SPEC, safety="off").act(obs), raw)
    assert raw[0] == pytest.approx(0.6, abs=1e-4)
    loaded = OnnxPolicy.load(path, SPEC)
    assert loaded.safety == sf
    assert loaded.act(obs) == pytest.approx([0.3, 0.0], abs=1e-5)
    other = OnnxPolicy.load(path, SPEC, safety=SafetyFilter(margin=0.15))
    assert other.act(obs)[0] == pytest.approx(0.1, abs=1e-5)
    # Scanned 0.25 s ago while holding 0.4 m/s towards the wall: 0.1 m less room.
    assert loaded.act(obs, age=0.25, moving=[0.4, 0.0]) == pytest.approx([0.1, 0.0], abs=1e-5)
    step, _ = loaded.step(obs[None], age=0.25, moving=[[0.4, 0.0]])
    assert step[0] == pytest.approx([0.1, 0.0], abs=1e-5)
    # Models exported without one (every older sidecar) run unfiltered.
    plain = tmp_path / "plain.onnx"
    export_policy(make_policy(), SPEC, plain, {"note": "test"})
    assert OnnxPolicy.load(plain, SPEC).safety is None
    # A broken record is refused like any other sidecar defect (even when stamped).
    from mrnav_ros.train.sidecar import restamp

    side = json.loads(sidecar_path(path).read_text())
    side["safety_filter"] = {"margin": -1.0}
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="edited"):
        OnnxPolicy.load(path, SPEC)
    restamp(path)
    with pytest.raises(ModelError, match="margin"):
        OnnxPolicy.load(path, SPEC)


def test_stall_escape_recorded_in_the_sidecar_is_the_default(tmp_path):
    from mrnav_ros.core.escape import EscapeConfig
    from mrnav_ros.train.sidecar import restamp

    esc = EscapeConfig(stall_steps=12)
    path = export_policy(make_policy(), SPEC, tmp_path / "esc.onnx", {"note": "test"},
                         escape=esc)
    assert json.loads(sidecar_path(path).read_text())["stall_escape"] == esc.to_dict()
    assert OnnxPolicy.load(path, SPEC).escape == esc
    assert OnnxPolicy.load(path, SPEC, escape=None).escape is None
    assert OnnxPolicy.load(path, SPEC, escape=EscapeConfig()).escape == EscapeConfig()
    plain = export_policy(make_policy(), SPEC, tmp_path / "plain.onnx", {"note": "test"})
    assert OnnxPolicy.load(plain, SPEC).escape is None
    side = json.loads(sidecar_path(path).read_text())
    side["stall_escape"] = {"stall_steps": 0}
    sidecar_path(path).write_text(json.dumps(side))
    restamp(path)
    with pytest.raises(ModelError, match="stall_steps"):
        OnnxPolicy.load(path, SPEC)


def test_sidecar_must_describe_the_runtime_observation(tmp_path):
    """A sidecar with goal and velocity swapped in the layout is refused, not driven."""
    path = tmp_path / "policy.onnx"
    export_policy(make_policy(SPEC), SPEC, path, {})
    side = json.loads(sidecar_path(path).read_text())
    layout = side["obs"]["layout"]
    layout["vel"], layout["goal"] = layout["goal"], layout["vel"]
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="obs is not the one this runtime builds.*layout"):
        OnnxPolicy.load(path, SPEC)


def test_model_and_sidecar_vouch_for_each_other(tmp_path):
    """Any edit of the sidecar, even one the other checks accept, is caught by the model."""
    from mrnav_ros.train.sidecar import restamp

    path = tmp_path / "policy.onnx"
    export_policy(make_policy(SPEC), SPEC, path, {"note": "original"})
    OnnxPolicy.load(path, SPEC)
    original = sidecar_path(path).read_text()
    side = json.loads(original)
    side["safety_filter"] = {"margin": 0.5, "n_project": 4, "teammates": True}
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="edited"):
        OnnxPolicy.load(path, SPEC)
    # Restamping (a deliberate act) makes the pair consistent again.
    restamp(path)
    assert OnnxPolicy.load(path, SPEC).safety.margin == 0.5
    # A model without the stamp (exported before format_version 2) is refused.
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    onnx.save(model, str(path))
    side = json.loads(sidecar_path(path).read_text())
    side["onnx_sha256"] = file_sha256(path)
    sidecar_path(path).write_text(json.dumps(side))
    with pytest.raises(ModelError, match="edited"):
        OnnxPolicy.load(path, SPEC)


def test_restamp_refuses_out_rather_than_ignore_it(tmp_path, capsys):
    """``mrnav-export --restamp`` works in place; an --out that it would ignore is an error."""
    from mrnav_ros.train.export import main

    path = tmp_path / "policy.onnx"
    export_policy(make_policy(SPEC), SPEC, path, {"note": "original"})
    before = path.read_bytes()
    with pytest.raises(SystemExit):
        main(["--restamp", str(path), "--out", str(tmp_path / "copy.onnx")])
    assert "--out does not apply" in capsys.readouterr().err
    assert path.read_bytes() == before and not (tmp_path / "copy.onnx").exists()
    assert main(["--restamp", str(path)]) == 0
    OnnxPolicy.load(path, SPEC)


def test_shipped_model_is_stamped():
    from mrnav_ros.resources import model_path

    OnnxPolicy.load(model_path("mrnav_policy.onnx"), SPEC)


def test_one_model_serves_teams_of_two_to_six(tmp_path):
    """A format-3 model exported for 2-6 robots acts as the fixed-size model of each size."""
    policy = make_policy()
    big = SPEC.replace(n_robots=6, connectivity="mst")
    wide_policy = RobotPolicy(big)
    wide_policy.load_state_dict(policy.state_dict())
    wide = export_policy(wide_policy, big, tmp_path / "wide.onnx", {}, team_sizes=(2, 6))
    for n in (2, 3, 4):
        spec = SPEC.replace(n_robots=n)
        fixed_policy = RobotPolicy(spec)
        fixed_policy.load_state_dict(policy.state_dict())
        fixed = export_policy(fixed_policy, spec, tmp_path / f"n{n}.onnx", {})
        obs = random_obs(32, spec)
        np.testing.assert_allclose(OnnxPolicy.load(wide, spec).act(obs),
                                   OnnxPolicy.load(fixed, spec).act(obs), atol=1e-5)
    side = json.loads(sidecar_path(wide).read_text())
    assert side["format_version"] == 3 and side["team_sizes"] == [2, 6]
    with pytest.raises(ModelError, match="serves teams of 2 to 6 robots"):
        OnnxPolicy.load(wide, SPEC.replace(n_robots=1))


def test_recurrent_model_equals_torch_over_a_sequence(tmp_path):
    """The recurrent ONNX model carries its state as the torch policy does, 50 steps."""
    from mrnav_ros.train.networks import RecurrentRobotPolicy

    torch.manual_seed(3)
    policy = RecurrentRobotPolicy(SPEC, hidden=32).eval()
    with torch.no_grad():
        policy.mean_head.weight.mul_(50.0)
    path = export_policy(policy, SPEC, tmp_path / "rec.onnx", {})
    loaded = OnnxPolicy.load(path, SPEC, safety="off")
    assert loaded.recurrent and loaded.hidden_size == 32
    h = policy.initial_state(4)
    explicit = loaded.initial_state(4)
    for t in range(50):
        obs = random_obs(4, seed=100 + t)
        with torch.no_grad():
            mean, h = policy.step(torch.as_tensor(obs), h)
        act = loaded.act(obs)
        step, explicit = loaded.step(obs, explicit)
        np.testing.assert_allclose(act, clip_action(mean.numpy(), SPEC.v_max), atol=1e-5)
        np.testing.assert_array_equal(step, act)
        np.testing.assert_allclose(loaded.state, h.numpy(), atol=1e-5)
    assert np.abs(h.numpy()).max() > 0.05  # the state moved
    loaded.reset()
    first = loaded.act(random_obs(4, seed=100))
    with torch.no_grad():
        ref, _ = policy.step(torch.as_tensor(random_obs(4, seed=100)), policy.initial_state(4))
    np.testing.assert_allclose(first, clip_action(ref.numpy(), SPEC.v_max), atol=1e-5)
    with pytest.raises(ValueError, match="state must have shape"):
        loaded.step(random_obs(4), np.zeros((3, 32), np.float32))
