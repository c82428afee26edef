"""End-to-end: tiny training runs (W=2, T=8) that checkpoint, resume, export and load.

The runs use the real ``mrnav_ros.sim.world.BatchedWorld`` when it is importable, otherwise
``StandInWorld`` below (a point-robot world with the contract's interface, test-only). The exact
resume test always uses the stand-in, whose ``get_state``/``set_state`` make a resumed run
bit-identical to an uninterrupted one.
"""

import csv
import dataclasses
import functools
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import body_to_world, clip_action, observe_team
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.runtime.policy import OnnxPolicy
from mrnav_ros.train import cli
from mrnav_ros.train.checkpoints import CHECKPOINT_NAME, load_checkpoint
from mrnav_ros.train.config import PPOConfig
from mrnav_ros.train.ppo import PPOTrainer

SPEC = TeamSpec()


class StandInWorld:
    """Test-only batched world with the BatchedWorld interface: no obstacles, constant lidar."""

    def __init__(self, spec, n_envs, horizon=256, seed=0):
        self.spec, self.n, self.horizon = spec, n_envs, horizon
        self.rng = np.random.default_rng(seed)
        n = spec.n_robots
        self.positions = np.zeros((n_envs, n, 2), np.float32)
        self.headings = np.zeros((n_envs, n), np.float32)
        self.velocities = np.zeros((n_envs, n, 2), np.float32)
        self.goal = np.zeros((n_envs, 2), np.float32)
        self.t = np.zeros(n_envs, np.int64)
        self.goal_fraction = 1.0  # the goal curriculum scales the goal offset

    def _obs(self):
        ranges = np.full((self.n, self.spec.n_robots, self.spec.n_beams), self.spec.lidar_range,
                         np.float32)
        return observe_team(self.positions, self.headings, self.velocities, self.goal, ranges)

    def reset_envs(self, mask):
        k = int(mask.sum())
        n = self.spec.n_robots
        centre = self.rng.uniform(3.0, 7.0, size=(k, 1, 2))
        offsets = np.array([[1.2 * np.cos(a), 1.2 * np.sin(a)]
                            for a in np.arange(n) * 2 * np.pi / n])
        self.positions[mask] = centre + offsets
        self.headings[mask] = self.rng.uniform(-np.pi, np.pi, size=(k, n))
        self.velocities[mask] = 0.0
        self.goal[mask] = centre[:, 0] + self.goal_fraction * self.rng.uniform(-2.0, 2.0,
                                                                                size=(k, 2))
        self.t[mask] = 0

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.reset_envs(np.ones(self.n, bool))
        return self._obs()

    def step(self, actions):
        spec = self.spec
        vel = body_to_world(clip_action(np.asarray(actions, np.float32), spec.v_max),
                            self.headings)
        c0 = self.positions.mean(axis=1)
        self.positions = (self.positions + spec.dt * vel).astype(np.float32)
        self.velocities = vel.astype(np.float32)
        self.t += 1
        c1 = self.positions.mean(axis=1)
        d0, d1 = np.linalg.norm(c0 - self.goal, axis=1), np.linalg.norm(c1 - self.goal, axis=1)
        gaps = np.linalg.norm(self.positions[:, :, None] - self.positions[:, None], axis=-1)
        gaps += np.eye(spec.n_robots) * 1e9
        collided = (gaps.min(axis=(1, 2)) < 2 * spec.radius) | \
            ((self.positions < 0) | (self.positions > spec.arena_size)).any(axis=(1, 2))
        success = d1 <= 0.5
        status = np.where(collided, EpisodeStatus.COLLISION,
                          np.where(success, EpisodeStatus.SUCCESS,
                                   np.where(self.t >= self.horizon, EpisodeStatus.TIMEOUT,
                                            EpisodeStatus.RUNNING))).astype(np.int8)
        terms = {"efficiency": np.full(self.n, spec.r_e),
                 "goal": spec.w_g * np.where(success, spec.r_goal, d0 - d1),
                 "collision": spec.w_c * np.where(collided, spec.r_collision, 0.0),
                 "connectivity": np.zeros(self.n), "smoothness": np.zeros(self.n)}
        terms["total"] = sum(terms.values())
        done = status != EpisodeStatus.RUNNING
        terminal_obs = self._obs()
        if done.any():
            self.reset_envs(done)
        return SimpleNamespace(obs=self._obs(), reward=terms["total"].astype(np.float32),
                               terms=terms, status=status, done=done, terminal_obs=terminal_obs,
                               truncated=status == EpisodeStatus.TIMEOUT,
                               connectivity=np.zeros(self.n), efficiency=np.ones(self.n))

    def get_state(self):
        return {"rng": self.rng.bit_generator.state, "positions": self.positions.copy(),
                "headings": self.headings.copy(), "velocities": self.velocities.copy(),
                "goal": self.goal.copy(), "t": self.t.copy()}

    def set_state(self, state):
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]
        for key in ("positions", "headings", "velocities", "goal", "t"):
            setattr(self, key, state[key].copy())


