"""The batched world against the core definitions, hand-worked episodes and noise statistics.

Oracles: ``core.observation`` (clip_action, body_to_world, observe_team), ``core.geometry``
(lidar_scan, swept collision tests), ``core.reward.team_reward``, ``core.metrics``
(episode_status, EpisodeRecord); hand-built scenarios whose outcome is worked out by hand.
"""

import dataclasses
import math

import numpy as np
import pytest

from mrnav_ros.core import collision, geometry, lidar
from mrnav_ros.core.metrics import EpisodeRecord, EpisodeStatus, episode_status
from mrnav_ros.core.observation import body_to_world, clip_action, observe_team
from mrnav_ros.core.random_scenes import random_scenario
from mrnav_ros.core.reward import goal_distance, team_reward
from mrnav_ros.core.scenarios import Scenario, validate_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.core.suites import RANDOM100_SEEDS
from mrnav_ros.sim import scene_bank
from mrnav_ros.sim.goal_curriculum import PULLED_GOAL_CLEARANCE
from mrnav_ros.sim.noise import SimNoise
from mrnav_ros.sim.world import DEFAULT_HORIZON, BatchedWorld, SceneSource

SPEC = TeamSpec()
DT = np.float32(SPEC.dt)


@pytest.fixture(scope="module")
def scenes():
    """Six generated scenes (training distribution)."""
    return [random_scenario(seed, SPEC) for seed in range(100, 106)]


@pytest.fixture(scope="module")
def obstacle_sets(scenes):
    return {s.name: geometry.ObstacleSet.from_polygons(s.obstacles, SPEC) for s in scenes}


def make(scenes, n_envs=8, **kwargs):
    kwargs.setdefault("scenes", SceneSource.from_scenarios(scenes, order="random"))
    return BatchedWorld(SPEC, n_envs, **kwargs)


def open_scene(starts, goal, headings=(0.0, 0.0, 0.0), obstacles=()):
    """A validated scenario with fixed headings (0: body frame = world frame)."""
    s = Scenario(name="hand", obstacles=tuple(np.asarray(o, float) for o in obstacles),
                 starts=np.asarray(starts, float), goal=np.asarray(goal, float),
                 headings=None if headings is None else np.asarray(headings, float))
    return validate_scenario(s, SPEC)


def actions_for(rng, n_envs, scale=1.0):
    return (rng.uniform(-1, 1, (n_envs, 3, 2)) * SPEC.v_max * scale).astype(np.float32)


# ------------------------------------------------------------------------- core agreement


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_step_matches_core_definitions(scenes, obstacle_sets, backend):
    """Every step: dynamics, swept collisions, reward terms, status and observation."""
    w = make(scenes, 12, backend=backend, horizon=15, seed=3)
    w.reset()
    rng = np.random.default_rng(0)
    seen = set()
    scale = np.repeat([1.2, 0.05], 6)[:, None, None]  # half of the teams crawl and time out
    for _ in range(40):
        a = (actions_for(rng, w.n_envs) * scale).astype(np.float32)
        p0, v0 = w.positions.copy(), w.velocities.copy()
        heads, goal, t0 = w.headings.copy(), w.goal.copy(), w.t.copy()
        names = [w.scenario(b).name for b in range(w.n_envs)]
        out = w.step(a)
        v1 = body_to_world(clip_action(a, SPEC.v_max), heads)
        p1 = p0 + DT * v1
        hit = np.array([
            collision.swept_circle_hits_obstacles(p0[b], p1[b], SPEC.radius,
                                                 obstacle_sets[names[b]]).any()
            for b in range(w.n_envs)])
        hit |= collision.swept_robots_collide(p0, p1, SPEC.radius)
        np.testing.assert_array_equal(out.collided, hit)
        terms = team_reward(p0, p1, v0, v1, goal, hit, SPEC)
        for name, value in terms._asdict().items():
            np.testing.assert_allclose(out.terms[name], value, rtol=0,
                                       atol=0 if backend == "core" else 1e-5)
        status = episode_status(goal_distance(p1, goal), hit, t0 + 1, w.horizon, SPEC)
        np.testing.assert_array_equal(out.status, status)
        np.testing.assert_array_equal(out.done, status != 0)
        np.testing.assert_array_equal(out.truncated, status == EpisodeStatus.TIMEOUT)
        ranges = np.stack([lidar.lidar_scan(p1[b], heads[b], obstacle_sets[names[b]], SPEC)
                           for b in range(w.n_envs)])
        want = observe_team(p1, heads, v1, goal, ranges)
        np.testing.assert_allclose(out.terminal_obs, want, rtol=0, atol=1e-5)
        np.testing.assert_array_equal(out.terminal_positions, p1)  # before any reset
        assert not out.frozen.any()
        live = ~out.done
        np.testing.assert_array_equal(w.positions[live], p1[live])
        np.testing.assert_array_equal(w.velocities[live], v1[live])
        np.testing.assert_array_equal(out.obs[live], out.terminal_obs[live])
        seen.update(int(s) for s in out.status)
    assert {0, 2, 3} <= seen  # running, collisions and timeouts all exercised


