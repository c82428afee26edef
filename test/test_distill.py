"""DAgger distillation (mrnav_ros.train.distill) and the safe checkpoint loader."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mrnav_ros.core.spec import ConfigError, TeamSpec  # noqa: E402
from mrnav_ros.train.checkpoints import load_checkpoint  # noqa: E402
from mrnav_ros.train.distill import (  # noqa: E402
    CHECKPOINT_NAME,
    DATA_NAME,
    DistillConfig,
    DistillTrainer,
    export_student,
    main,
    vel_reliance,
)

SPEC = TeamSpec()
TINY = dict(num_envs=3, num_steps=5, iterations=2, updates=3, minibatch=32, eval_every=0,
            checkpoint_every=1, pool_size=8, symmetries=False, torch_threads=1)


def test_aggregation_keeps_every_labelled_state(tmp_path) -> None:
    trainer = DistillTrainer(DistillConfig(**TINY), SPEC, tmp_path / "run")
    trainer.train()
    rows = TINY["iterations"] * TINY["num_steps"] * TINY["num_envs"] * SPEC.n_robots
    assert trainer.data.obs.shape == (rows, SPEC.obs_dim)
    assert trainer.data.labels.shape == (rows, 2)
    assert np.isfinite(trainer.data.labels).all()
    assert (np.linalg.norm(trainer.data.labels, axis=1) <= SPEC.v_max + 1e-5).all()
    # What was saved for a resume is the same data set.
    with np.load(tmp_path / "run" / DATA_NAME) as data:
        np.testing.assert_array_equal(data["obs"], trainer.data.obs)
        np.testing.assert_array_equal(data["labels"], trainer.data.labels)


def test_labels_are_the_teachers_for_the_states_visited(tmp_path) -> None:
    trainer = DistillTrainer(DistillConfig(**{**TINY, "iterations": 1}), SPEC, tmp_path / "r")
    first_obs = trainer.obs.copy()
    expected = trainer.teacher.actions(trainer.world.positions, trainer.world.headings)
    trainer.rollout()
    n = TINY["num_envs"] * SPEC.n_robots
    np.testing.assert_array_equal(trainer.data.obs[:n], first_obs.reshape(n, -1))
    np.testing.assert_array_equal(trainer.data.labels[:n], expected.reshape(n, 2))


def test_data_set_is_capped_oldest_first(tmp_path) -> None:
    trainer = DistillTrainer(DistillConfig(**{**TINY, "max_rows": 50}), SPEC, tmp_path / "r")
    trainer.rollout()
    newest = trainer.data.obs[-10:].copy()
    trainer.rollout()
    assert len(trainer.data.obs) == 50
    assert not np.array_equal(trainer.data.obs[-10:], newest)


def test_resume_continues_the_run_with_its_data(tmp_path) -> None:
    run = tmp_path / "run"
    DistillTrainer(DistillConfig(**TINY), SPEC, run).train()
    before = load_checkpoint(run / CHECKPOINT_NAME)
    resumed = DistillTrainer.resume(run, iterations=3)
    assert resumed.iteration == before["iteration"] == 2
    assert len(resumed.data.obs) == 2 * TINY["num_steps"] * TINY["num_envs"] * SPEC.n_robots
    for key, value in before["policy"].items():
        torch.testing.assert_close(resumed.policy.state_dict()[key], value)
    resumed.train()
    assert resumed.iteration == 3
    assert len(resumed.history) == 3


def test_cli_trains_exports_and_the_runtime_loads_it(tmp_path) -> None:
    from mrnav_ros.runtime.policy import OnnxPolicy

    run = tmp_path / "cli"
    args = ["--run-dir", str(run)] + [
        f"--{k.replace('_', '-')}" if v is True else f"--no-{k.replace('_', '-')}"
        if v is False else f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
    assert main(args) == 0
    policy = OnnxPolicy.load(run / "policy.onnx", SPEC, safety="off")
    obs = np.zeros((SPEC.n_robots, SPEC.obs_dim), np.float32)
    assert policy.act(obs).shape == (SPEC.n_robots, 2)
    assert main(["--run-dir", str(run)]) == 2  # a run is there: resume it instead
    assert main(["--resume", str(run), "--iterations", "3"]) == 0
    assert load_checkpoint(run / CHECKPOINT_NAME)["iteration"] == 3
    assert export_student(run / CHECKPOINT_NAME, tmp_path / "again.onnx").is_file()
    # mrnav-export takes a distillation checkpoint too (it has no PPO config or sigma).
    from mrnav_ros.train.export import main as export_main

    assert export_main([str(run / CHECKPOINT_NAME), "--out", str(tmp_path / "cli.onnx")]) == 0
    obs = np.random.default_rng(0).uniform(0, 1, (8, SPEC.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(
        OnnxPolicy.load(tmp_path / "cli.onnx", SPEC, safety="off").act(obs),
        OnnxPolicy.load(tmp_path / "again.onnx", SPEC, safety="off").act(obs))
    assert json.loads((tmp_path / "cli.json").read_text())["training"]["method"] == "dagger"


def test_checkpoint_feeds_ppo_fine_tuning(tmp_path) -> None:
    from mrnav_ros.train.config import PPOConfig
    from mrnav_ros.train.ppo import PPOTrainer

    run = tmp_path / "run"
    DistillTrainer(DistillConfig(**{**TINY, "iterations": 1}), SPEC, run).train()
    ppo = PPOTrainer(PPOConfig(num_envs=2, num_steps=4, total_steps=8, tensorboard=False,
                               progress_bar=False, init_from=str(run / CHECKPOINT_NAME)),
                     SPEC, tmp_path / "ppo")
    student = load_checkpoint(run / CHECKPOINT_NAME)["policy"]
    for key, value in student.items():
        torch.testing.assert_close(ppo.policy.state_dict()[key], value)


def test_vel_reliance_sees_a_student_that_copies_its_last_command() -> None:
    from mrnav_ros.core.observation import obs_slices
    from mrnav_ros.train.networks import RobotPolicy

    policy = RobotPolicy(SPEC, frame="body")
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(0, 0.3, (256, SPEC.obs_dim)), dtype=torch.float32)
    batch = {"obs": obs.numpy(), "labels": policy(obs).detach().numpy()}
    full, zeroed = vel_reliance(policy, batch, SPEC)
    assert full == pytest.approx(0.0, abs=1e-12)
    # A student that copies o_v is perfect with it and no better than zero without it.
    vel = obs_slices(SPEC).vel
    labels = obs[:, vel].clone()

    def copier(x: torch.Tensor) -> torch.Tensor:
        return x[:, vel]

    full, zeroed = vel_reliance(copier, {"obs": obs.numpy(), "labels": labels.numpy()}, SPEC)
    assert full == 0.0
    assert zeroed == pytest.approx(torch.mean(labels ** 2).item())


RECURRENT = {**TINY, "num_steps": 6, "hidden": 8, "sequence": 3}


def test_sequence_data_keeps_every_labelled_step(tmp_path) -> None:
    """A recurrent student's rollouts are kept whole: every step, in order, with its start."""
    trainer = DistillTrainer(DistillConfig(**RECURRENT), SPEC, tmp_path / "r")
    first_obs = trainer.obs.copy()
    trainer.rollout()
    data = trainer.data
    e, n, t, el = RECURRENT["num_envs"], SPEC.n_robots, RECURRENT["num_steps"], 3
    assert data.obs.shape == (t // el * e * n, el, SPEC.obs_dim)
    assert data.steps == t * e * n
    # Sequence 0 is robot 0 of env 0 over steps 0-2, starting its episode with h = 0.
    np.testing.assert_array_equal(data.obs[0, 0], first_obs[0, 0])
    np.testing.assert_array_equal(data.obs[1, 0], first_obs[0, 1])
    assert data.starts[:e * n, 0].all()
    np.testing.assert_array_equal(data.h0[:e * n], 0.0)
    # The second chunk continues each robot's sequence with the state the rollout held.
    assert np.abs(data.h0[e * n:]).max() > 0
    trainer.rollout()
    assert data.steps == 2 * t * e * n


def test_sequence_loss_unrolls_from_the_stored_state() -> None:
    """student_loss on sequences equals a step-by-step run with the resets applied."""
    from mrnav_ros.train.distill import student_loss
    from mrnav_ros.train.networks import RecurrentRobotPolicy

    policy = RecurrentRobotPolicy(SPEC, hidden=8)
    rng = np.random.default_rng(1)
    obs = rng.normal(0, 0.5, (4, 5, SPEC.obs_dim)).astype(np.float32)
    labels = rng.normal(0, 0.3, (4, 5, 2)).astype(np.float32)
    starts = np.zeros((4, 5), bool)
    starts[2, 1] = True
    h0 = rng.normal(0, 0.3, (5, 8)).astype(np.float32)
    loss = student_loss(policy, {"obs": obs, "labels": labels, "starts": starts, "h0": h0})
    h = torch.as_tensor(h0)
    errors = []
    with torch.no_grad():
        for t in range(4):
            h = h * torch.as_tensor(~starts[t], dtype=torch.float32)[:, None]
            mean, h = policy.step(torch.as_tensor(obs[t]), h)
            errors.append((mean - torch.as_tensor(labels[t])) ** 2)
    assert loss.item() == pytest.approx(torch.stack(errors).mean().item(), rel=1e-5)


def test_recurrent_student_trains_resumes_and_exports(tmp_path) -> None:
    from mrnav_ros.runtime.policy import OnnxPolicy

    run = tmp_path / "run"
    DistillTrainer(DistillConfig(**RECURRENT), SPEC, run).train()
    resumed = DistillTrainer.resume(run, iterations=3)
    assert resumed.policy.recurrent and resumed.data.steps == 2 * 6 * 3 * SPEC.n_robots
    resumed.train()
    out = export_student(run / CHECKPOINT_NAME, tmp_path / "rec.onnx")
    policy = OnnxPolicy.load(out, SPEC, safety="off")
    assert policy.recurrent and policy.hidden_size == 8


def test_config_rejects_meaningless_values() -> None:
    for bad in ({"num_envs": 0}, {"beta0": 1.5}, {"vel_dropout": -0.1},
                {"policy_frame": "world"}, {"learning_rate": float("nan")},
                {"teacher_sensing": "lidar"}, {"hidden": 4, "num_steps": 5, "sequence": 2}):
        with pytest.raises(ConfigError, match="DistillConfig"):
            DistillConfig(**bad)
    with pytest.raises(ConfigError, match="unknown"):
        DistillConfig.from_dict({"num_envs": 2, "gain": 1})


def test_loader_refuses_a_pickle_with_a_payload(tmp_path) -> None:
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "mrnav_ros.train.checkpoint", "policy": Payload()}, path)
    with pytest.raises(ConfigError, match="refused to load"):
        load_checkpoint(path)
    assert not marker.exists()
    # The evaluator's --checkpoint goes through the same loader.
    from mrnav_ros.evaluation.controllers import CheckpointController

    with pytest.raises(ConfigError, match="refused to load"):
        CheckpointController(path, SPEC)
    assert not marker.exists()


