"""PPO for the robot team (paper Sec. III-C, Algorithm 1), in three modes, read top to bottom.

This file is the training loop, in the order things run (:class:`PPOTrainer`: collect -> GAE
-> update -> validate -> log -> checkpoint). GAE and the clipped losses of the three modes are
:mod:`mrnav_ros.train.objectives`, the rollout buffer and the per-team-size lanes
:mod:`mrnav_ros.train.lanes`. The config
is :class:`mrnav_ros.train.config.PPOConfig`, the log :mod:`mrnav_ros.train.run_log`, the
networks and their Gaussian helpers :mod:`mrnav_ros.train.networks`; fine-tuning from a
distilled policy adds the teacher anchor (:mod:`mrnav_ros.train.anchor`) and the value
warm-up; the deployed loop's safety filter and stall escape can sit inside the rollout
(``safety_margin``, ``filter_penalty``, ``stall_escape``); and selection runs
:func:`mrnav_ros.train.validation.validate`.

With ``hidden`` > 0 the policy is the recurrent ``RecurrentRobotPolicy``: each robot's GRU
state is carried through the rollout (and from one rollout to the next) and zeroed where an
episode starts (:meth:`PPOTrainer._rollout_mean`), and the update keeps each environment's
rollout whole: a minibatch is a set of environments, unrolled from the state stored before
the rollout's first step (:meth:`PPOTrainer._minibatches`, :meth:`PPOTrainer._means`;
CleanRL's ``ppo_atari_lstm``). The losses, GAE and the value are the same code for both.

With ``team_sizes`` the run trains one policy on teams of several sizes: one
:class:`~mrnav_ros.train.lanes.TeamLane` (worlds, buffer, recurrent state, escape) per size,
stepped in turn with the shared policy; both networks read the largest team's layout, smaller
teams padded with their empty teammate slots masked, and each update step sums one minibatch
of every lane, weighted by its share of the worlds. Without it there is one lane, the team
spec's N, and everything is as before.

Modes (``--mode``), all with the same shared robot-level policy pi_hat (parameter sharing):

- ``joint`` (the paper's method): the team-level policy is the product of the robot-level
  policies, so one PPO ratio per *team-step*
  ``r = exp(sum_i [log pi(a_i|o_i) - log pi_old(a_i|o_i)])`` is clipped against one team
  advantage from the centralized value V(o_1..o_N) and the team reward.
- ``mappo``: one ratio per robot, each clipped against the same team advantage (centralized
  value); the loss is averaged over robots (Yu et al. 2022, "The surprising effectiveness of
  PPO in cooperative multi-agent games").
- ``ippo``: one ratio per robot and a per-robot value from the robot's own observation only;
  each robot's advantage comes from the (shared) team reward and its own value
  (de Witt et al. 2020, "Is independent learning all you need in the StarCraft challenge?").

Episode ends: the world reports ``done`` (any end) and ``truncated`` (TIMEOUT). On TIMEOUT the
bootstrap value is V(terminal_obs) (the pre-reset observation); on SUCCESS there is no
bootstrap (a true terminal state, value 0). On COLLISION the world ends the episode (the
paper's rule, so training and evaluation see the same episodes), but by default
(``collision_bootstrap``) the learner bootstraps it like a timeout: the target is
``r_collision + gamma * V(terminal_obs)``, the crash costs -100 *on top of* the value of going
on, so it is never an escape from the per-step penalties (see ``collision_bootstrap``).

Checkpoints hold the model, optimizer, torch and numpy RNG states, the torch generator, the
last observation and the world state (when the world has ``get_state``/``set_state``); a world
without them (``BatchedWorld`` today) is re-created on resume and reset with the deterministic
seed :func:`resume_world_seed` ``(seed, iteration)``, so a resumed run is reproducible but not
bit-identical to an uninterrupted one.

Timing (``time/env_s`` = rollout: world steps + policy sampling; ``time/learn_s`` = values, GAE
and the E x minibatch updates), W=16, T=128, N=3 (2048 team-steps per iteration) on the
2-core machine: alone at 2 torch threads env 0.21 s + learn 0.50 s per iteration (about 2.9k
team-steps/s); two runs side by side at 1 thread each, behind the filter and the escape, env
0.34-0.43 s + learn 1.2-1.4 s each (``progress.csv``); with the cores oversubscribed (load
about 5) and OpenMP spin-waiting, learn took 8-11 s at 2 threads (see ``torch_threads`` and
:mod:`mrnav_ros.train`).
"""

from __future__ import annotations

import functools
import math
import os
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from mrnav_ros.core.escape import StallEscape
from mrnav_ros.core.guide import with_goal
from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import clip_action
from mrnav_ros.core.spec import (
    ConfigError,
    TeamSpec,
    load_yaml_mapping,
    spec_differences,
)
from mrnav_ros.train.anchor import TeacherAnchor, anchor_loss
from mrnav_ros.train.checkpoints import (
    BEST_NAME,
    CHECKPOINT_NAME,
    checkpoint_config,
    load_checkpoint,
    load_init_checkpoint,
)
from mrnav_ros.train.config import PPOConfig
from mrnav_ros.train.lanes import RolloutBuffer, TeamLane, lane_specs
from mrnav_ros.train.networks import (
    TeamValue,
    gaussian_entropy,
    gaussian_log_prob,
    make_policy,
    numpy_obs,
)
from mrnav_ros.train.objectives import compute_gae, explained_variance, ppo_loss
from mrnav_ros.train.run_log import REWARD_TERMS, RunLogger, git_revision
from mrnav_ros.train.validation import NO_SELECTION, selection_key, stored_selection, validate

