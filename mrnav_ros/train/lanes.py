"""What one rollout keeps: the buffer, and one lane of worlds per team size.

:class:`RolloutBuffer` holds one iteration's ``(T, W, ...)`` tensors. :class:`TeamLane` is the
worlds of one team size with their rollout state (buffer, recurrent state, escape, anchor,
episode counters); a run trains on one lane per size of ``PPOConfig.team_sizes``
(:func:`lane_specs` splits the worlds), or on one lane of the team spec's N. The trainer
(:mod:`mrnav_ros.train.ppo`) steps the lanes in turn with the shared policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mrnav_ros.core.escape import StallEscape
from mrnav_ros.core.observation import pad_teammates
from mrnav_ros.core.spec import TeamSpec, default_connectivity
from mrnav_ros.train.anchor import TeacherAnchor
from mrnav_ros.train.config import PPOConfig

__all__ = ["RolloutBuffer", "TeamLane", "lane_specs"]


class RolloutBuffer:
    """One iteration's data, (T, W, ...) torch tensors; values are filled in after collection."""

    def __init__(self, cfg: PPOConfig, spec: TeamSpec, n_envs: int | None = None) -> None:
        """Preallocate for T = num_steps, W = ``n_envs`` (default num_envs), N robots."""
        t, n, d = cfg.num_steps, spec.n_robots, spec.obs_dim
        w = cfg.num_envs if n_envs is None else int(n_envs)
        self.obs = torch.zeros(t, w, n, d)
        self.actions = torch.zeros(t, w, n, 2)
        self.logprobs = torch.zeros(t, w, n)
        self.rewards = torch.zeros(t, w)
        self.dones = torch.zeros(t, w, dtype=torch.bool)
        self.truncated = torch.zeros(t, w, dtype=torch.bool)
        self.terminal_obs = torch.zeros(t, w, n, d)
        """Pre-reset observations, stored only where truncated (for the TIMEOUT bootstrap)."""
        self.last_obs = torch.zeros(w, n, d)
        self.teacher = torch.zeros(t, w, n, 2)
        """The teacher's action on every state (filled only with the teacher anchor on)."""
        self.filtered_mean = torch.zeros(t, w, n, 2)
        """The safety filter's version of the policy's mean on every state (filter anchor)."""
        self.starts = torch.zeros(t, w, dtype=torch.bool)
        """The step begins an episode: a recurrent policy's state is zeroed before it."""
        self.h0 = torch.zeros(w, n, max(cfg.hidden, 1))
        """A recurrent policy's state before the rollout's first step (zeroed where it starts)."""


class TeamLane:
    """The worlds of one team size and their rollout state (a run has one per size).

    The worlds run the lane's own ``spec`` (its N and connectivity rule), and the buffer
    holds their observations as they are. Policy and value read them in the run's layout
    (:meth:`inputs`): a team smaller than the layout's is padded, its empty teammate slots
    masked (``core.observation.pad_teammates``).
    """

    def __init__(self, cfg: PPOConfig, spec: TeamSpec, layout: TeamSpec, n_envs: int,
                 world: Any) -> None:
        """State for ``n_envs`` worlds of ``spec`` read in ``layout``'s observation layout."""
        self.spec, self.layout, self.n_envs, self.world = spec, layout, int(n_envs), world
        self.share = self.n_envs / cfg.num_envs
        """The lane's share of the worlds: its weight in each update step."""
        self.slots = layout.n_robots - 1
        self.mask: torch.Tensor | None = None
        """``(N, slots)``: which of the layout's teammate slots hold a teammate (None: all)."""
        if spec.n_robots != layout.n_robots:
            _, mask = pad_teammates(np.zeros((spec.n_robots, spec.obs_dim)), spec, self.slots)
            self.mask = torch.from_numpy(mask)
        self.buffer = RolloutBuffer(cfg, spec, self.n_envs)
        self.escape: StallEscape | None = None
        self.anchor: TeacherAnchor | None = None
        self.next_obs = torch.zeros(self.n_envs, spec.n_robots, spec.obs_dim)
        self.h = torch.zeros(self.n_envs, spec.n_robots, max(cfg.hidden, 1))
        """A recurrent policy's state per robot, carried across steps and rollouts."""
        self.starts = np.ones(self.n_envs, np.bool_)
        """Per environment: the next observation begins an episode."""
        self.episode_return = np.zeros(self.n_envs)
        self.episode_length = np.zeros(self.n_envs, dtype=np.int64)
        self.unfiltered = np.arange(self.n_envs) < round(cfg.unfiltered_fraction * self.n_envs)
        """Per environment: stepped without the safety filter (``unfiltered_fraction``)."""

    def inputs(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Observations ``(..., N, obs_dim)`` in the layout, and their mask (None: full team)."""
        if self.mask is None:
            return obs, None
        padded, _ = pad_teammates(obs.numpy(), self.spec, self.slots)
        return torch.from_numpy(padded), self.mask.expand(*obs.shape[:-1], self.slots)

    def get_state(self) -> dict[str, Any]:
        """What a checkpoint keeps of the lane (its world's state where the world has one)."""
        get_state = getattr(self.world, "get_state", None)
        return {"world_state": get_state() if callable(get_state) else None,
                "next_obs": self.next_obs.clone(), "h": self.h.clone(),
                "starts": self.starts.copy(), "episode_return": self.episode_return.copy(),
                "episode_length": self.episode_length.copy()}

    def set_state(self, state: dict[str, Any]) -> bool:
        """Continue from :meth:`get_state`; False when the world cannot (it must be reset)."""
        set_state = getattr(self.world, "set_state", None)
        if state.get("world_state") is None or not callable(set_state):
            return False
        set_state(state["world_state"])
        self.next_obs = state["next_obs"].clone()
        if "h" in state:
            self.h, self.starts = state["h"].clone(), state["starts"].copy()
        self.episode_return = state["episode_return"].copy()
        self.episode_length = state["episode_length"].copy()
        return True


def lane_specs(cfg: PPOConfig, spec: TeamSpec) -> list[tuple[TeamSpec, int]]:
    """Each team size's spec and world count: ``num_envs`` split over ``cfg.sizes``.

    The run's own N keeps the spec as given; the other sizes take the spec's constants with
    their N and ``core.spec.default_connectivity``. Larger teams get the leftover worlds.
    """
    sizes = cfg.sizes(spec.n_robots)
    counts = [len(part) for part in np.array_split(np.arange(cfg.num_envs), len(sizes))][::-1]
    return [(spec if n == spec.n_robots else
             spec.replace(n_robots=n, connectivity=default_connectivity(n)), count)
            for n, count in zip(sizes, counts, strict=True)]