def test_loader_reads_numpy_state_and_rejects_foreign_files(tmp_path) -> None:
    path = tmp_path / "ok.pt"
    torch.save({"format": "mrnav_ros.train.checkpoint", "rng": np.random.get_state(),
                "stats": np.arange(3.0), "scalar": np.float64(2.5)}, path)
    state = load_checkpoint(path)
    assert state["scalar"] == 2.5 and state["stats"].tolist() == [0.0, 1.0, 2.0]
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(ConfigError, match="not an mrnav_ros training checkpoint"):
        load_checkpoint(path)


def test_the_sensed_teacher_labels_a_recurrent_students_rollout(tmp_path) -> None:
    from mrnav_ros.sim.sensed_teacher import SensedTeacherFields

    trainer = DistillTrainer(DistillConfig(**{**RECURRENT, "teacher_sensing": "seen"}), SPEC,
                             tmp_path / "r")
    assert isinstance(trainer.teacher, SensedTeacherFields)
    trainer.rollout()
    assert trainer.data.steps == 6 * 3 * SPEC.n_robots
    assert np.isfinite(trainer.data.labels).all()
    assert trainer.teacher.computed >= RECURRENT["num_envs"]  # every episode planned once


# --- a deployed model as the teacher (mrnav_ros.train.model_teacher) -----------------------
SHIPPED = "models/mrnav_policy.onnx"
SHIPPED_CHECKPOINT = "models/resume/filter_anchor_s13.pt"