def stand_in(spec, n_envs, seed, horizon=6):
    return StandInWorld(spec, n_envs, horizon, seed)


def real_or_stand_in():
    """The real BatchedWorld (8 uncached pool scenes, short episodes) once it exists."""
    try:
        from mrnav_ros.sim.world import BatchedWorld, SceneSource
    except ImportError:
        return stand_in

    def real(spec, n_envs, seed):
        return BatchedWorld(spec, n_envs, scenes=SceneSource.pool(size=8, cache=False),
                            horizon=6, seed=seed)

    return real


TINY = ["--num-envs", "2", "--num-steps", "8", "--num-minibatches", "2",
        "--update-epochs", "2", "--no-progress-bar", "--torch-threads", "1"]


def tiny_cfg(**changes):
    base = dict(num_envs=2, num_steps=8, num_minibatches=2, update_epochs=2,
                total_steps=32, progress_bar=False, tensorboard=False, export_at_end=False,
                torch_threads=1)
    return PPOConfig(**{**base, **changes})


def read_rows(run_dir):
    with (run_dir / "progress.csv").open() as f:
        return list(csv.DictReader(f))


def params(trainer):
    return torch.cat([p.detach().flatten() for p in
                      [*trainer.policy.parameters(), *trainer.value.parameters()]])


@pytest.mark.slow
def test_cli_train_resume_export_load(tmp_path):
    world = real_or_stand_in()
    run = tmp_path / "run"
    argv = [*TINY, "--mode", "joint", "--total-steps", "32", "--checkpoint-every", "1",
            "--run-dir", str(run), "--seed", "3"]
    assert cli.main(argv, make_world=world) == 0
    rows = read_rows(run)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert [int(r["global_step"]) for r in rows] == [16, 32]
    for key in ("losses/approx_kl", "losses/clipfrac", "losses/explained_variance",
                "reward/goal", "time/env_s", "time/learn_s", "time/sps"):
        assert rows[-1][key] != ""
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())
    state = load_checkpoint(run / CHECKPOINT_NAME)
    assert (state["iteration"], state["global_step"]) == (2, 32)
    assert state["command"][:1] == ["mrnav-train"]
    policy = OnnxPolicy.load(run / "policy.onnx", SPEC)
    assert policy.sidecar["training"]["team_steps"] == 32
    assert policy.sidecar["training"]["command"] == ["mrnav-train", *argv]
    act = policy.act(np.zeros(SPEC.obs_dim, np.float32))
    assert act.shape == (2,) and np.isfinite(act).all()

    # Extend the run: resume appends to the same CSV and TB directory.
    assert cli.main(["--resume", str(run), "--total-steps", "48", "--no-progress-bar"],
                    make_world=world) == 0
    rows = read_rows(run)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert load_checkpoint(run / CHECKPOINT_NAME)["global_step"] == 48
    training = OnnxPolicy.load(run / "policy.onnx", SPEC).sidecar["training"]
    assert training["iterations"] == 3 and training["command"] == ["mrnav-train", *argv]
    assert training["resume_commands"] == [
        ["mrnav-train", "--resume", str(run), "--total-steps", "48", "--no-progress-bar"]]

    # Refusals: the run directory already holds a run; resume may not change the problem.
    assert cli.main([*TINY, "--run-dir", str(run)], make_world=world) == 2
    assert cli.main(["--resume", str(run), "--mode", "ippo"], make_world=world) == 2
    assert cli.main(["--resume", str(tmp_path / "nothing")], make_world=world) == 2


