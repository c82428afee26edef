"""Team controllers the evaluation harness runs: the learned policy and the APF baseline.

Every controller meets :class:`~mrnav_ros.episodes.controllers.TeamController`:
``reset(scenarios)`` at the start of an episode (batch) and ``act(observations, state)`` once
per control step, returning body-frame velocity commands for all robots. Observations are
``(N, obs_dim)`` for one team or ``(B, N, obs_dim)`` for a batch; the actions then have shape
``(N, 2)`` or ``(B, N, 2)``. The learned controllers, the team state and the stall escape are
defined in :mod:`mrnav_ros.episodes.controllers` (the trainers' validation runs them too) and
are importable from here.

- :class:`OnnxController`, :class:`CheckpointController` and :class:`TorchPolicyController`
  (an in-memory network) run the learned robot-level policy
  decentralized: each robot's action depends on its own observation row only, and the
  *deterministic* action (the Gaussian mean) is used. They ignore ``state``.
  The two file-based ones take ``safety``: ``"model"`` (default) runs the lidar safety
  filter the model was trained behind, if any (:mod:`mrnav_ros.core.safety`), ``None`` none,
  a ``SafetyFilter`` that one; the in-memory one takes a ``SafetyFilter`` or ``None``. The
  filter in use is :attr:`safety`.
- :class:`EscapingController` wraps a learned controller with the map-free stall escape
  (:mod:`mrnav_ros.core.escape`; ours): when the team's progress stalls it heads for a
  virtual goal to one side for a while, from ``state``'s positions and goal. The file-based
  controllers take ``escape`` like ``safety`` (``"model"``: the one the sidecar records) and
  expose it as :attr:`escape`; :func:`with_escape` wraps them when it is on.
- :class:`GuidedController` wraps a learned controller with guide points from a planner that
  knows the map (:mod:`mrnav_ros.core.guide`; the paper's remedy for dead ends, not its
  learned method): every step it replaces each robot's goal observation by the team's guide
  point, computed from ``state``.
- :class:`SensedGuidedController` is the same with no map: the guide points are planned on
  the map that the team's own dense scans build (:mod:`mrnav_ros.core.mapping`), as the
  guide node does with ``map_source: scans``.
- :class:`ApfController` is the paper's rule-based comparison with global environment
  knowledge: it reads the obstacle polygons of the scenario at ``reset`` and the team's
  positions, headings and goal from ``state`` at every step (not the lidar), as in Sec. IV-C.

- :class:`TeacherController` is the map-aware teacher of the distillation
  (:mod:`mrnav_ros.sim.teacher`): at ``reset`` it builds each scenario's fields (from the
  reference planner's plan, unless ``use_plan`` is off); at every step it reads the positions
  and headings from ``state``. Like the APF and the planner it is not a robot-side method.

torch is imported only inside :class:`TorchPolicyController` (and so
:class:`CheckpointController`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.baselines.apf import ApfGains, ObstacleField, apf_actions, noise_directions
from mrnav_ros.core.command_gain import CommandGain, resolve_gain
from mrnav_ros.core.escape import EscapeConfig, resolve_escape
from mrnav_ros.core.guide import GuideConfig, GuidePlanner
from mrnav_ros.core.mapping import SENSED_MARGIN, MappedGuide, MapperConfig, beam_directions
from mrnav_ros.core.safety import SafetyFilter, resolve_safety
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.controllers import (
    EscapingController,
    OnnxController,
    ReaimedController,
    RowPolicyController,
    TeamController,
    TeamState,
    TorchPolicyController,
    check_observations,
    with_escape,
)

__all__ = [
    "ApfController",
    "CheckpointController",
    "EscapingController",
    "TorchPolicyController",
    "GuidedController",
    "OnnxController",
    "SensedGuidedController",
    "SensedScans",
    "TeacherController",
    "TeamController",
    "TeamState",
    "with_escape",
]


class CheckpointController(TorchPolicyController):
    """The learned policy from a trainer checkpoint (torch is imported here only)."""

    def __init__(self, path: str | Path, spec: TeamSpec, name: str | None = None,
                 safety: str | SafetyFilter | None = "model",
                 escape: str | EscapeConfig | None = "model",
                 gain: str | CommandGain | None = "model") -> None:
        """Load the policy network from ``path`` via ``mrnav_ros.train``.

        ``escape="model"``: the stall escape's default settings when the run trained behind
        it (``stall_escape`` in its config), else none. ``gain="model"``: 1 (a checkpoint
        records no command gain; ``mrnav-export --command-gain`` adds one to a model).
        """
        from mrnav_ros.core.spec import SPEC_FIELDS_CHECKED, ConfigError, spec_differences
        from mrnav_ros.train.checkpoints import (
            CHECKPOINT_NAME,
            checkpoint_config,
            config_escape,
            config_hidden,
            config_safety_filter,
            load_checkpoint,
        )
        from mrnav_ros.train.networks import make_policy

        self.path = Path(path)
        if self.path.is_dir():
            self.path = self.path / CHECKPOINT_NAME
        state = load_checkpoint(self.path)
        trained = TeamSpec.from_dict(state["team_spec"], source=str(self.path))
        diff = spec_differences(trained.to_dict(), spec, SPEC_FIELDS_CHECKED)
        if diff:
            raise ConfigError(f"{self.path}: checkpoint was trained for another team: "
                              + "; ".join(diff))
        cfg = checkpoint_config(state)
        policy = make_policy(trained, frame=cfg["policy_frame"], hidden=config_hidden(cfg))
        policy.load_state_dict(state["policy"])
        policy.eval()
        name = name or (self.path.parent.name if self.path.name == CHECKPOINT_NAME
                        else self.path.stem)
        super().__init__(policy, spec, name, resolve_safety(safety, config_safety_filter(cfg)),
                         resolve_gain(gain, None, spec.n_robots))
        trained = config_escape(cfg)
        self.escape = resolve_escape(escape, None if trained is None else trained.to_dict(),
                                     spec.n_robots)


class GuidedController(ReaimedController):
    """A learned controller that heads for guide points instead of the goal (global map).

    At :meth:`reset` it builds a :class:`core.guide.GuidePlanner` for the scenarios; at every
    :meth:`act` it takes the team's guide point from ``state.positions``. Guide points replace
    the stall escape (:attr:`escape` is None).
    """

    def __init__(self, inner: RowPolicyController, spec: TeamSpec,
                 config: GuideConfig | None = None) -> None:
        super().__init__(inner, spec)
        self.config = config or GuideConfig()
        self.planner: GuidePlanner | None = None
        self.last_guide: np.ndarray | None = None
        """The guide points of the last :meth:`act` ``(B, 2)`` (or ``(2,)`` for one team)."""

    def _start(self, scenarios: list[Any]) -> None:
        self.planner = GuidePlanner(scenarios, self.spec, self.config)

    def _targets(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        assert self.planner is not None
        guide = self.planner.guide_points(positions)
        self.last_guide = guide[0] if self._single else guide
        return guide



@dataclasses.dataclass(frozen=True)
class SensedScans:
    """The scans the sensed guide points map from: the sim node's RPLIDAR-A2 emulation.

    Each robot's scan at every control step, rendered as ``nodes.sim_node`` renders it
    (``scan_count`` beams over the full circle from ``-pi``, ``range_min`` to ``range_max``,
    the teammates as discs), with the sim node's Gaussian range noise and beam dropout.
    """

    count: int = 720
    """Beams per scan (the sim node's ``scan_count``)."""
    range_min: float = 0.15
    """[m] (the A2 driver's)."""
    range_max: float = 12.0
    """[m] (the A2's)."""
    noise_std: float = 0.0
    """[m] Gaussian noise on every return (the sim node's ``scan_noise_std``)."""
    dropout: float = 0.0
    """Fraction of returns replaced by +inf (the sim node's ``scan_dropout``)."""

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for results files)."""
        return dataclasses.asdict(self)


class SensedGuidedController(ReaimedController):
    """Guide points planned on the map the team's own scans build (no prior map).

    The guide node's ``map_source: scans`` for a batch of teams: every step each robot's
    dense scan (:class:`SensedScans`, rendered and folded in by the numba twins in
    :mod:`mrnav_ros.sim.mapping_kernels` of :class:`core.mapping.ScanMapper`) updates its
    team's log-odds grid, and :class:`core.mapping.MappedGuide` re-plans when the map changes
    the route. :meth:`episode_info` reports how much of the arena each team has sensed.
    """

    def __init__(self, inner: RowPolicyController, spec: TeamSpec,
                 config: GuideConfig | None = None, mapper: MapperConfig | None = None,
                 scans: SensedScans | None = None, seed: int = 0,
                 replan_period: float = 2.0) -> None:
        super().__init__(inner, spec)
        self.config = config or GuideConfig(margin=SENSED_MARGIN)
        self.mapper_config = mapper or MapperConfig()
        self.scans = scans or SensedScans()
        self.seed = int(seed)
        self.replan_period = float(replan_period)
        self.guides: list[MappedGuide] = []
        self.last_guide: np.ndarray | None = None
        self._headings: np.ndarray | None = None

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """As the wrapped controller, aimed at the guide points of the sensed maps."""
        if state is not None:
            head = np.asarray(state.headings, dtype=np.float64)
            self._headings = head[None] if self._single else head
        return super().act(observations, state)

    def _start(self, scenarios: list[Any]) -> None:
        from mrnav_ros.core.geometry import ObstacleSet
        from mrnav_ros.sim.mapping_kernels import batch_mappers, pack_segments

        mappers, self._logodds, self._observed = batch_mappers(
            self.spec, self.mapper_config, len(scenarios))
        self.guides = [MappedGuide(m, self.config, self.replan_period) for m in mappers]
        for g, sc in zip(self.guides, scenarios):
            g.set_goal(sc.goal)
        self._segments, self._seg_start = pack_segments(
            [ObstacleSet.from_polygons(sc.obstacles, self.spec).segments for sc in scenarios])
        self._rng = np.random.default_rng(self.seed)
        self._dirs: np.ndarray | None = None
        self._step = 0

    def _targets(self, positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        from mrnav_ros.sim.mapping_kernels import dense_scans, integrate_scans, scan_faults

        pos = np.asarray(positions, dtype=np.float64)
        sc = self.scans
        if self._dirs is None:  # headings are fixed for an episode
            assert self._headings is not None
            inc = 2.0 * math.pi / (sc.count - 1)
            self._dirs = np.stack([np.stack([beam_directions(h, sc.count, -math.pi, inc)
                                             for h in team]) for team in self._headings])
        ranges = dense_scans(pos, self._dirs, self._segments, self._seg_start,
                             self.spec.radius, sc.range_min, sc.range_max)
        ranges = scan_faults(ranges, sc.noise_std, sc.dropout, sc.range_min, sc.range_max,
                             self._rng)
        integrate_scans(self._logodds, self._observed, pos, self._dirs, ranges, sc.range_min,
                        sc.range_max, self.mapper_config, self.spec.radius)
        now = self._step * self.spec.dt
        self._step += 1
        out = np.empty((len(self.guides), 2))
        for b, (g, c) in enumerate(zip(self.guides, pos.mean(axis=1))):
            g.set_goal(goals[b])
            g.refresh(c, now)
            out[b] = g.guide_point(c)
        self.last_guide = out[0] if self._single else out
        return out

    def episode_info(self, index: int) -> dict[str, Any]:
        """What environment ``index``'s episode sensed and how often it re-planned."""
        g = self.guides[index]
        return {**super().episode_info(index), "sensed_fraction": g.mapper.sensed_fraction(),
                "replans": g.replans}