def test_a_model_teacher_labels_its_command_behind_its_gain_and_filter(tmp_path) -> None:
    from mrnav_ros.core.safety import SafetyFilter
    from mrnav_ros.runtime.policy import OnnxPolicy
    from mrnav_ros.train.export import main as export_main

    model = tmp_path / "teacher.onnx"  # the shipped weights, teams of two at gain 1.3
    assert export_main([SHIPPED_CHECKPOINT, "--team-sizes", "2", "6", "--command-gain", "2=1.3",
                        "--out", str(model)]) == 0
    pair = TeamSpec(n_robots=2)
    cfg = DistillConfig(**{**TINY, "iterations": 1, "teacher_model": str(model),
                           "teacher_margin": 0.3})
    trainer = DistillTrainer(cfg, pair, tmp_path / "r")
    assert trainer.teacher.gain == 1.3
    assert trainer.teacher.label_safety.margin == 0.3
    assert trainer.teacher.deploy_safety.margin == 0.05  # what the student is deployed with
    assert trainer.teacher.escape is not None
    first_obs = trainer.obs.copy()
    trainer.rollout()
    rows = TINY["num_envs"] * pair.n_robots
    wider = OnnxPolicy.load(model, pair, escape=None,
                            safety=SafetyFilter(margin=0.3, teammates=True))
    expected = wider.act(first_obs.reshape(rows, -1))
    np.testing.assert_allclose(trainer.data.labels[:rows], expected, atol=1e-6)
    # Close to a wall the label is the filtered command, not the gained network's.
    obs = first_obs.reshape(rows, -1)[:1].copy()
    obs[0, -pair.n_beams:] = 0.6
    raw = OnnxPolicy.load(model, pair, escape=None, safety=None).act(obs)
    label = trainer.teacher.actions(np.repeat(obs[None], TINY["num_envs"], 0).reshape(
        TINY["num_envs"], 1, -1).repeat(2, 1), np.ones(TINY["num_envs"], bool))[0, 0]
    assert np.linalg.norm(label) < np.linalg.norm(raw[0]) - 0.1


