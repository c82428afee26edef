"""PPO fine-tuning: the teacher anchor, the value warm-up and validation's best.pt."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mrnav_ros.core.escape import EscapeConfig  # noqa: E402
from mrnav_ros.core.metrics import summarize  # noqa: E402
from mrnav_ros.core.spec import ConfigError, TeamSpec  # noqa: E402
from mrnav_ros.episodes.run import prepare_scenes, run_episodes  # noqa: E402
from mrnav_ros.evaluation.controllers import CheckpointController, with_escape  # noqa: E402
from mrnav_ros.sim.sensed_teacher import SensedTeacherFields  # noqa: E402
from mrnav_ros.sim.teacher_fields import TeacherFields  # noqa: E402
from mrnav_ros.sim.world import BatchedWorld, SceneSource  # noqa: E402
from mrnav_ros.train import ppo  # noqa: E402
from mrnav_ros.train.anchor import anchor_loss  # noqa: E402
from mrnav_ros.train.checkpoints import BEST_NAME, load_checkpoint  # noqa: E402
from mrnav_ros.train.config import PPOConfig  # noqa: E402
from mrnav_ros.train.ppo import PPOTrainer  # noqa: E402
from mrnav_ros.train.validation import NO_SELECTION, selection_key, stored_selection, validate  # noqa: E402

SPEC = TeamSpec()


def small_world(spec, n_envs, seed):
    return BatchedWorld(spec, n_envs, scenes=SceneSource.pool(size=4, cache=False,
                                                              symmetries=False),
                        horizon=12, seed=seed)


def cfg(**changes):
    base = dict(num_envs=2, num_steps=8, num_minibatches=2, update_epochs=2, total_steps=32,
                progress_bar=False, tensorboard=False, export_at_end=False, torch_threads=1)
    return PPOConfig(**{**base, **changes})


def policy_params(trainer):
    return torch.cat([p.detach().flatten().clone() for p in trainer.policy.parameters()])


def value_params(trainer):
    return torch.cat([p.detach().flatten().clone() for p in trainer.value.parameters()])


def test_anchor_labels_are_the_teachers_on_every_rollout_state(tmp_path) -> None:
    trainer = PPOTrainer(cfg(teacher_coef=1.0), SPEC, tmp_path / "run", make_world=small_world)
    world = trainer.world
    # An independent teacher on the same scenes labels the state the rollout starts from.
    fields = TeacherFields(SPEC, world.n_envs)
    for e in range(world.n_envs):
        fields.assign(e, world.scenario(e), np.asarray(world.goal[e], np.float64))
    first = fields.actions(world.positions, world.headings)
    trainer.collect_rollout()
    labels = trainer.buffer.teacher.numpy()
    np.testing.assert_allclose(labels[0], first, atol=1e-6)
    assert np.isfinite(labels).all()
    assert np.linalg.norm(labels, axis=-1).max() <= SPEC.v_max + 1e-6
    assert np.count_nonzero(np.abs(labels).sum(axis=-1)) > labels[..., 0].size // 2


def test_seen_anchor_labels_with_the_sensed_teacher_and_stops_once_its_weight_is_spent(
        tmp_path) -> None:
    options = "yield_gain=3.0 wish_weight=0.8"
    trainer = PPOTrainer(cfg(teacher_coef=1.0, teacher_sensing="seen", teacher_options=options,
                             teacher_decay=0.5, total_steps=16 * 4),
                         SPEC, tmp_path / "run", make_world=small_world)
    world = trainer.world
    assert isinstance(trainer.anchor.fields, SensedTeacherFields)
    assert trainer.anchor.fields.config.yield_gain == 3.0
    fields = SensedTeacherFields(SPEC, world.n_envs, trainer.cfg.teacher(), "seen")
    for e in range(world.n_envs):
        fields.assign(e, world.scenario(e), np.asarray(world.goal[e], np.float64))
    first = fields.actions(world.positions, world.headings)
    trainer.collect_rollout()
    np.testing.assert_allclose(trainer.buffer.teacher.numpy()[0], first, atol=1e-6)
    # Past teacher_decay of the budget the weight is 0 and no state is labelled any more.
    trainer.iteration = 2
    assert trainer.teacher_weight() == 0.0
    trainer.buffer.teacher.zero_()
    trainer.collect_rollout()
    assert not trainer.buffer.teacher.any()


def test_anchor_off_leaves_the_buffer_empty_and_logs_nan(tmp_path) -> None:
    trainer = PPOTrainer(cfg(), SPEC, tmp_path / "run", make_world=small_world)
    assert trainer.anchor is None and trainer.teacher_weight() == 0.0
    trainer.collect_rollout()
    assert not trainer.buffer.teacher.any()
    values, adv, ret = trainer.compute_advantages()
    assert np.isnan(trainer.update(values, adv, ret, 1e-4)["losses/teacher_mse"])


def test_anchor_needs_a_batched_world(tmp_path) -> None:
    from test_train_smoke import stand_in

    with pytest.raises(ConfigError, match="teacher anchor needs a BatchedWorld"):
        PPOTrainer(cfg(teacher_coef=1.0), SPEC, tmp_path / "run", make_world=stand_in)


def test_anchor_loss_is_scaled_by_v_max() -> None:
    mean = torch.tensor([[[0.7, 0.0]]])
    label = torch.tensor([[[0.0, 0.0]]])
    assert float(anchor_loss(mean, label, 0.7)) == pytest.approx(0.5)


def test_teacher_weight_falls_linearly_to_zero(tmp_path) -> None:
    trainer = PPOTrainer(cfg(teacher_coef=2.0, teacher_decay=0.5, total_steps=16 * 10),
                         SPEC, tmp_path / "run", make_world=small_world)
    weights = []
    for it in range(10):
        trainer.iteration = it
        weights.append(trainer.teacher_weight())
    np.testing.assert_allclose(weights, [2.0, 1.6, 1.2, 0.8, 0.4, 0, 0, 0, 0, 0], atol=1e-9)


def test_anchor_pulls_the_policy_towards_the_teacher(tmp_path) -> None:
    # A pure imitation update (no advantage signal: zero advantages) must lower the anchor's
    # MSE on the rollout; with the anchor off the same update leaves the MSE where it was.
    mses = {}
    for coef in (0.0, 5.0):
        trainer = PPOTrainer(cfg(teacher_coef=max(coef, 1e-9), update_epochs=8, seed=3),
                             SPEC, tmp_path / f"run{coef}", make_world=small_world)
        trainer.collect_rollout()
        values, _, ret = trainer.compute_advantages()
        zero = torch.zeros_like(ret)

        def mse():
            with torch.no_grad():
                mean = trainer.policy(trainer.buffer.obs)
            return float(anchor_loss(mean, trainer.buffer.teacher, SPEC.v_max))

        before = mse()
        trainer.update(values, zero, values, 1e-3, teacher_weight=coef)
        mses[coef] = (before, mse())
    before, after = mses[5.0]
    assert after < 0.7 * before
    before0, after0 = mses[0.0]
    assert after0 == pytest.approx(before0, rel=0.05)


def test_value_warmup_freezes_the_policy_and_fits_the_value(tmp_path) -> None:
    trainer = PPOTrainer(cfg(value_warmup=2, teacher_coef=1.0, total_steps=48), SPEC,
                         tmp_path / "run", make_world=small_world)
    pol, val = policy_params(trainer), value_params(trainer)
    trainer.train(max_iterations=2)
    assert torch.equal(policy_params(trainer), pol)
    assert not torch.equal(value_params(trainer), val)
    trainer.train(max_iterations=1)
    assert not torch.equal(policy_params(trainer), pol)


def validate_three_times(run, monkeypatch, scores):
    """Train 3 iterations, each validated with the next (success, connectivity) of ``scores``;
    returns the trainer and best.pt's iteration after each."""
    scores = iter(scores)

    def fake_validate(policy, spec, safety=None, horizon=256, prefix="val", suite="",
                      escape=None):
        success, connectivity = next(scores)
        return {f"{prefix}_success": success, f"{prefix}_collision": 0.0,
                f"{prefix}_efficiency": 0.5, f"{prefix}_connectivity": connectivity}

    monkeypatch.setattr(ppo, "validate", fake_validate)
    trainer = PPOTrainer(cfg(eval_every=1, total_steps=16 * 3, checkpoint_every=1), SPEC, run,
                         make_world=small_world)
    kept = []
    for _ in range(3):
        trainer.train(max_iterations=1)
        kept.append(load_checkpoint(run / BEST_NAME)["iteration"])
    return trainer, kept