class ApfController:
    """The APF baseline (``mrnav_ros.baselines.apf``) with global obstacle knowledge.

    At :meth:`reset` it reads each scenario's obstacle polygons (plus the arena walls) and its
    start formation (the offsets of the starts from their centroid, used by the ``"slot"``
    attraction); at every :meth:`act` it reads positions, headings and goal from the state.
    The noise schema (``gains.noise_gain > 0``) draws its directions from a generator seeded
    with ``seed`` at every reset, so repeated runs give identical actions.
    """

    deterministic = True

    def __init__(self, spec: TeamSpec, gains: ApfGains | None = None, name: str = "apf",
                 seed: int = 0) -> None:
        """Use ``gains`` (default :class:`ApfGains`, one gain set for every scene)."""
        self.spec = spec
        self.gains = ApfGains() if gains is None else gains
        self.gains.check(spec)
        self.name = name
        self.seed = int(seed)
        self.field: ObstacleField | None = None
        self.formation: np.ndarray | None = None
        self._batched = False
        self._rng = np.random.default_rng(self.seed)
        self._noise: np.ndarray | None = None
        self._steps = 0

    def reset(self, scenarios: Any) -> None:
        """Read the obstacles and start formation of one scenario or a sequence of B scenarios.

        Each scenario needs ``obstacles`` (a sequence of ``(K, 2)`` polygons) and ``starts``
        (``(N, 2)``); the arena walls are added when ``spec.arena_walls``.
        """
        many = isinstance(scenarios, Sequence) and not hasattr(scenarios, "obstacles")
        items = list(scenarios) if many else [scenarios]
        if not items:
            raise ValueError("ApfController.reset: no scenarios")
        fields = [ObstacleField.from_polygons(s.obstacles, self.spec) for s in items]
        starts = [np.asarray(s.starts, dtype=np.float64) for s in items]
        for i, st in enumerate(starts):
            if st.shape != (self.spec.n_robots, 2):
                raise ValueError(f"ApfController.reset: scenario {i} has starts of shape "
                                 f"{st.shape}, expected ({self.spec.n_robots}, 2)")
        offsets = np.stack([st - st.mean(axis=0) for st in starts])
        self._batched = many
        self.field = ObstacleField.stack(fields) if many else fields[0]
        self.formation = offsets if many else offsets[0]
        self._rng = np.random.default_rng(self.seed)
        self._noise = None
        self._steps = 0

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Body-frame APF commands from ``state`` (positions, headings, goal) and the obstacles.

        ``observations`` are used only for their shape: the APF plans on global knowledge.
        """
        obs = check_observations(observations, self.spec, "ApfController")
        if state is None:
            raise ValueError("ApfController: needs the world state (positions, headings, goal)")
        if self.field is None or self.formation is None:
            raise RuntimeError("ApfController: call reset(scenarios) before act()")
        pos = np.asarray(state.positions, dtype=np.float64)
        heading = np.asarray(state.headings, dtype=np.float64)
        goal = np.asarray(state.goal, dtype=np.float64)
        lead = obs.shape[:-2]
        if pos.shape != (*lead, self.spec.n_robots, 2) or heading.shape != pos.shape[:-1] \
                or goal.shape != (*lead, 2):
            raise ValueError(f"ApfController: state shapes positions {pos.shape}, headings "
                             f"{heading.shape}, goal {goal.shape} do not match observations "
                             f"{obs.shape}")
        if pos.shape[:-1] != self.formation.shape[:-1]:
            raise ValueError(f"ApfController: observations {obs.shape} do not match the "
                             f"{'batch' if self._batched else 'single'} scenario(s) given to "
                             f"reset() (formation {self.formation.shape})")
        noise = None
        if self.gains.noise_gain > 0:
            if self._steps % self.gains.noise_persistence == 0:
                self._noise = noise_directions(self._rng, pos.shape[:-1])
            noise = self._noise
        self._steps += 1
        return apf_actions(pos, heading, goal, self.field, self.spec, self.gains,
                           self.formation, noise)


class TeacherController:
    """The distillation teacher (:mod:`mrnav_ros.sim.teacher`) as a team controller.

    By default the teacher places the team and routes it itself (what the distillation uses).
    ``use_plan`` gives each robot the track of :func:`baselines.planner.plan_team` as its route
    and its planned goal place instead (about 1.3 s per scene at reset; where the planner
    finds no plan, the teacher places the team itself).
    """

    deterministic = True

    def __init__(self, spec: TeamSpec, config: Any = None, name: str = "teacher",
                 use_plan: bool = False) -> None:
        from mrnav_ros.sim.teacher import TeacherConfig

        self.spec = spec
        self.config = TeacherConfig() if config is None else config
        self.name = name
        self.use_plan = bool(use_plan)
        self.safety = None
        self.fields: Any = None
        self._single = False

    def reset(self, scenarios: Any) -> None:
        """Build the fields of one scenario or a sequence of B scenarios."""
        from mrnav_ros.baselines.planner import plan_team

        items = self._new_fields(scenarios)
        for i, sc in enumerate(items):
            plan = plan_team(sc, self.spec) if self.use_plan else None
            self.fields.assign(i, sc, plan=None if plan is None else plan.positions)

    def _new_fields(self, scenarios: Any) -> list[Scenario]:
        """Empty fields for one scenario or a sequence of them; the scenarios as a list."""
        from mrnav_ros.sim.teacher_fields import TeacherFields

        self._single = isinstance(scenarios, Scenario)
        items = [scenarios] if self._single else list(scenarios)
        if not items:
            raise ValueError(f"{type(self).__name__}.reset: no scenarios")
        self.fields = TeacherFields(self.spec, len(items), self.config)
        return items

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Body-frame teacher commands from ``state`` (``observations`` give the shape only)."""
        obs = check_observations(observations, self.spec, "TeacherController")
        if state is None:
            raise ValueError("TeacherController: needs the world state (positions, headings)")
        if self.fields is None:
            raise RuntimeError("TeacherController: call reset(scenarios) before act()")
        pos = np.asarray(state.positions, dtype=np.float64)
        head = np.asarray(state.headings, dtype=np.float64)
        if self._single:
            pos, head = pos[None], head[None]
        if pos.shape != (self.fields.n_envs, *obs.shape[-2:-1], 2):
            raise ValueError(f"TeacherController: positions {pos.shape} do not match the "
                             f"scenario(s) given to reset()")
        out = self.fields.actions(pos, head).astype(np.float64)
        return out[0] if self._single else out