# --------------------------------------------------------------------------------------------
# Training loop
# --------------------------------------------------------------------------------------------
WorldFactory = Callable[[TeamSpec, int, int], Any]
"""``make_world(spec, n_envs, seed)`` -> an object with the BatchedWorld interface."""


def sim_config_path(sim_config: str) -> Path | None:
    """The simulator YAML to use: ``sim_config``, else config/sim.yaml, else None (defaults)."""
    if sim_config:
        return Path(sim_config)
    from mrnav_ros.resources import ResourceNotFound, config_path

    try:
        return config_path("sim.yaml")
    except ResourceNotFound:
        return None


def default_world(spec: TeamSpec, n_envs: int, seed: int, sim_config: str = "") -> Any:
    """``mrnav_ros.sim.world.BatchedWorld`` built from the simulator YAML, seeded with ``seed``."""
    from mrnav_ros.sim.world import BatchedWorld

    path = sim_config_path(sim_config)
    if path is None:
        return BatchedWorld(spec, n_envs, seed=seed)
    return BatchedWorld.from_config(spec, n_envs, path, seed=seed)


def resume_world_seed(seed: int, iteration: int) -> int:
    """Seed of the fresh world reset on resume when the world cannot save its state."""
    return (int(seed) * 1_000_003 + int(iteration) * 7919) % (2**31 - 1)


def budget_progress(cfg: PPOConfig, iteration: int, elapsed: float) -> float:
    """Fraction of the budget spent: steps or time, whichever is further along."""
    progress = iteration / cfg.num_iterations
    if cfg.time_budget > 0:
        progress = max(progress, elapsed / cfg.time_budget)
    return progress


class TrainSummary(NamedTuple):
    """What a finished (or budget-stopped) run reports."""

    run_dir: Path
    iterations: int
    iterations_run: int
    global_step: int
    elapsed: float
    env_time: float
    learn_time: float
    onnx_path: Path | None


