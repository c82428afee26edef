"""Training on mixed team sizes (``PPOConfig.team_sizes``): one policy, one lane per size.

The runs use ``StandInWorld`` of ``test_train_smoke`` (no obstacles, short episodes), which
takes any N. What is checked: the sizes' specs and world counts, the padded inputs (a padded
team reads exactly as the same weights built for that team), the update taking every lane,
checkpoint, resume and the export's team range.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_train_smoke import stand_in  # noqa: E402

from mrnav_ros.core.observation import pad_teammates  # noqa: E402
from mrnav_ros.core.scenarios import load_scenario  # noqa: E402
from mrnav_ros.core.spec import (  # noqa: E402
    ConfigError,
    TeamSpec,
    default_connectivity,
    parse_team_sizes,
)
from mrnav_ros.episodes.controllers import TorchPolicyController  # noqa: E402
from mrnav_ros.runtime.policy import ModelError, OnnxPolicy  # noqa: E402
from mrnav_ros.train.checkpoints import CHECKPOINT_NAME, load_checkpoint  # noqa: E402
from mrnav_ros.train.config import PPOConfig  # noqa: E402
from mrnav_ros.train.export import export_checkpoint  # noqa: E402
from mrnav_ros.train.lanes import lane_specs  # noqa: E402
from mrnav_ros.train.networks import RobotPolicy, TeamValue  # noqa: E402
from mrnav_ros.train.ppo import PPOTrainer  # noqa: E402
from mrnav_ros.train.run_log import LOG_KEYS  # noqa: E402

SPEC = TeamSpec()


def cfg(**changes):
    base = dict(num_envs=6, num_steps=8, num_minibatches=2, update_epochs=2, total_steps=96,
                progress_bar=False, tensorboard=False, export_at_end=False, torch_threads=1,
                goal_curriculum=0.0, team_sizes="2-4")
    return PPOConfig(**{**base, **changes})


def rng_obs(spec: TeamSpec, rows: int, seed: int = 0) -> np.ndarray:
    """Plausible raw observations: velocities, goal, teammates within a few metres, ranges."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-3.0, 3.0, size=(rows, spec.obs_dim)).astype(np.float32)
    obs[:, -spec.n_beams:] = rng.uniform(0.3, spec.lidar_range, size=(rows, spec.n_beams))
    return obs


@pytest.mark.parametrize(("text", "sizes"), [
    ("", ()), ("2-6", (2, 3, 4, 5, 6)), ("2 3 5", (2, 3, 5)), ("4,2", (2, 4)),
    ("2-3 5", (2, 3, 5)), ("3 3", (3,))])
def test_team_sizes_are_read_as_users_write_them(text, sizes):
    assert parse_team_sizes(text) == sizes


@pytest.mark.parametrize("text", ["1-3", "7", "5-3", "two", "2-", "2--4"])
def test_team_sizes_outside_the_range_or_unreadable_are_refused_by_name(text):
    with pytest.raises(ConfigError, match="team_sizes"):
        parse_team_sizes(text)
    with pytest.raises(ConfigError, match="team_sizes"):
        cfg(team_sizes=text)


def test_each_size_has_a_world_and_the_recurrent_split_is_checked():
    with pytest.raises(ConfigError, match="team_sizes"):
        cfg(num_envs=4, team_sizes="2-6")  # five sizes, four worlds
    with pytest.raises(ConfigError, match="environments of one team size"):
        cfg(num_envs=6, team_sizes="2-4", hidden=8, num_minibatches=3)  # two worlds each
    cfg(num_envs=6, team_sizes="2-4", hidden=8, num_minibatches=2)


