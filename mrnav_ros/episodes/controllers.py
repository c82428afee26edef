"""The controllers every caller runs in the batched world: the learned policy and the escape.

:class:`TeamController` is what :func:`mrnav_ros.episodes.run.run_episodes` needs:
``reset(scenarios)`` at the start of an episode (batch) and ``act(observations, state)`` once
per control step, returning body-frame velocity commands for all robots. Observations are
``(N, obs_dim)`` for one team or ``(B, N, obs_dim)`` for a batch; the actions then have shape
``(N, 2)`` or ``(B, N, 2)``.

- :class:`OnnxController` (a model file, through ``runtime.policy.OnnxPolicy``) and
  :class:`TorchPolicyController` (an in-memory network, the trainers' validation) run the
  learned robot-level policy decentralized: each robot's action depends on its own
  observation row (and, for a recurrent model, its own state), and the *deterministic*
  action (the Gaussian mean) is used. The filter in use is :attr:`safety`.
- :class:`EscapingController` wraps a learned controller with the map-free stall escape
  (:mod:`mrnav_ros.core.escape`): when the team's progress stalls it heads for a virtual goal
  to one side for a while, from ``state``'s positions and goal; :func:`with_escape` wraps a
  controller whose model records the escape.

The evaluator's other controllers (checkpoints, guide points, the APF, the planner, the
teacher) build on these in :mod:`mrnav_ros.evaluation.controllers`. torch is imported only
inside :class:`TorchPolicyController`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mrnav_ros.core.command_gain import CommandGain, gained_action
from mrnav_ros.core.escape import EscapeConfig, StallEscape
from mrnav_ros.core.guide import with_goal
from mrnav_ros.core.observation import pad_teammates
from mrnav_ros.core.safety import SafetyFilter, interventions
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = ["EscapingController", "OnnxController", "TeamController", "TeamState",
           "TorchPolicyController", "check_observations", "with_escape"]


@dataclasses.dataclass(frozen=True)
class TeamState:
    """The world state a controller may read besides the observations (world frame).

    Shapes are ``(N, 2)``, ``(N,)``, ``(2,)`` for one team or carry a leading batch
    dimension ``B``. The APF (global knowledge), the guide points and the stall escape use
    it.
    """

    positions: np.ndarray
    """Robot positions [m]."""
    headings: np.ndarray
    """Fixed robot headings [rad] (body frame = world frame rotated by the heading)."""
    goal: np.ndarray
    """The team goal [m]."""

    @classmethod
    def from_world(cls, world: Any) -> TeamState:
        """Snapshot a ``sim.world.BatchedWorld``'s ``positions``, ``headings`` and ``goal``."""
        return cls(np.array(world.positions, dtype=np.float64),
                   np.array(world.headings, dtype=np.float64),
                   np.array(world.goal, dtype=np.float64))