# The serial (B = 1) and the parallel fused kernel; with auto_reset=False also frozen envs
# and their revival by reset_envs.
@pytest.mark.parametrize(("n_envs", "auto_reset"), [(1, True), (6, True), (6, False)])
def test_fused_backend_reproduces_core_rollouts_with_noise(scenes, n_envs, auto_reset):
    noise = SimNoise(lidar_noise_std=0.02, beam_dropout=0.1, action_noise_std=0.05,
                     mocap_noise_std=0.03, obs_latency=1, command_delay=0.2)
    worlds = [make(scenes, n_envs, backend=b, noise=noise, horizon=25, seed=9,
                   auto_reset=auto_reset) for b in ("core", "fused")]
    obs = [w.reset() for w in worlds]
    np.testing.assert_array_equal(obs[0], obs[1])
    rng = np.random.default_rng(1)
    n_done = n_frozen = 0
    for k in range(60):
        if k == 45:  # revive every frozen environment (a no-op with auto_reset)
            for w in worlds:
                w.reset_envs(w._frozen.copy())
        a = actions_for(rng, n_envs, scale=0.6)
        c, f = (w.step(a) for w in worlds)
        np.testing.assert_array_equal(c.obs, f.obs)
        np.testing.assert_array_equal(c.terminal_obs, f.terminal_obs)
        np.testing.assert_array_equal(c.terminal_positions, f.terminal_positions)
        np.testing.assert_array_equal(c.status, f.status)
        np.testing.assert_array_equal(c.done, f.done)
        np.testing.assert_array_equal(c.frozen, f.frozen)
        np.testing.assert_array_equal(worlds[0].positions, worlds[1].positions)
        np.testing.assert_array_equal(worlds[0].t, worlds[1].t)
        # numpy's float32 arccos is not correctly rounded (numba's is): 1-ulp differences.
        np.testing.assert_allclose(c.reward, f.reward, rtol=0, atol=1e-5)
        np.testing.assert_allclose(c.episode_return, f.episode_return, rtol=0, atol=1e-4)
        n_done += int((c.done & ~c.frozen).sum())
        n_frozen += int(c.frozen.sum())
    assert n_done >= 2
    assert (n_frozen > 0) == (not auto_reset)


def test_determinism_per_seed(scenes):
    noise = SimNoise(lidar_noise_std=0.01, action_noise_std=0.02, mocap_noise_std=0.01)

    def rollout(seed):
        w = make(scenes, 6, noise=noise, horizon=20, seed=seed)
        rng = np.random.default_rng(7)
        history = [w.reset()]
        for _ in range(50):
            out = w.step(actions_for(rng, 6, scale=0.8))
            history += [out.obs, out.reward, out.status, w.positions.copy(), w.headings.copy()]
        return history

    first, again, other = rollout(5), rollout(5), rollout(6)
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(first, other, strict=True))


# --------------------------------------------------------------------- resets and isolation


def test_reset_envs_leaves_other_environments_untouched(scenes):
    w = make(scenes, 6, seed=2)
    w.reset()
    rng = np.random.default_rng(3)
    for _ in range(3):
        w.step(actions_for(rng, 6, scale=0.2))
    mask = np.array([False, True, False, False, True, False])
    before = {k: getattr(w, k).copy() for k in ("positions", "headings", "velocities", "goal",
                                                 "t", "scene_of")}
    obs_before = w.obs
    idx = w.reset_envs(mask)
    assert idx.tolist() == [1, 4]
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(w, k)[~mask], v[~mask], err_msg=k)
    np.testing.assert_array_equal(w.obs[~mask], obs_before[~mask])
    assert (w.t[mask] == 0).all() and (w.velocities[mask] == 0).all()
    assert not np.array_equal(w.obs[mask], obs_before[mask])