def test_lanes_split_the_worlds_and_take_each_sizes_connectivity_rule():
    assert default_connectivity(2) == default_connectivity(3) == "pairwise"
    assert default_connectivity(4) == default_connectivity(6) == "mst"
    mst3 = SPEC.replace(connectivity="mst", comm_range=3.0)
    lanes = lane_specs(cfg(num_envs=16, team_sizes="2-6"), mst3)
    assert [spec.n_robots for spec, _ in lanes] == [2, 3, 4, 5, 6]
    assert [count for _, count in lanes] == [3, 3, 3, 3, 4]  # the largest team gets the rest
    assert lanes[1][0] == mst3, "the run's own N keeps the spec as given"
    assert [spec.connectivity for spec, _ in lanes] == ["pairwise", "mst", "mst", "mst", "mst"]
    assert all(spec.comm_range == 3.0 and spec.radius == SPEC.radius for spec, _ in lanes)
    assert lane_specs(cfg(team_sizes=""), SPEC) == [(SPEC, 6)]


def test_a_padded_team_reads_as_the_same_weights_built_for_that_team():
    torch.manual_seed(0)
    big = RobotPolicy(SPEC.replace(n_robots=5))
    for n in (2, 3, 4):
        spec = SPEC.replace(n_robots=n)
        own = RobotPolicy(spec)
        own.load_state_dict(big.state_dict())
        x = rng_obs(spec, 64, seed=n)
        padded, mask = pad_teammates(x, spec, 4)
        with torch.no_grad():
            want = own(torch.from_numpy(x))
            got = big(torch.from_numpy(padded), torch.from_numpy(mask))
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
        # The validation controller pads the same way.
        team = load_scenario("block", spec)
        for policy in (own, big):
            controller = TorchPolicyController(policy, spec)
            controller.reset(team)
            actions = controller.act(x[:n])
            if policy is own:
                first = actions
        np.testing.assert_allclose(actions, first, atol=1e-5)
        # So does the centralized value: its robots' mean runs over the team there is.
        own_value, big_value = TeamValue(spec), TeamValue(SPEC.replace(n_robots=5))
        big_value.load_state_dict(own_value.state_dict())
        team_obs = torch.from_numpy(x[: 8 * n].reshape(8, n, -1))
        team_pad, team_mask = pad_teammates(team_obs.numpy(), spec, 4)
        with torch.no_grad():
            torch.testing.assert_close(
                big_value(torch.from_numpy(team_pad), torch.from_numpy(team_mask)),
                own_value(team_obs), atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="reads 1 teammates"):
        TorchPolicyController(RobotPolicy(SPEC.replace(n_robots=2)), SPEC)


def test_a_mixed_run_steps_every_size_and_each_lane_moves_the_policy(tmp_path):
    trainer = PPOTrainer(cfg(), SPEC, tmp_path / "run", make_world=stand_in)
    assert trainer.layout.n_robots == 4 and trainer.policy.encoder.layout.n_mates == 3
    assert [(lane.spec.n_robots, lane.n_envs) for lane in trainer.lanes] == [(2, 2), (3, 2),
                                                                             (4, 2)]
    stats = trainer.collect_rollout()
    assert set(stats) <= set(LOG_KEYS), "every statistic has its progress.csv column"
    for lane in trainer.lanes:
        n = lane.spec.n_robots
        assert lane.buffer.obs.shape == (8, 2, n, lane.spec.obs_dim)
        assert f"charts/success_rate_n{n}" in stats
    assert trainer.global_step == trainer.cfg.batch_size
    # Each lane's loss reaches the weights: the gradient of one lane alone is not zero,
    # and it differs from the others'.
    grads = []
    for lane in trainer.lanes:
        values, adv, ret = trainer.compute_advantages(lane)
        batch = trainer._flat(lane, adv, ret)
        mb = trainer._minibatches(lane)[0]
        loss, terms = trainer._loss(lane, batch, mb, value_only=False, teacher_weight=0.0)
        trainer.optimizer.zero_grad()
        loss.backward()
        grads.append(trainer.policy.mean_head.weight.grad.clone())
        assert set(terms) >= {"pg_loss", "v_loss", "approx_kl"}
    assert all(g.abs().sum() > 0 for g in grads)
    assert not torch.allclose(grads[0], grads[2])
    before = [p.detach().clone() for p in trainer.policy.parameters()]
    out = trainer.update(*map(list, zip(*(trainer.compute_advantages(lane)
                                          for lane in trainer.lanes), strict=True)), lr=1e-3)
    assert np.isfinite(out["losses/pg_loss"]) and np.isfinite(out["losses/v_loss"])
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.policy.parameters(),
                                                     strict=True))


