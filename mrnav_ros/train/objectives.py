"""The PPO objectives of the three modes: GAE with episode ends and the clipped losses.

:func:`compute_gae` turns one rollout's rewards and values into advantages and returns,
bootstrapping timeouts (and, by default, collisions) from their terminal observation;
:func:`ppo_loss` is the clipped surrogate and value loss of one minibatch, with the ratio per
team-step (``joint``, the paper's) or per robot (``mappo``, ``ippo``). The trainer
(:mod:`mrnav_ros.train.ppo`) calls both; neither knows about worlds or networks.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from mrnav_ros.train.config import MODES

__all__ = ["LossTerms", "compute_gae", "explained_variance", "ppo_loss"]


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    truncated: torch.Tensor,
    terminal_values: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation (Schulman et al. 2016) with episode ends.

    Args:
        rewards: ``(T, W)`` team reward r_t of the transition o_t -> o_{t+1}.
        values: ``(T, W)`` V(o_t), or ``(T, W, N)`` per-robot values (IPPO).
        dones: ``(T, W)`` the episode ended at step t (any reason); o_{t+1} is then the
            first observation of the next episode.
        truncated: ``(T, W)`` the episode ended at step t and is bootstrapped from its terminal
            observation (TIMEOUT; and COLLISION with ``PPOConfig.collision_bootstrap``).
        terminal_values: same shape as ``values``: V(terminal_obs_t), read where truncated.
        last_value: ``(W)`` or ``(W, N)``: V(o_T) after the last step.

    Returns ``(advantages, returns)`` shaped like ``values``; returns = advantages + values.
    The one-step target is ``r_t + gamma * V(o_{t+1})`` while running,
    ``r_t + gamma * V(terminal_obs_t)`` where truncated and ``r_t`` at other ends (SUCCESS);
    the lambda-recursion never crosses an episode end.
    """
    extra = values.dim() - rewards.dim()
    if extra not in (0, 1) or values.shape[:2] != rewards.shape:
        raise ValueError(f"values {tuple(values.shape)} must be rewards' shape "
                         f"{tuple(rewards.shape)} (+ a robot axis)")
    if truncated.shape != dones.shape or dones.shape != rewards.shape:
        raise ValueError("rewards, dones and truncated must have the same shape")
    if bool((truncated.bool() & ~dones.bool()).any()):
        raise ValueError("truncated must imply done")

    def per_value(x: torch.Tensor) -> torch.Tensor:
        x = x.to(values.dtype)
        return x.unsqueeze(-1) if extra else x

    r, d, tr = per_value(rewards), per_value(dones), per_value(truncated)
    n_steps = rewards.shape[0]
    advantages = torch.zeros_like(values)
    last_gae = torch.zeros_like(last_value, dtype=values.dtype)
    for t in reversed(range(n_steps)):
        next_value = last_value if t == n_steps - 1 else values[t + 1]
        # Where done: bootstrap from the terminal observation only where truncated.
        next_value = torch.where(d[t] > 0, tr[t] * terminal_values[t], next_value)
        delta = r[t] + gamma * next_value - values[t]
        last_gae = delta + gamma * gae_lambda * (1.0 - d[t]) * last_gae
        advantages[t] = last_gae
    return advantages, advantages + values


class LossTerms(NamedTuple):
    """The PPO loss of one minibatch and its diagnostics (all scalar tensors)."""

    loss: torch.Tensor
    pg_loss: torch.Tensor
    v_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: torch.Tensor
    clipfrac: torch.Tensor


def ppo_loss(
    mode: str,
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    new_value: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    clip_coef: float,
    vf_coef: float,
    ent_coef: float,
    norm_adv: bool,
) -> LossTerms:
    """Clipped surrogate + value loss for one minibatch of M team-steps of N robots.

    Args:
        mode: ``joint``, ``mappo`` or ``ippo``.
        new_logprob, old_logprob: ``(M, N)`` per-robot log pi(a_i|o_i).
        advantages: ``(M,)`` team advantages (joint, mappo) or ``(M, N)`` (ippo).
        new_value, returns: ``(M,)`` (joint, mappo) or ``(M, N)`` (ippo).
        entropy: scalar mean per-robot policy entropy (the bonus weight is ``ent_coef``).

    joint: ``ratio (M,) = exp(sum_i logratio_i)``; mappo/ippo: ``ratio (M, N)`` with the
    advantage broadcast over robots (mappo) or per robot (ippo); in all modes
    ``pg_loss = mean(max(-A * ratio, -A * clip(ratio, 1 - eps, 1 + eps)))``,
    ``v_loss = 0.5 * mean((V - R)^2)``, ``loss = pg - ent_coef * H + vf_coef * v_loss``.
    approx_kl is the k3 estimator ``mean((ratio - 1) - log ratio)`` of the ratio the mode clips.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if new_logprob.dim() != 2 or new_logprob.shape != old_logprob.shape:
        raise ValueError("log-probs must be (M, N) and equal in shape")
    want = new_logprob.shape if mode == "ippo" else new_logprob.shape[:1]
    for name, x in (("advantages", advantages), ("new_value", new_value), ("returns", returns)):
        if x.shape != want:
            raise ValueError(f"{mode}: {name} must have shape {tuple(want)}, got {tuple(x.shape)}")
    if norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    logratio = new_logprob - old_logprob
    if mode == "joint":
        logratio = logratio.sum(dim=-1)
    elif mode == "mappo":
        advantages = advantages.unsqueeze(-1)
    ratio = torch.exp(logratio)
    clipped = torch.clamp(ratio, 1.0 - clip_coef, 1.0 + clip_coef)
    pg_loss = torch.max(-advantages * ratio, -advantages * clipped).mean()
    v_loss = 0.5 * ((new_value - returns) ** 2).mean()
    loss = pg_loss - ent_coef * entropy + vf_coef * v_loss
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    return LossTerms(loss, pg_loss, v_loss, entropy.detach(), approx_kl, clipfrac)


def explained_variance(predicted: np.ndarray, target: np.ndarray) -> float:
    """1 - Var(target - predicted) / Var(target); NaN when the target has no variance."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - predicted)) / var
