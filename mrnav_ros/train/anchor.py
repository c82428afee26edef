"""The teacher anchor of PPO fine-tuning: the teacher's action on every rollout state.

Fine-tuning a behaviour-cloned policy with RL tends to undo what was cloned before the critic
has learned anything (the known failure of BC-then-RL; Rajeswaran et al. 2018, "Learning
complex dexterous manipulation with deep RL and demonstrations", keep a decaying imitation
term for this reason). Here the imitation term needs no stored demonstrations: the teacher of
:mod:`mrnav_ros.sim.teacher` labels any state, so every state the PPO rollout visits gets the
teacher's action, and the update adds ``weight * mean(((mu(o) - a_teacher) / v_max)^2)`` to
the PPO loss (DAgger's relabelling on the learner's own states, inside PPO). The weight
decays to zero (``PPOConfig.teacher_coef``, ``teacher_decay``), so the paper's reward has the
last word. The teacher plans on the scene's map, or (``sensing="seen"``) on what the team's
lidar rays have hit this episode, the teacher a recurrent student was distilled from.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.sim.sensed_teacher import SensedTeacherFields
from mrnav_ros.sim.teacher import TeacherConfig
from mrnav_ros.sim.teacher_fields import TeacherFields

__all__ = ["TeacherAnchor", "anchor_loss"]


class TeacherAnchor:
    """The teacher's labels for the current state of every environment of a batched world."""

    def __init__(self, world: Any, spec: TeamSpec, config: TeacherConfig | None = None,
                 cache_size: int = 4096, sensing: str = "map") -> None:
        """Attach to ``world`` (a ``BatchedWorld``) and build the fields of its current scenes.

        ``sensing``: ``map`` (:class:`TeacherFields`) or ``seen``
        (:class:`SensedTeacherFields`, which must see every step of an episode: call
        :meth:`labels` once per world step).
        """
        needed = ("positions", "headings", "goal", "scene_of", "scenario", "n_envs")
        missing = [name for name in needed if not hasattr(world, name)]
        if missing:
            raise ConfigError(f"teacher_coef: the teacher anchor needs a BatchedWorld (the "
                              f"world lacks {missing}); set teacher_coef: 0")
        self.world = world
        self.spec = spec
        self.fields: TeacherFields | SensedTeacherFields = (
            TeacherFields(spec, world.n_envs, config, cache_size=cache_size) if sensing == "map"
            else SensedTeacherFields(spec, world.n_envs, config, sensing))
        self.refresh(np.arange(world.n_envs))

    def refresh(self, envs: np.ndarray) -> None:
        """Install the fields of the scenes that the environments ``envs`` run now."""
        for e in np.asarray(envs, dtype=np.int64).ravel():
            self.fields.assign(int(e), self.world.scenario(int(e)),
                               np.asarray(self.world.goal[e], np.float64),
                               key=int(self.world.scene_of[e]))

    def labels(self) -> np.ndarray:
        """The teacher's body-frame commands ``(W, N, 2)`` float32 for the world's state now."""
        return self.fields.actions(self.world.positions, self.world.headings)


def anchor_loss(mean: Any, labels: Any, v_max: float) -> Any:
    """``mean(((mean - labels) / v_max)^2)`` over robots and axes (torch tensors)."""
    return (((mean - labels) / v_max) ** 2).mean()
