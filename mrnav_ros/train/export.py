"""Export the robot-level policy to ONNX plus a JSON sidecar (console script ``mrnav-export``).

The graph is the policy's *deterministic mean* (the Gaussian's mu, no sampling), including the
fixed input scaling, so the robot feeds its raw SI observation:
input ``"obs"`` ``(B, obs_dim)`` float32 -> output ``"action"`` ``(B, 2)`` float32, body frame
[m/s], opset 17, dynamic batch. The output is *not* clipped: the runtime
(:mod:`mrnav_ros.runtime.policy`) clips it to ``v_max`` by norm with
``core.observation.clip_action``, exactly as the simulator did during training.

The sidecar ``<name>.json`` (read and checked by ``OnnxPolicy.load``) records: format and
version, the .onnx file's sha256, the observation spec (obs_dim, layout slices, units, beam
angles, beam half width), the action scaling, the full team spec, and the training run's
command line (and those of its resumes), git revision, mode, seed, iterations and team-steps.

Usage::

    mrnav-export runs/joint_s1                 # -> runs/joint_s1/policy.onnx + policy.json
    mrnav-export runs/joint_s1/checkpoint.pt --out models/policy.onnx

:func:`policy_from_onnx` is the inverse: it rebuilds the trainable ``RobotPolicy`` of an
exported model (the weights the exporter folded into the graph, and sigma from the sidecar),
checked to reproduce the model's actions, so ``mrnav-train --init-from models/x.onnx``
fine-tunes a shipped model whose checkpoint is not at hand.
"""

from __future__ import annotations

import argparse
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mrnav_ros.console import console_main
from mrnav_ros.core.command_gain import CommandGain, CommandGainError, parse_gain_options
from mrnav_ros.core.escape import (
    EscapeConfig,
    EscapeConfigError,
    parse_escape_choice,
    parse_escape_options,
)
from mrnav_ros.core.observation import action_description, clip_action, observation_description
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import TeamSpec, parse_team_sizes
from mrnav_ros.runtime.policy import (
    FORMAT_VERSION,
    INPUT_NAME,
    MASK_NAME,
    OUTPUT_NAME,
    SIDECAR_FORMAT,
    STATE_NAME,
    STATE_OUT_NAME,
    sidecar_path,
)
from mrnav_ros.train.checkpoints import (
    CHECKPOINT_NAME,
    checkpoint_config,
    config_escape,
    config_hidden,
    config_safety_filter,
    load_checkpoint,
)
from mrnav_ros.train.networks import RobotPolicy, make_policy
from mrnav_ros.train.sidecar import restamp, stamp

OPSET = 17
"""ONNX opset of the exported graph."""


class _DeterministicPolicy(nn.Module):
    """The exported graph: raw observation and teammate mask -> Gaussian mean [m/s].

    A recurrent policy also takes the state h and returns the next one.
    """

    def __init__(self, policy: RobotPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor, mask: torch.Tensor,
                h: torch.Tensor | None = None) -> Any:
        if h is None:
            return self.policy(obs, mask)
        return self.policy.step(obs, h, mask)