def test_a_recurrent_model_teacher_carries_its_state_and_zeroes_it_at_a_start(tmp_path) -> None:
    from mrnav_ros.train.model_teacher import ModelTeacher

    run = tmp_path / "rec"
    DistillTrainer(DistillConfig(**RECURRENT), SPEC, run).train()
    model = export_student(run / CHECKPOINT_NAME, tmp_path / "rec.onnx")
    teacher = ModelTeacher(model, SPEC, n_envs=2)
    obs = np.random.default_rng(1).uniform(0, 1.5, (2, SPEC.n_robots, SPEC.obs_dim))
    fresh = teacher.actions(obs, np.ones(2, bool))
    carried = teacher.actions(obs, np.zeros(2, bool))
    assert np.abs(teacher.state).max() > 0
    assert not np.allclose(carried, fresh)  # the state moved on
    np.testing.assert_array_equal(teacher.actions(obs, np.ones(2, bool)), fresh)  # zeroed
    with pytest.raises(ValueError, match="obs must be"):
        teacher.actions(obs[:1], np.ones(1, bool))


def test_the_student_starts_from_a_checkpoint_at_a_gain(tmp_path) -> None:
    from mrnav_ros.train.networks import make_policy

    source = load_checkpoint(SHIPPED_CHECKPOINT)
    original = make_policy(SPEC, frame="goal", hidden=0)
    original.load_state_dict(source["policy"])
    cfg = DistillConfig(**{**TINY, "teacher_model": SHIPPED, "init_from": SHIPPED_CHECKPOINT,
                           "init_gain": 2.0})
    trainer = DistillTrainer(cfg, SPEC, tmp_path / "r")
    obs = torch.as_tensor(trainer.obs.reshape(-1, SPEC.obs_dim))
    with torch.no_grad():
        torch.testing.assert_close(trainer.policy(obs), 2.0 * original(obs))
    # The checkpoint records the filter and the escape the student is deployed with, so
    # that mrnav-export writes them into the sidecar.
    trainer.train()
    saved = load_checkpoint(tmp_path / "r" / CHECKPOINT_NAME)
    assert saved["config"]["safety_margin"] == 0.05 and saved["config"]["stall_escape"]
    sidecar = json.loads(export_student(tmp_path / "r" / CHECKPOINT_NAME, tmp_path / "s.onnx")
                         .with_suffix(".json").read_text())
    assert sidecar["safety_filter"]["margin"] == 0.05 and sidecar["safety_filter"]["teammates"]
    assert sidecar["stall_escape"] is not None
    # The sidecar names the model that labelled the data, not the planner's settings.
    teacher = sidecar["training"]["teacher"]
    assert teacher["model"] == SHIPPED and teacher["gain"] == 1.0
    assert teacher["onnx_sha256"] == json.loads(open(SHIPPED[:-5] + ".json").read())["onnx_sha256"]
    # A resume takes the run's own weights and does not need the starting checkpoint again.
    resumed = DistillTrainer.resume(tmp_path / "r", iterations=3)
    for key, value in saved["policy"].items():
        torch.testing.assert_close(resumed.policy.state_dict()[key], value)


