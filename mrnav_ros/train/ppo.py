"""PPO for the robot team (paper Sec. III-C, Algorithm 1), in three modes, read top to bottom.

Order of this file is the order things run: the config (:class:`PPOConfig`), the Gaussian
helpers, GAE (:func:`compute_gae`), the clipped losses of the three modes (:func:`ppo_loss`),
the rollout buffer, and the training loop (:class:`PPOTrainer`: collect -> GAE -> update ->
log -> checkpoint).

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
and the E x minibatch updates). Measured with W=16, T=128, N=3 (2048 team-steps per
iteration) on a 2-core machine shared with other jobs: env 0.21 s + learn 0.50 s per iteration
at 2 torch threads (about 2.9k team-steps/s), learn 0.69 s at 1 thread; with the cores
oversubscribed (load about 5) and OpenMP spin-waiting, learn took 8-11 s at 2 threads and
0.7-1.1 s at 1 thread (see ``torch_threads`` and :mod:`mrnav_ros.train`).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import os
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import clip_action
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import (
    SPEC_FIELDS_CHECKED,
    ConfigError,
    TeamSpec,
    dataclass_from_mapping,
    load_yaml_mapping,
    spec_differences,
)
from mrnav_ros.train.anchor import TeacherAnchor, anchor_loss
from mrnav_ros.train.checkpoints import (
    BEST_NAME,
    CHECKPOINT_NAME,
    checkpoint_config,
    config_safety_filter,
    load_checkpoint,
)
from mrnav_ros.train.networks import (
    FRAMES,
    RobotPolicy,
    TeamValue,
    gaussian_entropy,
    gaussian_log_prob,
    numpy_obs,
)
from mrnav_ros.train.validation import selection_key, validate

MODES = ("joint", "mappo", "ippo")
"""The PPO variants selected by ``PPOConfig.mode``."""
REWARD_TERMS = ("total", "efficiency", "goal", "collision", "connectivity", "smoothness")
"""Fields of ``core.reward.RewardTerms`` that the world reports per step in ``terms``."""
"""File name of the (single, atomically replaced) checkpoint in a run directory."""
PAPER_TEAM_STEPS = 24000 * 16 * 128
"""The paper's budget: I = 24000 iterations of W = 16 workers x T = 128 steps (Sec. IV-A)."""


# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class PPOConfig:
    """Every training constant, with its source (paper Sec. IV-A where it gives one)."""

    mode: str = "joint"
    """PPO variant: joint (paper, one ratio per team-step), mappo or ippo (see module doc)."""
    seed: int = 1
    """Seed of torch (init, sampling, minibatches) and of the world; same seed -> same run."""
    total_steps: int = PAPER_TEAM_STEPS
    """Budget in team-steps (one step of one team); default = paper I*W*T = 49,152,000."""
    time_budget: float = 0.0
    """Budget in wall-clock seconds of training (summed over resumes); 0 = no time limit."""
    num_envs: int = 16
    """W, workers = batched worlds stepped together (paper Sec. IV-A)."""
    num_steps: int = 128
    """T, rollout steps per worker per iteration (paper Sec. IV-A; not the episode length)."""
    sim_config: str = ""
    """Simulator YAML (world: scenes, episode horizon, noise; see mrnav_ros.sim.world).

    "" = the package's config/sim.yaml, or BatchedWorld's defaults (pool of random scenes,
    horizon 256 steps = 128 s) where there is none. The world's seed is always ``seed``.
    """
    update_epochs: int = 4
    """E, epochs over each rollout (paper Sec. IV-A)."""
    num_minibatches: int = 4
    """Minibatches per epoch (paper silent; CleanRL ppo_continuous_action default)."""
    learning_rate: float = 2.5e-4
    """Adam step size for the first part of training (paper Sec. IV-A, lr_theta = lr_phi)."""
    learning_rate_late: float = 5e-5
    """Adam step size for the rest of training (paper Sec. IV-A: the second half)."""
    lr_switch: float = 0.5
    """Fraction of the budget (steps or time, whichever is further) at which lr drops (paper)."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL; Engstrom et al. 2020, "Implementation matters in deep RL")."""
    gamma: float = 0.99
    """Discount factor (paper silent; common default, Schulman et al. 2017)."""
    gae_lambda: float = 0.95
    """GAE lambda (paper silent; Schulman et al. 2016 GAE, common default)."""
    clip_coef: float = 0.2
    """PPO clipping epsilon (Schulman et al. 2017)."""
    ent_coef: float = 0.0
    """Entropy bonus weight (paper silent; 0 as in CleanRL's continuous-action PPO)."""
    vf_coef: float = 0.5
    """Value loss weight (CleanRL default); the value has its own parameters, see max_grad_norm."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to policy and value parameters separately (CleanRL value).

    Algorithm 1 of the paper updates theta on L_pi and phi on L_V separately; with disjoint
    parameters one Adam over both is the same thing, and clipping each network's gradient on
    its own keeps a large value loss from shrinking the policy step.
    """
    reward_scale: float = 0.01
    """Factor on the team reward before GAE, so value targets are of order 1 (ours).

    Episode returns here span about [-200, 200] (r_collision = -100, w_g * r_goal = 100).
    Adam moves each weight by about lr per step, so an unscaled value head needs thousands of
    iterations just to reach that range (measured: explained variance stayed at 0 for 40
    iterations). With advantage normalisation the policy update does not depend on this factor.
    Logged returns and reward terms are unscaled.
    """
    smoothness_warmup: float = 0.5
    """Fraction of the budget over which the smoothness weight ramps from 0 to w_p (ours).

    Measured: with the paper's w_p = 5 from the start, the random initial policy pays about
    w_p * pi/2 = 7.85 per step for direction changes, so ending the episode in a -100 crash
    beats surviving, and within 30 iterations every episode ended in a collision after 1.6
    steps. The trainer therefore learns on r_e + R_g + R_c + R_f + s * R_p with s rising
    linearly from 0 to 1 over this fraction of the budget (steps or time, whichever is further),
    then the paper's reward unchanged. 0 disables the warm-up. Logged returns and terms are the
    paper's (unshaped) reward.
    """
    goal_curriculum: float = 0.3
    """Fraction of the budget over which the goal curriculum runs (ours; 0 = off).

    The world's ``goal_fraction`` (``mrnav_ros.sim.world``) rises linearly from
    ``goal_curriculum_start`` to 1 over this fraction of the budget (steps or time, whichever
    is further), then stays at 1: the paper's scenes unchanged. Early goals lie that share of
    the way from the start to the scene's goal. Measured without it (joint, 1M team-steps):
    the policy first learns to avoid collisions by barely moving (77 % timeouts, centroid
    progress 0.08 m per 10 steps) and never sees a success, so the +100 goal reward never
    enters the value.
    """
    goal_curriculum_start: float = 0.2
    """The goal fraction at the start of the goal curriculum (ours)."""
    collision_bootstrap: bool = True
    """Bootstrap V(terminal_obs) after a COLLISION instead of treating it as terminal (ours).

    The paper's reward pays ``r_e = -0.5`` plus ``w_p * R_p`` (up to -5 pi) every step and
    ``r_collision = -100`` once. If a collision is a terminal state (value 0), a policy whose
    expected future per-step reward is below about -1 (gamma = 0.99) is better off crashing:
    measured with ``collision_bootstrap=false``, the joint run's episodes shrank to 7 steps
    with 98 % collisions after 7M team-steps (success 1-4 %), the policy crashing on purpose
    as the smoothness weight ramped up. With the bootstrap a crash is worth
    ``-100 + gamma V(s_T)``: the penalty is paid and the future is not forfeited, as if the
    team had to go on from where it hit. The world still ends the episode (new scene), so
    every collision is one penalised event and the data stay the paper's episodes.
    """
    norm_adv: bool = True
    """Normalize advantages per minibatch to zero mean, unit std (CleanRL; Schulman baselines)."""
    init_std: float = 0.2
    """Initial action sigma as a fraction of v_max (ours; paper: sigma is learned).

    Measured (joint, goal curriculum, 0.9M team-steps): 0.2 reached training success 0.87-0.90
    where 0.5 reached 0.74-0.78; with 0.5 the random early motion (0.35 m/s per axis) makes the
    robots, which start 0.3-1 m apart, collide with each other within about 7 steps.
    """
    policy_frame: str = "goal"
    """Input frame of both networks' encoders: goal (ours) or body (paper), see networks.FRAMES.

    ``goal``: inside the network each robot's observation is first turned about the robot so
    that the team's goal (seen from the centroid) lies along +x, and the action is turned
    back. The world is the same in every direction, so the policy's job is the same at every
    heading; in the body frame the network must learn that from data. Measured (joint PPO,
    seed 2, the same recipe otherwise): validation200 success 0.73 after 12.1M team-steps
    with ``goal``, against 0.28 for the best ``body`` checkpoint (6.55M team-steps). Block and
    narrow_passageway passed in 20 of 20 heading draws with the shipped ``goal`` policy (seed
    3), in 55 % with a ``body`` checkpoint (seed 1). Checkpoints written before this field
    existed are ``body``.
    """
    safety_margin: float = -1.0
    """Lidar safety filter in the loop: its margin [m]; < 0 = off (ours; not in the paper).

    When on, every command the policy samples passes through
    :class:`mrnav_ros.core.safety.SafetyFilter` before the world executes it, as it will on the
    robot. PPO's ratios still use the sampled action: the filter is part of the environment
    the policy learns in. A policy trained with it should be run with it (the export sidecar
    records it and the runtime applies it by default).
    """
    safety_project: int = 4
    """Safety filter: sliding projections on the tightest constraints (SafetyFilter.n_project)."""
    safety_teammates: bool = True
    """Safety filter: also cap the approach speed towards teammates (SafetyFilter.teammates)."""
    init_from: str = ""
    """Checkpoint (file or run directory) whose policy and value weights start this run (ours).

    "" = a fresh initialisation. The optimizer, schedules and curricula start anew. For
    fine-tuning: the checkpoint's policy frame and the team-spec fields that define the
    observation and action (``core.spec.SPEC_FIELDS_CHECKED``) must match this run's; the
    others (reward weights, dt, arena, d) may differ; the differences are printed at the
    start (the run's own team spec is in its checkpoints and sidecar).
    """
    teacher_coef: float = 0.0
    """Weight of the teacher anchor at the start: MSE / v_max^2 to the teacher (ours; 0 = off).

    Every rollout state is labelled by the map-aware teacher (:mod:`mrnav_ros.train.anchor`)
    and the update adds ``w * mean(((mu(o) - a_teacher) / v_max)^2)`` to the PPO loss, with
    ``w`` falling linearly from ``teacher_coef`` to 0 over ``teacher_decay`` of the budget:
    a decaying imitation term that keeps fine-tuning from undoing the distillation.
    """
    teacher_decay: float = 0.5
    """Fraction of the budget over which the teacher anchor's weight falls to 0 (ours)."""
    value_warmup: int = 0
    """Iterations at the start that update only the value (the policy is frozen; ours).

    A fine-tune from distilled weights starts with an untrained critic; its first advantages
    are noise, and PPO steps on them undo the distillation. The warm-up fits the critic to the
    distilled policy's returns first.
    """
    eval_every: int = 0
    """Iterations between validation200 evaluations that keep ``best.pt`` (ours; 0 = never).

    The deterministic policy is evaluated with the run's safety filter and, when that is on,
    also without it; ``best.pt`` keeps the best mean success, then mean efficiency
    (:func:`mrnav_ros.train.validation.selection_key`).
    """
    torch_threads: int = 2
    """torch.set_num_threads for rollout inference and learning (the machines have 2 cores).

    With the cores idle 2 threads learn about 1.3x faster than 1. On a machine whose cores are
    oversubscribed by other jobs use 1: there 2 threads were up to 2x slower than 1 even with
    the passive OpenMP waiting that :mod:`mrnav_ros.train` sets (and 5-25x slower without it).
    """
    checkpoint_every: int = 50
    """Checkpoint every this many iterations and at the end (resume loses at most this many)."""
    export_at_end: bool = True
    """Export the policy to <run_dir>/policy.onnx (+ policy.json) when training ends."""
    tensorboard: bool = True
    """Write TensorBoard scalars under <run_dir>/tb (progress.csv is always written)."""
    progress_bar: bool = True
    """Show a tqdm progress bar with steps/s and the recent success rate."""

    def __post_init__(self) -> None:
        """Reject invalid values with a message naming the field."""
        checks = {
            "mode": self.mode in MODES,
            "total_steps": self.total_steps >= 1,
            "time_budget": math.isfinite(self.time_budget) and self.time_budget >= 0,
            "num_envs": self.num_envs >= 1,
            "num_steps": self.num_steps >= 1,
            "update_epochs": self.update_epochs >= 1,
            "num_minibatches": 1 <= self.num_minibatches <= self.num_envs * self.num_steps,
            "learning_rate": self.learning_rate > 0,
            "learning_rate_late": self.learning_rate_late > 0,
            "lr_switch": 0 <= self.lr_switch <= 1,
            "adam_eps": self.adam_eps > 0,
            "gamma": 0 <= self.gamma <= 1,
            "gae_lambda": 0 <= self.gae_lambda <= 1,
            "clip_coef": self.clip_coef > 0,
            "ent_coef": self.ent_coef >= 0,
            "vf_coef": self.vf_coef >= 0,
            "reward_scale": math.isfinite(self.reward_scale) and self.reward_scale > 0,
            "smoothness_warmup": 0 <= self.smoothness_warmup <= 1,
            "goal_curriculum": 0 <= self.goal_curriculum <= 1,
            "goal_curriculum_start": 0 < self.goal_curriculum_start <= 1,
            "max_grad_norm": self.max_grad_norm > 0,
            "init_std": self.init_std > 0,
            "policy_frame": self.policy_frame in FRAMES,
            "safety_margin": math.isfinite(self.safety_margin),
            "safety_project": self.safety_project >= 0,
            "teacher_coef": math.isfinite(self.teacher_coef) and self.teacher_coef >= 0,
            "teacher_decay": 0 < self.teacher_decay <= 1,
            "value_warmup": self.value_warmup >= 0,
            "eval_every": self.eval_every >= 0,
            "torch_threads": self.torch_threads >= 1,
            "checkpoint_every": self.checkpoint_every >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                extra = f" (one of {list(MODES)})" if name == "mode" else ""
                raise ConfigError(f"train config: invalid value {name}={getattr(self, name)!r}"
                                  f"{extra}")

    def safety_filter(self) -> SafetyFilter | None:
        """The safety filter the rollout applies, or None when ``safety_margin < 0``."""
        return config_safety_filter(self.to_dict())

    # Derived sizes, computed once and named (CleanRL).
    @property
    def batch_size(self) -> int:
        """Team-steps per iteration, W * T."""
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        """Team-steps per minibatch (torch.tensor_split: sizes differ by at most one)."""
        return self.batch_size // self.num_minibatches

    @property
    def num_iterations(self) -> int:
        """Iterations needed for ``total_steps`` (rounded up)."""
        return -(-self.total_steps // self.batch_size)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> "PPOConfig":
        """Build a config from a mapping; unknown keys and wrong types raise ConfigError."""
        return dataclass_from_mapping(cls, data, source, "train config")

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> "PPOConfig":
        """Load ``config/train.yaml`` (or ``path``; key ``train:``), then apply overrides."""
        if path is None:
            from mrnav_ros.resources import config_path

            path = config_path("train.yaml")
        data = load_yaml_mapping(path)
        unknown_top = sorted(set(data) - {"train"})
        if "train" not in data or unknown_top:
            raise ConfigError(f"{path}: expected a single top-level key 'train', "
                              f"got {sorted(data)}")
        merged = dict(data["train"] or {})
        merged.update(overrides)
        return cls.from_dict(merged, source=str(path))


def config_field_docs() -> dict[str, str]:
    """First line of the docstring under each PPOConfig field (for --help and the tests)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(PPOConfig))
    body = tree.body[0].body  # type: ignore[attr-defined]
    out: dict[str, str] = {}
    for prev, node in zip(body, body[1:], strict=False):
        if isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name) and \
                isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            out[prev.target.id] = str(node.value.value).strip().split("\n")[0]
    return out


# --------------------------------------------------------------------------------------------
# GAE and the clipped losses
# --------------------------------------------------------------------------------------------
def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    truncated: torch.Tensor,
    terminal_values: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation (Schulman et al. 2016) with episode ends.

    Args:
        rewards: ``(T, W)`` team reward r_t of the transition o_t -> o_{t+1}.
        values: ``(T, W)`` V(o_t), or ``(T, W, N)`` per-robot values (IPPO).
        dones: ``(T, W)`` the episode ended at step t (any reason); o_{t+1} is then the
            first observation of the next episode.
        truncated: ``(T, W)`` the episode ended at step t and is bootstrapped from its terminal
            observation (TIMEOUT; and COLLISION with ``PPOConfig.collision_bootstrap``).
        terminal_values: same shape as ``values``: V(terminal_obs_t), read where truncated.
        last_value: ``(W)`` or ``(W, N)``: V(o_T) after the last step.

    Returns ``(advantages, returns)`` shaped like ``values``; returns = advantages + values.
    The one-step target is ``r_t + gamma * V(o_{t+1})`` while running,
    ``r_t + gamma * V(terminal_obs_t)`` where truncated and ``r_t`` at other ends (SUCCESS);
    the lambda-recursion never crosses an episode end.
    """
    extra = values.dim() - rewards.dim()
    if extra not in (0, 1) or values.shape[:2] != rewards.shape:
        raise ValueError(f"values {tuple(values.shape)} must be rewards' shape "
                         f"{tuple(rewards.shape)} (+ a robot axis)")
    if truncated.shape != dones.shape or dones.shape != rewards.shape:
        raise ValueError("rewards, dones and truncated must have the same shape")
    if bool((truncated.bool() & ~dones.bool()).any()):
        raise ValueError("truncated must imply done")

    def per_value(x: torch.Tensor) -> torch.Tensor:
        x = x.to(values.dtype)
        return x.unsqueeze(-1) if extra else x

    r, d, tr = per_value(rewards), per_value(dones), per_value(truncated)
    n_steps = rewards.shape[0]
    advantages = torch.zeros_like(values)
    last_gae = torch.zeros_like(last_value, dtype=values.dtype)
    for t in reversed(range(n_steps)):
        next_value = last_value if t == n_steps - 1 else values[t + 1]
        # Where done: bootstrap from the terminal observation only where truncated.
        next_value = torch.where(d[t] > 0, tr[t] * terminal_values[t], next_value)
        delta = r[t] + gamma * next_value - values[t]
        last_gae = delta + gamma * gae_lambda * (1.0 - d[t]) * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


class LossTerms(NamedTuple):
    """The PPO loss of one minibatch and its diagnostics (all scalar tensors)."""

    loss: torch.Tensor
    pg_loss: torch.Tensor
    v_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clipfrac: torch.Tensor


def ppo_loss(
    mode: str,
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    new_value: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    clip_coef: float,
    vf_coef: float,
    ent_coef: float,
    norm_adv: bool,
) -> LossTerms:
    """Clipped surrogate + value loss for one minibatch of M team-steps of N robots.

    Args:
        mode: ``joint``, ``mappo`` or ``ippo``.
        new_logprob, old_logprob: ``(M, N)`` per-robot log pi(a_i|o_i).
        advantages: ``(M,)`` team advantages (joint, mappo) or ``(M, N)`` (ippo).
        new_value, returns: ``(M,)`` (joint, mappo) or ``(M, N)`` (ippo).
        entropy: scalar mean per-robot policy entropy (the bonus weight is ``ent_coef``).

    joint: ``ratio (M,) = exp(sum_i logratio_i)``; mappo/ippo: ``ratio (M, N)`` with the
    advantage broadcast over robots (mappo) or per robot (ippo); in all modes
    ``pg_loss = mean(max(-A * ratio, -A * clip(ratio, 1 - eps, 1 + eps)))``,
    ``v_loss = 0.5 * mean((V - R)^2)``, ``loss = pg - ent_coef * H + vf_coef * v_loss``.
    approx_kl is the k3 estimator ``mean((ratio - 1) - log ratio)`` of the ratio the mode clips.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if new_logprob.dim() != 2 or new_logprob.shape != old_logprob.shape:
        raise ValueError("log-probs must be (M, N) and equal in shape")
    want = new_logprob.shape if mode == "ippo" else new_logprob.shape[:1]
    for name, x in (("advantages", advantages), ("new_value", new_value), ("returns", returns)):
        if x.shape != want:
            raise ValueError(f"{mode}: {name} must have shape {tuple(want)}, got {tuple(x.shape)}")
    if norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    logratio = new_logprob - old_logprob
    if mode == "joint":
        logratio = logratio.sum(dim=-1)
    elif mode == "mappo":
        advantages = advantages.unsqueeze(-1)
    ratio = torch.exp(logratio)
    clipped = torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    pg_loss = torch.max(-advantages * ratio, -advantages * clipped).mean()
    v_loss = 0.5 * ((new_value - returns) ** 2).mean()
    loss = pg_loss - ent_coef * entropy + vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    return LossTerms(loss, pg_loss, v_loss, entropy.detach(), approx_kl, clipfrac)


def explained_variance(predicted: np.ndarray, target: np.ndarray) -> float:
    """1 - Var(target - predicted) / Var(target); NaN when the target has no variance."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - predicted)) / var


# --------------------------------------------------------------------------------------------
# Rollout buffer
# --------------------------------------------------------------------------------------------
class RolloutBuffer:
    """One iteration's data, (T, W, ...) torch tensors; values are filled in after collection."""

    def __init__(self, cfg: PPOConfig, spec: TeamSpec) -> None:
        """Preallocate for T = num_steps, W = num_envs, N robots."""
        t, w, n, d = cfg.num_steps, cfg.num_envs, spec.n_robots, spec.obs_dim
        self.obs = torch.zeros(t, w, n, d)
        self.actions = torch.zeros(t, w, n, 2)
        self.logprobs = torch.zeros(t, w, n)
        self.rewards = torch.zeros(t, w)
        self.dones = torch.zeros(t, w, dtype=torch.bool)
        self.truncated = torch.zeros(t, w, dtype=torch.bool)
        self.terminal_obs = torch.zeros(t, w, n, d)
        """Pre-reset observations, stored only where truncated (for the TIMEOUT bootstrap)."""
        self.last_obs = torch.zeros(w, n, d)
        self.teacher = torch.zeros(t, w, n, 2)
        """The teacher's action on every state (filled only with the teacher anchor on)."""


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


def git_revision() -> str:
    """``git rev-parse HEAD`` of this source tree, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def budget_progress(cfg: PPOConfig, iteration: int, elapsed: float) -> float:
    """Fraction of the budget spent: steps or time, whichever is further along."""
    progress = iteration / cfg.num_iterations
    if cfg.time_budget > 0:
        progress = max(progress, elapsed / cfg.time_budget)
    return progress


LOG_KEYS = (
    "iteration", "global_step", "time/elapsed", "charts/learning_rate",
    "charts/smoothness_factor", "charts/goal_fraction",
    "charts/episodes", "charts/episode_return", "charts/episode_length",
    "charts/success_rate", "charts/collision_rate", "charts/timeout_rate",
    "charts/connectivity", "charts/efficiency",
    *(f"reward/{k}" for k in REWARD_TERMS),
    "losses/pg_loss", "losses/v_loss", "losses/entropy", "losses/approx_kl",
    "losses/clipfrac", "losses/explained_variance", "charts/action_std",
    "time/sps", "time/env_sps", "time/env_s", "time/learn_s",
    "charts/safety_filtered", "charts/teacher_weight", "losses/teacher_mse",
    *(f"{p}_{k}" for p in ("val", "val_nofilter")
      for k in ("success", "collision", "efficiency", "connectivity")),
)
"""Columns of progress.csv, which are also the TensorBoard tags (x-axis: global_step)."""


class RunLogger:
    """progress.csv (appended across resumes) and TensorBoard scalars for one run directory."""

    def __init__(self, run_dir: Path, tensorboard: bool, iteration: int) -> None:
        """Open the logs at ``iteration``, dropping rows and TB events logged after it.

        On resume those are the iterations run after the last checkpoint (they are run again);
        for a new run (iteration 0) they are a stale run's logs in the same directory.
        """
        self.csv_path = run_dir / "progress.csv"
        self._purge_step: int | None = None
        if self.csv_path.exists():
            self._truncate_csv(iteration)
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._file = self.csv_path.open("a", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=LOG_KEYS)
        if new:
            self._csv.writeheader()
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=self._purge_step)

    def _truncate_csv(self, iteration: int) -> None:
        """Keep the header and the rows up to ``iteration`` (rows logged after the checkpoint)."""
        with self.csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if int(r["iteration"]) <= iteration]
        self._purge_step = int(kept[-1]["global_step"]) + 1 if kept else 0
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=LOG_KEYS)
            writer.writeheader()
            writer.writerows(kept)
        os.replace(tmp, self.csv_path)

    def write(self, row: Mapping[str, float]) -> None:
        """Append one iteration's row and its scalars."""
        self._csv.writerow({k: row.get(k, float("nan")) for k in LOG_KEYS})
        self._file.flush()
        if self._tb is not None:
            step = int(row["global_step"])
            for key in LOG_KEYS[2:]:
                value = row.get(key, float("nan"))
                if math.isfinite(value):
                    self._tb.add_scalar(key, value, step)

    def close(self) -> None:
        """Flush and close both logs."""
        self._file.close()
        if self._tb is not None:
            self._tb.close()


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
        self.policy = RobotPolicy(spec, init_std=cfg.init_std, frame=cfg.policy_frame)
        self.value = TeamValue(spec, centralized=cfg.mode != "ippo", frame=cfg.policy_frame)
        self.init_spec_changes: list[str] = []
        """Team-spec fields this fine-tune changed from its ``init_from`` checkpoint."""
        if cfg.init_from and load_init:
            self._load_initial_weights(cfg.init_from)
        self.safety = cfg.safety_filter()
        """The lidar safety filter between sampled and executed actions (None: off)."""
        self.optimizer = torch.optim.Adam(
            [*self.policy.parameters(), *self.value.parameters()],
            lr=cfg.learning_rate, eps=cfg.adam_eps,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed)
        """Generator for action noise and minibatch permutations (saved in checkpoints)."""
        self.world = self.make_world(spec, cfg.num_envs, cfg.seed)
        self.next_obs = numpy_obs(self.world.reset(seed=cfg.seed)).clone()
        self.iteration = 0
        self.global_step = 0
        self.elapsed = 0.0
        self.episode_return = np.zeros(cfg.num_envs)
        self.episode_length = np.zeros(cfg.num_envs, dtype=np.int64)
        self.recent_success: deque[float] = deque(maxlen=100)
        self.buffer = RolloutBuffer(cfg, spec)
        self.anchor = TeacherAnchor(self.world, spec) if cfg.teacher_coef > 0 else None
        """The teacher's labels of the rollout states (None: ``teacher_coef`` is 0)."""
        self.best: tuple[float, float] = (-1.0, -1.0)
        """The best validation key so far (``best.pt``)."""

    def _load_initial_weights(self, source: str) -> None:
        """Copy policy and value weights from the checkpoint ``source`` (``init_from``)."""
        path = Path(source)
        path = path / CHECKPOINT_NAME if path.is_dir() else path
        if not path.is_file():
            raise ConfigError(f"init_from: {path}: no checkpoint there")
        state = load_checkpoint(path)
        theirs = TeamSpec.from_dict(state["team_spec"], source=str(path))
        labels = ("checkpoint", "this run")
        diffs = spec_differences(theirs.to_dict(), self.spec, SPEC_FIELDS_CHECKED, labels)
        if diffs:
            raise ConfigError(f"init_from: {path} was trained for another team (observation "
                              f"or action): " + "; ".join(diffs))
        # Reward weights, dt, arena or d may change: fine-tuning under another reward.
        self.init_spec_changes = spec_differences(theirs.to_dict(), self.spec, labels=labels)
        if self.init_spec_changes:
            print(f"init_from: {path}: team spec changes: " + "; ".join(self.init_spec_changes),
                  file=sys.stderr, flush=True)
        saved = checkpoint_config(state)
        for key in ("policy_frame", "mode"):
            mine = getattr(self.cfg, key)
            if key == "mode":
                # ippo's value sees one robot, the others' see the team: shapes differ.
                if (saved.get(key) == "ippo") != (mine == "ippo"):
                    raise ConfigError(f"init_from: {path} has mode {saved.get(key)!r}, its "
                                      f"value network does not fit mode {mine!r}")
            elif saved.get(key, "body") != mine:
                raise ConfigError(f"init_from: {path} has {key}={saved.get(key, 'body')!r}, "
                                  f"this run {mine!r}")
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
        """Everything needed to continue this run."""
        get_state = getattr(self.world, "get_state", None)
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
            "world_state": get_state() if callable(get_state) else None,
            "next_obs": self.next_obs.clone(),
            "episode_return": self.episode_return.copy(),
            "episode_length": self.episode_length.copy(),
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
        set_state = getattr(self.world, "set_state", None)
        if state["world_state"] is not None and callable(set_state):
            set_state(state["world_state"])
            self.next_obs = state["next_obs"].clone()
            self.episode_return = state["episode_return"].copy()
            self.episode_length = state["episode_length"].copy()
        else:
            seed = resume_world_seed(cfg.seed, self.iteration)
            self.next_obs = numpy_obs(self.world.reset(seed=seed)).clone()
        self.recent_success.extend(state["recent_success"])
        self.best = tuple(state.get("best", (-1.0, -1.0)))
        if self.anchor is not None:
            self.anchor.refresh(np.arange(cfg.num_envs))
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

    def collect_rollout(self) -> dict[str, float]:
        """Step the W worlds T times with the shared policy (all robots in one batch)."""
        cfg, buf = self.cfg, self.buffer
        if cfg.goal_curriculum > 0:
            if not hasattr(self.world, "goal_fraction"):
                raise ConfigError("goal_curriculum needs a world with a goal_fraction "
                                  "attribute (BatchedWorld); set goal_curriculum: 0")
            self.world.goal_fraction = self.goal_fraction()
        term_sums = dict.fromkeys(REWARD_TERMS, 0.0)
        ended: list[tuple[float, int, int]] = []
        quality: dict[str, list[float]] = {"connectivity": [], "efficiency": []}
        log_std = self.policy.log_std.detach()
        std = torch.exp(log_std)
        smooth_cut = 1.0 - self.smoothness_factor()
        filtered = 0.0
        for t in range(cfg.num_steps):
            obs = self.next_obs
            if self.anchor is not None:
                buf.teacher[t] = torch.from_numpy(self.anchor.labels())
            with torch.no_grad():
                mean = self.policy(obs)
                action = mean + std * torch.randn(mean.shape, generator=self.gen)
                logprob = gaussian_log_prob(mean, log_std, action)
            executed = action.numpy()
            if self.safety is not None:
                executed = self.safety.apply(executed, obs.numpy(), self.spec)
                filtered += float(np.count_nonzero(
                    np.abs(executed - clip_action(action.numpy(), self.spec.v_max)).max(-1)
                    > 1e-6))
            out = self.world.step(executed)
            reward = np.asarray(out.reward, dtype=np.float64)
            done = np.asarray(out.done, dtype=bool)
            truncated = np.asarray(out.truncated, dtype=bool) & done
            if cfg.collision_bootstrap:
                # Bootstrapped like a timeout (see PPOConfig.collision_bootstrap).
                truncated |= done & (np.asarray(out.status) == EpisodeStatus.COLLISION)
            buf.obs[t] = obs
            buf.actions[t] = action
            buf.logprobs[t] = logprob
            train_reward = reward - smooth_cut * np.asarray(out.terms.get("smoothness", 0.0))
            buf.rewards[t] = torch.as_tensor(train_reward * cfg.reward_scale,
                                             dtype=torch.float32)
            buf.dones[t] = torch.as_tensor(done)
            buf.truncated[t] = torch.as_tensor(truncated)
            if truncated.any():
                buf.terminal_obs[t, truncated] = numpy_obs(np.asarray(out.terminal_obs)[truncated])
            for key in REWARD_TERMS:
                if key in out.terms:
                    term_sums[key] += float(np.sum(out.terms[key]))
            self.episode_return += reward
            self.episode_length += 1
            if self.anchor is not None and done.any():
                self.anchor.refresh(np.flatnonzero(done))
            if done.any():
                status = np.asarray(out.status)
                for w in np.flatnonzero(done):
                    ended.append((self.episode_return[w], self.episode_length[w], int(status[w])))
                    if int(status[w]) == EpisodeStatus.SUCCESS:
                        for key in quality:
                            if hasattr(out, key):
                                quality[key].append(float(np.asarray(getattr(out, key))[w]))
                self.episode_return[done] = 0.0
                self.episode_length[done] = 0
            self.next_obs = numpy_obs(out.obs).clone()
        buf.last_obs.copy_(self.next_obs)
        self.global_step += cfg.batch_size
        n = cfg.batch_size
        stats = {f"reward/{k}": (v / n if k in out.terms else float("nan"))
                 for k, v in term_sums.items()}
        stats["charts/episodes"] = float(len(ended))
        stats["charts/safety_filtered"] = (filtered / (n * self.spec.n_robots)
                                           if self.safety is not None else float("nan"))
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
        for key, values in quality.items():
            stats[f"charts/{key}"] = float(np.mean(values)) if values else nan
        return stats

    def compute_advantages(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Values of the whole rollout in one batch, then GAE -> (values, advantages, returns)."""
        buf, cfg = self.buffer, self.cfg
        with torch.no_grad():
            values = self.value(buf.obs)
            last_value = self.value(buf.last_obs)
            terminal_values = torch.zeros_like(values)
            if bool(buf.truncated.any()):
                terminal_values[buf.truncated] = self.value(buf.terminal_obs[buf.truncated])
        advantages, returns = compute_gae(buf.rewards, values, buf.dones, buf.truncated,
                                          terminal_values, last_value, cfg.gamma, cfg.gae_lambda)
        return values, advantages, returns

    def update(self, values: torch.Tensor, advantages: torch.Tensor, returns: torch.Tensor,
               lr: float, teacher_weight: float = 0.0) -> dict[str, float]:
        """E epochs of minibatch PPO on the flattened rollout (B = T*W team-steps).

        ``teacher_weight`` > 0 adds the teacher anchor (:func:`train.anchor.anchor_loss`);
        during the ``value_warmup`` iterations only the value loss is minimised.
        """
        cfg, buf = self.cfg, self.buffer
        value_only = self.iteration < cfg.value_warmup
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        n, d = self.spec.n_robots, self.spec.obs_dim
        b_obs = buf.obs.reshape(-1, n, d)
        b_actions = buf.actions.reshape(-1, n, 2)
        b_logprobs = buf.logprobs.reshape(-1, n)
        value_shape = (-1, n) if cfg.mode == "ippo" else (-1,)
        b_adv, b_ret = advantages.reshape(value_shape), returns.reshape(value_shape)
        b_teacher = buf.teacher.reshape(-1, n, 2)
        sums = dict.fromkeys(("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac",
                              "teacher_mse"), 0.0)
        count = 0
        policy_params = list(self.policy.parameters())
        value_params = list(self.value.parameters())
        for _epoch in range(cfg.update_epochs):
            perm = torch.randperm(cfg.batch_size, generator=self.gen)
            for mb in torch.tensor_split(perm, cfg.num_minibatches):
                mean = self.policy(b_obs[mb])
                new_logprob = gaussian_log_prob(mean, self.policy.log_std, b_actions[mb])
                terms = ppo_loss(cfg.mode, new_logprob, b_logprobs[mb], b_adv[mb],
                                 self.value(b_obs[mb]), b_ret[mb],
                                 gaussian_entropy(self.policy.log_std), cfg.clip_coef,
                                 cfg.vf_coef, cfg.ent_coef, cfg.norm_adv)
                loss = terms.loss
                teacher_mse = anchor_loss(mean, b_teacher[mb], self.spec.v_max) \
                    if self.anchor is not None else torch.zeros(())
                if value_only:
                    loss = cfg.vf_coef * terms.v_loss
                elif teacher_weight > 0:
                    loss = loss + teacher_weight * teacher_mse
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy_params, cfg.max_grad_norm)
                torch.nn.utils.clip_grad_norm_(value_params, cfg.max_grad_norm)
                self.optimizer.step()
                for key in sums:
                    term = teacher_mse if key == "teacher_mse" else getattr(terms, key)
                    sums[key] += float(term.detach())
                count += 1
        stats = {f"losses/{k}": v / count for k, v in sums.items()}
        if self.anchor is None:
            stats["losses/teacher_mse"] = float("nan")
        stats["losses/explained_variance"] = explained_variance(
            values.flatten().numpy(), returns.flatten().numpy())
        stats["charts/action_std"] = float(torch.exp(self.policy.log_std.detach()).mean())
        return stats

    def validate(self) -> dict[str, float]:
        """The policy on validation200 (``val_*``; without the filter ``val_nofilter_*``).

        Keeps ``best.pt`` (a full checkpoint) when the selection key improves. Validation
        time is not counted in ``elapsed`` (the training budget).
        """
        row = validate(self.policy, self.spec, self.safety, prefix="val")
        prefixes: tuple[str, ...] = ("val",)
        if self.safety is not None:
            row.update(validate(self.policy, self.spec, None, prefix="val_nofilter"))
            prefixes = ("val", "val_nofilter")
        key = selection_key(row, prefixes)
        if key > self.best:
            self.best = key
            self.save_checkpoint(self.run_dir / BEST_NAME)
        print(f"validation200 at iteration {self.iteration}: " + " ".join(
            f"{k}={v:.3f}" for k, v in row.items()) + f" (best {self.best[0]:.3f})",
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
                values, advantages, returns = self.compute_advantages()
                stats.update(self.update(values, advantages, returns, lr, teacher_weight))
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