def export_policy(policy: RobotPolicy, spec: TeamSpec, onnx_path: str | Path,
                  training: dict[str, Any], safety: SafetyFilter | None = None,
                  escape: EscapeConfig | None = None,
                  team_sizes: tuple[int, int] | None = None,
                  gain: CommandGain | None = None) -> Path:
    """Write ``onnx_path`` and its sidecar (each atomically); returns ``onnx_path``.

    ``safety``: the lidar safety filter the policy was trained behind (sidecar key
    ``safety_filter``; null when none). ``escape``: the stall escape the model is deployed
    with (``stall_escape``; :mod:`mrnav_ros.core.escape`; null when none). ``gain``: the
    command gain per team size (``command_gain``; :mod:`mrnav_ros.core.command_gain`; the key
    is left out when every size runs at 1, so such a sidecar is what older runtimes read). The
    runtime applies all three by default. ``team_sizes``: the teams the model serves,
    ``(min, max)`` robots (default: ``spec``'s size only); ``spec`` is the largest team's,
    whose layout the graph reads (smaller teams are padded and masked,
    ``core.observation.pad_teammates``).
    """
    onnx_path = Path(onnx_path)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    sizes = (spec.n_robots, spec.n_robots) if team_sizes is None else tuple(team_sizes)
    if not 1 <= sizes[0] <= sizes[1] == spec.n_robots:
        raise ValueError(f"export_policy: team_sizes {sizes} must end at the spec's "
                         f"{spec.n_robots} robots")
    model = _DeterministicPolicy(policy).eval()
    tmp = onnx_path.with_name(onnx_path.name + ".tmp")
    hidden = int(getattr(policy, "hidden_size", 0))
    args: tuple[torch.Tensor, ...] = (torch.zeros(2, spec.obs_dim),
                                      torch.ones(2, spec.n_robots - 1))
    inputs, outputs = [INPUT_NAME, MASK_NAME], [OUTPUT_NAME]
    if hidden:
        args += (torch.zeros(2, hidden),)
        inputs.append(STATE_NAME)
        outputs.append(STATE_OUT_NAME)
    # The legacy TorchScript exporter (dynamo=False) writes opset 17 directly, in under a second;
    # the torch.export-based one took ~8 s here and had to down-convert from a newer opset.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        torch.onnx.export(
            model, args, str(tmp), input_names=inputs, output_names=outputs,
            dynamic_axes={name: {0: "batch"} for name in inputs + outputs},
            opset_version=OPSET, dynamo=False,
        )
    os.replace(tmp, onnx_path)
    sidecar = {
        "format": SIDECAR_FORMAT,
        "format_version": FORMAT_VERSION,
        "onnx_file": onnx_path.name,
        "onnx_opset": OPSET,
        "input": INPUT_NAME,
        "output": OUTPUT_NAME,
        "inputs": inputs,
        "outputs": outputs,
        "team_sizes": list(sizes),
        "state": None if not hidden else {
            "size": hidden, "dtype": "float32", "input": STATE_NAME, "output": STATE_OUT_NAME,
            "initial": "zeros",
            "reset": "zeros at the start of every episode; the policy node also resets it on "
                     "a goal change, at start and after a restart (docs/robots.md)"},
        "obs": observation_description(spec),
        "action": action_description(spec),
        "team_spec": spec.to_dict(),
        "safety_filter": None if safety is None else safety.to_dict(),
        "stall_escape": None if escape is None else escape.to_dict(),
        "training": training,
    }
    recorded_gain = None if gain is None else gain.to_dict()
    if recorded_gain is not None:
        sidecar["command_gain"] = recorded_gain
    return stamp(onnx_path, sidecar)


AS_TRAINED = "trained"
"""``export_checkpoint(escape=AS_TRAINED)``: record the stall escape when the run trained
behind it (``PPOConfig.stall_escape``), else none."""


def export_checkpoint(checkpoint: str | Path, onnx_path: str | Path | None = None,
                      escape: EscapeConfig | None | str = AS_TRAINED,
                      team_sizes: tuple[int, int] | None = None,
                      escape_options: Sequence[str] = (),
                      gain: CommandGain | None = None) -> Path:
    """Export the policy stored in a training checkpoint (file or run directory).

    ``gain``: the command gain to record (:func:`export_policy`; None: none).

    ``escape``: the stall escape to record in the sidecar; :data:`AS_TRAINED` (the default)
    records its default settings when the run trained behind it and none otherwise.
    ``escape_options``: ``KEY=VALUE`` overrides of that escape's fields, ``KEY@N=VALUE``
    for teams of N only (:func:`mrnav_ros.core.escape.parse_escape_options`; an
    :class:`EscapeConfigError` when there is no escape to set).
    ``team_sizes``: ``(min, max)`` robots the model is to serve (default: the sizes it was
    trained for, ``PPOConfig.team_sizes`` or the spec's N). The network's teammate layer is
    shared and averaged, so its weights fit any team; the graph reads the largest team's
    layout, smaller teams padded and masked. Serving
    sizes it was not trained on is the caller's claim to check (``mrnav-eval --suite
    random100_nN``).
    """
    checkpoint = Path(checkpoint)
    if checkpoint.is_dir():
        checkpoint = checkpoint / CHECKPOINT_NAME
    state = load_checkpoint(checkpoint)
    spec = TeamSpec.from_dict(state["team_spec"], source=str(checkpoint))
    trained = parse_team_sizes(checkpoint_config(state).get("team_sizes", ""))
    if team_sizes is None and trained:
        team_sizes = (min(trained), max(trained))
    if team_sizes is not None:
        lo, hi = (int(v) for v in team_sizes)
        if not 2 <= lo <= hi:
            raise ValueError(f"export_checkpoint: team_sizes must be 2 <= min <= max, got "
                             f"{team_sizes!r}")
        spec = spec.replace(n_robots=hi)
        team_sizes = (lo, hi)
    out = Path(onnx_path) if onnx_path is not None else checkpoint.parent / "policy.onnx"
    if "distill" in state:  # a mrnav-distill checkpoint: its student, trained without PPO
        return _export_student(state, spec, out, _escape(escape, checkpoint_config(state),
                                                         escape_options), team_sizes, gain)
    cfg = checkpoint_config(state)
    policy = make_policy(spec, init_std=cfg["init_std"], frame=cfg["policy_frame"],
                         hidden=config_hidden(cfg))
    policy.load_state_dict(state["policy"])
    training = {
        "command": state["command"],
        "resume_commands": state["resume_commands"],
        "git_revision": state["git_revision"],
        "mode": cfg["mode"],
        "seed": cfg["seed"],
        "iterations": state["iteration"],
        "team_steps": state["global_step"],
        "wall_time_s": state["elapsed"],
        "config": cfg,
        "sim_config": state.get("sim_config"),
        "action_std": torch.exp(policy.log_std.detach()).tolist(),
    }
    safety = config_safety_filter(cfg)
    return export_policy(policy, spec, out, training, safety,
                         _escape(escape, cfg, escape_options), team_sizes, gain)


