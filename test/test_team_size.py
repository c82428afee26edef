"""Team sizes from 2 to 6: the paper's N = 3 pinned bit for bit, and every N against oracles.

The N = 3 digests below were recorded on the code before team sizes other than three were
supported; they pin positions, observations, rewards, statuses and episode statistics of short
rollouts of both backends on random100 scenes, with and without sensor noise. Change them only
on purpose (a change of the paper's definitions), never to make a test pass.
"""

from __future__ import annotations

import hashlib

import hypothesis as hyp
import hypothesis.strategies as st
import numpy as np
import pytest

from mrnav_ros.core.clearance import team_can_reach_goal
from mrnav_ros.core.metrics import (
    EpisodeAccumulator,
    EpisodeRecord,
    EpisodeStatus,
    connection_lengths,
    connectivity_violation,
    mst_edge_lengths,
    pair_distances,
)
from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.reward import team_reward
from mrnav_ros.core.scenarios import NAMED_SCENARIOS, ScenarioError, load_scenario
from mrnav_ros.core.spec import (
    CONNECTIVITY_RULES,
    TEAM_SIZES,
    ConfigError,
    TeamSpec,
    spec_differences,
)
from mrnav_ros.core.suites import RANDOM100_SEEDS, TEAM_SUITES, evaluation_suite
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


# ------------------------------------------------------------------ connectivity rules


def prufer_trees(n: int):
    """Every labelled tree on n nodes, as edge lists (Cayley: n^(n-2) of them)."""
    import itertools

    if n == 2:
        yield [(0, 1)]
        return
    for seq in itertools.product(range(n), repeat=n - 2):
        degree = [1] * n
        for v in seq:
            degree[v] += 1
        edges = []
        for v in seq:
            leaf = min(u for u in range(n) if degree[u] == 1)
            edges.append((leaf, v))
            degree[leaf] -= 1
            degree[v] -= 1
        u, w = (u for u in range(n) if degree[u] == 1)
        edges.append((u, w))
        yield edges


def brute_force_mst(points: np.ndarray) -> np.ndarray:
    """Sorted edge lengths of the lightest of all spanning trees (the oracle)."""
    best = None
    for edges in prufer_trees(len(points)):
        lengths = sorted(float(np.linalg.norm(points[i] - points[j])) for i, j in edges)
        if best is None or sum(lengths) < sum(best) - 1e-12:
            best = lengths
    return np.array(best)


def connected_within(points: np.ndarray, d: float) -> bool:
    """Whether the graph linking robots within d is connected (flood fill, the oracle)."""
    reach, frontier = {0}, [0]
    while frontier:
        i = frontier.pop()
        for j in range(len(points)):
            if j not in reach and np.linalg.norm(points[i] - points[j]) <= d:
                reach.add(j)
                frontier.append(j)
    return len(reach) == len(points)


@hyp.settings(max_examples=150, deadline=None)
@hyp.given(n=st.integers(2, 6), seed=st.integers(0, 2**32 - 1),
           spread=st.floats(0.5, 9.0), d=st.floats(1.5, 5.0))
def test_mst_edges_and_violation_match_a_brute_force_oracle(n, seed, spread, d):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, spread, (n, 2))
    if seed % 7 == 0:  # ties: robots on a lattice
        points = np.round(points)
    edges = mst_edge_lengths(points)
    oracle = brute_force_mst(points)
    np.testing.assert_allclose(np.sort(edges), oracle, rtol=0, atol=1e-9)
    want = np.mean(np.maximum(oracle - d, 0.0))
    np.testing.assert_allclose(connectivity_violation(points, d, "mst"), want, atol=1e-9)
    spec = TeamSpec(n_robots=n, connectivity="mst", comm_range=d)
    np.testing.assert_allclose(connectivity_violation(points, spec), want, atol=1e-9)
    # Zero violation exactly when the communication graph is connected.
    assert (connection_lengths(points, "mst").max() <= d) == connected_within(points, d)
    # The tree never asks more than the paper's rule, and two robots have one pair.
    assert connectivity_violation(points, d, "mst") <= connectivity_violation(points, d) + 1e-12
    if n == 2:
        assert connectivity_violation(points, d, "mst") == connectivity_violation(points, d)