def test_auto_reset_isolation_and_valid_new_episode(scenes, obstacle_sets):
    """Envs 0-1 time out while envs 2-3 (reset later) keep stepping exactly as defined."""
    w = make(scenes, 4, horizon=5, seed=4)
    w.reset()
    rng = np.random.default_rng(5)
    for k in range(5):
        if k == 2:
            w.reset_envs(np.array([False, False, True, True]))
        a = actions_for(rng, 4, scale=0.05)  # slow: nobody collides
        p0, heads = w.positions.copy(), w.headings.copy()
        out = w.step(a)
        assert not out.collided.any()
    assert out.done.tolist() == [True, True, False, False]
    assert out.status.tolist() == [3, 3, 0, 0]
    assert out.truncated.tolist() == [True, True, False, False]
    v1 = body_to_world(clip_action(a, SPEC.v_max), heads)
    np.testing.assert_array_equal(w.positions[2:], (p0 + DT * v1)[2:])
    assert w.t.tolist() == [0, 0, 3, 3]
    np.testing.assert_array_equal(out.obs[2:], out.terminal_obs[2:])
    assert out.episode_length.tolist() == [5, 5, 0, 0]
    assert np.isnan(out.episode_return[2:]).all() and np.isfinite(out.episode_return[:2]).all()
    for b in (0, 1):  # the new episodes start from their scenario, standing still
        s = w.scenario(b)
        validate_scenario(s, SPEC)
        np.testing.assert_array_equal(w.positions[b], s.starts.astype(np.float32))
        np.testing.assert_array_equal(w.goal[b], s.goal.astype(np.float32))
        assert (w.velocities[b] == 0).all() and (np.abs(w.headings[b]) <= math.pi).all()
        ranges = lidar.lidar_scan(w.positions[b], w.headings[b], obstacle_sets[s.name], SPEC)
        want = observe_team(w.positions[b], w.headings[b], w.velocities[b], w.goal[b], ranges)
        np.testing.assert_allclose(out.obs[b], want, rtol=0, atol=1e-5)
        assert not np.array_equal(out.obs[b], out.terminal_obs[b])


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_terminal_positions_are_the_last_positions_before_the_reset(scenes, backend):
    """Oracle: the same world without auto-reset, whose state stays at the terminal one."""
    kwargs = {"backend": backend, "horizon": 8, "seed": 8}
    w = make(scenes, 6, **kwargs)
    ref = make(scenes, 6, auto_reset=False, **kwargs)
    w.reset()
    ref.reset()
    np.testing.assert_array_equal(w.positions, ref.positions)
    rng = np.random.default_rng(2)
    first = np.zeros(6, bool)  # envs whose first episode has ended
    while not first.all():
        a = actions_for(rng, 6, scale=1.5)
        out, want = w.step(a), ref.step(a)
        ends = out.done & ~first  # the first episode of these ended now, in both worlds
        np.testing.assert_array_equal(want.done & ~want.frozen, ends)
        np.testing.assert_array_equal(out.terminal_positions[ends], ref.positions[ends])
        np.testing.assert_array_equal(out.terminal_positions[~out.done], w.positions[~out.done])
        for b in np.flatnonzero(out.done):  # the world itself is back at a start
            start = w.scenario(b).starts.astype(np.float32)
            np.testing.assert_array_equal(w.positions[b], start)
            assert not np.array_equal(out.terminal_positions[b], start)
        first |= out.done
        # A copy: resetting an environment does not change what step() handed out.
        kept = out.terminal_positions.copy()
        w.reset_envs(out.done)
        np.testing.assert_array_equal(out.terminal_positions, kept)


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_auto_reset_off_freezes_finished_envs_until_reset_envs(backend):
    """Env 0 hits the wall on step 1 and stays frozen; env 1 keeps moving as defined."""
    wall = open_scene([[0.8, 5.0], [2.0, 5.0], [1.4, 6.0]], [8.0, 5.0])
    free = open_scene([[4.0, 4.5], [4.0, 5.7], [5.1, 5.1]], [8.0, 5.0])
    w = BatchedWorld(SPEC, 2, scenes=[wall, free], backend=backend, auto_reset=False)
    w.reset()
    a = np.zeros((2, 3, 2), np.float32)
    a[0, 0] = (-0.7, 0.0)  # robot 0 of env 0 into the wall at x = 0
    a[1] = (0.2, 0.0)
    first = w.step(a)
    assert first.done.tolist() == [True, False] and first.frozen.tolist() == [False, False]
    assert first.status[0] == EpisodeStatus.COLLISION and first.episode_length[0] == 1
    assert [env for env, _ in first.records()] == [0]
    end = first.terminal_positions[0].copy()
    np.testing.assert_array_equal(w.positions[0], end)  # not reset: the terminal state
    np.testing.assert_array_equal(end[0], np.float32([0.8, 5.0]) + DT * np.float32([-0.7, 0]))
    np.testing.assert_array_equal(first.obs, first.terminal_obs)
    frozen_obs, frozen_vel = first.obs[0].copy(), w.velocities[0].copy()
    for _ in range(3):
        p0 = w.positions.copy()
        out = w.step(a)
        assert out.frozen.tolist() == [True, False] and out.done.tolist() == [True, False]
        assert out.status[0] == EpisodeStatus.COLLISION and not out.truncated[0]
        assert not out.collided[0] and out.reward[0] == 0.0
        assert all(v[0] == 0.0 for v in out.terms.values())
        assert out.episode_length[0] == 0 and np.isnan(out.episode_return[0])
        assert out.records() == []
        np.testing.assert_array_equal(w.positions[0], end)
        np.testing.assert_array_equal(out.terminal_positions[0], end)
        np.testing.assert_array_equal(w.velocities[0], frozen_vel)
        np.testing.assert_array_equal(out.obs[0], frozen_obs)
        assert w.t[0] == 1
        # The running environment steps exactly as the dynamics define.
        np.testing.assert_array_equal(w.positions[1], p0[1] + DT * np.float32([0.2, 0.0]))
        assert out.reward[1] != 0.0
    assert w.t[1] == 4
    idx = w.reset_envs(np.array([True, False]))  # revive env 0
    assert idx.tolist() == [0] and w.t.tolist() == [0, 4]
    np.testing.assert_array_equal(w.positions[0], w.scenario(0).starts.astype(np.float32))
    out = w.step(np.zeros((2, 3, 2), np.float32))
    assert out.frozen.tolist() == [False, False] and out.status.tolist() == [0, 0]
    assert w.t.tolist() == [1, 5]


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_timeout_freezes_and_no_horizon_never_times_out(backend):
    scene = open_scene([[2, 5], [3.2, 5], [2.6, 6]], [8, 5])
    zero = np.zeros((1, 3, 2), np.float32)
    w = BatchedWorld(SPEC, 1, scenes=[scene], horizon=2, backend=backend, auto_reset=False)
    w.reset()
    outs = [w.step(zero) for _ in range(4)]
    assert [int(o.status[0]) for o in outs] == [0, 3, 3, 3]
    assert [bool(o.truncated[0]) for o in outs] == [False, True, True, True]
    assert [bool(o.frozen[0]) for o in outs] == [False, False, True, True]
    assert [int(o.episode_length[0]) for o in outs] == [0, 2, 0, 0]
    w = BatchedWorld(SPEC, 1, scenes=[scene], horizon=None, backend=backend, auto_reset=False)
    assert w.horizon is None
    w.reset()
    for _ in range(DEFAULT_HORIZON + 44):
        out = w.step(zero)
        assert out.status[0] == EpisodeStatus.RUNNING
    assert w.t[0] == DEFAULT_HORIZON + 44


