"""DAgger: distil the map-aware teacher into the paper's robot-level policy.

The student is the exact :class:`~mrnav_ros.train.networks.RobotPolicy` the PPO trainer trains
and :mod:`mrnav_ros.train.export` exports (same observation, same action, same ONNX interface);
the teacher is :mod:`mrnav_ros.sim.teacher`, which knows the map and labels any state. One
iteration (Ross et al. 2011, "A reduction of imitation learning to no-regret online learning"):

1. **Roll out** ``num_envs`` environments of the training pool for ``num_steps`` steps. In each
   environment and step the executed team action is the teacher's with probability ``beta``,
   else the student's mean (``beta = beta0 * beta_decay ** iteration``): at first the data
   follows the teacher, then the student's own states, which is what corrects compounding
   error and resolves the left-or-right cases that a plain regression would average.
2. **Label** every visited robot state with the teacher's action, whoever acted.
3. **Aggregate** the rows into one data set (every row is kept, up to ``max_rows``; then the
   oldest go first).
4. **Fit** the student by mean squared error on ``updates`` minibatches drawn from all of it.
   The own-velocity part o_v is zeroed in a ``vel_dropout`` fraction of the rows: o_v is the
   last command, which predicts the next one well, and a student that leans on it copies its
   own mistakes (causal confusion, de Haan et al. 2019). :func:`vel_reliance` measures it.

The teacher is the planner (:mod:`mrnav_ros.sim.teacher`) on the map or on what the team has
sensed (``teacher_sensing``), or, with ``teacher_model``, an exported model behind its command
gain and its safety filter (:mod:`mrnav_ros.train.model_teacher`): distilling the shield, and
the gain, into a student that starts from that model's own checkpoint (``init_from``, with its
mean head times ``init_gain``).

Every ``eval_every`` iterations the student is evaluated on the validation200 suite with the
deterministic mean and no safety filter, and ``best.pt`` keeps the best by (success,
efficiency). A student of a model teacher is validated as it is deployed, behind the model's
recorded stall escape, without and with its recorded filter, and selected on both
(:func:`~mrnav_ros.train.validation.selection_key`).

``checkpoint.pt`` is written atomically every ``checkpoint_every`` iterations; a run resumes
from it with ``mrnav-distill --resume RUN_DIR`` (the aggregated rows live in
``RUN_DIR/data.npz``; without that file the run goes on with an empty data set). Checkpoints
carry a PPO config and a fresh value network, so ``mrnav-train --init-from RUN_DIR/best.pt``
fine-tunes the student with the paper's PPO.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mrnav_ros.console import console_main
from mrnav_ros.core.observation import clip_action, obs_slices
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import ConfigError, TeamSpec, parse_overrides
from mrnav_ros.sim.sensed_teacher import SensedTeacherFields
from mrnav_ros.sim.teacher import TeacherConfig
from mrnav_ros.sim.teacher_fields import TeacherFields
from mrnav_ros.sim.world import BatchedWorld, SceneSource
from mrnav_ros.train.checkpoints import BEST_NAME, CHECKPOINT_NAME, load_init_checkpoint
from mrnav_ros.train.model_teacher import ModelTeacher
from mrnav_ros.train.networks import RobotPolicy, TeamValue, make_policy
from mrnav_ros.train.sequences import RowData, SequenceData
from mrnav_ros.train.validation import NO_SELECTION, selection_key, stored_selection, validate

__all__ = ["DistillConfig", "DistillTrainer", "export_student", "main", "vel_reliance"]

DATA_NAME = "data.npz"
FORMAT = "mrnav_ros.train.checkpoint"


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Settings of a DAgger run (ours; see the module docstring)."""

    seed: int = 1
    num_envs: int = 32
    """Environments rolled out per iteration."""
    num_steps: int = 64
    """Steps per environment per iteration."""
    iterations: int = 300
    beta0: float = 1.0
    """Probability that the teacher acts, at iteration 0."""
    beta_decay: float = 0.9
    """Factor on beta per iteration."""
    updates: int = 100
    """Minibatches per iteration."""
    minibatch: int = 1024
    """Robot rows per minibatch."""
    learning_rate: float = 1e-3
    learning_rate_late: float = 2e-4
    """Learning rate over the second half of the iterations."""
    vel_dropout: float = 0.5
    """Fraction of training rows whose o_v is zeroed."""
    max_rows: int = 3_000_000
    """Largest data set kept [robot rows]; the oldest rows go first beyond it."""
    pool_size: int = 1024
    pool_seed: int = 0
    symmetries: bool = True
    horizon: int = 256
    eval_every: int = 10
    """Iterations between validation200 evaluations (0: never)."""
    checkpoint_every: int = 5
    time_budget: float = 0.0
    """Seconds of training; 0 = no limit."""
    torch_threads: int = 2
    policy_frame: str = "goal"
    """The student's input frame (as PPOConfig.policy_frame)."""
    hidden: int = 0
    """The student's memory: 0 the paper's reactive RobotPolicy, else a RecurrentRobotPolicy
    with a hidden state of this size, trained on sequences."""
    sequence: int = 32
    """Steps per training sequence of a recurrent student (truncated BPTT); must divide
    ``num_steps``."""
    teacher_sensing: str = "map"
    """What the teacher plans on: the map (``map``), what the team has sensed this episode
    (``seen``) or what each robot has sensed itself (``own``;
    :mod:`mrnav_ros.sim.sensed_teacher`)."""
    teacher_model: str = ""
    """An exported model (``.onnx`` with its sidecar) that labels the states instead of the
    planner: its command at its recorded gain behind its safety filter
    (:mod:`mrnav_ros.train.model_teacher`); empty: the planner."""
    teacher_margin: float = -1.0
    """The clearance [m] of the filter the model teacher's labels are computed behind;
    negative: the filter its sidecar records."""
    init_from: str = ""
    """A checkpoint whose policy starts the student (same ``hidden`` and ``policy_frame``);
    empty: a fresh network."""
    init_gain: float = 1.0
    """Factor on the starting policy's mean head (a student that starts at a teacher's command
    gain)."""

    def __post_init__(self) -> None:
        """Reject meaningless values with a message naming the field."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "policy_frame":
                if value not in ("goal", "body"):
                    raise ConfigError(f"DistillConfig.policy_frame: goal or body, got {value!r}")
                continue
            if f.name == "teacher_sensing":
                if value not in ("map", "seen", "own"):
                    raise ConfigError(f"DistillConfig.teacher_sensing: map, seen or own, got "
                                      f"{value!r}")
                continue
            if f.name in ("teacher_model", "init_from"):
                if not isinstance(value, str):
                    raise ConfigError(f"DistillConfig.{f.name}: a path, got {value!r}")
                continue
            if f.name == "teacher_margin":
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or not math.isfinite(value):
                    raise ConfigError(f"DistillConfig.teacher_margin: invalid value {value!r}")
                continue
            if f.type in ("int", int):
                least = 0 if f.name in ("seed", "eval_every", "pool_seed", "hidden") else 1
                ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) \
                    and value >= least
            elif f.type in ("bool", bool):
                ok = isinstance(value, bool)
            else:
                ok = isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and math.isfinite(value) and value >= 0
            if not ok:
                raise ConfigError(f"DistillConfig.{f.name}: invalid value {value!r}")
        if not self.init_gain > 0:
            raise ConfigError(f"DistillConfig.init_gain: must be > 0, got {self.init_gain!r}")
        if self.teacher_model and self.teacher_sensing != "map":
            raise ConfigError("DistillConfig: teacher_model replaces the planner; leave "
                              f"teacher_sensing at map (got {self.teacher_sensing!r})")
        if self.hidden and self.num_steps % self.sequence:
            raise ConfigError(f"DistillConfig.sequence: {self.sequence} does not divide "
                              f"num_steps {self.num_steps}")
        for name in ("beta0", "beta_decay", "vel_dropout"):
            if getattr(self, name) > 1:
                raise ConfigError(f"DistillConfig.{name}: must be in [0, 1], got "
                                  f"{getattr(self, name)!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (checkpoints, config.yaml)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> DistillConfig:
        """Build from a dict; unknown keys are an error naming ``source``."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown distill keys {unknown}")
        return cls(**dict(data))


