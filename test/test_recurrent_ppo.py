"""Recurrent PPO: the rollout carries each robot's state, the update replays whole sequences.

The runs use ``StandInWorld`` of ``test_train_smoke`` (episodes of 6 steps, so every rollout of
8 steps crosses an episode end) and a small GRU.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_train_smoke import stand_in  # noqa: E402

from mrnav_ros.core.spec import ConfigError, TeamSpec  # noqa: E402
from mrnav_ros.runtime.policy import OnnxPolicy  # noqa: E402
from mrnav_ros.train.checkpoints import CHECKPOINT_NAME, load_checkpoint  # noqa: E402
from mrnav_ros.train.config import PPOConfig  # noqa: E402
from mrnav_ros.train.export import export_checkpoint  # noqa: E402
from mrnav_ros.train.networks import RecurrentRobotPolicy, gaussian_log_prob  # noqa: E402
from mrnav_ros.train.ppo import PPOTrainer  # noqa: E402

SPEC = TeamSpec()


def cfg(**changes):
    base = dict(num_envs=4, num_steps=8, num_minibatches=2, update_epochs=2, total_steps=64,
                progress_bar=False, tensorboard=False, export_at_end=False, torch_threads=1,
                hidden=8, goal_curriculum=0.0)
    return PPOConfig(**{**base, **changes})


@pytest.mark.parametrize("sizes", ["", "2-4"], ids=["one-size", "mixed-sizes"])
def test_the_update_replays_the_rollouts_log_probs_from_the_stored_state(tmp_path, sizes):
    # Mixed sizes: every lane's teams are read padded to four robots, the empty slots masked.
    trainer = PPOTrainer(cfg(num_envs=6 if sizes else 4, team_sizes=sizes), SPEC,
                         tmp_path / "run", make_world=stand_in)
    assert isinstance(trainer.policy, RecurrentRobotPolicy)
    trainer.collect_rollout()
    trainer.collect_rollout()  # the second rollout starts mid-episode, from a carried state
    assert [lane.spec.n_robots for lane in trainer.lanes] == ([3] if not sizes else [2, 3, 4])
    for lane in trainer.lanes:
        buf = lane.buffer
        assert buf.starts[1:].any(), "episodes of 6 steps must end inside a rollout of 8"
        assert buf.h0.abs().sum() > 0, "the state carried into the rollout is stored"
        n, d = lane.spec.n_robots, lane.spec.obs_dim
        b_obs, b_mask = lane.inputs(buf.obs.reshape(-1, n, d))
        assert (b_mask is None) == (n == trainer.layout.n_robots)
        b_actions, b_logprobs = buf.actions.reshape(-1, n, 2), buf.logprobs.reshape(-1, n)
        seen = []
        for mb in trainer._minibatches(lane):
            with torch.no_grad():
                mean = trainer._means(lane, b_obs, b_mask, mb)
            replay = gaussian_log_prob(mean, trainer.policy.log_std, b_actions[mb])
            torch.testing.assert_close(replay, b_logprobs[mb], atol=1e-5, rtol=0)
            seen.append(mb)
        # Whole sequences: each minibatch holds every step of its environments, and the
        # minibatches together hold every team-step once.
        flat = torch.cat(seen)
        assert sorted(flat.tolist()) == list(range(lane.n_envs * trainer.cfg.num_steps))
        for mb in seen:
            envs = set((mb % lane.n_envs).tolist())
            assert mb.numel() == len(envs) * trainer.cfg.num_steps
        # Without the stored state the replay differs: the state matters.
        saved = buf.h0.clone()
        buf.h0.zero_()
        with torch.no_grad():
            mean = trainer._means(lane, b_obs, b_mask, seen[0])
        buf.h0.copy_(saved)
        replay = gaussian_log_prob(mean, trainer.policy.log_std, b_actions[seen[0]])
        assert not torch.allclose(replay, b_logprobs[seen[0]], atol=1e-5)


def test_the_state_is_zeroed_where_an_episode_starts(tmp_path):
    trainer = PPOTrainer(cfg(num_envs=2), SPEC, tmp_path / "run", make_world=stand_in)
    trainer.collect_rollout()
    buf = trainer.buffer
    t, e = [int(i) for i in torch.nonzero(buf.starts[1:])[0]]
    t += 1
    # Replaying the episode's first step from a zero state gives the rollout's log-prob.
    with torch.no_grad():
        policy = trainer.policy
        mean, _ = policy.step(buf.obs[t, e], policy.initial_state(SPEC.n_robots))
    replay = gaussian_log_prob(mean, policy.log_std, buf.actions[t, e])
    torch.testing.assert_close(replay, buf.logprobs[t, e], atol=1e-5, rtol=0)


def test_recurrent_run_trains_resumes_and_exports_a_stateful_model(tmp_path):
    run = tmp_path / "run"
    first = PPOTrainer(cfg(total_steps=64, checkpoint_every=1), SPEC, run, make_world=stand_in)
    before = [p.detach().clone() for p in first.policy.parameters()]
    first.train(max_iterations=1)
    assert any(not torch.equal(a, b) for a, b in zip(before, first.policy.parameters()))
    state = load_checkpoint(run / CHECKPOINT_NAME)
    assert state["config"]["hidden"] == 8 and state["h"].shape == (4, SPEC.n_robots, 8)
    again = PPOTrainer.resume(run, make_world=stand_in)
    assert again.policy.recurrent and again.iteration == 1
    torch.testing.assert_close(again.h, first.h)
    again.train()
    assert again.iteration == 2
    onnx = export_checkpoint(run / CHECKPOINT_NAME, tmp_path / "policy.onnx")
    model = OnnxPolicy.load(onnx, SPEC)
    assert model.recurrent and model.hidden_size == 8
    obs = again.next_obs.numpy()[0]
    h = model.initial_state(SPEC.n_robots)
    action, h_next = model.step(obs, h)
    with torch.no_grad():
        mean, h_torch = again.policy.step(torch.as_tensor(obs), torch.as_tensor(h))
    np.testing.assert_allclose(h_next, h_torch.numpy(), atol=1e-5)
    assert np.isfinite(action).all()


def test_init_from_refuses_a_policy_of_another_memory(tmp_path):
    PPOTrainer(cfg(total_steps=32), SPEC, tmp_path / "src", make_world=stand_in).train()
    with pytest.raises(ConfigError, match="hidden=8"):
        PPOTrainer(cfg(hidden=0, init_from=str(tmp_path / "src")), SPEC, tmp_path / "x",
                   make_world=stand_in)
    fine = PPOTrainer(cfg(init_from=str(tmp_path / "src")), SPEC, tmp_path / "y",
                      make_world=stand_in)
    assert fine.policy.recurrent


def test_config_refuses_more_minibatches_than_environments_for_a_recurrent_policy():
    with pytest.raises(ConfigError, match="whole"):
        cfg(num_envs=2, num_minibatches=4)
    assert cfg(hidden=0, num_envs=2, num_minibatches=4).num_minibatches == 4
    with pytest.raises(ConfigError, match="hidden"):
        cfg(hidden=-1)
    with pytest.raises(ConfigError, match="teacher_options"):
        cfg(teacher_options="no_such_field=1")
    with pytest.raises(ConfigError, match="teacher_sensing"):
        cfg(teacher_sensing="own")
    assert cfg(teacher_options="yield_gain=3.0 wish_weight=0.8").teacher().yield_gain == 3.0