def test_headings_random_at_reset_unless_fixed(scenes):
    w = make(scenes, 50, seed=1)
    heads = []
    for _ in range(4):
        w.reset()
        heads.append(w.headings.ravel().copy())
    heads = np.concatenate(heads)
    assert (heads >= -math.pi).all() and (heads < math.pi).all()
    counts = np.histogram(heads, bins=4, range=(-math.pi, math.pi))[0]
    assert (counts > 0.18 * len(heads)).all()  # roughly uniform (600 draws)
    fixed = open_scene([[2, 5], [3.2, 5], [2.6, 6]], [8, 5], headings=[0.1, 0.2, -3.0])
    w = BatchedWorld(SPEC, 3, scenes=[fixed])
    w.reset()
    np.testing.assert_array_equal(w.headings, np.float32([[0.1, 0.2, -3.0]] * 3))


# ---------------------------------------------------------------------- hand-worked episodes


def test_collision_with_wall_ends_the_episode():
    s = open_scene([[0.8, 5.0], [2.0, 5.0], [1.4, 6.0]], [8.0, 5.0])
    w = BatchedWorld(SPEC, 1, scenes=[s])
    w.reset()
    out = w.step(np.float32([[[-0.7, 0.0], [0.0, 0.0], [0.0, 0.0]]]))  # robot 0 to x = 0.45
    assert out.collided[0] and out.done[0] and not out.truncated[0]
    assert out.status[0] == EpisodeStatus.COLLISION
    assert out.terms["collision"][0] == pytest.approx(SPEC.w_c * SPEC.r_collision)
    assert out.episode_length[0] == 1
    assert out.terminal_obs[0, 0, 0] == pytest.approx(-0.7)  # o_v of the colliding step
    np.testing.assert_array_equal(w.positions[0], s.starts.astype(np.float32))  # reset


def test_robots_colliding_with_each_other():
    s = open_scene([[4.0, 5.0], [5.2, 5.0], [4.6, 6.0]], [8.0, 2.0])
    w = BatchedWorld(SPEC, 1, scenes=[s])
    w.reset()
    out = w.step(np.float32([[[0.7, 0.0], [-0.7, 0.0], [0.0, 0.0]]]))  # gap 1.2 -> 0.5 m
    assert out.collided[0] and out.status[0] == EpisodeStatus.COLLISION


def test_goal_curriculum_pulls_goals_towards_the_start_into_free_space(scenes, obstacle_sets):
    ref = make(scenes, n_envs=32, seed=4)
    ref.reset()
    full = ref.goal
    assert ref.goal_fraction == 1.0
    w = make(scenes, n_envs=32, seed=4)
    w.goal_fraction = 0.3
    w.reset()  # the same scenes and starts as ref, goals pulled
    np.testing.assert_array_equal(w.positions, ref.positions)
    c0 = w.positions.mean(axis=1)
    # Every goal lies on its start-goal segment at a grid fraction, in free space.
    frac = np.linalg.norm(w.goal - c0, axis=1) / np.linalg.norm(full - c0, axis=1)
    np.testing.assert_allclose(frac * 20, np.round(frac * 20), atol=1e-3)
    cross = (w.goal - c0)[:, 0] * (full - c0)[:, 1] - (w.goal - c0)[:, 1] * (full - c0)[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-3)
    pulled = frac < 0.999
    assert pulled.mean() > 0.5 and np.median(frac[pulled]) <= 0.3 + 1e-6
    for b in np.flatnonzero(pulled):
        obst = obstacle_sets[w.scenario(b).name]
        assert not collision.circle_hits_obstacles(w.goal[b].astype(float),
                                                  PULLED_GOAL_CLEARANCE - 1e-6, obst)
        assert (w.goal[b] >= PULLED_GOAL_CLEARANCE - 1e-4).all()
        assert (w.goal[b] <= SPEC.arena_size - PULLED_GOAL_CLEARANCE + 1e-4).all()
    # Statistics use the pulled goal: efficiency's lower bound is the shorter distance.
    np.testing.assert_allclose(w._start_dist, np.linalg.norm(w.goal - c0, axis=1), rtol=1e-5)
    for bad in (0.0, 1.5, -0.2):
        with pytest.raises(ValueError, match="goal_fraction"):
            w.goal_fraction = bad