def vel_reliance(policy: RobotPolicy, batch: dict[str, np.ndarray],
                 spec: TeamSpec) -> tuple[float, float]:
    """``(mse, mse with o_v zeroed)`` of ``policy`` on a data ``batch`` against its labels.

    A student that ignores o_v scores the same both ways; one that copies its last command
    gets much worse without it.
    """
    vel = obs_slices(spec).vel
    with torch.no_grad():
        full = student_loss(policy, batch).item()
        blind = dict(batch, obs=batch["obs"].copy())
        blind["obs"][..., vel] = 0.0
        zeroed = student_loss(policy, blind).item()
    return full, zeroed


def student_loss(policy: RobotPolicy, batch: dict[str, np.ndarray]) -> torch.Tensor:
    """Mean squared error of the student's means against the labels of ``batch``.

    Rows (``obs (B, D)``) for a reactive student; sequences (``obs (L, S, D)``, ``starts``,
    ``h0``) unrolled from their stored state for a recurrent one.
    """
    obs = torch.as_tensor(batch["obs"])
    labels = torch.as_tensor(batch["labels"])
    if getattr(policy, "recurrent", False):
        mean, _ = policy.unroll(obs, torch.as_tensor(batch["h0"]),
                                torch.as_tensor(batch["starts"]))
    else:
        mean = policy(obs)
    return torch.mean((mean - labels) ** 2)


