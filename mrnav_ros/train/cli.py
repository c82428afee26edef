"""Console script ``mrnav-train``: train the team policy with PPO (joint, mappo or ippo).

Precedence: PPOConfig defaults < ``--config`` YAML (``config/train.yaml``) < command-line
options. Every PPOConfig field has an option (``--total-steps``, ``--num-envs``, ...; booleans
as ``--x/--no-x``). Examples::

    mrnav-train --mode joint --total-steps 2000000 --run-dir runs/joint_s1
    mrnav-train --mode ippo --time-budget 3600 --seed 2
    mrnav-train --resume runs/joint_s1 --total-steps 4000000   # continue / extend a run

A run directory holds ``checkpoint.pt`` (atomic, every ``checkpoint_every`` iterations and at
the end), ``progress.csv``, ``tb/`` (TensorBoard), ``config.yaml`` and, at the end,
``policy.onnx`` + ``policy.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from mrnav_ros.console import console_main
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.train.checkpoints import CHECKPOINT_NAME
from mrnav_ros.train.config import MODES, PPOConfig, config_field_docs
from mrnav_ros.train.ppo import PPOTrainer, WorldFactory


def build_parser() -> argparse.ArgumentParser:
    """The argument parser: file options plus one option per PPOConfig field."""
    parser = argparse.ArgumentParser(
        prog="mrnav-train", description=__doc__.split("\n")[0],
        epilog=__doc__.split("\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", default=None,
                        help="train config YAML (default: config/train.yaml)")
    parser.add_argument("--team", default=None, help="team spec YAML (default: config/team.yaml)")
    parser.add_argument("--run-dir", default=None,
                        help="output directory (default: runs/<mode>_s<seed>_<time>)")
    parser.add_argument("--resume", default=None, metavar="RUN_DIR",
                        help="continue the run in RUN_DIR (or a checkpoint file); only budget "
                             "and logging options may change")
    helps = config_field_docs()
    group = parser.add_argument_group("PPOConfig fields (override the YAML)")
    for field in dataclasses.fields(PPOConfig):
        flag = "--" + field.name.replace("_", "-")
        kind = type(field.default)
        text = helps.get(field.name, "")
        if kind is bool:
            group.add_argument(flag, dest=field.name, default=None,
                               action=argparse.BooleanOptionalAction, help=text)
        elif field.name == "mode":
            group.add_argument(flag, dest=field.name, default=None, choices=MODES, help=text)
        else:
            group.add_argument(flag, dest=field.name, default=None, type=kind, help=text)
    return parser


@console_main("mrnav-train")
def main(argv: list[str] | None = None, make_world: WorldFactory | None = None) -> int:
    """Run ``mrnav-train``; returns the exit status (2 on a configuration error)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    names = [f.name for f in dataclasses.fields(PPOConfig)]
    overrides: dict[str, Any] = {k: v for k in names if (v := getattr(args, k)) is not None}
    command = ["mrnav-train", *argv]
    try:
        if args.resume is not None:
            if args.config or args.team or args.run_dir:
                raise ConfigError("--resume takes the config, team spec and run directory from "
                                  "the checkpoint; drop --config/--team/--run-dir")
            trainer = PPOTrainer.resume(args.resume, make_world=make_world, command=command,
                                        **overrides)
        else:
            cfg = PPOConfig.load(args.config, **overrides)
            spec = TeamSpec.load(args.team)
            run_dir = Path(args.run_dir) if args.run_dir else Path("runs") / (
                f"{cfg.mode}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}")
            if (run_dir / CHECKPOINT_NAME).exists():
                raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or "
                                  f"another --run-dir")
            trainer = PPOTrainer(cfg, spec, run_dir, make_world=make_world, command=command)
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.yaml").write_text(yaml.safe_dump(
                {"train": cfg.to_dict(), "team": spec.to_dict()}, sort_keys=False))
    except (ConfigError, FileNotFoundError) as exc:
        print(f"mrnav-train: error: {exc}", file=sys.stderr)
        return 2
    cfg = trainer.cfg
    print(f"mrnav-train: mode={cfg.mode} seed={cfg.seed} W={cfg.num_envs} T={cfg.num_steps} "
          f"iterations={trainer.iteration}/{cfg.num_iterations} run_dir={trainer.run_dir}",
          file=sys.stderr)
    summary = trainer.train()
    done = summary.iterations_run
    per_it = f"{summary.env_time / done:.3f} s env + {summary.learn_time / done:.3f} s learn" \
        if done else "no iterations run"
    print(f"mrnav-train: {summary.iterations} iterations, {summary.global_step} team-steps, "
          f"{per_it} per iteration; checkpoint {trainer.checkpoint_path}"
          + (f"; exported {summary.onnx_path}" if summary.onnx_path else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
