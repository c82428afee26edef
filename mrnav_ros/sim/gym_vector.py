"""A gymnasium ``VectorEnv`` over :class:`~mrnav_ros.sim.world.BatchedWorld` (B teams at once).

A thin adapter. One sub-environment is one team, so:

- ``single_observation_space`` is ``Box((N, obs_dim))`` (row i is robot i's core observation)
  and ``observation_space`` is ``Box((B, N, obs_dim))``; nothing is flattened, so a
  parameter-shared robot-level policy applies to the last axis directly;
- ``single_action_space`` is ``Box(-v_max, v_max, (N, 2))`` (body-frame velocities; the world
  norm-clips each to v_max) and ``action_space`` is ``Box(-v_max, v_max, (B, N, 2))``;
- ``rewards (B,)`` float64 is the team reward; ``terminations`` = success or collision,
  ``truncations`` = timeout (``horizon`` steps).

Autoreset is gymnasium's ``SAME_STEP`` mode (``metadata["autoreset_mode"]``): a finished
sub-environment has already been reset in the observation returned by :meth:`step`; its last
observation is ``infos["final_obs"]`` (a ``(B, N, obs_dim)`` array, valid where
``infos["_final_obs"]``) and its episode statistics are in ``infos["final_info"]`` (arrays
``(B,)`` with the usual ``_name`` masks: ``status``, ``episode_return``, ``episode_length``,
``connectivity``, ``efficiency``). Every step's ``infos`` also has ``status``, ``collided`` and
``reward_terms`` (the ``core.reward.RewardTerms`` fields, each ``(B,)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.noise import SimNoise
from mrnav_ros.sim.world import DEFAULT_HORIZON, BatchedWorld, SceneSource, StepOut

__all__ = ["MultiRobotNavVectorEnv"]


class MultiRobotNavVectorEnv(VectorEnv):
    """B independent teams stepped as one batch (see the module docstring).

    Args:
        num_envs: B.
        spec: team spec (default ``TeamSpec.load()``).
        scenes, horizon, noise, seed, backend, lidar, progress: as for :class:`BatchedWorld`
            (``progress="geodesic"``: the training option of :mod:`mrnav_ros.sim.geodesic`).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, spec: TeamSpec | None = None,
                 scenes: SceneSource | Sequence[Scenario] | None = None,
                 horizon: int = DEFAULT_HORIZON, noise: SimNoise | None = None, seed: int = 0,
                 backend: str = "core", lidar: bool = True,
                 progress: str = "euclidean") -> None:
        """Build the batched world; call :meth:`reset` before :meth:`step`."""
        self.spec = TeamSpec.load() if spec is None else spec
        self.world = BatchedWorld(self.spec, num_envs, scenes=scenes, horizon=horizon,
                                  noise=noise, seed=seed, backend=backend, lidar=lidar,
                                  progress=progress)
        self.num_envs = self.world.n_envs
        spec = self.spec
        low = np.full((spec.n_robots, spec.obs_dim), -np.inf, np.float32)
        high = np.full((spec.n_robots, spec.obs_dim), np.inf, np.float32)
        low[:, spec.obs_dim - spec.n_beams:] = 0.0
        high[:, spec.obs_dim - spec.n_beams:] = spec.lidar_range
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Box(-spec.v_max, spec.v_max,
                                              shape=(spec.n_robots, 2), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-environment; ``seed`` re-seeds the world.

        ``options={"mask": (B,) bool}`` resets only those sub-environments.
        """
        super().reset(seed=seed)
        if options and "mask" in options:
            if seed is not None:
                raise ValueError("reset: pass either seed or options['mask'], not both")
            self.world.reset_envs(np.asarray(options["mask"], dtype=bool))
            obs = self.world.obs
        else:
            obs = self.world.reset(seed=seed)
        return obs, {"scenario": np.array([self.world.scenario(b).name
                                           for b in range(self.num_envs)])}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        """Step every sub-environment once (actions ``(B, N, 2)``, body frame)."""
        out = self.world.step(actions)
        terminated = out.done & ~out.truncated
        return (out.obs, out.reward.astype(np.float64), terminated, out.truncated.copy(),
                self._infos(out))

    @staticmethod
    def _infos(out: StepOut) -> dict[str, Any]:
        """The vector ``infos`` dict of a step (gymnasium's array-and-mask convention)."""
        every = np.ones_like(out.done)
        infos: dict[str, Any] = {
            "status": out.status, "_status": every,
            "collided": out.collided, "_collided": every,
            "reward_terms": dict(out.terms), "_reward_terms": every,
        }
        if out.done.any():
            done = out.done
            final = {"status": out.status, "episode_return": out.episode_return,
                     "episode_length": out.episode_length, "connectivity": out.connectivity,
                     "efficiency": out.efficiency}
            final.update({f"_{k}": done for k in list(final)})
            infos.update({"final_obs": out.terminal_obs, "_final_obs": done,
                          "final_info": final, "_final_info": done})
        return infos

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release."""