@runtime_checkable
class TeamController(Protocol):
    """What :func:`mrnav_ros.episodes.run.run_episodes` needs from a team controller."""

    name: str
    """Short label for tables and figures."""
    deterministic: bool
    """Whether ``act`` is a deterministic function of its inputs."""

    def reset(self, scenarios: Any) -> None:
        """Start new episodes: one scenario, or a sequence of B scenarios (one per env)."""
        ...

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Body-frame actions ``(..., N, 2)`` for observations ``(..., N, obs_dim)``."""
        ...


def check_observations(observations: Any, spec: TeamSpec, where: str) -> np.ndarray:
    """Validate ``(N, obs_dim)`` or ``(B, N, obs_dim)`` observations; return float32."""
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim not in (2, 3) or obs.shape[-2:] != (spec.n_robots, spec.obs_dim):
        raise ValueError(f"{where}: observations must have shape (N, obs_dim) or "
                         f"(B, N, obs_dim) = (..., {spec.n_robots}, {spec.obs_dim}), "
                         f"got {obs.shape}")
    return obs


class RowPolicyController:
    """Shared part of the learned controllers: apply a per-robot policy row by row."""

    name: str
    deterministic: bool = True

    def __init__(self, spec: TeamSpec) -> None:
        self.spec = spec
        self.start_counts()
        self._intervened = np.zeros(0, dtype=bool)
        self.safety: SafetyFilter | None = None
        self.escape: EscapeConfig | None = None
        """The stall escape this model is deployed with (run by :class:`EscapingController`)."""
        self.gain = 1.0
        """The command gain this team runs (:mod:`mrnav_ros.core.command_gain`)."""

    def reset(self, scenarios: Any) -> None:
        """New episodes: the decision counts start again (a reactive policy has no state)."""
        self.start_counts()

    def _rows(self, rows: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Deterministic (mean) actions; each robot sees only its own observation row.

        Behind a filter, counts per team the decisions and the filter's interventions
        (:func:`core.safety.interventions`) since the counts last started
        (:meth:`episode_info`).
        """
        obs = check_observations(observations, self.spec, type(self).__name__)
        rows = obs.reshape(-1, self.spec.obs_dim)
        self._intervened = np.zeros(rows.shape[0], dtype=bool)
        out = np.asarray(self._rows(rows), dtype=np.float64)
        if out.shape != (rows.shape[0], 2):
            raise ValueError(f"{type(self).__name__}: policy returned shape {out.shape} for "
                             f"{rows.shape[0]} observations, expected ({rows.shape[0]}, 2)")
        teams = self._intervened.reshape(-1, self.spec.n_robots).sum(axis=1)
        if self._decisions is None or self._decisions.shape != teams.shape:
            self._decisions = np.zeros(teams.shape, np.int64)
            self._interventions = np.zeros(teams.shape, np.int64)
        self._decisions += self.spec.n_robots
        self._interventions += teams
        return out.reshape(*obs.shape[:-1], 2)

    def start_counts(self) -> None:
        """Start the per-team decision and intervention counts again (at :meth:`reset`)."""
        self._decisions: np.ndarray | None = None
        self._interventions = np.zeros(0, np.int64)

    def episode_info(self, index: int) -> dict[str, Any]:
        """Team ``index``'s robot decisions so far and how many the filter changed.

        ``filter_decisions`` and ``filter_interventions`` (a change of more than
        ``core.safety.INTERVENTION``); empty without a filter.
        """
        if self.safety is None or self._decisions is None:
            return {}
        return {"filter_decisions": int(self._decisions[index]),
                "filter_interventions": int(self._interventions[index])}


class OnnxController(RowPolicyController):
    """The learned policy from an ONNX file via ``mrnav_ros.runtime.policy.OnnxPolicy``."""

    def __init__(self, path: str | Path, spec: TeamSpec, name: str | None = None,
                 safety: str | SafetyFilter | None = "model",
                 escape: str | EscapeConfig | None = "model",
                 gain: str | CommandGain | None = "model") -> None:
        """Load ``path`` (checked against ``spec``); ``name`` defaults to the file stem.

        ``safety``, ``escape`` and ``gain`` as in ``OnnxPolicy.load``.
        """
        super().__init__(spec)
        from mrnav_ros.runtime.policy import OnnxPolicy

        self.path = Path(path)
        self.policy = OnnxPolicy.load(self.path, spec, safety=safety, escape=escape, gain=gain)
        self.safety = self.policy.safety
        self.escape = self.policy.escape
        self.gain = self.policy.gain
        self.name = name or self.path.stem

    def reset(self, scenarios: Any) -> None:
        """New episodes: a recurrent model's states start at zero, the counts start again."""
        self.policy.reset()
        super().reset(scenarios)

    def _rows(self, rows: np.ndarray) -> np.ndarray:
        action = self.policy.act(rows)
        self._intervened = self.policy.last_intervened
        return action


