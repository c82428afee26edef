"""Tests for mrnav_ros.core.observation against hand-computed body-frame vectors."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrnav_ros.core.observation import (
    ObsSlices,
    body_to_world,
    clip_action,
    obs_slices,
    observe_robot,
    observe_team,
    team_obs_dim,
    teammate_indices,
    world_to_body,
)
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()
N_BEAMS = SPEC.n_beams


def hand_team():
    """Three robots; robot 0 faces +y (90 deg), robot 1 faces +x, robot 2 faces -x."""
    positions = np.array([[1.0, 1.0], [2.0, 1.0], [1.0, 3.0]])
    headings = np.array([math.pi / 2, 0.0, math.pi])
    velocities = np.array([[0.0, 0.5], [0.3, 0.0], [0.0, -0.2]])
    goal = np.array([1.0, 5.0])
    ranges = np.stack([np.full(N_BEAMS, 2.0), np.linspace(0.5, 2.0, N_BEAMS),
                       np.linspace(2.0, 0.6, N_BEAMS)])
    return positions, headings, velocities, goal, ranges


# Worked by hand: v_b = R(-h) v_w. h = 90 deg maps world +y -> body +x, world +x -> body -y;
# h = 180 deg negates both components.
EXPECTED = np.array([
    # o_v         o_g          o_m (mate 1)   o_m (mate 2)
    [0.5, 0.0, 4.0, 0.0, 0.0, -1.0, 2.0, 0.0],     # robot 0: mates 1 (rel (1,0)), 2 (rel (0,2))
    [0.3, 0.0, -1.0, 4.0, -1.0, 0.0, -1.0, 2.0],   # robot 1: mates 0 (rel (-1,0)), 2 (rel (-1,2))
    [0.0, 0.2, 0.0, -2.0, 0.0, 2.0, -1.0, 2.0],    # robot 2: mates 0 (rel (0,-2)), 1 (rel (1,-2))
])


def test_hand_built_team_body_frame_vectors():
    pos, head, vel, goal, ranges = hand_team()
    obs = observe_team(pos, head, vel, goal, ranges, spec=SPEC)
    assert obs.shape == (3, SPEC.obs_dim) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, :8], EXPECTED, atol=1e-6)
    np.testing.assert_array_equal(obs[:, 8:], ranges.astype(np.float32))


def test_single_robot_call_equals_team_row():
    pos, head, vel, goal, ranges = hand_team()
    team = observe_team(pos, head, vel, goal, ranges)
    for i in range(3):
        mates = pos[[j for j in range(3) if j != i]]
        single = observe_robot(pos[i], head[i], vel[i], mates, goal, ranges[i], spec=SPEC,
                               require_finite=True)
        assert single.shape == (SPEC.obs_dim,)
        np.testing.assert_array_equal(single, team[i])
    # Plain Python lists and a Python float heading work too (the ROS node path).
    lists = observe_robot(pos[0].tolist(), float(head[0]), vel[0].tolist(), pos[1:].tolist(),
                          goal.tolist(), ranges[0].tolist())
    np.testing.assert_array_equal(lists, team[0])


def test_teammate_order_is_increasing_index():
    pos, head, vel, goal, ranges = hand_team()
    perm = [0, 2, 1]
    obs = observe_team(pos[perm], head[perm], vel[perm], goal, ranges[perm])
    orig = observe_team(pos, head, vel, goal, ranges)
    s = obs_slices(SPEC)
    # Robot 0 keeps its own parts; its two mate blocks swap because the mates swapped indices.
    np.testing.assert_array_equal(obs[0, :4], orig[0, :4])
    np.testing.assert_array_equal(obs[0, s.mates].reshape(2, 2),
                                  orig[0, s.mates].reshape(2, 2)[::-1])
    # Rows follow the robots; the permuted robot 1 (old 2) sees mates old 0 then old 1.
    np.testing.assert_array_equal(obs[1], orig[2])
    np.testing.assert_array_equal(obs[2], orig[1])


def test_batched_equals_loop_over_envs():
    rng = np.random.default_rng(3)
    b, n = 5, 4
    pos = rng.uniform(0, 10, (b, n, 2)).astype(np.float32)
    head = rng.uniform(-np.pi, np.pi, (b, n)).astype(np.float32)
    vel = rng.uniform(-0.7, 0.7, (b, n, 2)).astype(np.float32)
    goal = rng.uniform(0, 10, (b, 2)).astype(np.float32)
    ranges = rng.uniform(0, 2, (b, n, 7)).astype(np.float32)
    obs = observe_team(pos, head, vel, goal, ranges)
    assert obs.shape == (b, n, 4 + 2 * (n - 1) + 7) and obs.dtype == np.float32
    for k in range(b):
        for i in range(n):
            mates = np.delete(pos[k], i, axis=0)
            ref = observe_robot(pos[k, i], head[k, i], vel[k, i], mates, goal[k], ranges[k, i])
            np.testing.assert_allclose(obs[k, i], ref, rtol=0, atol=1e-6)


def rotate(v, phi):
    """Rotate world vectors (..., 2) by phi (test oracle written with an explicit matrix)."""
    r = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    return v @ r.T


coords = st.floats(-20, 20, allow_nan=False)
angles = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), phi=angles, qx=coords, qy=coords)
def test_rotation_invariance(seed, phi, qx, qy):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 10, (3, 2))
    head = rng.uniform(-np.pi, np.pi, 3)
    vel = rng.uniform(-0.7, 0.7, (3, 2))
    goal = rng.uniform(0, 10, 2)
    ranges = rng.uniform(0, 2, (3, N_BEAMS))
    q = np.array([qx, qy])
    obs = observe_team(pos, head, vel, goal, ranges)
    rot = observe_team(q + rotate(pos - q, phi), head + phi, rotate(vel, phi),
                       q + rotate(goal - q, phi), ranges)
    np.testing.assert_allclose(rot, obs, rtol=0, atol=2e-4)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dx=coords, dy=coords)
def test_translation_invariance(seed, dx, dy):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 10, (3, 2))
    head = rng.uniform(-np.pi, np.pi, 3)
    vel = rng.uniform(-0.7, 0.7, (3, 2))
    goal = rng.uniform(0, 10, 2)
    ranges = rng.uniform(0, 2, (3, N_BEAMS))
    shift = np.array([dx, dy])
    obs = observe_team(pos, head, vel, goal, ranges)
    moved = observe_team(pos + shift, head, vel, goal + shift, ranges)
    np.testing.assert_allclose(moved, obs, rtol=0, atol=1e-4)


def test_heading_changes_observation():
    """Guard against a body frame that ignores heading: a 90 deg turn rotates o_g."""
    pos, head, vel, goal, ranges = hand_team()
    turned = observe_team(pos, head + math.pi / 2, vel, goal, ranges)
    # Robot 1 now faces +y: o_g = R(-90)(-1, 4) = (4, 1).
    np.testing.assert_allclose(turned[1, 2:4], [4.0, 1.0], atol=1e-6)


def test_single_robot_team():
    spec = TeamSpec(n_robots=1, n_beams=4)
    obs = observe_team([[1.0, 2.0]], [0.0], [[0.1, 0.2]], [3.0, 2.0], [[1, 2, 3, 4]], spec=spec)
    assert obs.shape == (1, spec.obs_dim) == (1, 8)
    np.testing.assert_allclose(obs[0], [0.1, 0.2, 2.0, 0.0, 1, 2, 3, 4])
    assert teammate_indices(1).shape == (1, 0)


def test_obs_slices_layout():
    s = obs_slices(SPEC)
    assert isinstance(s, ObsSlices)
    assert list(s) == ["vel", "goal", "mates", "lidar"]
    assert (s.vel, s.goal, s.mates, s.lidar) == (slice(0, 2), slice(2, 4), slice(4, 8),
                                                 slice(8, 38))
    assert s["lidar"] == s.lidar and dict(s)["mates"] == slice(4, 8)
    assert s.dim == SPEC.obs_dim == 38
    with pytest.raises(KeyError):
        s["speed"]
    with pytest.raises(AttributeError):
        s.vel = slice(0, 1)
    big = obs_slices(TeamSpec(n_robots=5, n_beams=12))
    assert big.mates == slice(4, 12) and big.lidar == slice(12, 24) and big.dim == 24
    assert team_obs_dim(SPEC) == 3 * 38
    # The slices pick out the parts of a real observation.
    pos, head, vel, goal, ranges = hand_team()
    obs = observe_team(pos, head, vel, goal, ranges)
    np.testing.assert_allclose(obs[0, s.goal], [4.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(obs[2, s.lidar], ranges[2].astype(np.float32))


def test_teammate_indices():
    np.testing.assert_array_equal(teammate_indices(3), [[1, 2], [0, 2], [0, 1]])
    np.testing.assert_array_equal(teammate_indices(4)[2], [0, 1, 3])
    with pytest.raises(ValueError):
        teammate_indices(3)[0, 0] = 5
    with pytest.raises(ValueError):
        teammate_indices(0)


def test_world_body_frames():
    np.testing.assert_allclose(world_to_body([1.0, 0.0], math.pi / 2), [0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(world_to_body([0.0, 1.0], math.pi / 2), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(body_to_world([1.0, 0.0], math.pi / 2), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(world_to_body([1.0, 1.0], math.pi / 4), [math.sqrt(2), 0.0],
                               atol=1e-15)
    # Broadcasting: one heading per vector, and one heading for many vectors.
    v = np.array([[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(world_to_body(v, [0.0, math.pi]), [[1, 0], [0, -1]], atol=1e-15)
    assert world_to_body(np.zeros((4, 3, 2)), np.zeros(3)).shape == (4, 3, 2)
    assert world_to_body(np.zeros(2, np.float32), np.float32(1.0)).dtype == np.float32
    assert world_to_body(np.zeros(2, np.float32), np.float64(1.0)).dtype == np.float64
    with pytest.raises(ValueError, match="heading"):
        world_to_body(np.zeros((4, 2)), np.zeros(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        body_to_world(np.zeros(3), 0.0)


@settings(max_examples=50, deadline=None)
@given(x=coords, y=coords, h=angles)
def test_body_world_round_trip(x, y, h):
    v = np.array([x, y])
    np.testing.assert_allclose(body_to_world(world_to_body(v, h), h), v, atol=1e-9)
    np.testing.assert_allclose(world_to_body(v, h), rotate(v, -h), atol=1e-9)


def test_shape_errors_name_the_argument():
    pos, head, vel, goal, ranges = hand_team()
    mates = pos[1:]
    with pytest.raises(ValueError, match="pos"):
        observe_robot(pos[0, :1], head[0], vel[0], mates, goal, ranges[0])
    with pytest.raises(ValueError, match="teammates"):
        observe_robot(pos[0], head[0], vel[0], mates[0], goal, ranges[0])
    with pytest.raises(ValueError, match="teammates"):
        observe_robot(pos[0], head[0], vel[0], pos, goal, ranges[0], spec=SPEC)
    with pytest.raises(ValueError, match="ranges"):
        observe_robot(pos[0], head[0], vel[0], mates, goal, ranges[0, :29], spec=SPEC)
    with pytest.raises(ValueError, match="ranges"):
        observe_robot(pos[0], head[0], vel[0], mates, goal, 1.0)
    with pytest.raises(ValueError, match="goal"):
        observe_robot(pos[0], head[0], vel[0], mates, goal[:1], ranges[0])
    with pytest.raises(ValueError, match="numeric"):
        observe_robot(pos[0], head[0], vel[0], mates, ["a", "b"], ranges[0])
    with pytest.raises(ValueError, match="heading has leading"):
        observe_robot(pos[0], head, vel[0], mates, goal, ranges[0])
    with pytest.raises(ValueError, match="ranges has leading"):
        observe_robot(pos[:2], head[:2], vel[:2], mates[None], goal, ranges)
    # Broadcasting a shared goal over a batch of robots is allowed.
    shared = observe_robot(pos[:2], head[:2], vel[:2], mates[None], goal, ranges[:2])
    assert shared.shape == (2, SPEC.obs_dim)
    with pytest.raises(ValueError, match="vel_world contains NaN"):
        observe_robot(pos[0], head[0], [np.nan, 0.0], mates, goal, ranges[0],
                      require_finite=True)
    with pytest.raises(ValueError, match="positions"):
        observe_team(pos, head, vel, goal, ranges, spec=TeamSpec(n_robots=4))
    with pytest.raises(ValueError, match="headings"):
        observe_team(pos, head[:2], vel, goal, ranges)
    with pytest.raises(ValueError, match="velocities"):
        observe_team(pos, head, vel[:2], goal, ranges)
    with pytest.raises(ValueError, match="ranges"):
        observe_team(pos, head, vel, goal, ranges[:2])
    with pytest.raises(ValueError, match="at least one robot"):
        observe_team(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), goal, np.zeros((0, 3)))


def test_clip_action_norm_clip():
    np.testing.assert_allclose(clip_action([3.0, 4.0], 0.7), [0.42, 0.56], rtol=1e-12)
    short = np.array([0.1, -0.2])
    np.testing.assert_array_equal(clip_action(short, 0.7), short)
    exact = np.array([0.7, 0.0])
    np.testing.assert_array_equal(clip_action(exact, 0.7), exact)
    out = clip_action(np.array([[0.0, -2.0], [0.3, 0.4], [-1.0, -1.0]]), 0.5)
    np.testing.assert_allclose(out, [[0.0, -0.5], [0.3, 0.4], [-0.5 / math.sqrt(2)] * 2],
                               rtol=1e-12)
    huge = clip_action(np.array([1e308, -1e308]), 0.7)
    np.testing.assert_allclose(huge, [0.7 / math.sqrt(2), -0.7 / math.sqrt(2)], rtol=1e-12)
    f32 = clip_action(np.array([[3.0, 4.0]], np.float32), 0.7)
    assert f32.dtype == np.float32 and f32.shape == (1, 2)
    assert clip_action(np.zeros((2, 3, 2)), 1.0).shape == (2, 3, 2)


def test_clip_action_non_finite_to_zero():
    a = np.array([[np.nan, 0.1], [np.inf, 0.0], [0.2, -np.inf], [0.1, 0.2]], np.float32)
    out = clip_action(a, 0.7)
    np.testing.assert_array_equal(out, np.array([[0, 0], [0, 0], [0, 0], [0.1, 0.2]], np.float32))
    assert np.isfinite(out).all()


def test_clip_action_bad_input():
    with pytest.raises(ValueError, match="v_max"):
        clip_action([1.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="v_max"):
        clip_action([1.0, 0.0], float("nan"))
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        clip_action([1.0, 0.0, 0.0], 0.7)


@settings(max_examples=50, deadline=None)
@given(x=st.floats(-1e6, 1e6), y=st.floats(-1e6, 1e6), vmax=st.floats(0.01, 5.0))
def test_clip_action_properties(x, y, vmax):
    a = np.array([x, y])
    out = clip_action(a, vmax)
    norm = math.hypot(x, y)
    assert np.hypot(*out) <= vmax * (1 + 1e-12)
    if norm <= vmax:
        np.testing.assert_array_equal(out, a)
    else:
        np.testing.assert_allclose(out, a * (vmax / norm), rtol=1e-12, atol=1e-300)