def test_success_episode_rewards_and_statistics():
    """Team moves +x at 0.6 m/s: centroid 0.3 m per step, goal 0.6 m away -> success at t=2."""
    starts = np.array([[4.0, 4.5], [4.0, 5.7], [5.1, 5.1]])
    goal = starts.mean(axis=0) + [0.6, 0.0]
    w = BatchedWorld(SPEC, 1, scenes=[open_scene(starts, goal)])
    w.reset()
    a = np.float32([[[0.6, 0.0]] * 3])
    first = w.step(a)
    assert first.status[0] == EpisodeStatus.RUNNING
    assert first.terms["goal"][0] == pytest.approx(SPEC.w_g * 0.3, abs=1e-5)
    assert first.terms["smoothness"][0] == pytest.approx(-SPEC.w_p * math.pi / 2)  # from rest
    second = w.step(a)
    assert second.status[0] == EpisodeStatus.SUCCESS and second.done[0]
    assert second.terms["goal"][0] == pytest.approx(SPEC.w_g * SPEC.r_goal)
    assert second.terms["smoothness"][0] == 0.0
    assert second.episode_length[0] == 2
    assert second.episode_return[0] == pytest.approx(first.reward[0] + second.reward[0])
    assert second.efficiency[0] == pytest.approx((0.6 / SPEC.v_max) / (2 * SPEC.dt), rel=1e-5)
    assert second.connectivity[0] == 0.0
    [(env, record)] = second.records()
    assert env == 0 and record == EpisodeRecord(EpisodeStatus.SUCCESS, 2,
                                                float(second.start_centroid_dist[0]), 0.0)


def test_timeout_after_horizon_steps():
    w = BatchedWorld(SPEC, 1, scenes=[open_scene([[2, 5], [3.2, 5], [2.6, 6]], [8, 5])],
                     horizon=3)
    w.reset()
    zero = np.zeros((1, 3, 2), np.float32)
    statuses = [int(w.step(zero).status[0]) for _ in range(2)]
    last = w.step(zero)
    assert statuses == [0, 0] and last.status[0] == EpisodeStatus.TIMEOUT
    assert last.truncated[0] and last.done[0]
    assert last.reward[0] == pytest.approx(SPEC.r_e)  # standing still, connected
    assert last.episode_return[0] == pytest.approx(3 * SPEC.r_e)


def test_non_finite_actions_stand_still():
    w = BatchedWorld(SPEC, 1, scenes=[open_scene([[2, 5], [3.2, 5], [2.6, 6]], [8, 5])])
    w.reset()
    p0 = w.positions.copy()
    w.step(np.float32([[[np.nan, 0.3], [np.inf, 0.0], [0.0, 0.0]]]))
    np.testing.assert_array_equal(w.positions, p0)


# ------------------------------------------------------------------------------- noise


def paired(scenes, noise, n_envs=64, **kwargs):
    """A clean world and a noisy one on the same seed: identical scene and heading draws."""
    return (make(scenes, n_envs, seed=11, **kwargs),
            make(scenes, n_envs, seed=11, noise=noise, **kwargs))


def lidar_part(obs):
    return obs[..., SPEC.obs_dim - SPEC.n_beams:]


def test_noise_off_by_default_and_validated():
    assert not SimNoise().enabled
    assert SimNoise(beam_dropout=0.1).enabled
    for bad in ({"lidar_noise_std": -1.0}, {"beam_dropout": 1.5}, {"obs_latency": -1},
                {"obs_latency": 1.5}, {"mocap_noise_std": float("nan")}):
        with pytest.raises(ConfigError):
            SimNoise(**bad)
    with pytest.raises(ConfigError, match="unknown noise key"):
        SimNoise.from_dict({"lidar_noise": 0.1})


def test_lidar_range_noise_statistics(scenes):
    clean, noisy = paired(scenes, SimNoise(lidar_noise_std=0.05))
    c_obs, n_obs = clean.reset(), noisy.reset()
    np.testing.assert_array_equal(c_obs[..., :8], n_obs[..., :8])
    c, n = lidar_part(c_obs), lidar_part(n_obs)
    assert (n >= 0).all() and (n <= SPEC.lidar_range).all()
    inner = (c > 0.3) & (c < SPEC.lidar_range - 0.3)  # never clipped at 6 sigma
    diff = (n - c)[inner]
    assert diff.size > 500
    assert abs(diff.mean()) < 0.01 and diff.std() == pytest.approx(0.05, rel=0.1)


def test_beam_dropout_statistics(scenes):
    clean, noisy = paired(scenes, SimNoise(beam_dropout=0.3))
    c, n = lidar_part(clean.reset()), lidar_part(noisy.reset())
    changed = n != c
    assert (n[changed] == np.float32(SPEC.lidar_range)).all()
    seen = c < SPEC.lidar_range
    assert changed[seen].mean() == pytest.approx(0.3, abs=0.04)


