"""Team sizes from 2 to 6: the paper's N = 3 pinned bit for bit, and every N against oracles.

The N = 3 digests below were recorded on the code before team sizes other than three were
supported; they pin positions, observations, rewards, statuses and episode statistics of short
rollouts of both backends on random100 scenes, with and without sensor noise. Change them only
on purpose (a change of the paper's definitions), never to make a test pass.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.core.suites import RANDOM100_SEEDS
from mrnav_ros.sim.noise import SimNoise
from mrnav_ros.sim.world import BatchedWorld

SPEC = TeamSpec()

NOISE = SimNoise(lidar_noise_std=0.02, beam_dropout=0.05, action_noise_std=0.03,
                 mocap_noise_std=0.01, obs_latency=1)

N3_ROLLOUT_SHA256 = {
    ("core", False):
        "187860913c209c29910dfd23c2bd86056ede2089e1b746f0cdd276fcccbebe66",
    ("core", True):
        "9a63b6a8c9e56735f25b1d9604a7c83e20f88e00c63a79389ec9f57b3a88b53b",
    ("fused", False):
        "489095d390e76f60be8c8d8dba272bdbf216ca69c1fad9b8046c593a0ef2f32a",
    ("fused", True):
        "a39777ca1f6890850f1ffdb9c04f380e522cb87391d7d39a6801a8915e959b8d",
}
"""sha256 of :func:`rollout_digest` for (backend, noise) at N = 3, before team sizes."""


def rollout_digest(spec: TeamSpec, backend: str, noisy: bool, steps: int = 60) -> str:
    """sha256 over a seeded rollout on the first four random100 scenes of ``spec``'s team.

    Actions are drawn up to 1.3 v_max (so the clip acts), environments auto-reset on collisions
    (so resets and new headings are in it too); every StepOut array that the trainer reads
    goes into the digest, as raw bytes.
    """
    scenes = [random_scenario(seed, spec, RandomSceneParams()) for seed in RANDOM100_SEEDS[:4]]
    world = BatchedWorld(spec, 6, scenes=scenes, horizon=40, backend=backend, seed=7,
                         noise=NOISE if noisy else None)
    h = hashlib.sha256()
    h.update(world.reset().tobytes())
    rng = np.random.default_rng(11)
    for _ in range(steps):
        a = rng.uniform(-1.3, 1.3, (6, spec.n_robots, 2)).astype(np.float32) * spec.v_max
        out = world.step(a)
        for arr in (world.positions, world.velocities, world.headings, out.obs,
                    out.terminal_obs, out.status, out.done, out.collided, out.episode_length,
                    out.violation_sum, out.start_centroid_dist):
            h.update(np.ascontiguousarray(arr).tobytes())
        # The fused backend's arccos differs from numpy's in the last bits: each backend's
        # rewards are pinned on their own.
        for name in sorted(out.terms):
            h.update(np.ascontiguousarray(out.terms[name]).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("backend", ["core", "fused"])
@pytest.mark.parametrize("noisy", [False, True])
def test_three_robot_rollouts_are_bit_identical_to_the_paper_code(backend, noisy):
    assert rollout_digest(SPEC, backend, noisy) == N3_ROLLOUT_SHA256[(backend, noisy)]


N3_PLANNER_SHA256 = "e9bce9f702da0e0cf7a62034d92dbc332625cfe88464a25807f0c18ffa3807fc"
"""sha256 of the reference planner's N = 3 plans of the five named scenes, before team sizes."""


def test_three_robot_planner_plans_are_bit_identical_to_the_paper_code():
    from mrnav_ros.baselines.planner import plan_team
    from mrnav_ros.core.scenarios import NAMED_SCENARIOS, load_scenario

    h = hashlib.sha256()
    for name in NAMED_SCENARIOS:
        plan = plan_team(load_scenario(name, SPEC), SPEC)
        assert plan is not None, name
        h.update(np.ascontiguousarray(plan.positions).tobytes())
    assert h.hexdigest() == N3_PLANNER_SHA256
