"""The team reward of the paper (Sec. III-A, Eq. "reward_function"), one definition.

``R(s_t, a_t) = r_e + w_g R_g + w_c R_c + w_f R_f + w_p R_p`` for the step from state ``t`` to
state ``t+1``; weights and constants come from the :class:`TeamSpec`. Time indices:

- ``R_g`` (goal) uses the team centroids ``c_t`` (``pos_prev``) and ``c_{t+1}`` (``pos_next``):
  ``r_goal`` if ``|c_{t+1} - g| <= eps_g``, else ``|c_t - g| - |c_{t+1} - g|`` (progress).
- ``R_c`` (collision) is about the step's motion (the caller's ``collided``, checked along the
  motion by the simulator): ``r_collision`` if any collision, else 0.
- ``R_f`` (connectivity) uses ``p_{t+1}``: mean over pairs of ``min(0, d - |p_i - p_j|)``,
  i.e. ``-connectivity_violation(p_{t+1}, spec)``; 0 for a one-robot team. With
  ``spec.connectivity = "mst"`` the mean runs over the minimum spanning tree's edges instead
  (:mod:`mrnav_ros.core.metrics`).
- ``R_p`` (smoothness) uses ``v_t`` (``vel_prev``, the command applied in the previous step;
  zero after a reset) and ``v_{t+1}`` (``vel_next``, this step's command): mean over robots of
  ``-arccos(<v_t, v_{t+1}> / (|v_t| |v_{t+1}|))``, cosine clipped to [-1, 1]. If both speeds are
  below ``SPEED_EPS`` the angle is 0; if exactly one is, the angle is pi/2 (the mean angle to a
  uniformly random direction).
- ``r_e`` (efficiency) is a constant per step.

:func:`with_progress` is the one variant (ours, for training only): the same goal term with the
progress measured by another distance to the goal, e.g. the geodesic one of
:mod:`mrnav_ros.sim.geodesic`; the goal reward and the goal test stay the straight-line ones.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from mrnav_ros.core.metrics import centroid, connectivity_violation
from mrnav_ros.core.observation import broadcasts_to
from mrnav_ros.core.spec import TeamSpec

__all__ = ["SPEED_EPS", "RewardTerms", "goal_distance", "team_reward", "turn_angles",
           "with_progress"]

SPEED_EPS = 1e-6
"""Speeds below this [m/s] count as standing still in the smoothness term."""


class RewardTerms(NamedTuple):
    """The weighted reward terms of one step, each an array ``(...)``; ``total`` is their sum."""

    total: np.ndarray
    """r_e + w_g R_g + w_c R_c + w_f R_f + w_p R_p."""
    efficiency: np.ndarray
    """r_e (constant per step)."""
    goal: np.ndarray
    """w_g R_g."""
    collision: np.ndarray
    """w_c R_c."""
    connectivity: np.ndarray
    """w_f R_f."""
    smoothness: np.ndarray
    """w_p R_p."""


def goal_distance(positions: Any, goal: Any) -> np.ndarray:
    """Distance from the team centroid to the goal: ``(..., N, 2), (..., 2) -> (...)``."""
    diff = centroid(positions) - np.asarray(goal)
    return np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])


def turn_angles(vel_prev: Any, vel_next: Any) -> np.ndarray:
    """Per-robot angle between consecutive velocities ``(..., 2) -> (...)`` in [0, pi].

    Both speeds below ``SPEED_EPS`` -> 0; exactly one below -> pi/2.
    """
    v0 = np.asarray(vel_prev)
    v1 = np.asarray(vel_next)
    s0 = np.sqrt(v0[..., 0] * v0[..., 0] + v0[..., 1] * v0[..., 1])
    s1 = np.sqrt(v1[..., 0] * v1[..., 0] + v1[..., 1] * v1[..., 1])
    moving0 = s0 >= SPEED_EPS
    moving1 = s1 >= SPEED_EPS
    both = moving0 & moving1
    dot = v0[..., 0] * v1[..., 0] + v0[..., 1] * v1[..., 1]
    denom = np.where(both, s0 * s1, 1)
    cos = np.clip(np.where(both, dot / denom, 1), -1, 1)
    angle = np.arccos(cos)
    half_pi = angle.dtype.type(math.pi / 2)
    return np.where(moving0 ^ moving1, half_pi, angle).astype(angle.dtype, copy=False)


def _team_array(value: Any, name: str, n: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"team_reward: {name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim < 2 or arr.shape[-2:] != (n, 2):
        raise ValueError(f"team_reward: {name} must have shape (..., {n}, 2), got {arr.shape}")
    return arr


def team_reward(
    pos_prev: Any,
    pos_next: Any,
    vel_prev: Any,
    vel_next: Any,
    goal: Any,
    collided: Any,
    spec: TeamSpec,
) -> RewardTerms:
    """Team reward of the step ``t -> t+1``, vectorised over leading dimensions ``...``.

    Args:
        pos_prev: positions ``p_t (..., N, 2)``.
        pos_next: positions ``p_{t+1} (..., N, 2)``.
        vel_prev: velocities ``v_t (..., N, 2)`` (world frame; the previous command).
        vel_next: velocities ``v_{t+1} (..., N, 2)`` (world frame; this step's command).
        goal: goal ``(..., 2)``.
        collided: ``(...)`` bool, whether the step had any collision.
        spec: the team spec (weights, constants, eps_g, d).

    Returns :class:`RewardTerms` of arrays with the batch shape (0-d for one team). The dtype
    is float32 when all inputs are float32, otherwise float64. ``pos_prev``, ``pos_next``,
    ``vel_prev`` and ``vel_next`` must have the same shape; goal and collided must broadcast
    to the batch shape.
    """
    n = spec.n_robots
    arrays = {name: _team_array(v, name, n) for name, v in
              (("pos_prev", pos_prev), ("pos_next", pos_next), ("vel_prev", vel_prev),
               ("vel_next", vel_next))}
    shape = arrays["pos_prev"].shape
    for name, arr in arrays.items():
        if arr.shape != shape:
            raise ValueError(f"team_reward: {name} has shape {arr.shape}, pos_prev has {shape}")
    batch = shape[:-2]
    goal = np.asarray(goal)
    if goal.dtype.kind not in "fiu" or goal.ndim < 1 or goal.shape[-1] != 2:
        raise ValueError(f"team_reward: goal must be numeric with shape (..., 2), "
                         f"got {goal.shape} {goal.dtype}")
    hit = np.asarray(collided)
    if hit.dtype.kind not in "biu":
        raise ValueError(f"team_reward: collided must be bool, got dtype {hit.dtype}")
    for name, sub in (("goal", goal.shape[:-1]), ("collided", hit.shape)):
        if not broadcasts_to(sub, batch):
            raise ValueError(f"team_reward: {name} has batch shape {sub}, which does not "
                             f"broadcast to {batch}")
    dtype = np.result_type(np.float32, goal.dtype, *(a.dtype for a in arrays.values()))
    p0, p1, v0, v1 = (arrays[k].astype(dtype, copy=False)
                      for k in ("pos_prev", "pos_next", "vel_prev", "vel_next"))
    goal = goal.astype(dtype, copy=False)
    hit = np.broadcast_to(hit.astype(bool), batch)

    def full(value: float | np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(value, dtype=dtype), batch).copy()

    dist_prev = goal_distance(p0, goal)
    dist_next = goal_distance(p1, goal)
    r_g = np.where(dist_next <= spec.goal_eps, dtype.type(spec.r_goal), dist_prev - dist_next)
    r_c = np.where(hit, dtype.type(spec.r_collision), dtype.type(0))
    r_f = dtype.type(0) - connectivity_violation(p1, spec)  # +0.0, not -0.0
    r_p = -turn_angles(v0, v1).mean(axis=-1)

    efficiency = full(spec.r_e)
    goal_term = full(spec.w_g * r_g)
    collision = full(spec.w_c * r_c)
    connectivity = full(spec.w_f * r_f)
    smoothness = full(spec.w_p * r_p)
    total = efficiency + goal_term + collision + connectivity + smoothness
    return RewardTerms(full(total), efficiency, goal_term, collision, connectivity, smoothness)


def with_progress(terms: RewardTerms, pos_next: Any, goal: Any, progress: Any,
                  spec: TeamSpec) -> RewardTerms:
    """``terms`` with the progress part of ``R_g`` replaced by ``progress``, and a new total.

    ``progress (...)`` is the decrease of some distance to the goal over the step (for example
    the geodesic one); NaN entries keep the straight-line progress of ``terms``. A step that
    ends within eps_g of the goal (straight line, as in :func:`team_reward`) keeps ``r_goal``.
    The other terms are returned unchanged.
    """
    goal_term = np.asarray(terms.goal)
    dtype = goal_term.dtype
    batch = goal_term.shape
    prog = np.asarray(progress, dtype=np.float64)
    if not broadcasts_to(prog.shape, batch):
        raise ValueError(f"with_progress: progress has shape {prog.shape}, the terms {batch}")
    prog = np.broadcast_to(prog, batch)
    # The goal test of team_reward, in the terms' precision, so both decide alike.
    reached = goal_distance(np.asarray(pos_next).astype(dtype, copy=False),
                            np.asarray(goal).astype(dtype, copy=False)) <= spec.goal_eps
    keep = reached | ~np.isfinite(prog)
    new_goal = np.where(keep, goal_term, (spec.w_g * np.where(keep, 0.0, prog))).astype(dtype)
    total = (np.asarray(terms.efficiency) + new_goal + np.asarray(terms.collision)
             + np.asarray(terms.connectivity) + np.asarray(terms.smoothness)).astype(dtype)
    return terms._replace(total=total, goal=new_goal)