def test_model_teacher_settings_are_checked(tmp_path) -> None:
    with pytest.raises(ConfigError, match="teacher_sensing"):
        DistillConfig(teacher_model=SHIPPED, teacher_sensing="seen")
    with pytest.raises(ConfigError, match="init_gain"):
        DistillConfig(init_gain=0.0)
    with pytest.raises(ConfigError, match="teacher_margin"):
        DistillConfig(teacher_margin=float("nan"))
    with pytest.raises(ConfigError, match="hidden=0"):
        DistillTrainer(DistillConfig(**{**RECURRENT, "init_from": SHIPPED_CHECKPOINT}), SPEC,
                       tmp_path / "a")
    with pytest.raises(ConfigError, match="no checkpoint"):
        DistillTrainer(DistillConfig(**{**TINY, "init_from": str(tmp_path / "none.pt")}), SPEC,
                       tmp_path / "b")
    with pytest.raises(ConfigError, match="another team"):  # 4 robots: another observation
        DistillTrainer(DistillConfig(**{**TINY, "init_from": SHIPPED_CHECKPOINT}),
                       TeamSpec(n_robots=4, connectivity="mst"), tmp_path / "d")
    with pytest.raises(ConfigError, match="teacher_model"):
        DistillTrainer(DistillConfig(**{**TINY, "teacher_model": str(tmp_path / "x.onnx")}),
                       SPEC, tmp_path / "c")
