"""The batched world: B environments x N holonomic robots stepped together.

One step of every environment, in this order (all arrays carry a leading ``B``):

1. ``a`` (body frame) -> ``core.observation.clip_action`` -> ``body_to_world`` = the command
   ``v_{t+1}`` (world frame; what ``o_v`` reports and the smoothness term compares).
2. ``p_{t+1} = p_t + dt * (v_{t+1} + command delay offset + action noise)``
   (:mod:`mrnav_ros.sim.noise`).
3. Swept collisions along the motion (``swept_clearance`` against obstacles and walls,
   ``swept_pair_distance`` between robots; :mod:`mrnav_ros.sim.geometry_kernels`): a robot
   cannot tunnel through a thin wall.
4. ``core.reward.team_reward`` on ``(p_t, p_{t+1}, v_t, v_{t+1}, goal, collided)``.
5. ``core.metrics.episode_status`` with ``t+1`` and the horizon (collision > success >
   timeout); episode statistics accumulate (return, ``core.metrics.connectivity_violation``).
6. The sector lidar at ``p_{t+1}`` (``sector_lidar``: obstacles, walls and teammates), sensor
   noise, then ``core.observation.observe_team``, then the observation latency FIFO.
7. Finished environments reset on their own (new scene, random headings) and their slot of
   ``obs`` holds the first observation of the new episode; ``terminal_obs`` and
   ``terminal_positions`` keep the last observation and positions of the finished episode.

With ``auto_reset=False`` step 7 is skipped: a finished environment is **frozen** at its
terminal state until :meth:`BatchedWorld.reset_envs` (or :meth:`~BatchedWorld.reset`) revives
it. While frozen, its actions are ignored and its state (positions, velocities, ``t``,
episode statistics) does not change; every step reports ``frozen`` and ``done`` true, the
final ``status`` (and ``truncated``) of its episode again, reward and every reward term 0,
``collided`` false, the same ``obs`` as on its last step, and no episode statistics (NaN / 0:
each episode is reported once, on the step it ends, and :meth:`StepOut.records` lists it once).
``horizon=None`` means no timeout (an episode ends only on success or collision), e.g. for the
ROS sim node, which steps one never-ending episode.

Goal curriculum (:attr:`BatchedWorld.goal_fraction`, training only; 1.0 by default and in
evaluation): with ``f < 1`` every reset pulls the scene's goal towards the start centroid
(:mod:`mrnav_ros.sim.goal_curriculum`).

Observation, reward, termination and metrics are the core's functions, called on the batch;
the compiled kernels do only geometry, and ``test/test_sim_kernels.py`` holds them to the
float64 reference (``core.lidar``, ``core.collision``) within 1e-5 m. There is no second
definition in this module. The optional ``backend="fused"`` is the one exception, for speed at
small B (the ROS sim node steps B = 1, where numpy's per-call overhead of the core functions
costs ~0.4 ms per step): :mod:`mrnav_ros.sim.fused_step` performs steps 1-6 in one compiled
call, a transcription of the core functions that ``test/test_world.py`` holds to them
bit for bit. Resets always use the core functions.

Speed (``mrnav-bench-sim``, random100 obstacles, lidar on, CPU time per step on this 2-core
machine): B = 512 costs about 3.3 ms (core) / 2.6 ms (fused), i.e. 155k / 195k team-steps per
CPU-second; B = 1 costs about 300 us (core: numpy's per-call overhead) / 22 us (fused).

Episode horizon: 256 steps = 128 s by default. The straight-line lower bound across the arena
is 10*sqrt(2) m / 0.7 m/s = 20 s = 40 steps; detours around clutter and a team that keeps
formation take several times that, and an episode cut too short teaches the value function
that timeouts are normal. The paper's T = 128 is the PPO rollout length per worker, not an
episode length (see ``config/train.yaml``).

Scenes come from a :class:`~mrnav_ros.sim.scene_bank.SceneSource` (a cached pool of random
scenes, fresh random scenes, or a list; :mod:`mrnav_ros.sim.scene_bank`). Headings are drawn
uniformly in [-pi, pi) at every reset unless the scenario fixes them: the policy must not depend
on the world frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.metrics import (
    EpisodeStatus,
    connectivity_violation,
    episode_connectivity,
    episode_efficiency,
    episode_status,
)
from mrnav_ros.core.observation import body_to_world, clip_action, observe_team
from mrnav_ros.core.reward import (
    RewardTerms,
    goal_distance,
    team_reward,
    with_progress,
)
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.sim.fused_step import FusedStepper
from mrnav_ros.sim.geodesic import PROGRESS_KINDS, GeodesicFields
from mrnav_ros.sim.geometry_kernels import (
    beam_table,
    sector_lidar,
    swept_clearance,
    swept_pair_distance,
)
from mrnav_ros.sim.goal_curriculum import pulled_goals
from mrnav_ros.sim.noise import SimNoise, command_delay_offset, load_sim_config
from mrnav_ros.sim.packed_scenes import PackedScenes
from mrnav_ros.sim.scene_bank import SceneSampler, SceneSource
from mrnav_ros.sim.step_out import StepOut

# SceneSource (the ``scenes`` argument) and StepOut (what ``step`` returns) are part of the
# world's interface and are imported from here with it.
__all__ = ["BatchedWorld", "DEFAULT_HORIZON", "SceneSource", "StepOut"]

DEFAULT_HORIZON = 256
"""Episode length limit [steps] (128 s at dt = 0.5 s); see the module docstring."""

_RUNNING = int(EpisodeStatus.RUNNING)
_SUCCESS = int(EpisodeStatus.SUCCESS)
_TIMEOUT = int(EpisodeStatus.TIMEOUT)
_NO_HORIZON = int(np.iinfo(np.int32).max)  # t (int32) never reaches it: no timeout


# --------------------------------------------------------------------------- the world


class BatchedWorld:
    """B environments of an N-robot team in float32 state arrays (contract "Batched world").

    Args:
        spec: the team spec (N, R, v_max, lidar, dt, reward weights, ...).
        n_envs: B.
        scenes: a :class:`SceneSource` (default: a cached pool of 1024 random scenes with
            symmetries), or a sequence of Scenarios (a cycling list).
        horizon: episode length limit [steps] (``t >= horizon`` times out); None: no timeout.
        noise: sim-to-real knobs, all off by default.
        lidar: compute the lidar (False: every beam reads ``lidar_range``; for benchmarks).
        seed: seeds the generator of scene draws, headings and noise.
        backend: ``"core"`` (the core's numpy functions on the batch; the definition) or
            ``"fused"`` (one compiled kernel per step, tested to match ``core``; faster at
            every B and 13x at B = 1, e.g. for the ROS sim node).
        auto_reset: reset finished environments within :meth:`step` (True, for training) or
            freeze them at their terminal state until :meth:`reset_envs` (False; see the
            module docstring).
        progress: what the goal term's progress measures, ``"euclidean"`` (the paper's
            straight-line distance) or ``"geodesic"`` (the shortest-path distance round the
            obstacles, :mod:`mrnav_ros.sim.geodesic`; ours, for training).

    State arrays (read them, do not write): ``positions (B,N,2)``, ``headings (B,N)``,
    ``velocities (B,N,2)`` (world frame; the last command), ``goal (B,2)``, ``t (B,)``,
    ``scene_of (B,)`` (scene index into the packed table ``scene_table``).
    """

    def __init__(self, spec: TeamSpec, n_envs: int, scenes: SceneSource | Sequence[Scenario]
                 | None = None, horizon: int | None = DEFAULT_HORIZON,
                 noise: SimNoise | None = None, lidar: bool = True, seed: int = 0,
                 backend: str = "core", auto_reset: bool = True,
                 progress: str = "euclidean") -> None:
        """Build the scene bank and allocate the state; call :meth:`reset` before stepping."""
        if isinstance(n_envs, bool) or int(n_envs) < 1:
            raise ValueError(f"BatchedWorld: n_envs must be >= 1, got {n_envs!r}")
        if horizon is not None and (isinstance(horizon, bool) or int(horizon) < 1):
            raise ValueError(f"BatchedWorld: horizon must be >= 1 or None, got {horizon!r}")
        if backend not in ("core", "fused"):
            raise ValueError(f"BatchedWorld: backend must be 'core' or 'fused', got {backend!r}")
        if progress not in PROGRESS_KINDS:
            raise ValueError(f"BatchedWorld: progress must be one of {PROGRESS_KINDS}, "
                             f"got {progress!r}")
        if not isinstance(auto_reset, (bool, np.bool_)):
            raise ValueError(f"BatchedWorld: auto_reset must be a bool, got {auto_reset!r}")
        if scenes is None:
            scenes = SceneSource.pool()
        elif not isinstance(scenes, SceneSource):
            scenes = SceneSource.from_scenarios(list(scenes))
        self.spec = spec
        self.n_envs = int(n_envs)
        self.horizon = None if horizon is None else int(horizon)
        # What the status rule compares t with: "no timeout" is a horizon t never reaches.
        self._horizon_steps = _NO_HORIZON if horizon is None else int(horizon)
        self.auto_reset = bool(auto_reset)
        self.noise = SimNoise() if noise is None else noise
        self.noise.check(spec)
        self.lidar = bool(lidar)
        self.backend = backend
        self.source = scenes
        self.seed = int(seed)
        b, n = self.n_envs, spec.n_robots
        self.obs_dim = spec.obs_dim
        self._rng = np.random.default_rng(self.seed)
        self._scenes = SceneSampler(scenes, spec, b)
        self._bank = self._scenes.bank
        self._beams = beam_table(spec.n_beams, spec.beam_half_width)
        self._arena = float(spec.arena_size) if spec.arena_walls else 0.0
        self.positions = np.zeros((b, n, 2), np.float32)
        self.headings = np.zeros((b, n), np.float32)
        self.velocities = np.zeros((b, n, 2), np.float32)
        self.goal = np.zeros((b, 2), np.float32)
        self.t = np.zeros(b, np.int32)
        self.scene_of = np.zeros(b, np.int32)
        self._return = np.zeros(b, np.float64)
        self._violation = np.zeros(b, np.float64)
        self._start_dist = np.zeros(b, np.float64)
        self._fifo: np.ndarray | None = None
        self._fifo_head = 0
        self._obs: np.ndarray | None = None
        self._cos_h = np.ones((b, n), np.float32)
        self._sin_h = np.zeros((b, n), np.float32)
        # auto_reset=False: environments whose episode ended, and the status it ended with.
        self._frozen = np.zeros(b, bool)
        self._any_frozen = False
        self._final_status = np.zeros(b, np.int8)
        self._none_frozen = np.zeros(b, bool)  # StepOut.frozen when nothing is frozen
        self._none_frozen.setflags(write=False)
        self._fused = FusedStepper(spec, b, self._arena) if backend == "fused" else None
        self._goal_fraction = 1.0
        self.progress = progress
        self._geodesic = GeodesicFields(spec, b) if progress == "geodesic" else None

    @property
    def goal_fraction(self) -> float:
        """Goal curriculum: the share of the start-goal distance kept at reset (module doc)."""
        return self._goal_fraction

    @goal_fraction.setter
    def goal_fraction(self, value: float) -> None:
        f = float(value)
        if not 0.0 < f <= 1.0:
            raise ValueError(f"BatchedWorld.goal_fraction must be in (0, 1], got {value!r}")
        self._goal_fraction = f

    # ------------------------------------------------------------------ scenes

    @property
    def scene_table(self) -> PackedScenes:
        """The packed obstacle table the kernels read (environment b uses ``scene_of[b]``)."""
        return self._bank.table

    @property
    def n_scenes(self) -> int:
        """Number of scenes in the bank (pool x symmetries, list length, or B for fresh)."""
        return self._bank.n_scenes

    def scenario(self, env: int) -> Scenario:
        """The Scenario environment ``env`` runs now (its start state, not the robots' state)."""
        return self._bank.scenario(int(self.scene_of[env]), self.spec.arena_size)

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every environment; with ``seed`` the generator is re-seeded first.

        Returns the first observation ``(B, N, obs_dim)`` float32.
        """
        if seed is not None:
            self.seed = int(seed)
            self._rng = np.random.default_rng(self.seed)
            self._scenes.cursor = 0
        self._obs = np.zeros((self.n_envs, self.spec.n_robots, self.obs_dim), np.float32)
        k = self.noise.obs_latency
        self._fifo = np.zeros((k, *self._obs.shape), np.float32) if k else None
        self._fifo_head = 0
        self.reset_envs(np.ones(self.n_envs, bool))
        return self._obs.copy()

    def reset_envs(self, mask: np.ndarray, scene_index: np.ndarray | None = None) -> np.ndarray:
        """Reset the environments where ``mask (B,)`` is true, leaving the others untouched.

        ``scene_index`` optionally names the bank scene of each reset environment (in
        increasing environment order); otherwise the source decides. Returns the indices reset.
        Their first observation is written into the world's current observation (see
        :attr:`obs`).
        """
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() before reset_envs()")
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_envs,):
            raise ValueError(f"reset_envs: mask must have shape ({self.n_envs},), "
                             f"got {mask.shape}")
        idx = np.flatnonzero(mask)
        if len(idx):
            # Arrays handed out by step() stay as they were.
            self._obs = self._obs.copy()
            self._reset_envs(idx, scene_index)
        return idx

    def _reset_envs(self, idx: np.ndarray, scene_index: np.ndarray | None) -> None:
        """Reset the environments ``idx`` (see :meth:`reset_envs`), writing into ``_obs``."""
        self.scene_of[idx] = self._scenes.draw(idx, scene_index, self._rng)
        sc = self.scene_of[idx]
        bank = self._bank
        self.positions[idx] = bank.starts[sc]
        self.goal[idx] = bank.goal[sc]
        if self._goal_fraction < 1.0:
            self._pull_goals(idx)
        heads = bank.headings[sc]
        free = np.isnan(heads)
        if free.any():
            drawn = self._rng.uniform(-math.pi, math.pi, heads.shape).astype(np.float32)
            heads = np.where(free, drawn, heads)
        self.headings[idx] = heads
        # The fused backend's body-frame rotation uses numpy's float32 cos/sin, exactly as
        # core.observation does, so both backends rotate by bit-identical factors.
        self._cos_h[idx] = np.cos(heads)
        self._sin_h[idx] = np.sin(heads)
        self.velocities[idx] = 0.0
        self.t[idx] = 0
        self._frozen[idx] = False
        self._any_frozen = bool(self._frozen.any())
        self._final_status[idx] = _RUNNING
        self._return[idx] = 0.0
        self._violation[idx] = 0.0
        self._start_dist[idx] = goal_distance(self.positions[idx].astype(np.float64),
                                              self.goal[idx].astype(np.float64))
        if self._geodesic is not None:
            # A random source reuses slot b for every fresh scene: nothing to cache there.
            cached = self.source.kind != "random"
            for b in idx:
                scene = int(self.scene_of[b])
                self._geodesic.assign(int(b), scene if cached else None,
                                      functools.partial(self.scenario, int(b)), self.goal[b])
        fresh = self._observe(idx)
        self._obs[idx] = fresh
        if self._fifo is not None:
            self._fifo[:, idx] = fresh

    def _pull_goals(self, idx: np.ndarray) -> None:
        """Goal curriculum: move the goals of the environments idx towards their start."""
        self.goal[idx] = pulled_goals(self.positions[idx], self.goal[idx], self.scene_of[idx],
                                      self._bank.table, self._goal_fraction, self._arena)

    @property
    def obs(self) -> np.ndarray:
        """The current observation ``(B, N, obs_dim)`` (a copy)."""
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() first")
        return self._obs.copy()

    # ------------------------------------------------------------------ sensing

    def _scan(self, idx: np.ndarray | slice) -> np.ndarray:
        """True (noise-free) lidar of the environments ``idx``: ``(len, N, n_beams)``."""
        spec = self.spec
        if not self.lidar:
            n = self.n_envs if isinstance(idx, slice) else len(idx)
            return np.full((n, spec.n_robots, spec.n_beams), spec.lidar_range, np.float32)
        if isinstance(idx, slice):
            pos, head, scene_of = self.positions, self.headings, self.scene_of
        else:
            pos = np.ascontiguousarray(self.positions[idx])
            head = np.ascontiguousarray(self.headings[idx])
            scene_of = np.ascontiguousarray(self.scene_of[idx])
        return sector_lidar(pos, head, scene_of, self._bank.table, self._beams,
                                    spec.beam_half_width, spec.lidar_range, spec.radius)

    def _perturb_ranges(self, ranges: np.ndarray) -> np.ndarray:
        """Apply lidar range noise and beam drop-outs (in place when on)."""
        nz = self.noise
        spec = self.spec
        if nz.lidar_noise_std > 0:
            ranges += self._rng.normal(0.0, nz.lidar_noise_std, ranges.shape).astype(np.float32)
            np.clip(ranges, 0.0, spec.lidar_range, out=ranges)
        if nz.beam_dropout > 0:
            ranges[self._rng.random(ranges.shape) < nz.beam_dropout] = spec.lidar_range
        return ranges

    def _observe(self, idx: np.ndarray | slice) -> np.ndarray:
        """Fresh observation (sensor noise on, latency not applied) of the environments idx."""
        ranges = self._perturb_ranges(self._scan(idx))
        pos = self.positions[idx]
        if self.noise.mocap_noise_std > 0:
            pos = pos + self._rng.normal(0.0, self.noise.mocap_noise_std,
                                         pos.shape).astype(np.float32)
        return observe_team(pos, self.headings[idx], self.velocities[idx], self.goal[idx],
                            ranges)

    # ------------------------------------------------------------------ step

    def _check_actions(self, actions: Any) -> np.ndarray:
        """Actions as ``(B, N, 2)`` float32, or ValueError."""
        a = np.asarray(actions)
        want = (self.n_envs, self.spec.n_robots, 2)
        if a.shape != want:
            raise ValueError(f"BatchedWorld.step: actions must have shape {want} (body frame), "
                             f"got {a.shape}")
        if a.dtype.kind not in "fiu":
            raise ValueError(f"BatchedWorld.step: actions must be numeric, got {a.dtype}")
        return a.astype(np.float32, copy=False)

    def step(self, actions: Any) -> StepOut:
        """Advance every environment by one control interval dt (see the module docstring)."""
        if self._obs is None:
            raise RuntimeError("BatchedWorld: call reset() before step()")
        a = self._check_actions(actions)
        prev_obs = self._obs
        frozen = self._frozen.copy() if self._any_frozen else None
        held = self._hold(frozen) if frozen is not None else None
        before = self.positions.mean(axis=1) if self._geodesic is not None else None
        offset = None
        if self.noise.command_delay > 0:
            offset = command_delay_offset(a, self.headings, self.velocities,
                                          self.noise.command_delay, self.spec, self._rng)
        if self._fused is not None:
            (self.positions, self.velocities, fresh, terms, status, collided, done, truncated,
             any_done) = self._fused.step(
                a, self.positions, self.headings, self._cos_h, self._sin_h, self.velocities,
                self.goal, self.t, self._horizon_steps, self.scene_of, self._bank.table,
                self._beams, self.lidar, self.noise, self._rng, self._return, self._violation,
                offset)
        else:
            fresh, terms, status, collided = self._core_step(a, offset)
            done = status != _RUNNING
            truncated = status == _TIMEOUT
            any_done = bool(done.any())
        if before is not None:
            terms = self._geodesic_terms(terms, before)
        if frozen is not None:
            self._restore(frozen, held)
            terms = {k: np.where(frozen, v.dtype.type(0), v) for k, v in terms.items()}
            status = np.where(frozen, self._final_status, status).astype(np.int8)
            collided = collided & ~frozen
            done = done | frozen
            truncated = np.where(frozen, self._final_status == _TIMEOUT, truncated)
        return self._finish(fresh, terms, status, collided, done, truncated, any_done, frozen,
                            prev_obs)

    def _core_step(self, a: np.ndarray, offset: np.ndarray | None = None
                   ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, np.ndarray]:
        """Steps 1-6 with the core's functions: ``(fresh obs, terms, status, collided)``.

        ``offset``: the command delay's velocity offset for the motion (or None).
        """
        spec = self.spec
        v_next = body_to_world(clip_action(a, spec.v_max), self.headings)
        extra = offset
        if self.noise.action_noise_std > 0:
            drawn = self._rng.normal(0.0, self.noise.action_noise_std,
                                     v_next.shape).astype(np.float32)
            extra = drawn if extra is None else extra + drawn
        move = v_next if extra is None else v_next + extra
        p0 = self.positions
        p1 = p0 + np.float32(spec.dt) * move
        collided = self._collisions(p0, p1)
        terms = team_reward(p0, p1, self.velocities, v_next, self.goal, collided, spec)
        self.positions = p1
        self.velocities = v_next
        self.t += 1
        status = episode_status(goal_distance(p1, self.goal), collided, self.t,
                                self._horizon_steps, spec)
        self._return += terms.total
        self._violation += connectivity_violation(p1, spec)
        fresh = self._observe(slice(None))
        return fresh, terms._asdict(), status, collided

    def _geodesic_terms(self, terms: dict[str, np.ndarray],
                        before: np.ndarray) -> dict[str, np.ndarray]:
        """``progress="geodesic"``: the step's terms with the geodesic progress (sim.geodesic).

        The running return is corrected by the change of the total.
        """
        fields = self._geodesic
        assert fields is not None
        d0 = fields.distance(before)
        d1 = fields.distance(self.positions.mean(axis=1))
        new = with_progress(RewardTerms(**terms), self.positions, self.goal, d0 - d1, self.spec)
        self._return += new.total.astype(np.float64) - terms["total"].astype(np.float64)
        return new._asdict()

    def _hold(self, frozen: np.ndarray) -> tuple[np.ndarray, ...]:
        """The state of the frozen environments, to put back after the batched step."""
        return (self.positions[frozen], self.velocities[frozen], self.t[frozen],
                self._return[frozen], self._violation[frozen])

    def _restore(self, frozen: np.ndarray, held: tuple[np.ndarray, ...]) -> None:
        """Undo the batched step for the frozen environments (see :meth:`_hold`)."""
        pos, vel, t, ret, vio = held
        self.positions[frozen] = pos
        self.velocities[frozen] = vel
        self.t[frozen] = t
        self._return[frozen] = ret
        self._violation[frozen] = vio

    def _collisions(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Swept collision of every environment's step ``(B,)`` bool."""
        r = self.spec.radius
        clear = swept_clearance(p0, p1, self.scene_of, self._bank.table, r, self._arena)
        hit = (clear < r).any(axis=1)
        if self.spec.n_robots > 1:
            hit |= swept_pair_distance(p0, p1) < 2.0 * r
        return hit

    def _finish(self, fresh: np.ndarray, terms: dict[str, np.ndarray], status: np.ndarray,
                collided: np.ndarray, done: np.ndarray, truncated: np.ndarray, any_done: bool,
                frozen: np.ndarray | None, prev_obs: np.ndarray) -> StepOut:
        """Latency FIFO, episode statistics, automatic resets or freezing; build the StepOut.

        ``any_done``: whether the batched step finished any episode (frozen ones aside).
        ``frozen`` (None: none) marks the environments frozen before this step; their
        observation stays ``prev_obs``.
        """
        if self._fifo is not None:
            obs = self._fifo[self._fifo_head].copy()
            self._fifo[self._fifo_head] = fresh
            self._fifo_head = (self._fifo_head + 1) % len(self._fifo)
        else:
            obs = fresh
        if frozen is None:
            frozen = self._none_frozen
            ended = done
        else:
            obs[frozen] = prev_obs[frozen]
            ended = done & ~frozen
            any_done = bool(ended.any())
        self._obs = obs
        b = self.n_envs
        ep_ret, vsum, start, conn, eff = np.full((5, b), np.nan)
        ep_len = np.zeros(b, np.int32)
        terminal = obs
        terminal_pos = self.positions.copy()
        if any_done:
            idx = np.flatnonzero(ended)
            ep_ret[idx] = self._return[idx]
            ep_len[idx] = self.t[idx]
            vsum[idx] = self._violation[idx]
            start[idx] = self._start_dist[idx]
            conn[idx] = episode_connectivity(vsum[idx], ep_len[idx])
            eff[idx] = episode_efficiency(start[idx], ep_len[idx], self.spec)
            if self.auto_reset:
                terminal = obs.copy()
                if self._goal_fraction == 1.0:
                    self._scenes.record(self.scene_of[idx], status[idx] == _SUCCESS)
                self._reset_envs(idx, None)
            else:
                self._frozen[idx] = True
                self._any_frozen = True
                self._final_status[idx] = status[idx]
        return StepOut(obs=obs, reward=terms["total"], terms=terms, status=status, done=done,
                       truncated=truncated, terminal_obs=terminal,
                       terminal_positions=terminal_pos, frozen=frozen,
                       collided=collided, episode_return=ep_ret, episode_length=ep_len,
                       violation_sum=vsum, start_centroid_dist=start, connectivity=conn,
                       efficiency=eff)

    # ------------------------------------------------------------------ config

    @classmethod
    def from_config(cls, spec: TeamSpec, n_envs: int, path: str | Path | None = None,
                    **overrides: Any) -> "BatchedWorld":
        """Build from ``config/sim.yaml`` (or ``path``); keyword arguments override it.

        The ``world`` section may set ``horizon`` (``null``: no timeout), ``lidar``,
        ``backend``, ``auto_reset``, ``seed`` and the scene source (``scenes``, ``pool_size``,
        ``pool_seed``, ``symmetries``, ``order``, ``replay_failed``); the ``noise`` section
        holds the :class:`SimNoise` knobs.
        """
        config, source = load_sim_config(path)
        world = dict(config.get("world") or {})
        known = ("horizon", "lidar", "backend", "auto_reset", "seed", "scenes", "pool_size",
                 "pool_seed", "symmetries", "order", "progress", "replay_failed")
        unknown = sorted(str(k) for k in world if k not in known)
        if unknown:
            raise ConfigError(f"{source}: unknown world key(s) {unknown}; known: {list(known)}")
        horizon = world.get("horizon", DEFAULT_HORIZON)
        progress = world.get("progress", "euclidean")
        if progress not in PROGRESS_KINDS:
            raise ConfigError(f"{source}: field 'progress': expected one of "
                              f"{list(PROGRESS_KINDS)}, got {progress!r}")
        auto_reset = world.get("auto_reset", True)
        if not isinstance(auto_reset, bool):
            raise ConfigError(f"{source}: field 'auto_reset': expected true or false, "
                              f"got {auto_reset!r}")
        kwargs: dict[str, Any] = {
            "scenes": SceneSource.from_config(world, spec, source),
            "horizon": None if horizon is None else int(horizon),
            "lidar": bool(world.get("lidar", True)),
            "backend": str(world.get("backend", "core")),
            "auto_reset": auto_reset,
            "seed": int(world.get("seed", 0)),
            "progress": progress,
            "noise": SimNoise.from_dict(config.get("noise") or {}, f"{source}: noise"),
        }
        kwargs.update(overrides)
        return cls(spec, n_envs, **kwargs)
