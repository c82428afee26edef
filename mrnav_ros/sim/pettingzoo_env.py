"""PettingZoo ``ParallelEnv`` over a one-environment :class:`~mrnav_ros.sim.world.BatchedWorld`.

A thin adapter: agents ``robot_0 .. robot_{N-1}``, each observing its own vector
(``Box(obs_dim)``, float32, the core observation) and acting with a body-frame velocity
(``Box(-v_max, v_max, (2,))``; the world norm-clips it to v_max). Every agent receives the
team reward; all agents terminate together (success or collision) or are truncated together
(timeout, ``horizon`` steps), and then ``agents`` is empty until :meth:`reset`.

The world resets itself when an episode ends; this adapter hides that: :meth:`step` returns the
final observation, and the next :meth:`reset` without a seed simply starts the episode the world
already prepared (so a ``cycle`` scenario list is not skipped). ``infos[agent]`` holds the step's
``status`` name, the reward ``terms`` and, at the end, the episode statistics.
An agent missing from ``actions`` stands still (zero velocity).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.noise import SimNoise
from mrnav_ros.sim.world import DEFAULT_HORIZON, BatchedWorld, SceneSource, StepOut

__all__ = ["MultiRobotNavParallelEnv", "observation_box"]


def observation_box(spec: TeamSpec) -> spaces.Box:
    """One robot's observation space: unbounded vectors, beams in ``[0, lidar_range]``."""
    low = np.full(spec.obs_dim, -np.inf, np.float32)
    high = np.full(spec.obs_dim, np.inf, np.float32)
    lidar = slice(spec.obs_dim - spec.n_beams, spec.obs_dim)
    low[lidar] = 0.0
    high[lidar] = spec.lidar_range
    return spaces.Box(low, high, dtype=np.float32)


class MultiRobotNavParallelEnv(ParallelEnv):
    """The paper's team navigation task as a PettingZoo parallel environment (B = 1).

    Args:
        spec: team spec (default ``TeamSpec.load()``, i.e. ``config/team.yaml``).
        scenes: scene source or list of scenarios (default: a cached pool of random scenes).
        horizon: episode length limit [steps].
        noise: sim-to-real knobs (default: all off).
        seed: seed of the world when :meth:`reset` gets none.
        backend: the world's backend; ``fused`` by default (one compiled call per step, the
            fast path for a single world, tested equal to ``core``).
        render_mode: only ``None`` is supported.
        progress: the goal term's progress, ``"euclidean"`` (the paper's) or ``"geodesic"``
            (the training option of :mod:`mrnav_ros.sim.geodesic`).
    """

    metadata = {"name": "mrnav_team_nav_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, spec: TeamSpec | None = None,
                 scenes: SceneSource | Sequence[Scenario] | None = None,
                 horizon: int = DEFAULT_HORIZON, noise: SimNoise | None = None, seed: int = 0,
                 backend: str = "fused", render_mode: str | None = None,
                 progress: str = "euclidean") -> None:
        """Build the one-environment world; call :meth:`reset` before :meth:`step`."""
        if render_mode is not None:
            raise ValueError(f"MultiRobotNavParallelEnv: render_mode {render_mode!r} is not "
                             "supported (use mrnav_ros.core.figures to draw scenes)")
        self.spec = TeamSpec.load() if spec is None else spec
        self.world = BatchedWorld(self.spec, 1, scenes=scenes, horizon=horizon, noise=noise,
                                  seed=seed, backend=backend, progress=progress)
        self.render_mode = None
        self.possible_agents = [f"robot_{i}" for i in range(self.spec.n_robots)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._prepared = False  # the world auto-reset after the last episode ended

    @functools.lru_cache(maxsize=None)  # one space object per agent, as the API requires
    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call)."""
        self._check_agent(agent)
        return observation_box(self.spec)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        """The action space of ``agent``: body-frame velocity ``[vx, vy]`` in m/s."""
        self._check_agent(agent)
        v = self.spec.v_max
        return spaces.Box(-v, v, shape=(2,), dtype=np.float32)

    def _check_agent(self, agent: str) -> None:
        """Raise KeyError for a name that is not one of ``possible_agents``."""
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray],
                                                              dict[str, dict]]:
        """Start an episode; ``seed`` re-seeds the world (scene draws, headings, noise)."""
        if seed is not None or not self._prepared:
            obs = self.world.reset(seed=seed)
        else:
            obs = self.world.obs
        self._prepared = False
        self.agents = list(self.possible_agents)
        return ({a: obs[0, i] for i, a in enumerate(self.agents)},
                {a: {"scenario": self.world.scenario(0).name} for a in self.agents})

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply every agent's action for one control interval (see the module docstring)."""
        if not self.agents:
            raise RuntimeError("MultiRobotNavParallelEnv.step: no live agents; call reset()")
        a = np.zeros((1, self.spec.n_robots, 2), np.float32)
        for agent, action in actions.items():
            self._check_agent(agent)
            a[0, self._index[agent]] = np.asarray(action, dtype=np.float32).reshape(2)
        out = self.world.step(a)
        obs = out.terminal_obs[0]
        done = bool(out.done[0])
        status = EpisodeStatus(int(out.status[0]))
        reward = float(out.reward[0])
        info = self._info(out, status)
        agents = self.agents
        observations = {ag: obs[self._index[ag]] for ag in agents}
        rewards = {ag: reward for ag in agents}
        terminations = {ag: status in (EpisodeStatus.SUCCESS, EpisodeStatus.COLLISION)
                        for ag in agents}
        truncations = {ag: status == EpisodeStatus.TIMEOUT for ag in agents}
        infos = {ag: dict(info) for ag in agents}
        if done:
            self.agents = []
            self._prepared = True
        return observations, rewards, terminations, truncations, infos

    @staticmethod
    def _info(out: StepOut, status: EpisodeStatus) -> dict[str, Any]:
        """The per-agent info of a step."""
        info: dict[str, Any] = {"status": status.name,
                                "terms": {k: float(v[0]) for k, v in out.terms.items()}}
        if out.done[0]:
            info["episode"] = {"return": float(out.episode_return[0]),
                               "length": int(out.episode_length[0]),
                               "connectivity": float(out.connectivity[0]),
                               "efficiency": float(out.efficiency[0])}
        return info

    def state(self) -> np.ndarray:
        """The global state: every robot's current observation, concatenated (N*obs_dim,)."""
        return self.world.obs[0].reshape(-1)

    def render(self) -> None:
        """No rendering (``render_mode`` is always None)."""
        return None

    def close(self) -> None:
        """Nothing to release."""