def test_a_mixed_run_checkpoints_resumes_and_exports_its_range(tmp_path):
    run = tmp_path / "run"
    trainer = PPOTrainer(cfg(), SPEC, run, make_world=stand_in)
    trainer.train(max_iterations=1)
    state = load_checkpoint(run / CHECKPOINT_NAME)
    assert len(state["lanes"]) == 3
    assert [s["next_obs"].shape[1] for s in state["lanes"]] == [2, 3, 4]
    again = PPOTrainer.resume(run, make_world=stand_in)
    for lane, saved in zip(again.lanes, trainer.lanes, strict=True):
        torch.testing.assert_close(lane.next_obs, saved.next_obs)
        np.testing.assert_array_equal(lane.episode_length, saved.episode_length)
    again.train()
    onnx = export_checkpoint(run, tmp_path / "mixed.onnx")
    for n in (2, 3, 4):
        spec = SPEC.replace(n_robots=n, connectivity=default_connectivity(n))
        policy = OnnxPolicy.load(onnx, spec, safety=None)
        x = rng_obs(spec, 5, seed=n)
        padded, mask = pad_teammates(x, spec, 3)
        with torch.no_grad():
            want = again.policy(torch.from_numpy(padded), torch.from_numpy(mask)).numpy()
        norm = np.linalg.norm(want, axis=-1, keepdims=True)
        want = want * np.minimum(1.0, spec.v_max / np.maximum(norm, 1e-12))
        np.testing.assert_allclose(policy.act(x), want, atol=1e-5)
    with pytest.raises(ModelError, match="serves teams of 2 to 4"):
        OnnxPolicy.load(onnx, SPEC.replace(n_robots=5, connectivity="mst"))


def test_a_checkpoint_written_before_lanes_resumes_as_one_lane(tmp_path):
    run = tmp_path / "run"
    trainer = PPOTrainer(cfg(team_sizes=""), SPEC, run, make_world=stand_in)
    trainer.train(max_iterations=1)
    state = load_checkpoint(run / CHECKPOINT_NAME)
    del state["lanes"]
    state["config"].pop("team_sizes")
    torch.save(state, run / CHECKPOINT_NAME)
    again = PPOTrainer.resume(run, make_world=stand_in)
    assert len(again.lanes) == 1 and again.layout == SPEC
    torch.testing.assert_close(again.next_obs, trainer.next_obs)


def test_each_other_size_must_meet_the_connectivity_floor_on_its_own():
    from mrnav_ros.train.validation import selection_key

    def row(**conn):
        out = {}
        for p in ("val", "val_nofilter", "val_n5"):
            out.update({f"{p}_success": 0.9, f"{p}_efficiency": 0.4,
                        f"{p}_connectivity": conn.get(p, 0.0)})
        return out

    prefixes, sizes = ("val", "val_nofilter"), ("val_n5",)
    assert selection_key(row(), prefixes, sizes) == pytest.approx((1.0, 0.9, 0.4))
    # N = 3 stretched: the mean over its two validations decides, as for one size.
    assert selection_key(row(val=-0.08, val_nofilter=-0.01), prefixes, sizes)[0] == 1.0
    assert selection_key(row(val=-0.08, val_nofilter=-0.04), prefixes, sizes)[0] == 0.0
    # N = 5 stretched: not averaged away by the others.
    assert selection_key(row(val_n5=-0.06), prefixes, sizes)[0] == 0.0
    assert selection_key(row(val_n5=-0.06), (*prefixes, "val_n5"))[0] == 1.0
