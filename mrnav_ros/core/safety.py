"""Lidar safety filter: the single definition of the optional speed cap on a policy's action.

This is **not** part of the paper's method. It is a per-robot layer between the policy and
the wheels, off unless asked for (``SafetyFilter(margin=...)``; ``mrnav-eval
--safety-filter``, the policy node's ``safety_filter`` parameter, ``mrnav-train
--safety-margin``). It uses only what the robot itself observes (its 30-beam scan and, if
``teammates`` is on, its teammates' relative positions), so it keeps execution decentralized.

The rule, for one robot with body-frame command ``a`` (m/s) and control interval ``dt``:

- Every beam ``j`` (body direction ``u_j``, reading ``r_j``; a beam reads the nearest return
  in its sector, see :mod:`mrnav_ros.core.scan`) allows at most
  ``max(0, r_j - R - margin) / dt`` of speed towards ``u_j``: in one step the body may not
  close more than the clearance it sees there, less ``margin``. A beam that sees nothing
  (``r_j >= lidar_range``) allows any speed.
- With ``teammates`` on, teammate ``k`` at body offset ``p_k`` allows
  ``max(0, |p_k| - 2R - margin) / (2 dt)`` towards ``p_k / |p_k|``: each of the two robots
  may close half of the gap, since the other may be coming too.
- First the command is norm-clipped to ``v_max`` (:func:`mrnav_ros.core.observation.clip_action`,
  which also turns a non-finite command into zero). Then, for the ``n_project`` tightest
  constraints (smallest allowance first), the excess of ``a . u`` over its allowance is
  removed along ``u``: the robot slides along the obstacle instead of stopping. Last, the
  command is scaled by the largest ``s`` in [0, 1] that meets *every* constraint.

So the output never exceeds any allowance and is never longer than the clipped input. The
guarantee is only as good as the scan: an obstacle between the returns a sector reports, a
moving obstacle or an executed velocity that differs from the command (slip, latency) are
not covered. A non-finite beam reading counts as an obstacle touching the body.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mrnav_ros.core.observation import clip_action, obs_slices
from mrnav_ros.core.spec import TeamSpec, optional_dataclass

__all__ = ["INTERVENTION", "SAFETY_CHOICES", "SafetyFilter", "SafetyFilterError",
           "interventions", "parse_safety_choice", "resolve_safety"]


class SafetyFilterError(ValueError):
    """The safety filter's settings or inputs are unusable."""