class DistillTrainer:
    """One DAgger run: ``train()`` runs it to its budget, checkpointing as it goes."""

    def __init__(self, cfg: DistillConfig, spec: TeamSpec, run_dir: str | Path,
                 teacher: TeacherConfig | None = None, command: list[str] | None = None,
                 init: bool = True) -> None:
        """A new run (``init``: start the student from ``cfg.init_from``; a resume does not)."""
        self.cfg = cfg
        self.spec = spec
        self.teacher_cfg = teacher or TeacherConfig()
        self.run_dir = Path(run_dir)
        self.command = list(command or [])
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.policy = make_policy(spec, frame=cfg.policy_frame, hidden=cfg.hidden)
        self.value = TeamValue(spec, centralized=True, frame=cfg.policy_frame)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=cfg.learning_rate)
        self.iteration = 0
        self.elapsed = 0.0
        self.best: tuple[float, float, float] = NO_SELECTION
        self.history: list[dict[str, float]] = []
        self.data: RowData | SequenceData = (
            SequenceData(spec.obs_dim, cfg.hidden, cfg.sequence, cfg.max_rows) if cfg.hidden
            else RowData(spec.obs_dim, cfg.max_rows))
        self.world = BatchedWorld(
            spec, cfg.num_envs, scenes=SceneSource.pool(cfg.pool_size, seed=cfg.pool_seed,
                                                        symmetries=cfg.symmetries),
            horizon=cfg.horizon, seed=cfg.seed, backend="fused")
        self.teacher: TeacherFields | SensedTeacherFields | ModelTeacher
        if cfg.teacher_model:
            self.teacher = ModelTeacher(cfg.teacher_model, spec, cfg.num_envs,
                                        cfg.teacher_margin)
        elif cfg.teacher_sensing != "map":
            self.teacher = SensedTeacherFields(spec, cfg.num_envs, self.teacher_cfg,
                                               cfg.teacher_sensing)
        else:
            self.teacher = TeacherFields(spec, cfg.num_envs, self.teacher_cfg)
        if init and cfg.init_from:
            self._init_student(Path(cfg.init_from), cfg.init_gain)
        self.obs = self.world.reset(seed=cfg.seed)
        self._assign(np.arange(cfg.num_envs))
        # The student's state per robot (recurrent students) and the episode-start flags.
        self.h = torch.zeros(cfg.num_envs * spec.n_robots, max(cfg.hidden, 1))
        self.starts = np.ones(cfg.num_envs, np.bool_)

    def _init_student(self, path: Path, gain: float) -> None:
        """Start the student from the policy of the checkpoint ``path``, mean head x ``gain``."""
        state, path, _ = load_init_checkpoint(path, self.spec, self.cfg.hidden,
                                              self.cfg.policy_frame)
        try:
            self.policy.load_state_dict(state["policy"])
        except RuntimeError as exc:
            raise ConfigError(f"init_from: {path}: {exc}") from None
        with torch.no_grad():
            self.policy.mean_head.weight.mul_(gain)
            self.policy.mean_head.bias.mul_(gain)

    @property
    def validation_prefixes(self) -> tuple[str, ...]:
        """The validations a checkpoint is selected on.

        ``val`` (no filter), and ``fval`` (behind the deployed filter) for the student of a
        model teacher that records one: what :meth:`validate` reports.
        """
        return ("val", "fval") if self._deploy_safety is not None else ("val",)

    @property
    def _deploy_safety(self) -> SafetyFilter | None:
        """The filter the student is deployed with: a model teacher's recorded one, else none."""
        return self.teacher.deploy_safety if isinstance(self.teacher, ModelTeacher) else None

    # --- the story: rollout, label, aggregate, fit ------------------------------------------
    def _assign(self, envs: np.ndarray) -> None:
        """Install the teacher's fields of the scenes the environments ``envs`` now run."""
        for e in envs:
            self.teacher.assign(int(e), self.world.scenario(int(e)),
                                np.asarray(self.world.goal[e], np.float64),
                                key=int(self.world.scene_of[e]))

    @property
    def checkpoint_path(self) -> Path:
        """``<run_dir>/checkpoint.pt``."""
        return self.run_dir / CHECKPOINT_NAME

    @property
    def beta(self) -> float:
        """Probability that the teacher acts in this iteration."""
        return self.cfg.beta0 * self.cfg.beta_decay ** self.iteration

    def rollout(self) -> dict[str, float]:
        """Steps 1-2: roll out the beta-mixture and return its rows' statistics.

        A recurrent student carries its state through the rollout (and from one rollout to
        the next), zeroed where an episode starts, whoever acts: its state follows what its
        robot observes.
        """
        cfg, spec = self.cfg, self.spec
        e_n, n = cfg.num_envs, spec.n_robots
        obs_out = np.empty((cfg.num_steps, e_n, n, spec.obs_dim), np.float32)
        lab_out = np.empty((cfg.num_steps, e_n, n, 2), np.float32)
        starts_out = np.empty((cfg.num_steps, e_n), np.bool_)
        length = cfg.sequence if cfg.hidden else cfg.num_steps
        h0_out = np.empty((cfg.num_steps // length, e_n, n, self.h.shape[-1]), np.float32)
        wins = ends = 0
        for t in range(cfg.num_steps):
            labels = (self.teacher.actions(self.obs, self.starts)
                      if isinstance(self.teacher, ModelTeacher)
                      else self.teacher.actions(self.world.positions, self.world.headings))
            obs_out[t], lab_out[t], starts_out[t] = self.obs, labels, self.starts
            keep = torch.as_tensor(np.repeat(~self.starts, n), dtype=torch.float32)
            self.h = self.h * keep.unsqueeze(-1)
            if t % length == 0:
                h0_out[t // length] = self.h.numpy().reshape(e_n, n, -1)
            mine = self._student(self.obs)
            teach = self.rng.random(e_n) < self.beta
            out = self.world.step(np.where(teach[:, None, None], labels, mine))
            self.starts = out.done.copy()
            if out.done.any():
                done = np.flatnonzero(out.done)
                ends += len(done)
                wins += int((out.status[done] == 1).sum())
                self._assign(done)
            self.obs = out.obs
        self.data.add(obs_out, lab_out, starts_out, h0_out)
        return {"rollout_episodes": float(ends),
                "rollout_success": wins / ends if ends else float("nan")}

    def _student(self, obs: np.ndarray) -> np.ndarray:
        """The student's clipped mean actions ``(E, N, 2)``; a recurrent one advances ``h``."""
        rows = torch.as_tensor(obs.reshape(-1, self.spec.obs_dim))
        with torch.no_grad():
            if self.policy.recurrent:
                mean, self.h = self.policy.step(rows, self.h)
            else:
                mean = self.policy(rows)
        return clip_action(mean.numpy(), self.spec.v_max).reshape(obs.shape[:-1] + (2,))

    def fit(self) -> dict[str, float]:
        """Step 4: MSE on minibatches drawn from the whole data set, o_v dropped out.

        A recurrent student's minibatch is whole sequences (about ``minibatch`` steps),
        unrolled from their stored states: truncated back-propagation through time.
        """
        cfg = self.cfg
        lr = cfg.learning_rate if self.iteration < cfg.iterations // 2 \
            else cfg.learning_rate_late
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        vel = obs_slices(self.spec).vel
        losses = []
        self.policy.train()
        for _ in range(cfg.updates):
            batch = self.data.sample(self.rng, cfg.minibatch)
            drop = self.rng.random(batch["obs"].shape[:-1]) < cfg.vel_dropout
            batch["obs"][drop, vel] = 0.0
            loss = student_loss(self.policy, batch)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
        self.policy.eval()
        full, zeroed = vel_reliance(self.policy, self.data.sample(self.rng, 8192), self.spec)
        return {"loss": float(np.mean(losses)), "mse": full, "mse_without_vel": zeroed,
                "rows": float(self.data.steps), "lr": lr}

    def validate(self) -> dict[str, float]:
        """The student on validation200 (deterministic mean, no safety filter).

        A model teacher's student runs behind the teacher's recorded escape, and again behind
        its recorded filter (``fval_*``), as it is deployed.
        """
        if not isinstance(self.teacher, ModelTeacher):
            return validate(self.policy, self.spec, horizon=self.cfg.horizon)
        escape = self.teacher.escape
        row = validate(self.policy, self.spec, horizon=self.cfg.horizon, escape=escape)
        if self._deploy_safety is not None:
            row.update(validate(self.policy, self.spec, safety=self._deploy_safety,
                                escape=escape, horizon=self.cfg.horizon, prefix="fval"))
        return row

    def train(self) -> dict[str, float]:
        """Run iterations until the budget; checkpoint and log as it goes."""
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        row: dict[str, float] = {}
        start = time.monotonic() - self.elapsed
        while self.iteration < cfg.iterations:
            if cfg.time_budget and time.monotonic() - start >= cfg.time_budget:
                break
            t0 = time.monotonic()
            row = {"iteration": float(self.iteration), "beta": self.beta,
                   **self.rollout(), **self.fit()}
            self.iteration += 1
            if cfg.eval_every and self.iteration % cfg.eval_every == 0:
                row.update(self.validate())
                key = selection_key(row, self.validation_prefixes)
                if key > self.best:
                    self.best = key
                    self._save(self.run_dir / BEST_NAME, data=False)
            self.elapsed = time.monotonic() - start
            row["elapsed"] = self.elapsed
            row["seconds"] = time.monotonic() - t0
            self.history.append(row)
            print("mrnav-distill: " + " ".join(f"{k}={v:.4g}" for k, v in row.items()),
                  file=sys.stderr, flush=True)
            if self.iteration % cfg.checkpoint_every == 0 or self.iteration == cfg.iterations:
                self._save(self.run_dir / CHECKPOINT_NAME, data=True)
        self._save(self.run_dir / CHECKPOINT_NAME, data=True)
        return row

    # --- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue (the data set is saved beside it)."""
        return {
            "format": FORMAT, "format_version": 1, "kind": "distill",
            # A PPO config, so that mrnav-train --init-from and mrnav-eval --checkpoint read it.
            "config": {"mode": "joint", "policy_frame": self.cfg.policy_frame,
                       "hidden": self.cfg.hidden, **self._deployment()},
            "distill": self.cfg.to_dict(), "teacher": self.teacher_cfg.to_dict(),
            "teacher_model": (self.teacher.describe() if isinstance(self.teacher, ModelTeacher)
                              else None),
            "team_spec": self.spec.to_dict(), "command": self.command,
            "iteration": self.iteration, "elapsed": self.elapsed, "best": list(self.best),
            "history": self.history,
            "policy": self.policy.state_dict(), "value": self.value.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "world_state": self.world.get_state() if hasattr(self.world, "get_state") else None,
        }

    def _deployment(self) -> dict[str, Any]:
        """What the student is deployed with, as PPO config keys (``mrnav-export`` records it).

        A model teacher's filter and escape, else no filter.
        """
        safety = self._deploy_safety
        if safety is None:
            return {"safety_margin": -1.0, "stall_escape": False}
        assert isinstance(self.teacher, ModelTeacher)
        return {"safety_margin": float(safety.margin), "safety_project": int(safety.n_project),
                "safety_teammates": bool(safety.teammates),
                "stall_escape": self.teacher.escape is not None}

    def _save(self, path: Path, data: bool) -> None:
        """Write ``path`` (and the data set) atomically."""
        tmp = path.with_suffix(".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)
        if data:
            tmp_data = self.run_dir / (DATA_NAME + ".tmp.npz")
            self.data.save(tmp_data)
            os.replace(tmp_data, self.run_dir / DATA_NAME)

    @classmethod
    def resume(cls, run_dir: str | Path, **changes: Any) -> DistillTrainer:
        """Continue the run in ``run_dir`` (``changes``: budget fields such as iterations)."""
        from mrnav_ros.train.checkpoints import load_checkpoint

        run_dir = Path(run_dir)
        state = load_checkpoint(run_dir / CHECKPOINT_NAME)
        if state.get("kind") != "distill":
            raise ConfigError(f"{run_dir}: not a distillation checkpoint")
        cfg = DistillConfig.from_dict({**state["distill"], **changes}, source=str(run_dir))
        spec = TeamSpec.from_dict(state["team_spec"], source=str(run_dir))
        trainer = cls(cfg, spec, run_dir, TeacherConfig(**{
            k: tuple(v) if isinstance(v, list) else v for k, v in state["teacher"].items()}),
            command=state["command"], init=False)
        trainer.policy.load_state_dict(state["policy"])
        trainer.value.load_state_dict(state["value"])
        trainer.optimizer.load_state_dict(state["optimizer"])
        trainer.iteration = int(state["iteration"])
        trainer.elapsed = float(state["elapsed"])
        trainer.best = stored_selection(state["best"])
        trainer.history = list(state["history"])
        trainer.rng.bit_generator.state = json.loads(state["numpy_rng"])
        data = run_dir / DATA_NAME
        if data.is_file():
            trainer.data.load(data)
        return trainer


def export_student(checkpoint: str | Path, onnx_path: str | Path) -> Path:
    """Export the student of a distillation checkpoint (what ``mrnav-export`` does with it)."""
    from mrnav_ros.train.export import export_checkpoint

    return export_checkpoint(checkpoint, onnx_path)


@console_main("mrnav-distill")
def main(argv: list[str] | None = None) -> int:
    """Console script ``mrnav-distill``: a DAgger run (see the module docstring)."""
    import argparse


    parser = argparse.ArgumentParser(prog="mrnav-distill", description=__doc__.split("\n")[0])
    parser.add_argument("--run-dir", default=None, help="output directory (new run)")
    parser.add_argument("--resume", default=None, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR; budget options may change")
    parser.add_argument("--team", default=None, help="team spec YAML (default config/team.yaml)")
    parser.add_argument("--teacher-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override TeacherConfig fields")
    group = parser.add_argument_group("DistillConfig fields")
    for f in dataclasses.fields(DistillConfig):
        kind = type(f.default)
        flag = "--" + f.name.replace("_", "-")
        if kind is bool:
            group.add_argument(flag, dest=f.name, default=None,
                               action=argparse.BooleanOptionalAction)
        else:
            group.add_argument(flag, dest=f.name, default=None, type=kind)
    args = parser.parse_args(argv)
    changes = {f.name: v for f in dataclasses.fields(DistillConfig)
               if (v := getattr(args, f.name)) is not None}
    command = ["mrnav-distill", *(sys.argv[1:] if argv is None else argv)]
    try:
        if args.resume:
            if args.run_dir or args.team or args.teacher_options:
                raise ConfigError("--resume takes the run's own settings; drop --run-dir, "
                                  "--team and --teacher-options")
            trainer = DistillTrainer.resume(args.resume, **changes)
        else:
            if not args.run_dir:
                raise ConfigError("give --run-dir (new run) or --resume RUN_DIR")
            if (Path(args.run_dir) / CHECKPOINT_NAME).exists():
                raise ConfigError(f"{args.run_dir} already holds a run; use --resume")
            trainer = DistillTrainer(
                DistillConfig(**changes), TeamSpec.load(args.team), args.run_dir,
                parse_overrides(TeacherConfig(), args.teacher_options, "--teacher-options"),
                command=command)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"mrnav-distill: error: {exc}", file=sys.stderr)
        return 2
    trainer.train()
    best = trainer.run_dir / BEST_NAME
    source = best if best.is_file() else trainer.checkpoint_path
    out = export_student(source, trainer.run_dir / "policy.onnx")
    print(f"mrnav-distill: {trainer.iteration} iterations; exported {out} from {source.name}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