def test_validation_keeps_best_pt_only_when_it_improves(tmp_path, monkeypatch) -> None:
    run = tmp_path / "run"
    trainer, kept = validate_three_times(run, monkeypatch, [(0.4, 0.0), (0.2, 0.0), (0.6, 0.0)])
    assert kept == [1, 1, 3]
    assert trainer.best == (1.0, 0.6, 0.5)
    rows = (run / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert [r.split(",")[header.index("val_success")] for r in rows[1:]] == ["0.4", "0.2", "0.6"]
    resumed = PPOTrainer.resume(run, make_world=small_world)
    assert resumed.best == (1.0, 0.6, 0.5)


def test_validation_prefers_the_connectivity_floor_over_success(tmp_path, monkeypatch) -> None:
    # the second succeeds more but stretches the team below the floor, so best.pt stays at
    # the first until the third meets both
    trainer, kept = validate_three_times(tmp_path / "run", monkeypatch,
                                         [(0.5, -0.04), (0.9, -0.08), (0.6, -0.03)])
    assert kept == [1, 1, 3]
    assert trainer.best == (1.0, 0.6, 0.5)


def test_selection_key_averages_filter_on_and_off() -> None:
    row = {"val_success": 0.8, "val_efficiency": 0.6, "val_nofilter_success": 0.6,
           "val_nofilter_efficiency": 0.4}
    row.update(val_connectivity=-0.03, val_nofilter_connectivity=-0.08)
    # mean connectivity -0.055 misses the floor; the filtered validation alone meets it
    assert selection_key(row, ("val", "val_nofilter")) == pytest.approx((0.0, 0.7, 0.5))
    assert selection_key(row) == (1.0, 0.8, 0.6)


def test_stored_selection_reads_old_and_new_checkpoint_keys() -> None:
    assert stored_selection([0.8, 0.6]) == (0.0, 0.8, 0.6)  # before the connectivity floor
    assert stored_selection([1.0, 0.8, 0.6]) == (1.0, 0.8, 0.6)
    assert stored_selection(None) == NO_SELECTION
    with pytest.raises(ValueError, match="2 or 3 entries"):
        stored_selection([0.8])


@pytest.mark.parametrize("escape", [None, EscapeConfig(stall_steps=3, duration_steps=4)])
def test_validate_is_what_mrnav_eval_reports(tmp_path, escape) -> None:
    # The same network through the trainers' validate and through mrnav-eval's checkpoint
    # controller (behind the same escape) on the same suite and headings: the same summary.
    run = tmp_path / "run"
    trainer = PPOTrainer(cfg(), SPEC, run, make_world=small_world)
    trainer.save_checkpoint()
    mine = validate(trainer.policy, SPEC, suite="named", horizon=40, escape=escape)
    scenes = prepare_scenes(SPEC, ["named"], [], seed=0)
    controller = with_escape(CheckpointController(run, SPEC, safety=None, escape=escape), SPEC)
    summary = summarize([r.record for r in run_episodes(controller, scenes, SPEC, horizon=40)],
                        SPEC)
    assert mine["val_success"] == summary["success_rate"]
    assert mine["val_collision"] == summary["collision_rate"]
    assert mine["val_efficiency"] == pytest.approx(summary["efficiency"], nan_ok=True)
    assert trainer.policy.training  # validate restores the training mode


def test_init_from_an_exported_model_rebuilds_its_policy(tmp_path) -> None:
    # Export a trained-looking policy, rebuild it from the .onnx alone: same actions, same
    # sigma; the value starts fresh. A model of another frame is refused.
    from mrnav_ros.runtime.policy import OnnxPolicy
    from mrnav_ros.train.export import export_checkpoint, policy_from_onnx

    source = PPOTrainer(cfg(seed=7), SPEC, tmp_path / "src", make_world=small_world)
    with torch.no_grad():
        for p in source.policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    source.save_checkpoint()
    onnx_path = export_checkpoint(tmp_path / "src" / "checkpoint.pt", tmp_path / "m.onnx")
    rebuilt, _ = policy_from_onnx(onnx_path, SPEC)
    for key, value in source.policy.state_dict().items():
        torch.testing.assert_close(rebuilt.state_dict()[key], value, atol=1e-6, rtol=1e-6)
    tuned = PPOTrainer(cfg(init_from=str(onnx_path), value_warmup=1), SPEC, tmp_path / "ft",
                       make_world=small_world)
    obs = np.random.default_rng(1).uniform(0, 1, (32, SPEC.obs_dim)).astype(np.float32)
    with torch.no_grad():
        mine = tuned.policy(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(np.clip(np.linalg.norm(mine, axis=-1), 0, SPEC.v_max),
                               np.linalg.norm(OnnxPolicy.load(onnx_path, SPEC).act(obs),
                                              axis=-1), atol=1e-5)
    with pytest.raises(ConfigError, match="policy_frame"):
        PPOTrainer(cfg(init_from=str(onnx_path), policy_frame="body"), SPEC, tmp_path / "b",
                   make_world=small_world)
    (tmp_path / "m.json").write_text("{}")
    with pytest.raises(ConfigError, match="init_from"):
        PPOTrainer(cfg(init_from=str(onnx_path)), SPEC, tmp_path / "c", make_world=small_world)