def test_mst_is_vectorised_over_leading_dimensions():
    rng = np.random.default_rng(3)
    batch = rng.uniform(0, 8, (4, 5, 6, 2)).astype(np.float32)
    out = mst_edge_lengths(batch)
    assert out.shape == (4, 5, 5) and out.dtype == np.float32
    for idx in np.ndindex(4, 5):
        np.testing.assert_allclose(np.sort(out[idx]), brute_force_mst(batch[idx].astype(float)),
                                   rtol=1e-6)
    # A chain 3 m apart: connected under mst at d = 3.5, far from it pairwise.
    chain = np.array([[0.0, 0.0], [3.0, 0.0], [6.0, 0.0], [9.0, 0.0]])
    assert connectivity_violation(chain, 3.5, "mst") == 0.0
    np.testing.assert_allclose(connectivity_violation(chain, 3.5),
                               np.mean([0, 0, 0, 2.5, 2.5, 5.5]))
    with pytest.raises(ValueError, match="connectivity rule"):
        connection_lengths(chain, "star")


def test_connectivity_is_a_validated_spec_field_with_the_paper_default():
    assert SPEC.connectivity == "pairwise"
    assert TeamSpec.load().connectivity == "pairwise"
    with pytest.raises(ConfigError, match="connectivity"):
        TeamSpec(connectivity="ring")
    # Files written before the field existed (sidecars, checkpoints) differ in nothing.
    old = {k: v for k, v in SPEC.to_dict().items() if k != "connectivity"}
    assert spec_differences(old, SPEC) == []
    assert spec_differences(old, SPEC.replace(connectivity="mst")) == [
        "connectivity: missing in the model's team spec, robot='mst'"]


@pytest.mark.parametrize("rule", ["pairwise", "mst"])
def test_reward_and_metrics_follow_the_rule(rule):
    spec = TeamSpec(n_robots=5, connectivity=rule)
    rng = np.random.default_rng(5)
    p0 = rng.uniform(2, 8, (7, 5, 2))
    p1 = p0 + rng.uniform(-0.3, 0.3, p0.shape)
    v = rng.uniform(-0.5, 0.5, p0.shape)
    terms = team_reward(p0, p1, v, v, np.full((7, 2), 5.0), np.zeros(7, bool), spec)
    want = -spec.w_f * np.maximum(connection_lengths(p1, rule) - spec.comm_range, 0).mean(-1)
    np.testing.assert_allclose(terms.connectivity, want, atol=1e-12)
    traj = np.concatenate([p0[:1], p1], axis=0)
    rec = EpisodeRecord.from_trajectory(traj, [5.0, 5.0], EpisodeStatus.TIMEOUT, spec)
    np.testing.assert_allclose(rec.violation_sum,
                               connectivity_violation(p1, spec.comm_range, rule).sum())
    acc = EpisodeAccumulator(spec, [5.0, 5.0], p0[0])
    for p in p1:
        acc.update(p)
    np.testing.assert_allclose(acc.violation_sum, rec.violation_sum)


# ------------------------------------------------------------------ scenes, suites, the world


@pytest.mark.parametrize("n", TEAM_SIZES)
def test_named_scenes_have_valid_starts_for_every_team_size(n):
    three = {name: load_scenario(name, SPEC) for name in NAMED_SCENARIOS}
    for rule in CONNECTIVITY_RULES:
        spec = TeamSpec(n_robots=n, connectivity=rule)
        scenes = evaluation_suite("named", spec)
        assert [s.name for s in scenes] == list(NAMED_SCENARIOS)
        for s in scenes:
            assert s.starts.shape == (n, 2)
            assert np.array_equal(s.goal, three[s.name].goal)  # obstacles and goal shared
            assert all(np.array_equal(a, b) for a, b in zip(s.obstacles, three[s.name].obstacles))
            gaps = pair_distances(s.starts)
            assert gaps.min() >= 2 * spec.radius and gaps.max() <= spec.comm_range
            assert team_can_reach_goal(s, spec)
            if n == 3:
                assert s == three[s.name]


def test_team_starts_are_checked(tmp_path):
    base = ("obstacles: []\nstarts: [[1, 1], [2.2, 1], [1.6, 2]]\ngoal: [8, 8]\n")
    path = tmp_path / "s.yaml"
    path.write_text(base + "team_starts: {2: [[1, 1]]}\n")
    with pytest.raises(ScenarioError, match=r"team_starts\[2\].*expected 2 starts"):
        load_scenario(path, SPEC)
    path.write_text(base + "team_starts: {2: [[1, 1], [2.5, 1]]}\n")
    assert load_scenario(path, SPEC).n_robots == 3
    assert load_scenario(path, SPEC.replace(n_robots=2)).n_robots == 2
    with pytest.raises(ScenarioError, match="no starts for a team of 4"):
        load_scenario(path, SPEC.replace(n_robots=4))
    path.write_text(base + "team_starts: {2: [[1, 1], [1.5, 1]]}\n")  # the pair overlaps
    with pytest.raises(ScenarioError, match="overlaps robot 0"):
        load_scenario(path, SPEC.replace(n_robots=2))
    path.write_text(base + "headings: [0, 0, 0]\nteam_starts: {2: [[1, 1], [2.5, 1]]}\n")
    with pytest.raises(ScenarioError, match="not allowed with fixed headings"):
        load_scenario(path, SPEC)


