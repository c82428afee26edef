"""A deployed model as the DAgger teacher: its commands behind its gain and safety filter (ours).

A policy fine-tuned behind the lidar safety filter leans on it, and a faster one more so: the
recurrent PPO model at command gain 2 reaches validation200 0.950 behind the filter and 0.50
without it (docs/experiments.md). The filter uses only the robot's own observation
(:mod:`mrnav_ros.core.safety`), so what the robot does behind it, ``filter(clip(k mean(o)))``,
is itself a function of the observation and the policy's memory, which a student of the same
inputs can learn. :class:`ModelTeacher` labels every state with exactly that command of an
exported model, run by :class:`~mrnav_ros.runtime.policy.OnnxPolicy` with the gain its sidecar
records for the team and its filter (or the same filter at a wider ``margin``, which leaves the
student slack). On the student's own unfiltered states (DAgger's beta-mixture,
:mod:`mrnav_ros.train.distill`) it learns where the filter would have stepped in, and the
gain and the filter end up inside the network.

A recurrent teacher carries one state per robot along the rollout's observations, zeroed
where an episode starts, as the runtime does on a robot.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.escape import EscapeConfig
from mrnav_ros.core.safety import SafetyFilter
from mrnav_ros.core.spec import ConfigError, TeamSpec

__all__ = ["ModelTeacher"]


class ModelTeacher:
    """Labels from an exported model: its command at its gain behind its safety filter."""

    def __init__(self, path: str | Path, spec: TeamSpec, n_envs: int,
                 margin: float = -1.0) -> None:
        """Load ``path`` (an ``.onnx`` with its sidecar) for ``spec``'s team and ``n_envs`` worlds.

        ``margin`` < 0 labels behind the filter the sidecar records; ``margin`` >= 0 behind that
        filter (the default filter with teammates, if it records none) at this clearance [m].
        :attr:`deploy_safety` and :attr:`escape` keep what the sidecar records: what a student
        of this teacher is deployed, and validated, with.
        """
        from mrnav_ros.runtime.policy import ModelError, OnnxPolicy

        try:
            recorded = OnnxPolicy.load(path, spec, safety="model", escape="model", gain="model")
            self.deploy_safety: SafetyFilter | None = recorded.safety
            self.escape: EscapeConfig | None = recorded.escape
            if margin < 0:
                self.policy = recorded
            else:
                base = recorded.safety or SafetyFilter(teammates=True)
                self.policy = OnnxPolicy.load(path, spec, escape="model", gain="model",
                                              safety=dataclasses.replace(base, margin=margin))
        except (ModelError, ValueError) as exc:
            raise ConfigError(f"teacher_model: {exc}") from None
        self.path = Path(path)
        self.spec = spec
        self.n_envs = int(n_envs)
        self.state = self.policy.initial_state(self.n_envs * spec.n_robots)

    @property
    def label_safety(self) -> SafetyFilter | None:
        """The filter the labels are computed behind."""
        return self.policy.safety

    @property
    def gain(self) -> float:
        """The command gain of the labels (the sidecar's, for this team size)."""
        return self.policy.gain

    def describe(self) -> dict[str, Any]:
        """What labelled the data, for checkpoints and sidecars.

        The file and its digest, the gain and filter of the labels, and the filter and escape
        the student is deployed with.
        """
        def record(value: Any) -> Any:
            return None if value is None else value.to_dict()

        return {"model": str(self.path), "onnx_sha256": self.policy.sidecar.get("onnx_sha256"),
                "gain": self.gain, "label_filter": record(self.label_safety),
                "deploy_filter": record(self.deploy_safety), "escape": record(self.escape)}

    def assign(self, env: int, *_: Any, **__: Any) -> None:
        """A new scene in environment ``env``: nothing to build (a model needs no map)."""

    def actions(self, obs: Any, starts: Any) -> np.ndarray:
        """The labels ``(E, N, 2)`` for observations ``(E, N, obs_dim)``; advances the state.

        ``starts`` ``(E,)`` marks the environments whose episode starts with these
        observations: their robots' states are zeroed first. Call once per world step.
        """
        obs = np.asarray(obs, dtype=np.float32)
        n = self.spec.n_robots
        if obs.shape != (self.n_envs, n, self.spec.obs_dim):
            raise ValueError(f"ModelTeacher.actions: obs must be ({self.n_envs}, {n}, "
                             f"{self.spec.obs_dim}), got {obs.shape}")
        keep = np.repeat(~np.asarray(starts, dtype=bool).reshape(self.n_envs), n)
        self.state = self.state * keep[:, None].astype(np.float32)
        action, self.state = self.policy.step(obs.reshape(-1, self.spec.obs_dim), self.state)
        return np.asarray(action, dtype=np.float32).reshape(self.n_envs, n, 2)
