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
from mrnav_ros.core.spec import ConfigError

__all__ = ["BEST_NAME", "CHECKPOINT_FORMAT", "CHECKPOINT_NAME", "SAFE_GLOBALS",
           "checkpoint_config", "config_escape", "config_hidden", "config_safety_filter",
           "load_checkpoint"]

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
