"""Teams of different sizes in one run: one :class:`BatchedWorld` per team size, stepped together.

Why not one batch padded to the largest team with an active-robot mask: every array of the
world, the kernels and the core functions would carry dead robots that must be kept out of the
lidar, the collisions, the centroid, the reward means and the metrics, and the N = 3 path would
no longer be the paper's code. Grouping by size keeps each group exactly a
:class:`~mrnav_ros.sim.world.BatchedWorld` of that N (observation length
``spec.obs_dim = 2 + 2 + 2(N-1) + n_beams``, its own scene pool sized for N), so every team
size runs the one tested code path; the cost is one step call per size instead of one.

The group of the spec's own team size gets the run's ``seed`` and so behaves exactly as a
``BatchedWorld`` of that size alone; the group of size ``n`` gets ``seed + SIZE_SEED_STRIDE * n``
otherwise. Whoever consumes the observations (the trainer) batches them per size, or pads
them to its own layout; this module does not define a padded layout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.metrics import EpisodeRecord
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TEAM_SIZES, ConfigError, TeamSpec
from mrnav_ros.sim.noise import load_sim_config
from mrnav_ros.sim.scene_bank import SceneSource
from mrnav_ros.sim.step_out import StepOut
from mrnav_ros.sim.world import BatchedWorld

__all__ = ["SIZE_SEED_STRIDE", "MixedTeamWorld"]

SIZE_SEED_STRIDE = 1_000_003
"""Seed offset per robot of the groups whose size is not the spec's own (a prime, so groups of
different runs' seeds do not collide for small seeds)."""


class MixedTeamWorld:
    """Environments of teams of several sizes; ``worlds[n]`` is the BatchedWorld of size n.

    Args:
        spec: the team spec; every field but ``n_robots`` is shared by all groups.
        envs_per_size: ``{n: B_n}``, team size (2..6) to its number of environments.
        scenes: ``{n: SceneSource or scenarios}`` per size; a size left out (or None) gets
            the default of BatchedWorld, a cached pool of random scenes generated for n.
        seed: the run's seed (see the module docstring for each group's).
        **world: keyword arguments every group's BatchedWorld gets (horizon, noise, backend,
            auto_reset, lidar, progress).
    """

    def __init__(self, spec: TeamSpec, envs_per_size: Mapping[int, int],
                 scenes: Mapping[int, SceneSource | Sequence[Scenario] | None] | None = None,
                 seed: int = 0, **world: Any) -> None:
        """Build one BatchedWorld per team size."""
        sizes = self._sizes(envs_per_size)
        scenes = dict(scenes or {})
        extra = sorted(set(scenes) - set(sizes))
        if extra:
            raise ValueError(f"MixedTeamWorld: scenes given for team sizes {extra} that have no "
                             f"environments (sizes: {list(sizes)})")
        self.spec = spec
        self.seed = int(seed)
        self.worlds: dict[int, BatchedWorld] = {
            n: BatchedWorld(spec.replace(n_robots=n), int(envs_per_size[n]),
                            scenes=scenes.get(n), seed=self.size_seed(n), **world)
            for n in sizes}

    @staticmethod
    def _sizes(envs_per_size: Mapping[int, int]) -> tuple[int, ...]:
        """The sorted team sizes, each checked (2..6, at least one environment)."""
        if not envs_per_size:
            raise ValueError("MixedTeamWorld: envs_per_size is empty")
        for n, b in envs_per_size.items():
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n not in TEAM_SIZES:
                raise ValueError(f"MixedTeamWorld: team size {n!r} is not one of "
                                 f"{list(TEAM_SIZES)}")
            if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 1:
                raise ValueError(f"MixedTeamWorld: team size {n} needs >= 1 environment, "
                                 f"got {b!r}")
        return tuple(sorted(int(n) for n in envs_per_size))

    def size_seed(self, n: int) -> int:
        """The seed of the group of size ``n``."""
        return self.seed if n == self.spec.n_robots else self.seed + SIZE_SEED_STRIDE * n

    @property
    def sizes(self) -> tuple[int, ...]:
        """The team sizes, increasing."""
        return tuple(self.worlds)

    @property
    def n_envs(self) -> int:
        """Environments over all sizes."""
        return sum(w.n_envs for w in self.worlds.values())

    @property
    def goal_fraction(self) -> float:
        """The goal curriculum's fraction, the same for every group (BatchedWorld's)."""
        return next(iter(self.worlds.values())).goal_fraction

    @goal_fraction.setter
    def goal_fraction(self, value: float) -> None:
        for w in self.worlds.values():
            w.goal_fraction = value

    def reset(self, seed: int | None = None) -> dict[int, np.ndarray]:
        """Reset every group (re-seeded as in the module docstring when ``seed`` is given).

        Returns ``{n: obs (B_n, n, obs_dim_n)}``.
        """
        if seed is not None:
            self.seed = int(seed)
        return {n: w.reset(None if seed is None else self.size_seed(n))
                for n, w in self.worlds.items()}

    def step(self, actions: Mapping[int, Any]) -> dict[int, StepOut]:
        """Step every group: ``{n: actions (B_n, n, 2)}`` in, ``{n: StepOut}`` out."""
        if set(actions) != set(self.worlds):
            raise ValueError(f"MixedTeamWorld.step: actions for team sizes {sorted(actions)}, "
                             f"the world has {list(self.worlds)}")
        return {n: w.step(actions[n]) for n, w in self.worlds.items()}

    @staticmethod
    def records(outs: Mapping[int, StepOut]) -> list[tuple[int, int, EpisodeRecord]]:
        """``(team size, environment, record)`` of every episode that ended on this step."""
        return [(n, env, rec) for n, out in outs.items() for env, rec in out.records()]

    @classmethod
    def from_config(cls, spec: TeamSpec, envs_per_size: Mapping[int, int],
                    path: str | Path | None = None, **overrides: Any) -> MixedTeamWorld:
        """One :meth:`BatchedWorld.from_config` per size (``config/sim.yaml`` or ``path``).

        The scene source of the file is built for each size (a pool is generated and cached
        per team size); ``seed`` (the file's, or an override) seeds the run as in the module
        docstring.
        """
        sizes = cls._sizes(envs_per_size)
        if "scenes" in overrides:
            raise ConfigError("MixedTeamWorld.from_config: give scenes per size to the "
                              "constructor, not as an override")
        self = cls.__new__(cls)
        self.spec = spec
        config, _ = load_sim_config(path)
        self.seed = int(overrides.pop("seed", (config.get("world") or {}).get("seed", 0)))
        self.worlds = {n: BatchedWorld.from_config(spec.replace(n_robots=n),
                                                   int(envs_per_size[n]), path,
                                                   seed=self.size_seed(n), **overrides)
                       for n in sizes}
        return self