def _escape(escape: EscapeConfig | None | str, cfg: dict[str, Any],
            options: Sequence[str] = ()) -> EscapeConfig | None:
    """The stall escape to record (``options`` override its fields).

    ``escape`` itself, or with :data:`AS_TRAINED` the run's own.
    """
    if escape == AS_TRAINED:
        escape = config_escape(cfg)
    if escape is not None and not isinstance(escape, EscapeConfig):
        raise ValueError(f"export_checkpoint: escape must be an EscapeConfig, None or "
                         f"{AS_TRAINED!r}, got {escape!r}")
    if not options:
        return escape
    if escape is None:
        raise EscapeConfigError("--stall-escape-options: the model records no stall escape "
                                "to set (add --stall-escape on)")
    return parse_escape_options(escape, options)


def _export_student(state: dict[str, Any], spec: TeamSpec, out: Path,
                    escape: EscapeConfig | None,
                    team_sizes: tuple[int, int] | None = None,
                    gain: CommandGain | None = None) -> Path:
    """Export the student of a ``mrnav-distill`` checkpoint (DAgger: no PPO config, no sigma)."""
    cfg = checkpoint_config(state)
    policy = make_policy(spec, frame=cfg["policy_frame"], hidden=config_hidden(cfg))
    policy.load_state_dict(state["policy"])
    training = {"command": state["command"], "method": "dagger", "distill": state["distill"],
                "teacher": state.get("teacher_model") or state["teacher"],
                "iterations": state["iteration"],
                "wall_time_s": state["elapsed"], "config": cfg}
    return export_policy(policy, spec, out, training, config_safety_filter(cfg), escape,
                         team_sizes, gain)