@pytest.mark.parametrize("mode", ["joint", "mappo", "ippo"])
def test_same_seed_same_run(tmp_path, mode):
    world = real_or_stand_in()
    a = PPOTrainer(tiny_cfg(mode=mode, seed=5), SPEC, tmp_path / "a", make_world=world)
    b = PPOTrainer(tiny_cfg(mode=mode, seed=5), SPEC, tmp_path / "b", make_world=world)
    start = params(a).clone()
    a.train()
    b.train()
    assert a.iteration == b.iteration == 2
    assert torch.equal(params(a), params(b))
    assert not torch.equal(params(a), start)  # it learned something
    c = PPOTrainer(tiny_cfg(mode=mode, seed=6), SPEC, tmp_path / "c", make_world=world)
    c.train()
    assert not torch.equal(params(a), params(c))


def test_resume_is_exact_with_world_state(tmp_path):
    """2 iterations straight == 1 iteration, checkpoint, new process state, 1 more."""
    cfg = tiny_cfg(mode="joint", seed=9)
    world = functools.partial(stand_in, horizon=5)  # TIMEOUTs inside a rollout
    straight = PPOTrainer(cfg, SPEC, tmp_path / "straight", make_world=world)
    straight.train()
    part = PPOTrainer(cfg, SPEC, tmp_path / "part", make_world=world)
    part.train(max_iterations=1)
    torch.manual_seed(1234)  # disturb the global RNG: the checkpoint must restore everything
    resumed = PPOTrainer.resume(tmp_path / "part", make_world=world)
    assert resumed.iteration == 1
    resumed.train()
    assert resumed.iteration == 2
    assert torch.equal(params(straight), params(resumed))
    assert [int(r["iteration"]) for r in read_rows(tmp_path / "part")] == [1, 2]


def test_resume_after_kill_drops_rows_logged_after_checkpoint(tmp_path):
    run = tmp_path / "run"
    trainer = PPOTrainer(tiny_cfg(total_steps=64, checkpoint_every=2), SPEC, run,
                         make_world=stand_in)
    trainer.train(max_iterations=2)
    saved = tmp_path / "at2.pt"
    shutil.copy(run / CHECKPOINT_NAME, saved)
    PPOTrainer.resume(run, make_world=stand_in).train(max_iterations=1)
    assert [int(r["iteration"]) for r in read_rows(run)] == [1, 2, 3]
    shutil.copy(saved, run / CHECKPOINT_NAME)  # as if killed after logging iteration 3
    resumed = PPOTrainer.resume(run, make_world=stand_in)
    assert resumed.iteration == 2
    resumed.train()
    assert [int(r["iteration"]) for r in read_rows(run)] == [1, 2, 3, 4]


def test_resume_without_world_state_reseeds_deterministically(tmp_path):
    class NoState(StandInWorld):
        get_state = None
        set_state = None

    def make(spec, n_envs, seed):
        return NoState(spec, n_envs, 6, seed)

    cfg = tiny_cfg(total_steps=48)
    PPOTrainer(cfg, SPEC, tmp_path / "r", make_world=make).train(max_iterations=1)
    shutil.copy(tmp_path / "r" / CHECKPOINT_NAME, tmp_path / "c.pt")
    assert load_checkpoint(tmp_path / "c.pt")["world_state"] is None
    first = PPOTrainer.resume(tmp_path / "r", make_world=make)
    first.train()
    shutil.copy(tmp_path / "c.pt", tmp_path / "r" / CHECKPOINT_NAME)
    second = PPOTrainer.resume(tmp_path / "r", make_world=make)
    second.train()
    assert torch.equal(params(first), params(second))


