"""Sim-to-real knobs of the batched world (:class:`SimNoise`), all off by default.

Each knob models one way the real robots differ from the ideal simulator (paper Sec. IV-D:
"both the observations and actions in real world are fairly noisy and imperfect"):

- ``lidar_noise_std``: Gaussian noise on every beam reading [m]; the noisy reading is clipped to
  ``[0, lidar_range]``.
- ``beam_dropout``: probability that a beam returns nothing; a dropped beam reads
  ``lidar_range`` (the contract's "no return", as an RPLIDAR ``inf`` is read).
- ``action_noise_std``: Gaussian noise on the executed world velocity [m/s], per robot and axis.
  The robot moves with ``v_cmd + noise``; its observation ``o_v`` and the smoothness reward keep
  the commanded (clipped) velocity, which is what the real robot knows.
- ``mocap_noise_std``: Gaussian noise on the positions the robots observe [m] (motion capture
  error): each robot's measured position is perturbed once per step and used for its own
  ``o_g`` and for every teammate's ``o_m``. Collisions, rewards and termination use the true
  positions.
- ``obs_latency``: the observation returned after a step is the one from ``k`` steps earlier
  (a FIFO of observations, filled with the reset observation at every reset).
- ``command_delay``: the deployed loop's delay between the state a command is computed from
  and the command taking effect (sensor age, the tick's phase against the 10 Hz scans and
  poses, transport). Each environment and step draws ``tau ~ U(0, command_delay)``; for the
  first ``tau`` of the step the robots keep their previous velocity, so the step moves them by
  ``tau * v_t + (dt - tau) * v_{t+1}`` (:func:`command_delay_offset`). ``o_v`` and the
  smoothness term keep the command, as with ``action_noise_std``.

All noise is drawn from the world's seeded generator, so a run stays deterministic per seed;
each step draws the command delay first, then the action noise, lidar noise, drop-outs and
mocap noise.
The values load from ``config/sim.yaml`` (section ``noise``); unknown keys are rejected.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mrnav_ros.core.observation import body_to_world, clip_action
from mrnav_ros.core.spec import ConfigError, TeamSpec, dataclass_from_mapping, load_yaml_mapping

__all__ = ["SimNoise", "command_delay_offset", "load_sim_config"]


@dataclasses.dataclass(frozen=True)
class SimNoise:
    """Sim-to-real perturbations of the batched world; the defaults switch every one off."""

    lidar_noise_std: float = 0.0
    """Standard deviation of Gaussian noise on each beam reading [m]."""
    beam_dropout: float = 0.0
    """Probability that a beam returns nothing and reads ``lidar_range``."""
    action_noise_std: float = 0.0
    """Standard deviation of Gaussian noise on the executed velocity, per axis [m/s]."""
    mocap_noise_std: float = 0.0
    """Standard deviation of Gaussian noise on observed positions, per axis [m]."""
    obs_latency: int = 0
    """Observation delay k [steps]: the policy sees the observation from k steps ago."""
    command_delay: float = 0.0
    """Largest delay before a command takes effect [s], drawn uniformly per env and step."""

    def __post_init__(self) -> None:
        """Reject negative, non-finite or out-of-range values, naming the field."""
        for name in ("lidar_noise_std", "action_noise_std", "mocap_noise_std", "command_delay"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"sim noise: {name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"sim noise: {name} must be finite and >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        drop = self.beam_dropout
        if isinstance(drop, bool) or not isinstance(drop, (int, float)) or not 0 <= drop <= 1:
            raise ConfigError(f"sim noise: beam_dropout must be a probability in [0, 1], "
                              f"got {drop!r}")
        object.__setattr__(self, "beam_dropout", float(drop))
        lat = self.obs_latency
        if isinstance(lat, bool) or not isinstance(lat, int) or lat < 0:
            raise ConfigError(f"sim noise: obs_latency must be an integer >= 0, got {lat!r}")

    def check(self, spec: TeamSpec) -> None:
        """Reject knobs that do not fit ``spec`` (a command delay must be shorter than dt)."""
        if self.command_delay >= spec.dt:
            raise ConfigError(f"sim noise: command_delay must be < dt = {spec.dt} s, got "
                              f"{self.command_delay!r}")

    @property
    def enabled(self) -> bool:
        """Whether any knob is on."""
        return self != SimNoise()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> "SimNoise":
        """Build from a mapping; unknown keys and bad values raise ConfigError naming source."""
        return dataclass_from_mapping(cls, data, source, "noise")

    @classmethod
    def load(cls, path: str | Path | None = None) -> "SimNoise":
        """Load the ``noise`` section of ``config/sim.yaml`` (or of ``path``)."""
        config, source = load_sim_config(path)
        return cls.from_dict(config.get("noise") or {}, source=f"{source}: noise")


_SECTIONS = ("world", "noise")


def load_sim_config(path: str | Path | None = None) -> tuple[dict[str, Any], str]:
    """Read ``config/sim.yaml`` (or ``path``): its ``sim`` mapping and the file name.

    The mapping may hold the sections ``world`` and ``noise``; anything else is rejected.
    """
    if path is None:
        from mrnav_ros.resources import config_path

        path = config_path("sim.yaml")
    path = Path(path)
    data = load_yaml_mapping(path)
    sim = data.get("sim", data)
    if not isinstance(sim, dict):
        raise ConfigError(f"{path}: 'sim' must be a mapping, got {type(sim).__name__}")
    unknown = sorted(str(k) for k in sim if k not in _SECTIONS)
    if unknown:
        raise ConfigError(f"{path}: unknown sim section(s) {unknown}; known: {list(_SECTIONS)}")
    return dict(sim), str(path)


def command_delay_offset(actions: np.ndarray, headings: np.ndarray, velocities: np.ndarray,
                         max_delay: float, spec: TeamSpec,
                         rng: np.random.Generator) -> np.ndarray:
    """The step's velocity offset ``(B, N, 2)`` float32 from a command delay (``command_delay``).

    ``tau ~ U(0, max_delay)`` per environment; the robots move ``tau * v_t + (dt - tau) *
    v_{t+1}``, i.e. with ``v_{t+1} + (tau / dt) * (v_t - v_{t+1})``, where ``v_{t+1}`` is the
    clipped command in the world frame and ``v_t`` (``velocities``) the previous one.
    """
    share = rng.uniform(0.0, max_delay / spec.dt, (actions.shape[0], 1, 1)).astype(np.float32)
    command = body_to_world(clip_action(actions, spec.v_max), headings)
    return (share * (velocities - command)).astype(np.float32)