class PPOTrainer:
    """The training loop of Algorithm 1: W worlds x T steps -> E epochs of PPO updates."""

    def __init__(
        self,
        cfg: PPOConfig,
        spec: TeamSpec,
        run_dir: str | Path,
        make_world: WorldFactory | None = None,
        command: list[str] | None = None,
        load_init: bool = True,
    ) -> None:
        """Build networks, optimizer and world for a new run in ``run_dir``.

        ``load_init``: take the starting weights from ``cfg.init_from`` when it is set
        (:meth:`resume` passes False: it loads the run's own weights).
        """
        self.cfg, self.spec = cfg, spec
        self.run_dir = Path(run_dir)
        self.sim_config: dict[str, Any] | None = None
        """The simulator YAML's contents when the default world is used (for provenance)."""
        if make_world is None:
            path = sim_config_path(cfg.sim_config)
            self.sim_config = load_yaml_mapping(path) if path is not None else {}
            make_world = functools.partial(default_world, sim_config=cfg.sim_config)
        self.make_world = make_world
        self.command = list(command) if command is not None else list(sys.argv)
        """The command line that started the run (kept across resumes)."""
        self.resume_commands: list[list[str]] = []
        """The command lines of each resume, in order."""
        self.git_revision = git_revision()
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        lanes = lane_specs(cfg, spec)
        largest = max(lane.n_robots for lane, _ in lanes)
        self.layout = spec if largest == spec.n_robots else spec.replace(n_robots=largest)
        """The observation layout of both networks: the largest team trained on."""
        self.policy = make_policy(self.layout, init_std=cfg.init_std, frame=cfg.policy_frame,
                                  hidden=cfg.hidden)
        self.value = TeamValue(self.layout, centralized=cfg.mode != "ippo",
                               frame=cfg.policy_frame)
        self.init_spec_changes: list[str] = []
        """Team-spec fields this fine-tune changed from its ``init_from`` checkpoint."""
        if cfg.init_from and load_init:
            self._load_initial_weights(cfg.init_from)
            if cfg.init_from_std > 0:
                with torch.no_grad():
                    self.policy.log_std.fill_(math.log(cfg.init_from_std * spec.v_max))
        self.safety = cfg.safety_filter()
        """The lidar safety filter between sampled and executed actions (None: off)."""
        self.optimizer = torch.optim.Adam(
            [*self.policy.parameters(), *self.value.parameters()],
            lr=cfg.learning_rate, eps=cfg.adam_eps,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed)
        """Generator for action noise and minibatch permutations (saved in checkpoints)."""
        self.lanes: list[TeamLane] = []
        """One per team size (``team_sizes``; one lane, the spec's N, by default)."""
        for k, (lane_spec, n_envs) in enumerate(lanes):
            lane = TeamLane(cfg, lane_spec, self.layout, n_envs,
                            self.make_world(lane_spec, n_envs, self.lane_seed(k)))
            lane.escape = self._make_escape(lane)
            lane.next_obs = self._aimed(lane, lane.world.reset(seed=self.lane_seed(k)))
            if cfg.teacher_coef > 0:
                lane.anchor = TeacherAnchor(lane.world, lane_spec, cfg.teacher(),
                                            sensing=cfg.teacher_sensing)
            self.lanes.append(lane)
        self.iteration = 0
        self.global_step = 0
        self.elapsed = 0.0
        self.recent_success: deque[float] = deque(maxlen=100)
        self.best: tuple[float, float, float] = NO_SELECTION
        """The best validation key so far (``best.pt``; ``selection_key``)."""

    def lane_seed(self, k: int, seed: int | None = None) -> int:
        """The world seed of lane ``k`` (lane 0: ``seed``, by default the run's)."""
        return (self.cfg.seed if seed is None else int(seed)) + 7919 * int(k)

    # The first (without ``team_sizes`` the only) lane's state, by its old names.
    @property
    def world(self) -> Any:
        """The first team size's worlds."""
        return self.lanes[0].world

    @property
    def buffer(self) -> RolloutBuffer:
        """The first team size's rollout buffer."""
        return self.lanes[0].buffer

    @property
    def next_obs(self) -> torch.Tensor:
        """The first team size's next observations."""
        return self.lanes[0].next_obs

    @property
    def h(self) -> torch.Tensor:
        """The first team size's recurrent states."""
        return self.lanes[0].h

    @property
    def anchor(self) -> TeacherAnchor | None:
        """The first team size's teacher anchor (None: ``teacher_coef`` is 0)."""
        return self.lanes[0].anchor

    def _load_initial_weights(self, source: str) -> None:
        """Copy policy and value weights from the checkpoint ``source`` (``init_from``).

        An exported model (``.onnx`` with its sidecar) gives the policy only
        (:func:`mrnav_ros.train.export.policy_from_onnx`); the value starts fresh, so pair it
        with ``value_warmup``.
        """
        path = Path(source)
        if path.suffix == ".onnx":
            from mrnav_ros.runtime.policy import ModelError
            from mrnav_ros.train.export import policy_from_onnx

            try:
                policy, _ = policy_from_onnx(path, self.spec)
            except (OSError, ValueError, ModelError) as exc:
                raise ConfigError(f"init_from: {exc}") from None
            if policy.encoder.frame != self.cfg.policy_frame:
                raise ConfigError(f"init_from: {path} has policy_frame="
                                  f"{policy.encoder.frame!r}, this run {self.cfg.policy_frame!r}")
            self.policy.load_state_dict(policy.state_dict())
            return
        state, path, theirs = load_init_checkpoint(path, self.spec, self.cfg.hidden,
                                                   self.cfg.policy_frame)
        # Reward weights, dt, arena or d may change: fine-tuning under another reward.
        labels = ("checkpoint", "this run")
        self.init_spec_changes = spec_differences(theirs.to_dict(), self.spec, labels=labels)
        if self.init_spec_changes:
            print(f"init_from: {path}: team spec changes: " + "; ".join(self.init_spec_changes),
                  file=sys.stderr, flush=True)
        saved = checkpoint_config(state)
        # ippo's value sees one robot, the others' see the team: shapes differ.
        if (saved.get("mode") == "ippo") != (self.cfg.mode == "ippo"):
            raise ConfigError(f"init_from: {path} has mode {saved.get('mode')!r}, its "
                              f"value network does not fit mode {self.cfg.mode!r}")
        try:
            self.policy.load_state_dict(state["policy"])
            self.value.load_state_dict(state["value"])
        except (KeyError, RuntimeError) as exc:
            raise ConfigError(f"init_from: {path}: weights do not fit ({exc})") from None

    # --- checkpoints -------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        """``<run_dir>/checkpoint.pt``."""
        return self.run_dir / CHECKPOINT_NAME

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue this run (lane 0's state also by its old keys)."""
        lanes = [lane.get_state() for lane in self.lanes]
        return {
            "format": "mrnav_ros.train.checkpoint", "format_version": 1,
            "config": self.cfg.to_dict(), "team_spec": self.spec.to_dict(),
            "command": self.command, "resume_commands": self.resume_commands,
            "git_revision": self.git_revision,
            "sim_config": self.sim_config,
            "iteration": self.iteration, "global_step": self.global_step,
            "elapsed": self.elapsed,
            "policy": self.policy.state_dict(), "value": self.value.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(), "generator": self.gen.get_state(),
            "numpy_rng": np.random.get_state(),
            **lanes[0], "lanes": lanes,
            "recent_success": list(self.recent_success),
            "best": list(self.best),
        }

    def save_checkpoint(self, path: Path | None = None) -> Path:
        """Write the checkpoint (default ``checkpoint.pt``) atomically (temp file + os.replace)."""
        path = self.checkpoint_path if path is None else path
        self.run_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".pt.tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        return path

    @classmethod
    def resume(
        cls,
        path: str | Path,
        make_world: WorldFactory | None = None,
        command: list[str] | None = None,
        **overrides: Any,
    ) -> "PPOTrainer":
        """Continue the run whose directory (or checkpoint file) is ``path``.

        ``overrides`` may change budget and logging fields (e.g. ``total_steps``); fields that
        change the learning problem are refused.
        """
        path = Path(path)
        ckpt_path = path / CHECKPOINT_NAME if path.is_dir() else path
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"{ckpt_path}: no checkpoint to resume from")
        state = load_checkpoint(ckpt_path)
        allowed = {"total_steps", "time_budget", "checkpoint_every", "export_at_end",
                   "tensorboard", "progress_bar", "torch_threads", "eval_every"}
        saved = checkpoint_config(state)
        refused = sorted(k for k, v in overrides.items()
                         if k not in allowed and v != saved.get(k))
        if refused:
            raise ConfigError(f"{ckpt_path}: cannot change {refused} when resuming "
                              f"(allowed: {sorted(allowed)})")
        cfg = PPOConfig.from_dict({**saved, **overrides}, source=str(ckpt_path))
        spec = TeamSpec.from_dict(state["team_spec"], source=str(ckpt_path))
        self = cls(cfg, spec, ckpt_path.parent, make_world=make_world, command=state["command"],
                   load_init=False)
        self.resume_commands = [*state["resume_commands"],
                                list(command) if command is not None else list(sys.argv)]
        self.git_revision = state["git_revision"]
        self.policy.load_state_dict(state["policy"])
        self.value.load_state_dict(state["value"])
        self.optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        self.gen.set_state(state["generator"])
        np.random.set_state(state["numpy_rng"])
        self.iteration, self.global_step = state["iteration"], state["global_step"]
        self.elapsed = state["elapsed"]
        saved_lanes = state.get("lanes", [state])  # written before team_sizes: one lane
        seed = resume_world_seed(cfg.seed, self.iteration)
        for k, (lane, saved) in enumerate(zip(self.lanes, saved_lanes, strict=True)):
            if not lane.set_state(saved):
                lane.next_obs = self._aimed(lane, lane.world.reset(seed=self.lane_seed(k, seed)))
            if lane.anchor is not None:
                lane.anchor.refresh(np.arange(lane.n_envs))
        self.recent_success.extend(state["recent_success"])
        self.best = stored_selection(state.get("best"))
        return self

    # --- one iteration -----------------------------------------------------------------------
    def learning_rate(self) -> float:
        """Paper schedule: learning_rate until lr_switch of the budget, then learning_rate_late."""
        progress = budget_progress(self.cfg, self.iteration, self.elapsed)
        return self.cfg.learning_rate if progress < self.cfg.lr_switch else \
            self.cfg.learning_rate_late

    def smoothness_factor(self) -> float:
        """Share s of the smoothness term in the training reward (see ``smoothness_warmup``)."""
        if self.cfg.smoothness_warmup <= 0:
            return 1.0
        progress = budget_progress(self.cfg, self.iteration, self.elapsed)
        return min(1.0, progress / self.cfg.smoothness_warmup)

    def teacher_weight(self) -> float:
        """The teacher anchor's weight now: ``teacher_coef``, falling to 0 by ``teacher_decay``."""
        if self.anchor is None:
            return 0.0
        progress = budget_progress(self.cfg, self.iteration, self.elapsed)
        return self.cfg.teacher_coef * max(0.0, 1.0 - progress / self.cfg.teacher_decay)

    def goal_fraction(self) -> float:
        """The world's goal fraction now (see ``goal_curriculum``); 1 when it is off."""
        cfg = self.cfg
        if cfg.goal_curriculum <= 0:
            return 1.0
        progress = budget_progress(cfg, self.iteration, self.elapsed)
        share = min(1.0, progress / cfg.goal_curriculum)
        return cfg.goal_curriculum_start + (1.0 - cfg.goal_curriculum_start) * share

    def _make_escape(self, lane: TeamLane) -> StallEscape | None:
        """The stall escape's state for a lane's teams, or None when ``stall_escape`` is off."""
        if not self.cfg.stall_escape:
            return None
        if not all(hasattr(lane.world, k) for k in ("positions", "headings", "goal")):
            raise ConfigError("stall_escape needs a world with positions, headings and goal "
                              "attributes (BatchedWorld); set stall_escape: false")
        config = self.cfg.escape()
        assert config is not None
        return StallEscape(config, lane.n_envs)

    def _aimed(self, lane: TeamLane, obs: Any) -> torch.Tensor:
        """A lane's observations as the policy sees them: o_g re-aimed by the escape.

        Advances the escape by one step (call once per world step). Without the escape the
        observations are returned unchanged.
        """
        if lane.escape is None:
            return numpy_obs(obs).clone()
        pos = np.asarray(lane.world.positions, dtype=np.float64)
        head = np.asarray(lane.world.headings, dtype=np.float64)
        target = lane.escape.target(pos.mean(axis=1), np.asarray(lane.world.goal))
        return numpy_obs(with_goal(obs, pos, head, target, lane.spec))

    def collect_rollout(self) -> dict[str, float]:
        """Step every lane's worlds T times with the shared policy (all robots in one batch)."""
        cfg = self.cfg
        tallies = [self._collect(lane) for lane in self.lanes]
        self.global_step += cfg.batch_size
        n = cfg.batch_size
        term_sums = {k: sum(t["terms"][k] for t in tallies) for k in REWARD_TERMS}
        seen_terms = set().union(*(t["seen_terms"] for t in tallies))
        ended = [e for t in tallies for e in t["ended"]]
        robot_steps = sum(lane.n_envs * lane.spec.n_robots for lane in self.lanes) \
            * cfg.num_steps
        stats = {f"reward/{k}": (v / n if k in seen_terms else float("nan"))
                 for k, v in term_sums.items()}
        stats["charts/episodes"] = float(len(ended))
        escaping = sum(t["escaping"] for t in tallies)
        stats["charts/escaping"] = (escaping / n if cfg.stall_escape else float("nan"))
        filtered = sum(t["filtered"] for t in tallies)
        corrected = sum(t["corrected"] for t in tallies)
        stats["charts/safety_filtered"] = (filtered / robot_steps
                                           if self.safety is not None else float("nan"))
        stats["charts/filter_correction"] = (corrected / n if self.safety is not None
                                             else float("nan"))
        nan = float("nan")
        if ended:
            returns, lengths, statuses = zip(*ended, strict=True)
            statuses = np.array(statuses)
            stats["charts/episode_return"] = float(np.mean(returns))
            stats["charts/episode_length"] = float(np.mean(lengths))
            for name, code in (("success", EpisodeStatus.SUCCESS),
                               ("collision", EpisodeStatus.COLLISION),
                               ("timeout", EpisodeStatus.TIMEOUT)):
                stats[f"charts/{name}_rate"] = float(np.mean(statuses == code))
            self.recent_success.extend((statuses == EpisodeStatus.SUCCESS).astype(float))
        if len(self.lanes) > 1:
            for lane, tally in zip(self.lanes, tallies, strict=True):
                codes = np.array([e[2] for e in tally["ended"]])
                stats[f"charts/success_rate_n{lane.spec.n_robots}"] = (
                    float(np.mean(codes == EpisodeStatus.SUCCESS)) if codes.size else nan)
        for key in ("connectivity", "efficiency"):
            values = [v for t in tallies for v in t["quality"][key]]
            stats[f"charts/{key}"] = float(np.mean(values)) if values else nan
        return stats

    def _collect(self, lane: TeamLane) -> dict[str, Any]:
        """Step one lane's worlds T times into its buffer; the tallies for the statistics."""
        cfg, buf, world = self.cfg, lane.buffer, lane.world
        if cfg.goal_curriculum > 0:
            if not hasattr(world, "goal_fraction"):
                raise ConfigError("goal_curriculum needs a world with a goal_fraction "
                                  "attribute (BatchedWorld); set goal_curriculum: 0")
            world.goal_fraction = self.goal_fraction()
        term_sums = dict.fromkeys(REWARD_TERMS, 0.0)
        seen_terms: set[str] = set()
        ended: list[tuple[float, int, int]] = []
        quality: dict[str, list[float]] = {"connectivity": [], "efficiency": []}
        log_std = self.policy.log_std.detach()
        std = torch.exp(log_std)
        smooth_cut = 1.0 - self.smoothness_factor()
        filtered = corrected = escaping = 0.0
        label = lane.anchor is not None and self.teacher_weight() > 0
        spec = lane.spec
        for t in range(cfg.num_steps):
            obs = lane.next_obs
            if label:
                buf.teacher[t] = torch.from_numpy(lane.anchor.labels())
            with torch.no_grad():
                mean = self._rollout_mean(lane, obs, t)
                action = mean + std * torch.randn(mean.shape, generator=self.gen)
                logprob = gaussian_log_prob(mean, log_std, action)
            if cfg.filter_anchor > 0:
                assert self.safety is not None  # PPOConfig checks it
                # SafetyFilter.apply norm-clips to v_max before it filters.
                buf.filtered_mean[t] = torch.from_numpy(
                    self.safety.apply(mean.numpy(), obs.numpy(), spec))
            executed = action.numpy()
            correction = 0.0
            if self.safety is not None:
                clipped = clip_action(executed, spec.v_max)
                executed = clipped.copy()
                behind = ~lane.unfiltered  # only these environments pay for the filter
                executed[behind] = self.safety.apply(clipped[behind], obs.numpy()[behind], spec)
                change = np.linalg.norm(executed - clipped, axis=-1)
                filtered += float(np.count_nonzero(change > 1e-6))
                correction = change.sum(axis=-1) / spec.v_max
                corrected += float(correction.sum())
            out = world.step(executed)
            reward = np.asarray(out.reward, dtype=np.float64)
            done = np.asarray(out.done, dtype=bool)
            truncated = np.asarray(out.truncated, dtype=bool) & done
            if cfg.collision_bootstrap:
                # Bootstrapped like a timeout (see PPOConfig.collision_bootstrap).
                truncated |= done & (np.asarray(out.status) == EpisodeStatus.COLLISION)
            buf.obs[t] = obs
            buf.actions[t] = action
            buf.logprobs[t] = logprob
            train_reward = (reward - smooth_cut * np.asarray(out.terms.get("smoothness", 0.0))
                            - cfg.filter_penalty * correction)
            buf.rewards[t] = torch.as_tensor(train_reward * cfg.reward_scale,
                                             dtype=torch.float32)
            buf.dones[t] = torch.as_tensor(done)
            buf.truncated[t] = torch.as_tensor(truncated)
            if truncated.any():
                buf.terminal_obs[t, truncated] = numpy_obs(np.asarray(out.terminal_obs)[truncated])
            for key in REWARD_TERMS:
                if key in out.terms:
                    term_sums[key] += float(np.sum(out.terms[key]))
                    seen_terms.add(key)
            lane.episode_return += reward
            lane.episode_length += 1
            lane.starts = done.copy()
            if lane.anchor is not None and done.any():
                lane.anchor.refresh(np.flatnonzero(done))
            if done.any():
                status = np.asarray(out.status)
                for w in np.flatnonzero(done):
                    ended.append((lane.episode_return[w], lane.episode_length[w],
                                  int(status[w])))
                    if int(status[w]) == EpisodeStatus.SUCCESS:
                        for key in quality:
                            if hasattr(out, key):
                                quality[key].append(float(np.asarray(getattr(out, key))[w]))
                lane.episode_return[done] = 0.0
                lane.episode_length[done] = 0
            if lane.escape is not None:
                escaping += float(np.count_nonzero(lane.escape.escaping))
                if done.any():
                    lane.escape.reset(np.flatnonzero(done))
            lane.next_obs = self._aimed(lane, out.obs)
        buf.last_obs.copy_(lane.next_obs)
        return {"terms": term_sums, "seen_terms": seen_terms, "ended": ended,
                "quality": quality, "filtered": filtered, "corrected": corrected,
                "escaping": escaping}

    def _rollout_mean(self, lane: TeamLane, obs: torch.Tensor, t: int) -> torch.Tensor:
        """The policy's mean ``(W, N, 2)`` at rollout step ``t``; a recurrent one steps ``h``.

        The state is zeroed where an episode starts, and stored before the rollout's first
        step (``buffer.h0``) with the start flags, so that :meth:`_means` can unroll it again.
        """
        x, mask = lane.inputs(obs)
        if not self.policy.recurrent:
            return self.policy(x, mask)
        w, n, d = x.shape
        lane.buffer.starts[t] = torch.from_numpy(lane.starts)
        lane.h = lane.h * torch.from_numpy(~lane.starts).to(lane.h.dtype)[:, None, None]
        if t == 0:
            lane.buffer.h0.copy_(lane.h)
        flat_mask = None if mask is None else mask.reshape(w * n, -1)
        mean, h = self.policy.step(x.reshape(w * n, d), lane.h.reshape(w * n, -1), flat_mask)
        lane.h = h.reshape(w, n, -1)
        return mean.reshape(w, n, 2)

    def _minibatches(self, lane: TeamLane) -> list[torch.Tensor]:
        """One epoch's minibatches of a lane as flat indices into its ``T * W`` team-steps.

        Reactive: a random permutation in ``num_minibatches`` parts. Recurrent: whole
        sequences, a random split of the environments, each part with all ``T`` steps of its
        environments in time order (index ``t * W + e``), so :meth:`_means` can unroll them.
        """
        cfg = self.cfg
        if not self.policy.recurrent:
            perm = torch.randperm(cfg.num_steps * lane.n_envs, generator=self.gen)
            return list(torch.tensor_split(perm, cfg.num_minibatches))
        envs = torch.randperm(lane.n_envs, generator=self.gen)
        steps = torch.arange(cfg.num_steps).unsqueeze(1) * lane.n_envs
        return [(steps + part.unsqueeze(0)).reshape(-1)
                for part in torch.tensor_split(envs, cfg.num_minibatches)]

    def _means(self, lane: TeamLane, b_obs: torch.Tensor, b_mask: torch.Tensor | None,
               mb: torch.Tensor) -> torch.Tensor:
        """The policy's means ``(M, N, 2)`` on a lane's team-steps ``mb`` (:meth:`_minibatches`).

        ``b_obs``, ``b_mask``: the lane's flattened rollout in the layout
        (:meth:`TeamLane.inputs`).
        A recurrent policy unrolls each environment's rollout from its stored state, zeroed
        at episode starts (back-propagation through the whole rollout).
        """
        mask = None if b_mask is None else b_mask[mb]
        if not self.policy.recurrent:
            return self.policy(b_obs[mb], mask)
        t_len, n = self.cfg.num_steps, lane.spec.n_robots
        e = mb.numel() // t_len
        envs = mb[:e]  # the first step's indices are the environments
        starts = lane.buffer.starts[:, envs].repeat_interleave(n, dim=1)
        h0 = lane.buffer.h0[envs].reshape(e * n, -1)
        mean, _ = self.policy.unroll(b_obs[mb].reshape(t_len, e * n, -1), h0, starts,
                                     None if mask is None else mask.reshape(t_len, e * n, -1))
        return mean.reshape(t_len * e, n, 2)

    def compute_advantages(self, lane: TeamLane | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A lane's values in one batch, then GAE -> (values, advantages, returns).

        ``lane``: default the first (without ``team_sizes`` the only) one.
        """
        lane = self.lanes[0] if lane is None else lane
        buf, cfg = lane.buffer, self.cfg
        with torch.no_grad():
            values = self.value(*lane.inputs(buf.obs))
            last_value = self.value(*lane.inputs(buf.last_obs))
            terminal_values = torch.zeros_like(values)
            if bool(buf.truncated.any()):
                terminal_values[buf.truncated] = self.value(
                    *lane.inputs(buf.terminal_obs[buf.truncated]))
        advantages, returns = compute_gae(buf.rewards, values, buf.dones, buf.truncated,
                                          terminal_values, last_value, cfg.gamma, cfg.gae_lambda)
        return values, advantages, returns

    def update(self, values: Any, advantages: Any, returns: Any,
               lr: float, teacher_weight: float = 0.0) -> dict[str, float]:
        """E epochs of minibatch PPO on the flattened rollouts (B = T*W team-steps).

        ``values``, ``advantages``, ``returns``: :meth:`compute_advantages`'s, one tensor for
        a single lane or a list with one per lane. Each step's loss sums one minibatch of
        every lane, weighted by the lane's share of the worlds.
        ``teacher_weight`` > 0 adds the teacher anchor (:func:`train.anchor.anchor_loss`);
        during the ``value_warmup`` iterations only the value loss is minimised.
        """
        cfg = self.cfg
        if isinstance(values, torch.Tensor):
            values, advantages, returns = [values], [advantages], [returns]
        value_only = self.iteration < cfg.value_warmup
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        batches = [self._flat(lane, adv, ret)
                   for lane, adv, ret in zip(self.lanes, advantages, returns, strict=True)]
        sums = dict.fromkeys(("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac",
                              "teacher_mse", "filter_mse"), 0.0)
        count = 0
        policy_params = list(self.policy.parameters())
        value_params = list(self.value.parameters())
        for _epoch in range(cfg.update_epochs):
            parts = [self._minibatches(lane) for lane in self.lanes]
            for k in range(cfg.num_minibatches):
                loss = torch.zeros(())
                step = dict.fromkeys(sums, 0.0)
                for lane, b, mbs in zip(self.lanes, batches, parts, strict=True):
                    lane_loss, terms = self._loss(lane, b, mbs[k], value_only, teacher_weight)
                    loss = loss + lane.share * lane_loss
                    for key in step:
                        step[key] += lane.share * float(terms[key])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy_params, cfg.max_grad_norm)
                torch.nn.utils.clip_grad_norm_(value_params, cfg.max_grad_norm)
                self.optimizer.step()
                for key in sums:
                    sums[key] += step[key]
                count += 1
        stats = {f"losses/{k}": v / count for k, v in sums.items()}
        if self.lanes[0].anchor is None:
            stats["losses/teacher_mse"] = float("nan")
        if cfg.filter_anchor <= 0:
            stats["losses/filter_mse"] = float("nan")
        stats["losses/explained_variance"] = explained_variance(
            torch.cat([v.flatten() for v in values]).numpy(),
            torch.cat([r.flatten() for r in returns]).numpy())
        stats["charts/action_std"] = float(torch.exp(self.policy.log_std.detach()).mean())
        return stats

    def _flat(self, lane: TeamLane, advantages: torch.Tensor, returns: torch.Tensor
              ) -> dict[str, Any]:
        """A lane's rollout flattened to team-steps, its observations in the layout."""
        buf, n = lane.buffer, lane.spec.n_robots
        obs, mask = lane.inputs(buf.obs.reshape(-1, n, lane.spec.obs_dim))
        value_shape = (-1, n) if self.cfg.mode == "ippo" else (-1,)
        return {"obs": obs, "mask": mask, "actions": buf.actions.reshape(-1, n, 2),
                "logprobs": buf.logprobs.reshape(-1, n),
                "adv": advantages.reshape(value_shape), "ret": returns.reshape(value_shape),
                "teacher": buf.teacher.reshape(-1, n, 2),
                "filtered": buf.filtered_mean.reshape(-1, n, 2)}

    def _loss(self, lane: TeamLane, b: dict[str, Any], mb: torch.Tensor, value_only: bool,
              teacher_weight: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One lane's loss on its minibatch ``mb`` and its terms (for the statistics)."""
        cfg = self.cfg
        mean = self._means(lane, b["obs"], b["mask"], mb)
        mask = None if b["mask"] is None else b["mask"][mb]
        new_logprob = gaussian_log_prob(mean, self.policy.log_std, b["actions"][mb])
        terms = ppo_loss(cfg.mode, new_logprob, b["logprobs"][mb], b["adv"][mb],
                         self.value(b["obs"][mb], mask), b["ret"][mb],
                         gaussian_entropy(self.policy.log_std), cfg.clip_coef,
                         cfg.vf_coef, cfg.ent_coef, cfg.norm_adv)
        loss = terms.loss
        teacher_mse = anchor_loss(mean, b["teacher"][mb], lane.spec.v_max) \
            if lane.anchor is not None else torch.zeros(())
        filter_mse = anchor_loss(mean, b["filtered"][mb], lane.spec.v_max) \
            if cfg.filter_anchor > 0 else torch.zeros(())
        if value_only:
            loss = cfg.vf_coef * terms.v_loss
        else:
            if teacher_weight > 0:
                loss = loss + teacher_weight * teacher_mse
            if cfg.filter_anchor > 0:
                loss = loss + cfg.filter_anchor * filter_mse
        stats = {key: getattr(terms, key).detach() for key in
                 ("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac")}
        stats.update(teacher_mse=teacher_mse.detach(), filter_mse=filter_mse.detach())
        return loss, stats

    def validate(self) -> dict[str, float]:
        """The policy on validation200 (``val_*``; without the filter ``val_nofilter_*``).

        With ``team_sizes`` the other sizes are validated too, behind the filter
        (``val_n{N}_*``, validation200's scenes drawn for that N): the selection key averages
        success over all of them, and each size must meet the connectivity floor. Keeps
        ``best.pt`` (a full checkpoint) when the key improves. Validation time is not counted
        in ``elapsed`` (the training budget).
        """
        escape = self.cfg.escape()
        row = validate(self.policy, self.spec, self.safety, prefix="val", escape=escape)
        prefixes: tuple[str, ...] = ("val",)
        if self.safety is not None:
            row.update(validate(self.policy, self.spec, None, prefix="val_nofilter",
                                escape=escape))
            prefixes = ("val", "val_nofilter")
        sizes: tuple[str, ...] = ()
        for lane in self.lanes:
            if lane.spec.n_robots != self.spec.n_robots:
                prefix = f"val_n{lane.spec.n_robots}"
                row.update(validate(self.policy, lane.spec, self.safety, prefix=prefix,
                                    escape=escape))
                sizes = (*sizes, prefix)
        key = selection_key(row, prefixes, sizes)
        if key > self.best:
            self.best = key
            self.save_checkpoint(self.run_dir / BEST_NAME)
        print(f"validation200 at iteration {self.iteration}: " + " ".join(
            f"{k}={v:.3f}" for k, v in row.items()) + f" (best success {self.best[1]:.3f})",
            file=sys.stderr, flush=True)
        return row

    def done(self) -> bool:
        """Whether the step or time budget is spent."""
        if self.iteration >= self.cfg.num_iterations:
            return True
        return self.cfg.time_budget > 0 and self.elapsed >= self.cfg.time_budget

    def train(self, max_iterations: int | None = None) -> TrainSummary:
        """Run iterations until the budget (or ``max_iterations`` more) is spent; checkpoint."""
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        logger = RunLogger(self.run_dir, cfg.tensorboard, self.iteration)
        bar = None
        if cfg.progress_bar:
            from tqdm import tqdm

            bar = tqdm(total=cfg.num_iterations * cfg.batch_size, initial=self.global_step,
                       unit="step", unit_scale=True, dynamic_ncols=True)
        env_total = learn_total = 0.0
        start_iteration = self.iteration
        try:
            while not self.done():
                if max_iterations is not None and self.iteration - start_iteration >= \
                        max_iterations:
                    break
                lr = self.learning_rate()
                teacher_weight = self.teacher_weight()
                smoothness = self.smoothness_factor()
                goal_fraction = self.goal_fraction()
                t0 = time.perf_counter()
                stats = self.collect_rollout()
                t1 = time.perf_counter()
                values, advantages, returns = zip(
                    *(self.compute_advantages(lane) for lane in self.lanes), strict=True)
                stats.update(self.update(list(values), list(advantages), list(returns), lr,
                                         teacher_weight))
                t2 = time.perf_counter()
                self.iteration += 1
                env_s, learn_s = t1 - t0, t2 - t1
                env_total += env_s
                learn_total += learn_s
                self.elapsed += t2 - t0
                stats.update({
                    "iteration": self.iteration, "global_step": self.global_step,
                    "time/elapsed": self.elapsed, "charts/learning_rate": lr,
                    "charts/smoothness_factor": smoothness,
                    "charts/teacher_weight": teacher_weight,
                    "charts/goal_fraction": goal_fraction,
                    "time/sps": cfg.batch_size / (t2 - t0),
                    "time/env_sps": cfg.batch_size / max(env_s, 1e-9),
                    "time/env_s": env_s, "time/learn_s": learn_s,
                })
                if cfg.eval_every and self.iteration % cfg.eval_every == 0:
                    stats.update(self.validate())
                logger.write(stats)
                if bar is not None:
                    recent = np.mean(self.recent_success) if self.recent_success else float("nan")
                    bar.update(cfg.batch_size)
                    bar.set_postfix(it=self.iteration, sps=f"{stats['time/sps']:.0f}",
                                    success=f"{recent:.2f}")
                if self.iteration % cfg.checkpoint_every == 0:
                    self.save_checkpoint()
            self.save_checkpoint()
        finally:
            logger.close()
            if bar is not None:
                bar.close()
        onnx_path = None
        if cfg.export_at_end and self.done():
            from mrnav_ros.train.export import export_checkpoint

            best = self.run_dir / BEST_NAME
            source = best if cfg.eval_every and best.is_file() else self.checkpoint_path
            onnx_path = export_checkpoint(source, self.run_dir / "policy.onnx")
        return TrainSummary(self.run_dir, self.iteration, self.iteration - start_iteration,
                            self.global_step, self.elapsed, env_total, learn_total, onnx_path)
