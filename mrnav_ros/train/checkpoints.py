"""Reading training checkpoints safely: ``torch.load(weights_only=True)`` with a short allow-list.

A checkpoint is a pickle, and ``mrnav-eval --checkpoint`` or ``--init-from`` may be handed a
file from anywhere. Unpickling with ``weights_only=False`` runs whatever code the file names,
so every checkpoint of this project is read with torch's restricted unpickler, which builds
only tensors, containers and plain values, plus the few numpy types a checkpoint holds (arrays
and their dtypes: the numpy RNG state, episode statistics). Anything else, such as a pickle
that calls ``os.system``, is refused with :class:`~mrnav_ros.core.spec.ConfigError`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mrnav_ros.core.escape import EscapeConfig
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import SPEC_FIELDS_CHECKED, ConfigError, TeamSpec, spec_differences

__all__ = ["BEST_NAME", "CHECKPOINT_FORMAT", "CHECKPOINT_NAME", "SAFE_GLOBALS",
           "checkpoint_config", "config_escape", "config_hidden", "config_safety_filter",
           "load_checkpoint", "load_init_checkpoint"]

CHECKPOINT_NAME = "checkpoint.pt"
"""The checkpoint's file name in a run directory."""

BEST_NAME = "best.pt"
"""The checkpoint that validation selected, beside ``checkpoint.pt`` (same format)."""

CHECKPOINT_FORMAT = "mrnav_ros.train.checkpoint"
"""The ``format`` key every checkpoint of this project carries."""

SAFE_GLOBALS: tuple[Any, ...] = (
    np._core.multiarray._reconstruct, np._core.multiarray.scalar, np.ndarray, np.dtype,
    *(type(np.dtype(t)) for t in ("bool", "int8", "int16", "int32", "int64", "uint8",
                                  "uint32", "uint64", "float16", "float32", "float64")),
)
"""What the restricted unpickler may build besides torch's own types: numpy arrays and scalars."""


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint of this project (PPO or distillation) without running its code."""
    path = Path(path)
    try:
        with torch.serialization.safe_globals(list(SAFE_GLOBALS)):
            state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # the unpickler raises UnpicklingError, RuntimeError, ...
        found = re.search(r"(?i)unsupported (?:global: )?GLOBAL \S+|Unsupported operand \S+",
                          str(exc))
        why = found.group(0) if found else type(exc).__name__
        raise ConfigError(f"{path}: refused to load: it is not a plain checkpoint and may run "
                          f"code ({why})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path}: not an mrnav_ros training checkpoint")
    return state


def checkpoint_config(state: dict[str, Any]) -> dict[str, Any]:
    """The PPOConfig dict of a loaded checkpoint.

    Fields added since it was written get the value that reproduces its networks
    (``policy_frame``: ``body``). A recurrent student's config also holds ``hidden`` (read
    with :func:`config_hidden`).
    """
    return {"policy_frame": "body", **state["config"]}


def config_hidden(config: dict[str, Any]) -> int:
    """The size of a checkpoint's policy state: 0 (absent) for the reactive RobotPolicy."""
    return int(config.get("hidden", 0))


def config_safety_filter(config: dict[str, Any]) -> SafetyFilter | None:
    """The safety filter a training config's rollout runs behind (None: ``safety_margin < 0``).

    The one definition, used by ``PPOConfig.safety_filter`` and by the export of a checkpoint.
    """
    margin = float(config.get("safety_margin", -1.0))
    if margin < 0:
        return None
    return SafetyFilter(margin=margin, n_project=int(config.get("safety_project", 4)),
                        teammates=bool(config.get("safety_teammates", True)))


def config_escape(config: dict[str, Any]) -> EscapeConfig | None:
    """The stall escape a training config's rollout runs behind (None: ``stall_escape`` off).

    The one definition, used by ``PPOConfig.escape``, the trainer's validation, the export of
    a checkpoint and ``mrnav-eval --checkpoint``.
    """
    return EscapeConfig() if config.get("stall_escape") else None


def load_init_checkpoint(source: str | Path, spec: TeamSpec, hidden: int, frame: str
                         ) -> tuple[dict[str, Any], Path, TeamSpec]:
    """The checkpoint a run starts its policy from (``init_from``): ``(state, path, its spec)``.

    ``source`` is a checkpoint file or a run directory holding one. ConfigError, naming
    ``init_from``, when there is none, when it was trained for another observation or action
    than ``spec``'s, or when its policy's ``hidden`` size or ``policy_frame`` differ from this
    run's. The one check, used by the PPO trainer and the distiller.
    """
    path = Path(source)
    path = path / CHECKPOINT_NAME if path.is_dir() else path
    if not path.is_file():
        raise ConfigError(f"init_from: {path}: no checkpoint there")
    state = load_checkpoint(path)
    theirs = TeamSpec.from_dict(state["team_spec"], source=str(path))
    diffs = spec_differences(theirs.to_dict(), spec, SPEC_FIELDS_CHECKED,
                             ("checkpoint", "this run"))
    if diffs:
        raise ConfigError(f"init_from: {path} was trained for another team (observation "
                          f"or action): " + "; ".join(diffs))
    saved = checkpoint_config(state)
    if config_hidden(saved) != hidden:
        raise ConfigError(f"init_from: {path} holds a policy with hidden="
                          f"{config_hidden(saved)} (0: reactive), this run has hidden="
                          f"{hidden}; set hidden: {config_hidden(saved)}")
    if saved.get("policy_frame", "body") != frame:
        raise ConfigError(f"init_from: {path} has policy_frame="
                          f"{saved.get('policy_frame', 'body')!r}, this run {frame!r}")
    return state, path, theirs