def test_new_run_replaces_stale_logs(tmp_path):
    PPOTrainer(tiny_cfg(), SPEC, tmp_path, make_world=stand_in).train()
    PPOTrainer(tiny_cfg(total_steps=16), SPEC, tmp_path, make_world=stand_in).train()
    assert [int(r["iteration"]) for r in read_rows(tmp_path)] == [1]


def test_time_budget_stops_training(tmp_path):
    trainer = PPOTrainer(tiny_cfg(total_steps=10_000, time_budget=1e-6), SPEC, tmp_path,
                         make_world=stand_in)
    summary = trainer.train()
    assert summary.iterations == 1 and summary.global_step == 16
    assert (tmp_path / CHECKPOINT_NAME).is_file()


def test_resume_refuses_problem_changes(tmp_path):
    PPOTrainer(tiny_cfg(total_steps=16), SPEC, tmp_path, make_world=stand_in).train()
    with pytest.raises(ConfigError, match="gamma"):
        PPOTrainer.resume(tmp_path, make_world=stand_in, gamma=0.9)
    with pytest.raises(ConfigError, match="policy_frame"):
        PPOTrainer.resume(tmp_path, make_world=stand_in, policy_frame="body")
    trainer = PPOTrainer.resume(tmp_path, make_world=stand_in, total_steps=32)
    assert trainer.cfg.total_steps == 32 and trainer.iteration == 1


@pytest.mark.parametrize("frame", ["body", "goal"])
def test_trainer_builds_both_networks_in_the_configured_frame(tmp_path, frame):
    trainer = PPOTrainer(tiny_cfg(policy_frame=frame), SPEC, tmp_path, make_world=stand_in)
    assert trainer.policy.encoder.frame == frame == trainer.value.encoder.frame
    with pytest.raises(ConfigError, match="policy_frame"):
        tiny_cfg(policy_frame="world")


@pytest.mark.parametrize("bootstrap", [True, False])
def test_collisions_are_bootstrapped_like_timeouts_unless_disabled(tmp_path, bootstrap):
    """collision_bootstrap: a COLLISION end is marked for the V(terminal_obs) bootstrap."""
    cfg = tiny_cfg(num_envs=4, num_steps=16, collision_bootstrap=bootstrap, seed=2,
                   init_std=3.0)  # wide actions: robots 1.2 m apart soon collide
    trainer = PPOTrainer(cfg, SPEC, tmp_path / "run", make_world=stand_in)
    statuses = []
    step = trainer.world.step

    def recording_step(actions):
        out = step(actions)
        statuses.append(np.asarray(out.status).copy())
        return out

    trainer.world.step = recording_step
    trainer.collect_rollout()
    status = torch.as_tensor(np.array(statuses))
    collided = status == EpisodeStatus.COLLISION
    timeout = status == EpisodeStatus.TIMEOUT
    assert collided.any() and timeout.any()
    buf = trainer.buffer
    assert torch.equal(buf.truncated, timeout | collided if bootstrap else timeout)
    assert torch.equal(buf.dones, status != EpisodeStatus.RUNNING)
    # The terminal observation is stored for every bootstrapped end.
    assert (buf.terminal_obs[buf.truncated].abs().sum(dim=(-1, -2)) > 0).all()


def test_safety_filter_in_the_loop_filters_what_the_world_executes(tmp_path):
    """The world gets SafetyFilter.apply(sampled, obs); the buffer keeps the sampled action."""
    from mrnav_ros.core.safety import SafetyFilter

    cfg = tiny_cfg(num_envs=4, num_steps=8, seed=2, init_std=3.0, safety_margin=0.05)
    assert cfg.safety_filter() == SafetyFilter(margin=0.05, n_project=4, teammates=True)
    assert tiny_cfg().safety_filter() is None
    trainer = PPOTrainer(cfg, SPEC, tmp_path / "run", make_world=stand_in)
    executed, seen = [], []
    step = trainer.world.step

    def recording_step(actions):
        executed.append(np.array(actions))
        seen.append(trainer.next_obs.numpy().copy())
        return step(actions)

    trainer.world.step = recording_step
    stats = trainer.collect_rollout()
    sampled = trainer.buffer.actions.numpy()
    want = np.stack([SafetyFilter(margin=0.05, teammates=True).apply(a, o, SPEC)
                     for a, o in zip(sampled, seen, strict=True)])
    np.testing.assert_allclose(np.stack(executed), want, atol=1e-6)
    assert not np.allclose(np.stack(executed), sampled)  # wide actions: the filter acted
    assert 0.0 < stats["charts/safety_filtered"] <= 1.0
    with pytest.raises(ConfigError, match="safety_margin"):
        tiny_cfg(safety_margin=float("inf"))


