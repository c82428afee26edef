"""Command gain: the policy's commands scaled for a team size before the clip (ours).

The shared policy learned its pace mostly in teams of three under the paper's pairwise rule,
where a faster team strings out past ``d``. Larger teams judged by the spanning-tree rule, and
pairs, have slack there: the same network moves them slowly and keeps them far inside the
range. A gain ``k`` multiplies each robot's raw command (the Gaussian mean) before it is
norm-clipped to ``v_max`` (:func:`mrnav_ros.core.observation.clip_action`) and before the safety
filter, so the filter still limits every command that reaches the wheels:

    ``a = filter(clip(k * mean(o), v_max))``

It uses nothing but the robot's own command, needs no message, and is the identity (``k = 1``)
unless a model's sidecar records it (``command_gain``) or it is asked for. The gain a team runs
is ``by_team_size[N]`` when that is set and ``base`` otherwise (:meth:`CommandGain.for_team`).
It is not in the paper and is recorded beside the filter and the stall escape in every result.

A runtime older than this key loads such a model and runs it at ``k = 1``: slower, never
faster, than the setting it was exported with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from mrnav_ros.core.observation import clip_action
from mrnav_ros.core.spec import team_size_key

__all__ = ["GAIN_MAX", "CommandGain", "CommandGainError", "gained_action", "parse_gain_choice",
           "parse_gain_options", "resolve_gain"]

GAIN_MAX = 4.0
"""Largest gain accepted: beyond it every command of a trained policy is at ``v_max``."""


def gained_action(raw: Any, gain: float, v_max: float) -> np.ndarray:
    """The command at ``gain``: ``clip_action(gain * raw, v_max)`` (gain 1: the plain clip).

    ``raw`` is the network's output ``(..., 2)``; float32 stays float32.
    """
    if gain != 1.0:
        raw = np.asarray(raw) * np.float32(gain)
    return clip_action(raw, v_max)


class CommandGainError(ValueError):
    """An unusable command-gain setting (the message names the value)."""


def _check_gain(value: Any, where: str) -> float:
    """``value`` as a gain in (0, GAIN_MAX], or CommandGainError naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or not 0.0 < value <= GAIN_MAX:
        raise CommandGainError(f"command gain: {where} must be a finite number in "
                               f"(0, {GAIN_MAX:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class CommandGain:
    """The gain on the policy's commands, for every team size."""

    base: float = 1.0
    """The gain of a team whose size has no entry."""
    by_team_size: Mapping[int, float] = field(default_factory=dict, hash=False)
    """Gains for teams of one size, e.g. ``{5: 1.6}`` (keys may be digit strings, as JSON
    writes them)."""

    def __post_init__(self) -> None:
        """Reject unusable settings with a message naming the value."""
        object.__setattr__(self, "base", _check_gain(self.base, "base"))
        table = self.by_team_size
        if not isinstance(table, Mapping):
            raise CommandGainError(f"command gain: by_team_size must map team sizes to gains, "
                                   f"got {table!r}")
        clean = {}
        for key, value in table.items():
            size = team_size_key(key, "command gain", CommandGainError)
            clean[size] = _check_gain(value, f"by_team_size[{size}]")
        object.__setattr__(self, "by_team_size", dict(sorted(clean.items())))

    def for_team(self, n_robots: int) -> float:
        """The gain a team of ``n_robots`` runs."""
        return self.by_team_size.get(int(n_robots), self.base)

    @property
    def identity(self) -> bool:
        """Whether every team size runs at gain 1 (nothing to record)."""
        return self.base == 1.0 and all(v == 1.0 for v in self.by_team_size.values())

    def to_dict(self) -> dict[str, Any] | None:
        """The sidecar / results form, keyed by strings; None when it is the identity."""
        if self.identity:
            return None
        out: dict[str, Any] = {"base": self.base}
        if self.by_team_size:
            out["by_team_size"] = {str(n): v for n, v in self.by_team_size.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "CommandGain":
        """The inverse of :meth:`to_dict` (None: the identity); unknown keys are an error."""
        if data is None:
            return cls()
        if not isinstance(data, Mapping) or set(data) - {"base", "by_team_size"}:
            raise CommandGainError(f"command gain: expected a mapping with 'base' and "
                                   f"optionally 'by_team_size', got {data!r}")
        return cls(base=data.get("base", 1.0), by_team_size=data.get("by_team_size") or {})


def parse_gain_choice(text: str) -> "str | CommandGain":
    """A CLI / parameter value: ``model`` (the sidecar's) or ``off`` (gain 1 everywhere)."""
    choice = str(text).strip().lower()
    if choice == "model":
        return "model"
    if choice == "off":
        return CommandGain()
    raise CommandGainError(f"command gain: expected 'model' or 'off', got {text!r}")


def parse_gain_options(items: Sequence[str], flag: str = "--command-gain") -> CommandGain:
    """A gain from CLI items: ``K`` sets the base, ``N=K`` the gain of teams of N robots.

    E.g. ``2=1.3 5=1.6``. Errors name ``flag`` and the item.
    """
    base: Any = 1.0
    table: dict[int, Any] = {}
    for item in items:
        size, sep, text = str(item).rpartition("=")
        if sep and not size.isdigit():
            raise CommandGainError(f"{flag}: expected K or N=K (N a team size), got {item!r}")
        try:
            value = float(text)
        except ValueError:
            raise CommandGainError(f"{flag}: expected K or N=K (N a team size), got "
                                   f"{item!r}") from None
        if sep:
            table[int(size)] = value
        else:
            base = value
    try:
        return CommandGain(base=base, by_team_size=table)
    except CommandGainError as exc:
        raise CommandGainError(f"{flag}: {exc}") from None


def resolve_gain(choice: "str | CommandGain | None", recorded: Mapping[str, Any] | None,
                 n_robots: int) -> float:
    """The gain a team of ``n_robots`` runs: ``choice``'s, or for ``"model"`` the recorded one.

    None and ``"off"`` mean gain 1.
    """
    if choice == "model":
        choice = CommandGain.from_dict(recorded)
    elif choice is None or choice == "off":
        choice = CommandGain()
    elif not isinstance(choice, CommandGain):
        raise CommandGainError(f"command gain: expected 'model', 'off', None or a CommandGain, "
                               f"got {choice!r}")
    return choice.for_team(n_robots)