def test_action_noise_moves_robots_off_command(scenes):
    clean, noisy = paired(scenes, SimNoise(action_noise_std=0.1), n_envs=200)
    clean.reset()
    noisy.reset()
    a = np.zeros((200, 3, 2), np.float32)
    oc, on = clean.step(a), noisy.step(a)
    live = ~(oc.done | on.done)
    assert live.sum() > 150
    step = (noisy.positions - clean.positions)[live] / SPEC.dt
    assert step.std() == pytest.approx(0.1, rel=0.1) and abs(step.mean()) < 0.02
    np.testing.assert_array_equal(noisy.velocities[live], 0.0)  # o_v keeps the command


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_command_delay_keeps_the_previous_velocity_for_part_of_the_step(backend):
    # One robot team in an open arena: step 1 commands v1, step 2 commands v2. With the delay
    # the second step moves tau * v1 + (dt - tau) * v2 with tau in [0, command_delay], drawn
    # anew per environment; o_v reports the command v2.
    scene = open_scene([[2.0, 2.0], [3.0, 2.0], [2.5, 3.0]], [8.0, 8.0])
    n = 400
    world = make([scene], n, backend=backend, seed=4,
                 noise=SimNoise(command_delay=0.2), horizon=None)
    world.reset()
    v1 = np.zeros((n, 3, 2), np.float32)
    v1[..., 0] = 0.6
    v2 = np.zeros((n, 3, 2), np.float32)
    v2[..., 1] = 0.6
    world.step(v1)  # from rest: tau * 0 + (dt - tau) * v1
    first = world.positions.copy()
    moved1 = first - scene.starts[None].astype(np.float32)
    world.step(v2)
    moved2 = world.positions - first
    tau1 = SPEC.dt - moved1[..., 0] / 0.6
    tau2 = moved2[..., 0] / 0.6
    np.testing.assert_allclose(moved2[..., 1], (SPEC.dt - tau2) * 0.6, atol=1e-5)
    np.testing.assert_allclose(moved1[..., 1], 0.0, atol=1e-6)
    for tau in (tau1, tau2):
        assert tau.min() >= -1e-5 and tau.max() <= 0.2 + 1e-5
        np.testing.assert_allclose(tau, np.repeat(tau[:, :1], 3, axis=1), atol=1e-5)  # per team
        assert tau[:, 0].mean() == pytest.approx(0.1, abs=0.01)
        assert tau[:, 0].std() == pytest.approx(0.2 / 12 ** 0.5, rel=0.15)
    np.testing.assert_allclose(world.velocities, v2, atol=1e-6)  # o_v keeps the command


def test_command_delay_must_be_shorter_than_dt(scenes):
    with pytest.raises(ConfigError, match="command_delay must be < dt"):
        make(scenes, 2, noise=SimNoise(command_delay=SPEC.dt))
    with pytest.raises(ConfigError, match="command_delay"):
        SimNoise(command_delay=-0.1)


def test_mocap_noise_perturbs_relative_positions_only(scenes):
    clean, noisy = paired(scenes, SimNoise(mocap_noise_std=0.05), n_envs=200)
    c, n = clean.reset(), noisy.reset()
    np.testing.assert_array_equal(c[..., :2], n[..., :2])  # o_v
    np.testing.assert_array_equal(lidar_part(c), lidar_part(n))  # lidar uses true positions
    goal_err = (n - c)[..., 2:4]
    mate_err = (n - c)[..., 4:8]
    assert goal_err.std() == pytest.approx(0.05, rel=0.1)
    assert mate_err.std() == pytest.approx(0.05 * math.sqrt(2), rel=0.1)
    np.testing.assert_array_equal(clean.positions, noisy.positions)