def test_a_chain_start_is_connected_only_under_the_tree_rule(tmp_path):
    path = tmp_path / "chain.yaml"
    path.write_text("obstacles: []\nstarts: [[1, 5], [4, 5], [7, 5]]\ngoal: [5, 8]\n")
    with pytest.raises(ScenarioError, match="beyond the communication range"):
        load_scenario(path, SPEC)
    assert load_scenario(path, SPEC.replace(connectivity="mst")).n_robots == 3
    path.write_text("obstacles: []\nstarts: [[1, 5], [4.6, 5], [8.2, 5]]\ngoal: [5, 8]\n")
    with pytest.raises(ScenarioError, match="minimum spanning tree has an edge of 3.600"):
        load_scenario(path, SPEC.replace(connectivity="mst"))


@pytest.mark.parametrize("n", TEAM_SIZES)
def test_random_scenes_fit_the_team_under_either_rule(n):
    for rule in CONNECTIVITY_RULES:
        spec = TeamSpec(n_robots=n, connectivity=rule)
        for seed in RANDOM100_SEEDS[:3]:
            s = random_scenario(seed, spec, RandomSceneParams())
            assert s.starts.shape == (n, 2)
            gaps = pair_distances(s.starts)
            assert gaps.min() >= 2 * spec.radius + 0.05 - 2e-4  # rounded to 0.1 mm
            assert connection_lengths(s.starts, rule).max() <= spec.comm_range - 0.05 + 2e-4
            assert team_can_reach_goal(s, spec)


def test_per_size_suite_names():
    assert set(TEAM_SUITES) == {f"random100_n{n}" for n in TEAM_SIZES}
    with pytest.raises(ScenarioError, match="for a team of 5 robots.*n_robots = 3"):
        evaluation_suite("random100_n5", SPEC)
    spec2 = TeamSpec(n_robots=2)
    two = evaluation_suite("random100_n2", spec2)
    assert len(two) == 100 and two == evaluation_suite("random100", spec2)
    assert all(s.n_robots == 2 for s in two)
    assert [s.name for s in two] == [f"random_{seed}" for seed in RANDOM100_SEEDS]


def actions(rng, b, n, scale=1.3):
    return rng.uniform(-scale, scale, (b, n, 2)).astype(np.float32) * SPEC.v_max


@pytest.mark.parametrize("n", TEAM_SIZES)
@pytest.mark.parametrize("rule", CONNECTIVITY_RULES)
def test_world_backends_agree_and_follow_the_core_for_every_team_size(n, rule):
    spec = TeamSpec(n_robots=n, connectivity=rule)
    scenes = [random_scenario(seed, spec) for seed in (100, 101, 102)]
    scenes += [load_scenario("narrow_passageway", spec)]
    worlds = [BatchedWorld(spec, 4, scenes=scenes, horizon=30, backend=b, seed=3, noise=NOISE)
              for b in ("core", "fused")]
    obs = [w.reset() for w in worlds]
    assert obs[0].shape == (4, n, 2 + 2 + 2 * (n - 1) + spec.n_beams) == (4, n, spec.obs_dim)
    np.testing.assert_array_equal(obs[0], obs[1])
    rng = np.random.default_rng(n)
    ended = 0
    for _ in range(50):
        a = actions(rng, 4, n)
        p0 = worlds[0].positions.copy()
        c, f = (w.step(a) for w in worlds)
        for x, y in ((c.obs, f.obs), (c.status, f.status), (c.terminal_obs, f.terminal_obs),
                     (worlds[0].positions, worlds[1].positions), (c.collided, f.collided)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_allclose(c.reward, f.reward, rtol=0, atol=1e-5)
        np.testing.assert_allclose(c.violation_sum, f.violation_sum, rtol=0, atol=1e-5)
        # The connectivity term is the rule's, on the positions after the step.
        p1 = c.terminal_positions
        want = -spec.w_f * connectivity_violation(p1, spec)
        np.testing.assert_allclose(c.terms["connectivity"], want, rtol=0, atol=1e-5)
        np.testing.assert_allclose(f.terms["connectivity"], want, rtol=0, atol=1e-5)
        assert np.all(np.linalg.norm(p1 - p0, axis=-1) <= spec.v_max * spec.dt * 1.1 + 0.1)
        ended += int(c.done.sum())
    assert ended >= 2