class TorchPolicyController(RowPolicyController):
    """An in-memory torch ``RobotPolicy`` (the trainers' validation; torch is imported here).

    The action is the network's Gaussian mean times ``gain``
    (:mod:`mrnav_ros.core.command_gain`), norm-clipped to v_max like the ONNX runtime's, then
    passed through ``safety`` when it is given. A recurrent policy
    (``RecurrentRobotPolicy``) keeps one state per robot row, zeroed by :meth:`reset`. A
    policy built for a larger team reads ``spec``'s team padded, its empty teammate slots
    masked (:func:`core.observation.pad_teammates`), as the ONNX runtime does.
    """

    def __init__(self, policy: Any, spec: TeamSpec, name: str = "policy",
                 safety: SafetyFilter | None = None, gain: float = 1.0) -> None:
        """Wrap ``policy`` (a ``mrnav_ros.train.networks.RobotPolicy``) for ``spec``."""
        super().__init__(spec)
        import torch

        self._torch = torch
        self.policy = policy
        self.safety = safety
        self.gain = float(gain)
        self.name = name
        self._state: Any = None
        self._slots = int(policy.encoder.layout.n_mates)
        if self._slots < spec.n_robots - 1:
            raise ValueError(f"TorchPolicyController: the policy reads {self._slots} teammates, "
                             f"the team has {spec.n_robots - 1}")

    def reset(self, scenarios: Any) -> None:
        """New episodes: a recurrent policy's states start at zero, the counts start again."""
        self._state = None
        super().reset(scenarios)

    def _rows(self, rows: np.ndarray) -> np.ndarray:
        mask = None
        if self._slots != self.spec.n_robots - 1:
            padded, slots = pad_teammates(rows, self.spec, self._slots)
            x = self._torch.as_tensor(padded)
            mask = self._torch.as_tensor(slots)
        else:
            x = self._torch.as_tensor(rows, dtype=self._torch.float32)
        with self._torch.no_grad():
            if getattr(self.policy, "recurrent", False):
                if self._state is None or self._state.shape[0] != x.shape[0]:
                    self._state = self.policy.initial_state(x.shape[0])
                mean, self._state = self.policy.step(x, self._state, mask)
            else:
                mean = self.policy(x, mask)
        action = gained_action(mean.cpu().numpy(), self.gain, self.spec.v_max)
        if self.safety is not None:
            commanded = action
            action = self.safety.apply(action, rows, self.spec)
            self._intervened = interventions(commanded, action)
        return action


class ReaimedController:
    """Shared part of the wrappers that re-aim a learned controller's o_g (escape, guide points).

    Every step it reads the team's world state, asks :meth:`_targets` where each team heads,
    and gives the inner controller observations whose o_g points there
    (:func:`core.guide.with_goal`). The episode, its goal test and its metrics keep the goal.
    """

    escape: EscapeConfig | None = None

    def __init__(self, inner: RowPolicyController, spec: TeamSpec) -> None:
        self.inner = inner
        self.spec = spec
        self.name = inner.name
        self.gain = getattr(inner, "gain", 1.0)
        self.deterministic = inner.deterministic
        self.path = getattr(inner, "path", None)
        self.safety = inner.safety
        self._ready = False

    def reset(self, scenarios: Any) -> None:
        """Start the wrapper's per-team state for one scenario or one per environment."""
        self._single = isinstance(scenarios, Scenario)
        self._start([scenarios] if self._single else list(scenarios))
        self._ready = True
        self.inner.reset(scenarios)

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """The inner controller's actions on observations aimed at :meth:`_targets`."""
        where = type(self).__name__
        if not self._ready:
            raise RuntimeError(f"{where}.act: call reset(scenarios) first")
        if state is None:
            raise ValueError(f"{where}.act: needs the team state (positions, headings, goal)")
        obs = check_observations(observations, self.spec, where)
        pos, head = np.asarray(state.positions), np.asarray(state.headings)
        goal = np.asarray(state.goal, dtype=np.float64)
        if self._single:
            obs, pos, head, goal = obs[None], pos[None], head[None], goal[None]
        target = self._targets(pos, goal.reshape(-1, 2))
        actions = self.inner.act(with_goal(obs, pos, head, target, self.spec))
        return actions[0] if self._single else actions

    def episode_info(self, index: int) -> dict[str, Any]:
        """The inner controller's account of team ``index``'s episode (its filter counts)."""
        info = getattr(self.inner, "episode_info", None)
        return {} if info is None else info(index)

    def _start(self, scenarios: list[Any]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _targets(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover - abstract


class EscapingController(ReaimedController):
    """A learned controller behind the stall escape (:class:`core.escape.StallEscape`).

    Every step the escape takes the team centroid from ``state.positions`` and the goal from
    ``state.goal`` and says where to head: the goal, or a virtual goal while a stall lasts.
    """

    def __init__(self, inner: RowPolicyController, spec: TeamSpec,
                 config: EscapeConfig) -> None:
        super().__init__(inner, spec)
        self.config = config
        self.escape = config
        self.state: StallEscape | None = None
        """The escape's per-team state (after :meth:`reset`)."""

    def _start(self, scenarios: list[Any]) -> None:
        self.state = StallEscape(self.config, len(scenarios))

    def _targets(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        assert self.state is not None
        return self.state.target(positions.mean(axis=1), goals)


def with_escape(controller: Any, spec: TeamSpec) -> Any:
    """``controller`` behind its model's stall escape, or itself when it has none."""
    config = getattr(controller, "escape", None)
    return controller if config is None else EscapingController(controller, spec, config)