def test_observation_latency_delays_exactly_k_steps(scenes):
    k = 2
    clean, late = paired(scenes, SimNoise(obs_latency=k), n_envs=4, horizon=6)
    history = [clean.reset()]
    np.testing.assert_array_equal(late.reset(), history[0])
    rng = np.random.default_rng(2)
    for t in range(1, 13):
        a = actions_for(rng, 4, scale=0.05)
        oc, ol = clean.step(a), late.step(a)
        history.append(oc.obs)
        if t % 6 == 0:  # every env times out together; the new episode is not delayed
            assert oc.done.all() and ol.done.all()
            np.testing.assert_array_equal(ol.obs, oc.obs)
            np.testing.assert_array_equal(ol.terminal_obs, history[t - k])
        elif t % 6 < k:  # the FIFO was refilled with the reset observation
            np.testing.assert_array_equal(ol.obs, history[6 * (t // 6)])
        else:
            np.testing.assert_array_equal(ol.obs, history[t - k])


# ------------------------------------------------------------------------ scene sources


def test_pool_symmetries_are_valid_scenes_with_matching_geometry(monkeypatch, tmp_path):
    monkeypatch.setenv("MRNAV_ROS_CACHE", str(tmp_path))
    w = BatchedWorld(SPEC, 1, scenes=SceneSource.pool(size=2, seed=3), seed=0)
    assert w.n_scenes == 16
    w.reset()
    variants = []
    for j in range(16):
        w.reset_envs(np.array([True]), scene_index=[j])
        s = validate_scenario(w.scenario(0), SPEC)
        variants.append(s)
        np.testing.assert_allclose(w.positions[0], s.starts, atol=1e-6)
        np.testing.assert_allclose(w.goal[0], s.goal, atol=1e-6)
        obst = geometry.ObstacleSet.from_polygons(s.obstacles, SPEC)
        ranges = lidar.lidar_scan(w.positions[0], w.headings[0], obst, SPEC)
        want = observe_team(w.positions[0], w.headings[0], w.velocities[0], w.goal[0], ranges)
        np.testing.assert_allclose(w.obs[0], want, rtol=0, atol=1e-5)
    assert variants[0].name == "random_2000006" and variants[9].name == "random_2000007~sym1"
    starts = {tuple(np.round(v.starts.ravel(), 6)) for v in variants}
    assert len(starts) == 16  # the 8 symmetries of each scene are all different


def test_pool_is_cached_on_disk(monkeypatch, tmp_path):
    monkeypatch.setenv("MRNAV_ROS_CACHE", str(tmp_path))
    first = BatchedWorld(SPEC, 2, scenes=SceneSource.pool(size=2, symmetries=False))
    assert len(list((tmp_path / "scene_pools").glob("pool_*.npz"))) == 1

    def no_generation(*args, **kwargs):
        raise AssertionError("the cached pool must not be generated again")

    monkeypatch.setattr(scene_bank, "random_scenario", no_generation)
    again = BatchedWorld(SPEC, 2, scenes=SceneSource.pool(size=2, symmetries=False))
    for name in ("segments", "n_segments", "groups", "group_circle", "group_poly", "n_groups"):
        np.testing.assert_array_equal(getattr(first.scene_table, name),
                                      getattr(again.scene_table, name))
    first.reset()
    again.reset()
    assert first.scenario(0) == again.scenario(0)
    np.testing.assert_array_equal(first.obs, again.obs)


def test_list_source_cycles_and_scene_index(scenes):
    w = BatchedWorld(SPEC, 2, scenes=SceneSource.from_scenarios(scenes[:3]))
    w.reset()
    assert [w.scenario(b).name for b in range(2)] == [scenes[0].name, scenes[1].name]
    w.reset_envs(np.array([True, False]))
    assert w.scenario(0).name == scenes[2].name
    w.reset_envs(np.array([True, True]))
    assert [w.scenario(b).name for b in range(2)] == [scenes[0].name, scenes[1].name]
    w.reset_envs(np.array([False, True]), scene_index=[2])
    assert w.scenario(1).name == scenes[2].name
    with pytest.raises(ValueError, match="out of range"):
        w.reset_envs(np.array([True, False]), scene_index=[3])
    with pytest.raises(ValueError, match="one entry per"):
        w.reset_envs(np.array([True, True]), scene_index=[0])


def test_failure_replay_draws_the_failed_scenes_more_often():
    # Driving +x at v_max, scene 0's goal is reached at the first step and scene 1's is not
    # reached in two (a timeout).
    done = open_scene([[3.5, 5.0], [5.0, 5.0], [6.5, 5.0]], [5.3, 5.0])
    far = open_scene([[1.0, 1.5], [2.5, 1.5], [4.0, 1.5]], [8.0, 8.0])
    shares = {}
    for replay in (0.0, 0.5):
        src = dataclasses.replace(SceneSource.from_scenarios([done, far], order="random"),
                                  replay_failed=replay)
        w = BatchedWorld(SPEC, 64, scenes=src, horizon=2, seed=3)
        w.reset()
        in_far = []
        ahead = np.zeros((64, 3, 2), np.float32)
        ahead[..., 0] = SPEC.v_max
        for _ in range(40):
            w.step(ahead)
            in_far.append(np.mean(w.scene_of == 1))
        shares[replay] = float(np.mean(in_far[10:]))
        failed = w._scenes.failed
        assert failed.tolist() == ([False, False] if replay == 0 else [False, True])
    # Uniform draws put a timeout episode (2 steps) against a success (1 step) at 2:1 of the
    # environments; replaying the failed scene in half the resets raises its share.
    assert shares[0.0] == pytest.approx(2 / 3, abs=0.05)
    assert shares[0.5] == pytest.approx(6 / 7, abs=0.05)  # 3/4 of the resets, 2 steps each
    sampler = w._scenes
    sampler.record(np.array([1]), np.array([True]))
    assert not sampler.failed.any()  # a success takes a scene out of the replay set


def test_failure_replay_ignores_pulled_goals_and_checks_its_share(scenes):
    src = dataclasses.replace(SceneSource.from_scenarios(scenes, order="random"),
                              replay_failed=0.5)
    w = BatchedWorld(SPEC, 8, scenes=src, horizon=2, seed=1)
    w.goal_fraction = 0.5
    w.reset()
    for _ in range(6):
        w.step(np.zeros((8, 3, 2), np.float32))
    assert not w._scenes.failed.any()  # outcomes of pulled goals are not the scenes'
    for bad in (1.0, -0.1, True):
        with pytest.raises(ConfigError, match="replay_failed"):
            SceneSource.pool(replay_failed=bad)
    with pytest.raises(ConfigError, match="replay_failed needs"):
        SceneSource(kind="list", scenarios=tuple(scenes), replay_failed=0.2)  # cycle order
    with pytest.raises(ConfigError, match="replay_failed needs"):
        SceneSource(kind="random", replay_failed=0.2)


def test_fresh_random_scene_at_every_reset():
    w = BatchedWorld(SPEC, 2, scenes=SceneSource.random(), seed=4)
    w.reset()
    names = {w.scenario(b).name for b in range(2)}
    w.reset_envs(np.array([True, False]))
    names.add(w.scenario(0).name)
    assert len(names) == 3
    for b in range(2):
        s = validate_scenario(w.scenario(b), SPEC)
        assert int(s.name.split("_")[1]) not in RANDOM100_SEEDS
        np.testing.assert_array_equal(w.positions[b], s.starts.astype(np.float32))
        obst = geometry.ObstacleSet.from_polygons(s.obstacles, SPEC)
        ranges = lidar.lidar_scan(w.positions[b], w.headings[b], obst, SPEC)
        np.testing.assert_allclose(lidar_part(w.obs[b]), ranges, rtol=0, atol=1e-5)


def test_lidar_off_reads_no_return(scenes):
    w = make(scenes, 3, lidar=False)
    np.testing.assert_array_equal(lidar_part(w.reset()), np.float32(SPEC.lidar_range))


# ------------------------------------------------------------------------ bad input, config


def test_bad_arguments_are_rejected(scenes):
    with pytest.raises(ValueError, match="n_envs"):
        make(scenes, 0)
    with pytest.raises(ValueError, match="horizon"):
        make(scenes, 1, horizon=0)
    with pytest.raises(ValueError, match="backend"):
        make(scenes, 1, backend="gpu")
    with pytest.raises(ValueError, match="horizon"):
        make(scenes, 1, horizon=True)
    with pytest.raises(ValueError, match="auto_reset"):
        make(scenes, 1, auto_reset="no")
    with pytest.raises(ConfigError, match="kind"):
        SceneSource(kind="maze")
    with pytest.raises(ConfigError, match="at least one"):
        SceneSource.from_scenarios([])
    two = TeamSpec(n_robots=2)
    with pytest.raises(ConfigError, match="robots"):
        BatchedWorld(two, 1, scenes=scenes[:1])
    w = make(scenes, 2)
    with pytest.raises(RuntimeError, match="reset"):
        w.step(np.zeros((2, 3, 2)))
    w.reset()
    with pytest.raises(ValueError, match="shape"):
        w.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="numeric"):
        w.step(np.full((2, 3, 2), "x"))
    with pytest.raises(ValueError, match="mask"):
        w.reset_envs(np.ones(3, bool))


def test_from_config(tmp_path, scenes):
    path = tmp_path / "sim.yaml"
    path.write_text("sim:\n  world:\n    horizon: 7\n    scenes: named:block,gear\n"
                    "    backend: fused\n  noise:\n    obs_latency: 2\n")
    w = BatchedWorld.from_config(SPEC, 2, path)
    assert (w.horizon, w.backend, w.noise.obs_latency, w.n_scenes) == (7, "fused", 2, 2)
    w.reset()
    assert [w.scenario(b).name for b in range(2)] == ["block", "gear"]
    assert w.auto_reset  # the default, also in the shipped config/sim.yaml:
    assert BatchedWorld.from_config(SPEC, 1, scenes=scenes[:1]).auto_reset
    w = BatchedWorld.from_config(SPEC, 1, path, horizon=9, scenes=scenes[:1])
    assert w.horizon == 9
    path.write_text("sim:\n  world:\n    horizon: null\n    auto_reset: false\n"
                    "    scenes: named:block\n")
    w = BatchedWorld.from_config(SPEC, 1, path)
    assert w.horizon is None and not w.auto_reset
    path.write_text("sim:\n  world:\n    auto_reset: maybe\n    scenes: named:block\n")
    with pytest.raises(ConfigError, match="auto_reset"):
        BatchedWorld.from_config(SPEC, 1, path)
    path.write_text("sim:\n  world:\n    horizn: 7\n")
    with pytest.raises(ConfigError, match="unknown world key"):
        BatchedWorld.from_config(SPEC, 1, path)
    path.write_text("sim:\n  world:\n    scenes: suite:validation200\n    order: random\n"
                    "    replay_failed: 0.25\n")
    assert BatchedWorld.from_config(SPEC, 1, path).source.replay_failed == 0.25
    assert BatchedWorld.from_config(SPEC, 1, "config/sim_train_replay.yaml").source == \
        SceneSource.pool(replay_failed=0.25)
    for text in ("scenes: random\n    replay_failed: 0.25\n",
                 "scenes: pool\n    replay_failed: yes\n",
                 "scenes: suite:validation200\n    replay_failed: 0.25\n"):  # cycle order
        path.write_text("sim:\n  world:\n    " + text)
        with pytest.raises(ConfigError, match="replay_failed"):
            BatchedWorld.from_config(SPEC, 1, path)
    path.write_text("sim:\n  world:\n    scenes: maze\n")
    with pytest.raises(ConfigError, match="scenes"):
        BatchedWorld.from_config(SPEC, 1, path)
    path.write_text("sim:\n  physics: {}\n")
    with pytest.raises(ConfigError, match="unknown sim section"):
        SimNoise.load(path)
    assert SimNoise.load() == SimNoise()  # the shipped config/sim.yaml: all off


def test_benchmark_cli_prints_a_row_per_configuration(capsys):
    from mrnav_ros.sim.benchmark import main

    assert main(["--batch", "1", "2", "--seconds", "0.01", "--scenes", "densest",
                 "--backend", "fused", "core", "--lidar", "on",
                 "--progress", "euclidean", "geodesic"]) == 0
    out = capsys.readouterr().out
    assert "numba compile/load" in out and "team-steps/s" in out
    assert "geodesic field:" in out and " ms per scene" in out
    rows = [line for line in out.splitlines() if line.startswith("gear")]
    assert len(rows) == 8 and all(float(r.split()[-4].replace(",", "")) > 0 for r in rows)
    assert sum("geodesic" in r.split() for r in rows) == 4
