"""Episodes of a team controller over scenes, all at once in one batched world.

The one episode runner of the project: ``mrnav-eval`` (:mod:`mrnav_ros.evaluation.evaluate`)
and the trainers' validation (:mod:`mrnav_ros.train.validation`) both call
:func:`run_episodes` on the scenes :func:`prepare_scenes` fixes, so a validation figure in a
training log is the figure ``mrnav-eval`` reproduces. :class:`EpisodeResult` is one scene's
episode under one controller.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mrnav_ros.core.metrics import EpisodeRecord, efficiency_factors, is_trapped
from mrnav_ros.core.scenarios import Scenario, load_scenario, named_scenarios
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.core.suites import evaluation_suite
from mrnav_ros.episodes.controllers import TeamController, TeamState
from mrnav_ros.sim.noise import SimNoise

__all__ = ["NAMED_SET", "EpisodeResult", "prepare_scenes", "run_episodes"]

NAMED_SET = "named"
"""Scene-set label of the named scenes."""


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """One scene's episode under one model."""

    scene: str
    """Scenario name."""
    scene_set: str
    """``random100`` (or another suite name) or ``named``."""
    record: EpisodeRecord
    """What the metrics need (status, steps, start distance, violation sum)."""
    trajectory: np.ndarray
    """``(T'+1, N, 2)`` positions ``p_0 .. p_T'`` (float64 copy of the world's float32)."""
    episode_return: float
    """Undiscounted team return of the episode."""
    goal: np.ndarray
    """``(2,)`` the scene's goal."""
    seed: int | None = None
    """The ``--seed`` that drew the headings, where one run holds several (mrnav-eval-loop)."""
    extra: dict[str, Any] | None = None
    """What the controller reports of the episode (sensed guide points: ``sensed_fraction``
    of the arena and ``replans``)."""

    def to_dict(self, spec: TeamSpec) -> dict[str, Any]:
        """JSON-ready summary of the episode (no trajectory)."""
        rec = self.record
        final = float(np.linalg.norm(self.trajectory[-1].mean(axis=0) - self.goal))
        speed, directness = efficiency_factors(self.trajectory, self.goal, spec)
        return {
            "scene": self.scene, "set": self.scene_set, "status": rec.status.name,
            "steps": rec.steps, "return": self.episode_return,
            "start_centroid_dist": rec.start_centroid_dist,
            "final_centroid_dist": final, "violation_sum": rec.violation_sum,
            "connectivity": rec.connectivity, "efficiency": rec.efficiency(spec),
            "centroid_speed": speed, "directness": directness,
            "trapped": is_trapped(self.trajectory, self.goal),
            **({} if self.seed is None else {"seed": self.seed}),
            **(self.extra or {}),
        }


def prepare_scenes(spec: TeamSpec, suites: Sequence[str], scenes: Sequence[str],
                   seed: int) -> list[tuple[str, Scenario]]:
    """The evaluation scenes ``(set, scenario)`` in run order, headings fixed from ``seed``.

    ``scenes`` holds named scene names or scenario file paths (``"all"`` = every named scene).
    A scenario that leaves its headings random gets ``default_rng(seed).uniform(-pi, pi, N)``
    draws, one scene after the other, so the starts do not depend on the model evaluated.
    """
    chosen: list[tuple[str, Scenario]] = []
    for suite in suites:
        chosen += [(suite, s) for s in evaluation_suite(suite, spec)]
    names: list[str] = []
    for item in scenes:
        names += list(named_scenarios()) if item == "all" else [item]
    chosen += [(NAMED_SET, load_scenario(n, spec)) for n in names]
    if not chosen:
        raise ValueError("no scenes to evaluate: give --suite and/or --scenes")
    rng = np.random.default_rng(seed)
    out = []
    for scene_set, sc in chosen:
        if sc.headings is None:
            sc = dataclasses.replace(sc, headings=rng.uniform(-math.pi, math.pi, sc.n_robots))
        out.append((scene_set, sc))
    return out


def run_episodes(controller: TeamController, scenes: Sequence[tuple[str, Scenario]],
                 spec: TeamSpec, horizon: int = 256, seed: int = 0,
                 noise: SimNoise | None = None) -> list[EpisodeResult]:
    """Run every scene once under ``controller`` in one batched world; return the episodes.

    ``noise``: the world's sim-to-real knobs (:class:`mrnav_ros.sim.noise.SimNoise`; off by
    default, the evaluation protocol), drawn from the world's generator seeded by ``seed``.

    The scenes must carry fixed headings (see :func:`prepare_scenes`). Each trajectory is the
    start followed by the world's positions after every step: ``StepOut.terminal_positions``
    (before the automatic reset, so an episode's last entry is where it ended).
    """
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    scenarios = [sc for _, sc in scenes]
    if any(sc.headings is None for sc in scenarios):
        raise ValueError("run_episodes: scenes need fixed headings (use prepare_scenes)")
    b = len(scenarios)
    world = BatchedWorld(spec, b, scenes=SceneSource.from_scenarios(scenarios, order="cycle"),
                         horizon=horizon, seed=seed, noise=noise)
    obs = world.reset(seed=seed)
    for i, sc in enumerate(scenarios):
        if not np.array_equal(world.positions[i], sc.starts.astype(np.float32)):
            raise RuntimeError(f"run_episodes: environment {i} did not start in scene "
                               f"{sc.name}")
    controller.reset(scenarios)
    paths: list[list[np.ndarray]] = [[world.positions[i].copy()] for i in range(b)]
    results: list[EpisodeResult | None] = [None] * b
    while any(r is None for r in results):
        actions = np.asarray(controller.act(obs, TeamState.from_world(world)))
        out = world.step(actions)
        records = dict(out.records())
        for i in range(b):
            if results[i] is not None:
                continue
            paths[i].append(out.terminal_positions[i])
            if out.done[i]:
                traj = np.asarray(paths[i], dtype=np.float64)
                info = getattr(controller, "episode_info", None)
                results[i] = EpisodeResult(scenarios[i].name, scenes[i][0], records[i], traj,
                                           float(out.episode_return[i]),
                                           scenarios[i].goal.copy(),
                                           extra=None if info is None else info(i))
        obs = out.obs
    return [r for r in results if r is not None]