def test_init_from_copies_the_weights_and_refuses_what_does_not_fit(tmp_path):
    src = PPOTrainer(tiny_cfg(total_steps=16, seed=5), SPEC, tmp_path / "src",
                     make_world=stand_in)
    src.train()
    fine = PPOTrainer(tiny_cfg(seed=6, init_from=str(tmp_path / "src")), SPEC,
                      tmp_path / "fine", make_world=stand_in)
    assert torch.equal(params(fine), params(src))
    assert fine.iteration == 0
    # init_from_std widens sigma and copies every other weight.
    wide = PPOTrainer(tiny_cfg(seed=6, init_from=str(tmp_path / "src"), init_from_std=0.3),
                      SPEC, tmp_path / "wide", make_world=stand_in)
    torch.testing.assert_close(torch.exp(wide.policy.log_std),
                               torch.full((2,), 0.3 * SPEC.v_max))
    assert not torch.allclose(wide.policy.log_std, src.policy.log_std)
    for (name, mine), theirs in zip(wide.policy.state_dict().items(),
                                    src.policy.state_dict().values(), strict=True):
        if name != "log_std":
            assert torch.equal(mine, theirs), name
    fresh = PPOTrainer(tiny_cfg(seed=6), SPEC, tmp_path / "fresh", make_world=stand_in)
    assert not torch.equal(params(fresh), params(src))
    # Resume keeps the run's own weights (init_from is read only at the start).
    fine.train()
    trained = params(fine)
    (tmp_path / "src" / CHECKPOINT_NAME).unlink()
    again = PPOTrainer.resume(tmp_path / "fine", make_world=stand_in)
    assert torch.equal(params(again), trained)
    with pytest.raises(ConfigError, match="no checkpoint"):
        PPOTrainer(tiny_cfg(init_from=str(tmp_path / "src")), SPEC, tmp_path / "x",
                   make_world=stand_in)
    with pytest.raises(ConfigError, match="policy_frame"):
        PPOTrainer(tiny_cfg(policy_frame="body", init_from=str(tmp_path / "fine")), SPEC,
                   tmp_path / "y", make_world=stand_in)
    with pytest.raises(ConfigError, match="mode"):
        PPOTrainer(tiny_cfg(mode="ippo", init_from=str(tmp_path / "fine")), SPEC,
                   tmp_path / "z", make_world=stand_in)
    assert fine.init_spec_changes == []


def test_init_from_may_change_the_reward_but_not_the_observation(tmp_path, capsys):
    src = PPOTrainer(tiny_cfg(total_steps=16, seed=5), SPEC, tmp_path / "src",
                     make_world=stand_in)
    src.train()
    faster = dataclasses.replace(SPEC, r_e=-2.0, w_p=2.5)
    fine = PPOTrainer(tiny_cfg(seed=6, init_from=str(tmp_path / "src")), faster,
                      tmp_path / "fine", make_world=stand_in)
    assert torch.equal(params(fine), params(src))
    assert fine.init_spec_changes == ["r_e: checkpoint=-0.5, this run=-2.0",
                                      "w_p: checkpoint=5.0, this run=2.5"]
    assert "team spec changes: r_e" in capsys.readouterr().err
    fine.train()
    again = PPOTrainer.resume(tmp_path / "fine", make_world=stand_in)
    assert again.spec.r_e == -2.0  # the run keeps its own reward
    for field, value in (("radius", 0.4), ("v_max", 0.5), ("lidar_range", 3.0)):
        with pytest.raises(ConfigError, match=f"another team .*{field}: checkpoint="):
            PPOTrainer(tiny_cfg(init_from=str(tmp_path / "src")),
                       dataclasses.replace(SPEC, **{field: value}), tmp_path / field,
                       make_world=stand_in)