@dataclasses.dataclass(frozen=True)
class SafetyFilter:
    """Settings of the lidar safety filter (see the module docstring)."""

    margin: float = 0.05
    """Clearance [m] kept beyond the body radius after one step at the filtered command."""
    n_project: int = 4
    """How many of the tightest constraints get a sliding projection before the final scale."""
    teammates: bool = False
    """Also cap the approach speed towards each teammate (half the gap per robot)."""

    def __post_init__(self) -> None:
        """Reject unusable settings with a message naming the field."""
        m = self.margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) \
                or m < 0:
            raise SafetyFilterError(f"safety filter: margin must be a finite number >= 0 [m], "
                                    f"got {m!r}")
        k = self.n_project
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise SafetyFilterError(f"safety filter: n_project must be an integer >= 0, "
                                    f"got {k!r}")
        if not isinstance(self.teammates, (bool, np.bool_)):
            raise SafetyFilterError(f"safety filter: teammates must be a bool, "
                                    f"got {self.teammates!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for sidecars and checkpoints)."""
        return {"margin": float(self.margin), "n_project": int(self.n_project),
                "teammates": bool(self.teammates)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "SafetyFilter | None":
        """Inverse of :meth:`to_dict`; ``None`` (filter off) stays ``None``."""
        return optional_dataclass(cls, data, "safety filter", SafetyFilterError)

    # ------------------------------------------------------------------------------------
    def limits(self, obs: Any, spec: TeamSpec, age: Any = 0.0,
               moving: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """The constraints of observations ``(..., obs_dim)``: directions and allowances.

        Returns ``(u, allow)``: ``u (..., C, 2)`` unit body-frame directions and
        ``allow (..., C)`` the most speed [m/s] the command may have along each (``inf``:
        no limit). ``C = n_beams`` (+ ``N - 1`` with ``teammates``).

        ``age`` (seconds, scalar or ``(...,)``): how old the observation is when the command
        starts. Meanwhile the robot has kept moving at ``moving (..., 2)`` (body frame; default
        the observation's own velocity o_v), so each constraint's clearance is first reduced
        by the distance covered towards it, ``max(0, moving . u) * age``; towards a teammate
        that comes out of this robot's half of the gap (the teammate accounts for its own).
        At ``age`` 0 the limits are exactly those without it.
        """
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim < 1 or o.shape[-1] != spec.obs_dim:
            raise SafetyFilterError(f"safety filter: observations must end in obs_dim = "
                                    f"{spec.obs_dim}, got shape {o.shape}")
        lay = obs_slices(spec)
        age = np.asarray(age, dtype=np.float64)
        if not (np.isfinite(age).all() and (age >= 0).all()):
            raise SafetyFilterError(f"safety filter: age must be finite and >= 0, got {age!r}")
        vel = None  # fresh inputs (the batched world, training): nothing to take off
        if (age > 0).any():
            vel = o[..., lay.vel] if moving is None else np.asarray(moving, dtype=np.float64)
            vel = np.where(np.isfinite(vel), vel, 0.0)
        ranges = o[..., lay.lidar]
        ranges = np.where(np.isfinite(ranges), ranges, 0.0)
        ang = spec.beam_angles()
        u = np.broadcast_to(np.stack([np.cos(ang), np.sin(ang)], axis=-1),
                            (*o.shape[:-1], spec.n_beams, 2))
        allow = np.maximum(0.0, ranges - spec.radius - self.margin
                            - _covered(u, vel, age)) / spec.dt
        allow = np.where(ranges >= spec.lidar_range, np.inf, allow)
        if self.teammates and spec.n_robots > 1:
            rel = o[..., lay.mates].reshape(*o.shape[:-1], spec.n_robots - 1, 2)
            rel = np.where(np.isfinite(rel), rel, 0.0)
            dist = np.hypot(rel[..., 0], rel[..., 1])
            # A teammate exactly on top gives no direction: block nothing along a made-up one.
            safe = np.maximum(dist, 1e-9)[..., None]
            u_m = np.where(dist[..., None] > 1e-9, rel / safe, 0.0)
            allow_m = np.maximum(0.0, dist - 2.0 * spec.radius - self.margin
                                 - 2.0 * _covered(u_m, vel, age)) / (2.0 * spec.dt)
            u = np.concatenate([u, u_m], axis=-2)
            allow = np.concatenate([allow, allow_m], axis=-1)
        return u, allow

    def apply(self, actions: Any, obs: Any, spec: TeamSpec, age: Any = 0.0,
              moving: Any = None) -> np.ndarray:
        """Filter body-frame commands ``(..., 2)`` given the same robots' observations.

        ``obs`` is ``(..., obs_dim)`` with the same leading shape. The result keeps float32
        for float32 actions (else float64) and meets every constraint of :meth:`limits`
        (``age`` and ``moving`` as there).
        """
        a_in = np.asarray(actions)
        if a_in.ndim < 1 or a_in.shape[-1] != 2:
            raise SafetyFilterError(f"safety filter: actions must end in 2, got {a_in.shape}")
        u, allow = self.limits(obs, spec, age, moving)
        if u.shape[:-2] != a_in.shape[:-1]:
            raise SafetyFilterError(f"safety filter: actions {a_in.shape} and observations "
                                    f"(leading shape {u.shape[:-2]}) do not match")
        clipped = clip_action(a_in, spec.v_max)
        a = clipped.astype(np.float64)
        if self.n_project > 0:
            order = np.argsort(allow, axis=-1, kind="stable")[..., :self.n_project]
            for k in range(order.shape[-1]):
                j = order[..., k]
                uj = np.take_along_axis(u, j[..., None, None], axis=-2)[..., 0, :]
                lim = np.take_along_axis(allow, j[..., None], axis=-1)[..., 0]
                comp = np.einsum("...i,...i->...", a, uj)
                excess = np.where(np.isfinite(lim), np.maximum(0.0, comp - lim), 0.0)
                a = a - excess[..., None] * uj
        comp = np.einsum("...ci,...i->...c", u, a)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(comp > allow, allow / np.where(comp > 0, comp, 1.0), 1.0)
        scale = np.clip(ratio.min(axis=-1, initial=1.0), 0.0, 1.0)
        return (a * scale[..., None]).astype(clipped.dtype)


def _covered(dirs: np.ndarray, vel: np.ndarray | None, age: np.ndarray) -> Any:
    """Way covered towards each direction ``dirs (..., C, 2)`` at ``vel`` during ``age``."""
    if vel is None:
        return 0.0
    return np.maximum(0.0, np.einsum("...ci,...i->...c", dirs, vel)) * age[..., None]


INTERVENTION = 0.05
"""A decision counts as one of the filter's interventions when the filter changes the command by
more than this [m/s] (Euclidean norm of the change)."""


def interventions(commanded: np.ndarray, executed: np.ndarray) -> np.ndarray:
    """Per command ``(...,)``: whether the filter intervened.

    That is, whether ``executed`` differs from ``commanded (..., 2)`` by more than
    :data:`INTERVENTION`.
    """
    change = np.asarray(executed, np.float64) - np.asarray(commanded, np.float64)
    return np.linalg.norm(change, axis=-1) > INTERVENTION


SAFETY_CHOICES = "'model' (as the model was trained), 'off', or a margin in metres"
"""What :func:`parse_safety_choice` accepts (for command lines and node parameters)."""


def parse_safety_choice(text: str) -> "str | SafetyFilter | None":
    """``"model"`` -> ``"model"``; ``"off"`` -> None; ``"0.05"`` -> ``SafetyFilter(0.05)``.

    A margin builds the default filter (4 projections, teammates on). Anything else raises
    :class:`SafetyFilterError` listing the choices.
    """
    word = str(text).strip().lower()
    if word == "model":
        return "model"
    if word in ("off", "none", ""):
        return None
    try:
        margin = float(word)
    except ValueError:
        raise SafetyFilterError(f"safety filter: expected {SAFETY_CHOICES}, got {text!r}") \
            from None
    return SafetyFilter(margin=margin, teammates=True)


def resolve_safety(choice: "str | SafetyFilter | None",
                   trained: "SafetyFilter | Mapping[str, Any] | None") -> SafetyFilter | None:
    """The filter to run: ``choice`` itself, or with ``"model"`` the one the model records.

    ``trained`` is the model's filter, or its record (sidecar ``safety_filter`` /
    ``SafetyFilter.to_dict``); None when it was trained without one. A string choice takes
    the one vocabulary of :func:`parse_safety_choice` (``"model"``, ``"off"``, a margin), so
    an API caller and a command line or node parameter say the same thing.
    """
    if isinstance(choice, str):
        choice = parse_safety_choice(choice)
    if choice is None or isinstance(choice, SafetyFilter):
        return choice
    if choice == "model":
        return trained if isinstance(trained, SafetyFilter) else SafetyFilter.from_dict(trained)
    raise SafetyFilterError(f"safety filter: expected {SAFETY_CHOICES} or a SafetyFilter, "
                            f"got {choice!r}")