def policy_from_onnx(onnx_path: str | Path, spec: TeamSpec) -> tuple[RobotPolicy, dict[str, Any]]:
    """The ``RobotPolicy`` of an exported model and its sidecar, or ValueError.

    The exporter stores the linear layers' weights under their parameter names, the
    convolutions' as the ``(C_out, K, C_in)`` matrices of
    :func:`~mrnav_ros.train.networks.circular_conv1d` and the teammate layer's transposed; they
    are matched by shape. sigma is the sidecar's ``training.action_std``. The rebuilt policy
    must give the model's actions (``OnnxPolicy``, clipped to v_max) on 256 random
    observations to 1e-5 m/s.
    """
    import numpy as np
    import onnx
    from onnx import numpy_helper

    from mrnav_ros.runtime.policy import OnnxPolicy

    path = Path(onnx_path)
    runtime = OnnxPolicy.load(path, spec, safety=None)
    sidecar = runtime.sidecar
    if runtime.recurrent:
        raise ValueError(f"{path}: a recurrent model is rebuilt from its checkpoint, not its "
                         f"ONNX file (give mrnav-train --init-from the checkpoint)")
    training = sidecar.get("training") or {}
    frame = (training.get("config") or {}).get("policy_frame", "body")
    std = training.get("action_std")
    policy = RobotPolicy(spec, frame=frame)
    state = policy.state_dict()
    weights = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy())
               for i in onnx.load(str(path)).graph.initializer}
    by_shape: dict[tuple[int, ...], list[torch.Tensor]] = {}
    for name, value in weights.items():
        key = name.removeprefix("policy.")
        if key in state and state[key].shape == value.shape:
            state[key] = value
        else:
            by_shape.setdefault(tuple(value.shape), []).append(value)
    folded = {"encoder.conv1.weight": lambda w: w.permute(0, 2, 1),
              "encoder.conv2.weight": lambda w: w.permute(0, 2, 1),
              "encoder.mate_fc.weight": lambda w: w.t()}
    for key, unfold in folded.items():
        want = state[key].shape
        shape = tuple(unfold(torch.empty(want)).shape) if key == "encoder.mate_fc.weight" else \
            (want[0], want[2], want[1])
        found = by_shape.get(shape, [])
        if len(found) != 1:
            raise ValueError(f"{path}: cannot find {key} in the graph (shape {shape})")
        state[key] = unfold(found[0]).contiguous()
    if std is None or len(std) != 2:
        raise ValueError(f"{path}: the sidecar has no training.action_std")
    state["log_std"] = torch.log(torch.as_tensor(std, dtype=torch.float32))
    policy.load_state_dict(state)
    policy.eval()
    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, (256, spec.obs_dim)).astype(np.float32)
    obs[:, -spec.n_beams:] *= spec.lidar_range
    with torch.no_grad():
        mine = clip_action(policy(torch.from_numpy(obs)).numpy(), spec.v_max)
    theirs = runtime.act(obs)
    if not np.allclose(mine, theirs, atol=1e-5):
        raise ValueError(f"{path}: the rebuilt policy does not reproduce the model "
                         f"(max difference {np.abs(mine - theirs).max():.3g} m/s)")
    return policy, sidecar


@console_main("mrnav-export")
def main(argv: list[str] | None = None) -> int:
    """Console script ``mrnav-export CHECKPOINT_OR_RUN_DIR [--out PATH]``."""
    parser = argparse.ArgumentParser(prog="mrnav-export", description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="checkpoint.pt or a run directory holding one (with "
                        "--restamp: an exported .onnx)")
    parser.add_argument("--restamp", action="store_true",
                        help="re-stamp an exported model and its sidecar so that each vouches "
                        "for the other (models exported before format_version 2)")
    parser.add_argument("--out", default=None,
                        help="output .onnx path (default: <run dir>/policy.onnx); the sidecar "
                             "is written next to it with a .json suffix")
    parser.add_argument("--team-sizes", type=int, nargs=2, default=None, metavar=("MIN", "MAX"),
                        help="serve teams of MIN to MAX robots (default: the size trained for)")
    parser.add_argument("--stall-escape", choices=("off", "on"), default=None,
                        help="record the stall escape (mrnav_ros.core.escape, its default "
                        "settings) in the sidecar, so that the nodes and mrnav-eval run it "
                        "by default (default: on when the run trained behind it)")
    parser.add_argument("--stall-escape-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override the recorded escape's EscapeConfig fields (e.g. "
                        "angle=75 growth=2; KEY@N=VALUE for teams of N robots only, e.g. "
                        "progress@2=0.8); needs an escape: --stall-escape on, or a run "
                        "trained behind it")
    parser.add_argument("--command-gain", nargs="+", default=[], metavar="GAIN",
                        help="record a gain on the commands before the clip and the filter "
                        "(mrnav_ros.core.command_gain): K for every team size, N=K for teams "
                        "of N robots (e.g. 2=1.3 5=1.6); default: none (1)")
    args = parser.parse_args(argv)
    if args.restamp and (args.stall_escape is not None or args.stall_escape_options
                         or args.command_gain):
        parser.error("--stall-escape and --command-gain re-export from a checkpoint; "
                     "--restamp keeps the sidecar")
    if args.restamp and args.out is not None:
        parser.error("--restamp re-stamps the model and its sidecar in place; copy them first "
                     "to keep the originals (--out does not apply)")
    if args.restamp:
        path = restamp(args.checkpoint)
        print(f"restamped {path} and {sidecar_path(path)}")
        return 0
    escape = (AS_TRAINED if args.stall_escape is None
              else parse_escape_choice(args.stall_escape))
    try:
        gain = parse_gain_options(args.command_gain) if args.command_gain else None
        path = export_checkpoint(args.checkpoint, args.out, escape,  # type: ignore[arg-type]
                                 args.team_sizes, args.stall_escape_options, gain)
    except (EscapeConfigError, CommandGainError) as exc:
        parser.error(str(exc))
    print(f"exported {path} and {sidecar_path(path)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
