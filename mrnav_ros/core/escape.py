"""Stall escape: a map-free way out of the dead ends that trap the reactive policy (ours).

The learned policy is memoryless and sees 2 m of lidar, so a concave obstacle between the team
and its goal can hold it: on validation200 every failure of the shipped policy behind the
safety filter is a timeout, and nine in ten of those end more than 1.5 m from the goal with
under 2 m of net centroid motion over their last 100 steps, while the same policy heading for
map-made guide points solves every one of those scenes (docs/training.md). The team does not
lack the skill to drive out; it lacks the route.

:class:`StallEscape` gives it one without a map. It watches the team centroid's distance to the
goal, once per policy step. When that distance has not dropped by ``progress`` for
``stall_steps`` steps, the team heads for a *virtual goal* ``distance`` metres from where the
centroid is then, at ``angle`` from the goal direction (90 deg: straight to one side), for
``duration_steps`` steps; then it heads for the real goal again with a fresh stall count.
Successive escapes of one episode alternate sides (left first, as seen facing the goal), and
each earlier pair of them adds ``growth`` metres to the distance. ``by_team_size`` may set any
of these for teams of one size (:meth:`EscapeConfig.for_team`). The policy gets the virtual
goal in place of the goal in its observation (o_g), exactly as it gets guide points; the
episode, its goal test and its metrics keep the real goal.

Every input is what each robot already has: the team's positions (mocap) and the goal. Each
policy node runs its own copy and no message is exchanged: the robots see the same mocap poses,
so copies that tick together (``tick_sync`` in the loop evaluator) take the same decisions, and
copies whose ticks are up to one period apart start an escape up to one step apart, towards
virtual goals up to ``v_max * dt`` apart. A node restarted mid-episode starts over, and may then
pick the other side than its teammates for its next escape. It is not in the paper,
it is off unless a model's sidecar records it (``stall_escape``) or it is asked for, and it is
recorded beside the safety filter in every result.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from mrnav_ros.core.spec import optional_dataclass, parse_overrides, team_size_key

__all__ = ["EscapeConfig", "EscapeConfigError", "StallEscape", "parse_escape_choice",
           "parse_escape_options", "resolve_escape"]


class EscapeConfigError(ValueError):
    """An unusable stall-escape setting (the message names the field)."""


@dataclass(frozen=True)
class EscapeConfig:
    """The stall escape's settings (steps are policy steps of ``dt``)."""

    stall_steps: int = 25
    """Steps without ``progress`` metres of centroid progress that start an escape (12.5 s)."""
    duration_steps: int = 25
    """Steps an escape heads for its virtual goal."""
    distance: float = 4.0
    """How far to the side of the goal direction the virtual goal lies [m]."""
    progress: float = 0.5
    """Decrease of the centroid's goal distance below its best so far that counts as progress
    [m]."""
    angle: float = 90.0
    """Direction of the virtual goal from the goal direction [deg]: 90 straight to the side,
    more turns it back, away from the goal."""
    growth: float = 0.0
    """Added to ``distance`` for each earlier pair of escapes in the episode [m]: the third and
    fourth escapes reach ``distance + growth``, and so on."""
    by_team_size: Mapping[int, Mapping[str, Any]] = field(default_factory=dict, hash=False)
    """Settings for teams of one size only, e.g. ``{2: {"progress": 0.8}}``: a team of that
    many robots runs :meth:`for_team`, these fields replaced (keys may be digit strings, as
    JSON writes them)."""

    def __post_init__(self) -> None:
        """Reject unusable settings with a message naming the field."""
        self._check_scalars()
        table = self.by_team_size
        if not isinstance(table, Mapping):
            raise EscapeConfigError(f"stall escape: by_team_size must be a mapping of team "
                                    f"sizes to settings, got {table!r}")
        names = _settings_names()
        clean: dict[int, dict[str, Any]] = {}
        for key, settings in table.items():
            size = team_size_key(key, "stall escape", EscapeConfigError)
            if not isinstance(settings, Mapping) or set(settings) - set(names):
                raise EscapeConfigError(f"stall escape: by_team_size[{size}] must map some of "
                                        f"{names} to values, got {settings!r}")
            clean[size] = dict(settings)
            try:
                dataclasses.replace(self, by_team_size={}, **settings)
            except EscapeConfigError as exc:
                raise EscapeConfigError(f"{exc} (by_team_size[{size}])") from None
        object.__setattr__(self, "by_team_size", dict(sorted(clean.items())))

    def for_team(self, n_robots: int) -> "EscapeConfig":
        """The settings a team of ``n_robots`` runs: its ``by_team_size`` entry applied."""
        return dataclasses.replace(self, by_team_size={},
                                   **self.by_team_size.get(int(n_robots), {}))

    def _check_scalars(self) -> None:
        """Reject unusable scalar settings with a message naming the field."""
        for name in ("stall_steps", "duration_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise EscapeConfigError(f"stall escape: {name} must be an integer >= 1, "
                                        f"got {v!r}")
        for name in ("distance", "progress"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise EscapeConfigError(f"stall escape: {name} must be a finite number > 0 "
                                        f"[m], got {v!r}")
        for name, low, high in (("angle", 0.0, 180.0), ("growth", 0.0, math.inf)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not low <= v <= high:
                raise EscapeConfigError(f"stall escape: {name} must be a finite number in "
                                        f"[{low:g}, {high:g}], got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        """The sidecar / results form (``by_team_size`` only when set, keyed by strings)."""
        out = dataclasses.asdict(self)
        table = out.pop("by_team_size")
        if table:
            out["by_team_size"] = {str(n): dict(v) for n, v in table.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "EscapeConfig | None":
        """The inverse of :meth:`to_dict` (None stays None); unknown keys are an error."""
        return optional_dataclass(cls, data, "stall escape", EscapeConfigError)


def _settings_names() -> list[str]:
    """The settings one team size may set: every field but ``by_team_size``, sorted."""
    return sorted(f.name for f in dataclasses.fields(EscapeConfig) if f.name != "by_team_size")


def parse_escape_choice(text: str) -> "str | EscapeConfig | None":
    """A CLI / parameter value: ``model`` (the sidecar's), ``off``, or ``on`` (the defaults)."""
    choice = str(text).strip().lower()
    if choice == "model":
        return "model"
    if choice == "off":
        return None
    if choice == "on":
        return EscapeConfig()
    raise EscapeConfigError(f"stall escape: expected 'model', 'on' or 'off', got {text!r}")


def parse_escape_options(config: EscapeConfig, items: Sequence[str],
                         flag: str = "--stall-escape-options") -> EscapeConfig:
    """``config`` with ``KEY=VALUE`` overrides; ``KEY@N=VALUE`` sets KEY for teams of N only.

    E.g. ``angle=75 growth=2 progress@2=0.8``. Errors name ``flag`` and the item.
    """
    names = _settings_names()
    plain: list[str] = []
    sized: list[tuple[int, str, str]] = []
    for item in items:
        key, sep, text = item.partition("=")
        name, at, size = key.partition("@")
        if not sep or name not in names or (at and not size.isdigit()):
            raise EscapeConfigError(f"{flag}: expected KEY=VALUE or KEY@N=VALUE (N a team "
                                    f"size) with KEY one of {names}, got {item!r}")
        if at:
            sized.append((int(size), name, text))
        else:
            plain.append(item)
    try:
        out = parse_overrides(config, plain, flag)
    except ValueError as exc:
        raise EscapeConfigError(str(exc)) from None
    table = {n: dict(v) for n, v in out.by_team_size.items()}
    for size, name, text in sized:
        try:
            typed = parse_overrides(out, [f"{name}={text}"], flag)
        except ValueError as exc:
            raise EscapeConfigError(f"{exc} (for teams of {size})") from None
        table.setdefault(size, {})[name] = getattr(typed, name)
    return dataclasses.replace(out, by_team_size=table)


def resolve_escape(choice: "str | EscapeConfig | None", recorded: Mapping[str, Any] | None,
                   n_robots: int | None = None) -> EscapeConfig | None:
    """The escape to run: ``choice`` itself, or for ``"model"`` the one a sidecar ``recorded``.

    With ``n_robots``, the settings of that team size (:meth:`EscapeConfig.for_team`).
    """
    if choice == "model":
        choice = EscapeConfig.from_dict(recorded)
    elif choice is not None and not isinstance(choice, EscapeConfig):
        raise EscapeConfigError(f"stall escape: expected 'model', None or an EscapeConfig, "
                                f"got {choice!r}")
    return choice if choice is None or n_robots is None else choice.for_team(n_robots)


class StallEscape:
    """The escape's state for ``batch`` teams; :meth:`target` once per policy step.

    A team's state starts over at :meth:`reset` and whenever its goal moves (a new episode or a
    new goal from the operator).
    """

    def __init__(self, config: EscapeConfig, batch: int = 1) -> None:
        if not isinstance(config, EscapeConfig):
            raise TypeError(f"StallEscape: config must be an EscapeConfig, got {config!r}")
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"StallEscape: batch must be an integer >= 1, got {batch!r}")
        self.config = config
        self.batch = int(batch)
        self.goal = np.full((self.batch, 2), np.nan)
        """The goal each team's state belongs to."""
        self.best = np.full(self.batch, np.inf)
        """Smallest centroid goal distance since the last escape (or the start) [m]."""
        self.stalled = np.zeros(self.batch, dtype=np.int64)
        """Steps since ``best`` last dropped by ``progress``."""
        self.remaining = np.zeros(self.batch, dtype=np.int64)
        """Steps left of the running escape (0: heading for the goal)."""
        self.escapes = np.zeros(self.batch, dtype=np.int64)
        """Escapes started this episode (their parity picks the side)."""
        self.virtual = np.zeros((self.batch, 2))
        """The running escape's virtual goal [m, world]."""

    def reset(self, envs: Any = None) -> None:
        """Start over for the teams ``envs`` (all when None)."""
        idx = slice(None) if envs is None else np.asarray(envs, dtype=np.int64)
        self.goal[idx] = np.nan
        self.best[idx] = np.inf
        self.stalled[idx] = 0
        self.remaining[idx] = 0
        self.escapes[idx] = 0

    @property
    def escaping(self) -> np.ndarray:
        """(B,) whether each team heads for a virtual goal now."""
        return self.remaining > 0

    def target(self, centroids: Any, goals: Any) -> np.ndarray:
        """The point each team heads for this step ``(B, 2)``: its goal or its virtual goal.

        ``centroids`` and ``goals`` are ``(B, 2)`` (or ``(2,)`` for one team) in the world
        frame. Advances the state by one step.
        """
        single = np.ndim(centroids) == 1
        c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)
        g = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        if c.shape != (self.batch, 2) or g.shape != (self.batch, 2):
            raise ValueError(f"StallEscape.target: centroids and goals must be ({self.batch}, 2)"
                             f", got {np.shape(centroids)} and {np.shape(goals)}")
        if not (np.isfinite(c).all() and np.isfinite(g).all()):
            raise ValueError("StallEscape.target: centroids and goals must be finite")
        moved = ~np.all(np.isclose(g, self.goal, rtol=0.0, atol=1e-6), axis=1)
        if moved.any():
            self.reset(np.flatnonzero(moved))
            self.goal[moved] = g[moved]
        cfg = self.config
        dist = np.linalg.norm(g - c, axis=1)
        out = g.copy()

        running = self.remaining > 0
        out[running] = self.virtual[running]
        self.remaining[running] -= 1
        ended = running & (self.remaining == 0)
        self.best[ended] = dist[ended]
        self.stalled[ended] = 0

        seeking = ~running
        improved = seeking & (dist < self.best - cfg.progress)
        self.best[improved] = dist[improved]
        self.stalled[improved] = 0
        self.stalled[seeking & ~improved] += 1
        start = seeking & (self.stalled >= cfg.stall_steps)
        if start.any():
            u = (g[start] - c[start]) / np.maximum(dist[start], 1e-9)[:, None]
            side = np.where(self.escapes[start] % 2 == 0, 1.0, -1.0)[:, None]
            left = np.stack([-u[:, 1], u[:, 0]], axis=1)
            # Exactly aside at 90 deg (cos(pi/2) is not 0 in floating point).
            a = math.radians(cfg.angle)
            back, aside = (0.0, 1.0) if cfg.angle == 90.0 else (math.cos(a), math.sin(a))
            away = back * u + aside * side * left
            reach = cfg.distance + cfg.growth * (self.escapes[start] // 2)
            self.virtual[start] = c[start] + reach[:, None] * away
            out[start] = self.virtual[start]
            self.escapes[start] += 1
            self.remaining[start] = cfg.duration_steps - 1
            self.stalled[start] = 0
            done_now = start & (self.remaining == 0)
            self.best[done_now] = dist[done_now]
        return out[0] if single else out