def test_bench_learn_prints_the_update_breakdown(capsys):
    from mrnav_ros.train.benchmark import GROUPS
    from mrnav_ros.train.benchmark import main as bench

    assert bench(["--num-envs", "2", "--num-steps", "8", "--repeat", "1",
                  "--update-epochs", "1", "--num-minibatches", "2"]) == 0
    out = capsys.readouterr().out
    assert "update: median" in out and "16 team-steps" in out
    shares = [float(line.split()[-2]) for line in out.splitlines()
              if line.startswith("  ") and line.strip().endswith("%")]
    assert len(shares) == len(GROUPS) + 1
    assert sum(shares) == pytest.approx(100.0, abs=0.5)
    assert bench(["--repeat", "0"]) == 2


@pytest.mark.parametrize("penalty", [0.0, 4.0])
def test_filter_penalty_charges_the_filters_corrections_in_the_training_reward(tmp_path,
                                                                              penalty):
    """Training reward = the world's reward - penalty * sum_i |a_exec - clip(a)| / v_max."""
    from mrnav_ros.core.observation import clip_action

    cfg = tiny_cfg(num_envs=4, num_steps=8, seed=2, init_std=3.0, safety_margin=0.05,
                   filter_penalty=penalty, smoothness_warmup=0.0)
    trainer = PPOTrainer(cfg, SPEC, tmp_path / "run", make_world=stand_in)
    executed, rewards = [], []
    step = trainer.world.step

    def recording_step(actions):
        executed.append(np.array(actions))
        out = step(actions)
        rewards.append(np.array(out.reward, dtype=np.float64))
        return out

    trainer.world.step = recording_step
    stats = trainer.collect_rollout()
    sampled = clip_action(trainer.buffer.actions.numpy(), SPEC.v_max)
    correction = np.linalg.norm(np.stack(executed) - sampled, axis=-1).sum(-1) / SPEC.v_max
    assert correction.max() > 0.1  # wide actions: the filter corrected them
    want = (np.stack(rewards) - penalty * correction) * cfg.reward_scale
    np.testing.assert_allclose(trainer.buffer.rewards.numpy(), want, rtol=1e-5, atol=1e-4)
    assert stats["charts/filter_correction"] == pytest.approx(correction.mean(), rel=1e-5)


def test_filter_penalty_needs_the_filter_and_a_finite_weight():
    with pytest.raises(ConfigError, match="filter_penalty"):
        tiny_cfg(filter_penalty=1.0)
    with pytest.raises(ConfigError, match="filter_penalty"):
        tiny_cfg(filter_penalty=-1.0, safety_margin=0.05)
    tiny_cfg(filter_penalty=1.0, safety_margin=0.05)


def test_every_rollout_statistic_is_a_progress_csv_column(tmp_path):
    """progress.csv has a fixed header: a statistic missing from it would be dropped silently."""
    import csv

    from mrnav_ros.train.run_log import LOG_KEYS

    trainer = PPOTrainer(tiny_cfg(safety_margin=0.05, filter_penalty=1.0), SPEC,
                         tmp_path / "run", make_world=stand_in)
    assert set(trainer.collect_rollout()) <= set(LOG_KEYS)
    trainer.train(max_iterations=1)
    with (tmp_path / "run" / "progress.csv").open(newline="") as f:
        row = next(csv.DictReader(f))
    assert float(row["charts/filter_correction"]) >= 0.0
    assert row["charts/escaping"] == "nan"


