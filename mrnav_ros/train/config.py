"""The PPO trainer's config: every training constant in one dataclass, with its source.

:class:`PPOConfig` is read from ``config/train.yaml`` (key ``train:``) and overridden by
``mrnav-train``'s options, one per field (:func:`config_field_docs` gives their help). The
docstring under each field says where its value comes from: the paper (Lin et al., Sec. IV-A),
CleanRL, or ours (with why). Unknown keys and meaningless values are refused with the field's
name.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mrnav_ros.core.escape import EscapeConfig
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import (
    ConfigError,
    dataclass_from_mapping,
    load_yaml_mapping,
    parse_overrides,
    parse_team_sizes,
)
from mrnav_ros.sim.teacher import TeacherConfig
from mrnav_ros.train.checkpoints import config_escape, config_safety_filter
from mrnav_ros.train.networks import FRAMES

__all__ = ["MODES", "PAPER_TEAM_STEPS", "PPOConfig", "TEACHER_SENSING", "config_field_docs"]

MODES = ("joint", "mappo", "ippo")
"""The PPO variants selected by ``PPOConfig.mode``."""
TEACHER_SENSING = ("map", "seen")
"""What the teacher anchor may plan on (``PPOConfig.teacher_sensing``)."""
PAPER_TEAM_STEPS = 24000 * 16 * 128
"""The paper's budget: I = 24000 iterations of W = 16 workers x T = 128 steps (Sec. IV-A)."""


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
    hidden: int = 0
    """Size of the policy's recurrent state h (``RecurrentRobotPolicy``, a GRU; 0 = reactive).

    A recurrent policy carries one h per robot through the rollout, zeroed where an episode
    starts; the update keeps each environment's rollout whole (minibatches are sets of
    environments, unrolled from the state stored at the rollout's start: CleanRL's recurrent
    PPO), so ``num_minibatches`` may not exceed ``num_envs``. With ``init_from`` it must match
    the checkpoint's. The value stays reactive: it sees the whole team's observation.
    """
    team_sizes: str = ""
    """Team sizes to train on together, ``"2-6"`` or ``"2 3 5"`` (ours; "" = the team spec's N).

    The ``num_envs`` worlds are split as evenly as the count allows into one
    ``BatchedWorld`` per size, each with the team spec's constants at that N and its
    connectivity rule (the spec's own at the spec's N, ``core.spec.default_connectivity``
    at the others). Policy and value read the largest team's observation layout, smaller
    teams padded with their teammate slots masked (``core.observation.pad_teammates``), so
    their shared teammate layers average over the teammates there are; every update step
    takes a minibatch from each size, weighted by its share of the worlds. Validation runs
    validation200 at every size, and the export serves the sizes' range.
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

    "" = a fresh initialisation. An exported model (``.onnx`` with its sidecar) gives the
    policy only, the value starts fresh (see ``value_warmup``). The optimizer, schedules and
    curricula start anew. For
    fine-tuning: the checkpoint's policy frame and the team-spec fields that define the
    observation and action (``core.spec.SPEC_FIELDS_CHECKED``) must match this run's; the
    others (reward weights, dt, arena, d) may differ; the differences are printed at the
    start (the run's own team spec is in its checkpoints and sidecar).
    """
    init_from_std: float = 0.0
    """A fine-tune's action sigma at its start, as a fraction of v_max (ours; 0 = keep the sigma
    of the ``init_from`` weights).

    PPO shrinks sigma as it converges (the shipped stage 2: 0.043 m/s, 6 % of v_max), and a
    fine-tune from such weights explores little; a larger start widens it again.
    """
    teacher_coef: float = 0.0
    """Weight of the teacher anchor at the start: MSE / v_max^2 to the teacher (ours; 0 = off).

    Every rollout state is labelled by the teacher (:mod:`mrnav_ros.train.anchor`;
    ``teacher_sensing``)
    and the update adds ``w * mean(((mu(o) - a_teacher) / v_max)^2)`` to the PPO loss, with
    ``w`` falling linearly from ``teacher_coef`` to 0 over ``teacher_decay`` of the budget:
    a decaying imitation term that keeps fine-tuning from undoing the distillation.
    """
    teacher_decay: float = 0.5
    """Fraction of the budget over which the teacher anchor's weight falls to 0 (ours)."""
    teacher_sensing: str = "map"
    """What the anchor's teacher plans on: ``map`` (the scene) or ``seen`` (what the team's
    lidar rays have hit this episode, :mod:`mrnav_ros.sim.sensed_teacher`; ours).

    A student distilled from the ``seen`` teacher keeps that teacher as its anchor. Labels
    stop once the anchor's weight is 0.
    """
    teacher_options: str = ""
    """The anchor teacher's ``TeacherConfig`` overrides, ``KEY=VALUE`` separated by spaces
    (as ``mrnav-distill --teacher-options``; "" = its defaults)."""
    filter_penalty: float = 0.0
    """Training-only cost of the safety filter's corrections (ours; 0 = off).

    Each team-step's training reward loses ``filter_penalty * sum_i |a_exec,i - a_i| / v_max``,
    where ``a_i`` is robot i's sampled command (norm-clipped to v_max) and ``a_exec,i`` what the
    filter let through. A policy trained behind the filter otherwise learns to lean on it: the
    filter turns its grazing approaches into near misses, so no collision penalty ever teaches
    it to keep its distance, and without the filter it collides. Logged rewards and returns
    stay the paper's. Needs ``safety_margin >= 0``.
    """
    filter_anchor: float = 0.0
    """Weight of the filter anchor: MSE / v_max^2 of the policy's mean to its filtered mean
    (ours; 0 = off).

    Every rollout state is labelled with what the safety filter makes of the policy's own mean
    command there, ``SafetyFilter.apply(clip(mu(o)), o)``, and the update adds
    ``filter_anchor * mean(((mu(o) - label) / v_max)^2)`` to the PPO loss. Where the filter
    lets the mean through the label is the mean itself; where it corrects it, the policy is
    pulled to the corrected command. A policy whose mean needs no correction drives the same
    with and without the filter. Needs ``safety_margin >= 0``.
    """
    unfiltered_fraction: float = 0.0
    """Fraction of the rollout's environments stepped without the safety filter (ours; 0 = all
    behind it).

    The first ``round(unfiltered_fraction * num_envs)`` environments execute the sampled
    command unfiltered (norm-clipped to v_max), so that the rollout visits the states that the
    policy reaches on its own, where the filter would have stepped in. With ``filter_anchor``
    those states are labelled too, with what the filter would make of the policy's mean there
    (the DAgger argument, applied to the filter). Needs ``safety_margin >= 0``.
    """
    stall_escape: bool = False
    """Train behind the stall escape (:mod:`mrnav_ros.core.escape`, its defaults; ours).

    Every rollout step the escape reads each team's centroid and goal and, while a stall
    lasts, turns the goal that the policy sees (o_g) towards its virtual goal, as the runtime
    does for a model whose sidecar records the escape. The reward and the episode keep the
    real goal. Validation runs the escape too, and the export records it. A resumed run starts
    the escape's per-team state afresh.
    """
    value_warmup: int = 0
    """Iterations at the start that update only the value (the policy is frozen; ours).

    A fine-tune from distilled weights starts with an untrained critic; its first advantages
    are noise, and PPO steps on them undo the distillation. The warm-up fits the critic to the
    distilled policy's returns first.
    """
    eval_every: int = 0
    """Iterations between validation200 evaluations that keep ``best.pt`` (ours; 0 = never).

    The deterministic policy is evaluated with the run's safety filter and, when that is on,
    also without it; ``best.pt`` keeps the best by connectivity floor met (-0.05), then mean
    success, then mean efficiency (:func:`mrnav_ros.train.validation.selection_key`).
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
            "init_from_std": math.isfinite(self.init_from_std) and self.init_from_std >= 0,
            "teacher_coef": math.isfinite(self.teacher_coef) and self.teacher_coef >= 0,
            "teacher_decay": 0 < self.teacher_decay <= 1,
            "teacher_sensing": self.teacher_sensing in TEACHER_SENSING,
            "teacher_options": _overrides_ok(self.teacher_options),
            "hidden": self.hidden >= 0,
            "team_sizes": _team_sizes_ok(self.team_sizes, self.num_envs),
            "num_minibatches_recurrent": (self.hidden == 0
                                          or self.num_minibatches <= self._fewest_envs()),
            "value_warmup": self.value_warmup >= 0,
            "filter_penalty": (math.isfinite(self.filter_penalty) and self.filter_penalty >= 0
                               and (self.filter_penalty == 0 or self.safety_margin >= 0)),
            "filter_anchor": (math.isfinite(self.filter_anchor) and self.filter_anchor >= 0
                              and (self.filter_anchor == 0 or self.safety_margin >= 0)),
            "unfiltered_fraction": (0 <= self.unfiltered_fraction <= 1
                                    and (self.unfiltered_fraction == 0
                                         or self.safety_margin >= 0)),
            "eval_every": self.eval_every >= 0,
            "torch_threads": self.torch_threads >= 1,
            "checkpoint_every": self.checkpoint_every >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                extra = f" (one of {list(MODES)})" if name == "mode" else ""
                if name == "num_minibatches_recurrent":
                    raise ConfigError(f"train config: a recurrent policy (hidden="
                                      f"{self.hidden}) keeps each environment's rollout whole, "
                                      f"so num_minibatches ({self.num_minibatches}) may not "
                                      f"exceed the environments of one team size "
                                      f"({self._fewest_envs()} of num_envs={self.num_envs})")
                raise ConfigError(f"train config: invalid value {name}={getattr(self, name)!r}"
                                  f"{extra}")

    def _fewest_envs(self) -> int:
        """The fewest worlds any one team size gets (``num_envs`` split over ``team_sizes``)."""
        try:
            count = max(1, len(parse_team_sizes(self.team_sizes)))
        except ConfigError:
            count = 1
        return self.num_envs // count

    def sizes(self, spec_n: int) -> tuple[int, ...]:
        """The team sizes this run trains on: ``team_sizes``, or ``(spec_n,)`` when it is ""."""
        return parse_team_sizes(self.team_sizes) or (int(spec_n),)

    def teacher(self) -> TeacherConfig:
        """The anchor teacher's config: the defaults with ``teacher_options`` applied."""
        return parse_overrides(TeacherConfig(), self.teacher_options.split(), "teacher_options")

    def safety_filter(self) -> SafetyFilter | None:
        """The safety filter the rollout applies, or None when ``safety_margin < 0``."""
        return config_safety_filter(self.to_dict())

    def escape(self) -> EscapeConfig | None:
        """The stall escape the rollout runs behind, or None when ``stall_escape`` is off."""
        return config_escape(self.to_dict())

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


def _team_sizes_ok(text: str, num_envs: int) -> bool:
    """Whether ``text`` names team sizes (``team_sizes``), with a world for each."""
    try:
        sizes = parse_team_sizes(text)
    except ConfigError:
        return False
    return len(sizes) <= num_envs


def _overrides_ok(text: str) -> bool:
    """Whether ``text`` is valid ``TeacherConfig`` overrides (``teacher_options``)."""
    try:
        parse_overrides(TeacherConfig(), text.split(), "teacher_options")
    except (ValueError, TypeError):
        return False
    return True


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