def test_filter_anchor_labels_each_state_with_the_filtered_mean_and_pulls_towards_it(tmp_path):
    """Labels = SafetyFilter.apply(clip(mu(o)), o) on the rollout states; the update lowers
    the policy's distance to them."""
    from mrnav_ros.core.observation import clip_action
    from mrnav_ros.core.safety import SafetyFilter
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    def world(spec, n_envs, seed):  # obstacles, so that the filter has something to do
        return BatchedWorld(spec, n_envs, scenes=SceneSource.pool(size=4, cache=False,
                                                                  symmetries=False),
                            horizon=40, seed=seed)

    cfg = tiny_cfg(num_envs=4, num_steps=16, seed=2, safety_margin=0.05, filter_anchor=50.0,
                   update_epochs=4, num_minibatches=1, learning_rate=3e-3)
    trainer = PPOTrainer(cfg, SPEC, tmp_path / "run", make_world=world)
    with torch.no_grad():  # a policy that drives fast, so that the filter corrects it
        trainer.policy.mean_head.bias.fill_(2.0)
    trainer.collect_rollout()
    buf = trainer.buffer
    with torch.no_grad():
        mean = trainer.policy(buf.obs).numpy()
    want = SafetyFilter(margin=0.05, teammates=True).apply(
        clip_action(mean, SPEC.v_max), buf.obs.numpy(), SPEC)
    np.testing.assert_allclose(buf.filtered_mean.numpy(), want, atol=1e-5)
    assert np.abs(want - clip_action(mean, SPEC.v_max)).max() > 0.05  # the filter acted

    def gap():
        with torch.no_grad():
            return float(((trainer.policy(buf.obs) - buf.filtered_mean) ** 2).mean())

    before = gap()
    assert before > 1e-3
    values, adv, ret = trainer.compute_advantages()
    stats = trainer.update(values, adv, ret, cfg.learning_rate)
    assert stats["losses/filter_mse"] > 0
    assert gap() < 0.5 * before
    with pytest.raises(ConfigError, match="filter_anchor"):
        tiny_cfg(filter_anchor=1.0)


def test_unfiltered_fraction_steps_those_environments_without_the_filter(tmp_path):
    """The first round(F * W) environments execute the clipped sampled command, the others
    what the filter lets through; the anchor labels both."""
    from mrnav_ros.core.observation import clip_action
    from mrnav_ros.core.safety import SafetyFilter
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    executed: list[np.ndarray] = []

    class Recording(BatchedWorld):
        def step(self, actions):
            executed.append(np.array(actions, dtype=np.float64))
            return super().step(actions)

    def world(spec, n_envs, seed):
        return Recording(spec, n_envs, scenes=SceneSource.pool(size=4, cache=False,
                                                              symmetries=False),
                         horizon=40, seed=seed)

    cfg = tiny_cfg(num_envs=4, num_steps=16, seed=2, safety_margin=0.05, filter_anchor=5.0,
                   unfiltered_fraction=0.5)
    trainer = PPOTrainer(cfg, SPEC, tmp_path / "run", make_world=world)
    with torch.no_grad():  # a policy that drives fast, so that the filter corrects it
        trainer.policy.mean_head.bias.fill_(2.0)
    trainer.collect_rollout()
    buf = trainer.buffer
    done = np.asarray(executed)
    actions, obs = buf.actions.numpy(), buf.obs.numpy()
    np.testing.assert_allclose(done[:, :2], clip_action(actions[:, :2], SPEC.v_max), atol=1e-6)
    filtered = SafetyFilter(margin=0.05, teammates=True).apply(actions[:, 2:], obs[:, 2:], SPEC)
    np.testing.assert_allclose(done[:, 2:], filtered, atol=1e-5)
    assert np.abs(filtered - clip_action(actions[:, 2:], SPEC.v_max)).max() > 0.05
    with torch.no_grad():
        mean = trainer.policy(buf.obs[:, :2]).numpy()
    np.testing.assert_allclose(  # unfiltered states are labelled too
        buf.filtered_mean.numpy()[:, :2],
        SafetyFilter(margin=0.05, teammates=True).apply(mean, obs[:, :2], SPEC), atol=1e-5)
    with pytest.raises(ConfigError, match="unfiltered_fraction"):
        tiny_cfg(unfiltered_fraction=0.5)
    with pytest.raises(ConfigError, match="unfiltered_fraction"):
        tiny_cfg(unfiltered_fraction=1.5, safety_margin=0.05)
