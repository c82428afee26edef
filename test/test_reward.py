"""Tests for mrnav_ros.core.reward: each term on hand-computed steps, plus a loop oracle."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrnav_ros.core.metrics import EpisodeStatus, episode_status
from mrnav_ros.core.reward import RewardTerms, goal_distance, team_reward, turn_angles
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()  # r_e -0.5, w_g 10, w_c 1, w_f 10, w_p 5, r_goal 10, r_collision -100
# A triangle with centroid (1, 1) and all pair distances below d = 3.5 (2, sqrt 10, sqrt 10).
P0 = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
UP = np.array([[0.0, 0.7]] * 3)
GOAL = np.array([1.0, 5.0])


def reward(pos_next, vel_prev=UP, vel_next=UP, goal=GOAL, collided=False, pos_prev=P0,
           spec=SPEC):
    """Shorthand: the reward of one step of the test team."""
    return team_reward(pos_prev, pos_next, vel_prev, vel_next, goal, collided, spec)


def assert_terms(terms, **expected):
    """Check the named terms; every term not named must be the neutral value."""
    neutral = {"efficiency": SPEC.r_e, "goal": 0.0, "collision": 0.0, "connectivity": 0.0,
               "smoothness": 0.0}
    neutral.update(expected)
    for name, value in neutral.items():
        np.testing.assert_allclose(getattr(terms, name), value, rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(terms.total, sum(neutral.values()), rtol=1e-12, atol=1e-12)


def test_progress_toward_and_away_from_goal():
    # Centroid (1, 1) -> (1, 1.35): distance to (1, 5) goes 4 -> 3.65, R_g = 0.35.
    assert_terms(reward(P0 + [0.0, 0.35]), goal=10 * 0.35)
    assert_terms(reward(P0 + [0.0, -0.35], vel_next=-UP, vel_prev=-UP), goal=-10 * 0.35)
    # Sideways by 3: distance 4 -> 5.
    assert_terms(reward(P0 + [3.0, 0.0], vel_prev=UP * 0 + [0.7, 0], vel_next=UP * 0 + [0.7, 0]),
                 goal=-10 * 1.0)


def test_goal_reached_gives_w_g_times_r_goal():
    # p_{t+1} centroid (1, 1.35); goal 0.1 away -> inside eps_g = 0.15.
    assert_terms(reward(P0 + [0.0, 0.35], goal=[1.0, 1.45]), goal=10 * 10.0)
    # 0.2 away: not reached, progress |c_t - g| - |c_{t+1} - g| = 0.55 - 0.2.
    assert_terms(reward(P0 + [0.0, 0.35], goal=[1.0, 1.55]), goal=10 * 0.35)
    # Reached at t, not at t+1 (overshoot): plain progress, no bonus.
    assert_terms(reward(P0 + [0.0, 0.35], goal=[1.0, 1.0]), goal=10 * (0.0 - 0.35))


def test_goal_zone_boundary_counts_as_reached():
    spec = SPEC.replace(goal_eps=0.25)                 # exactly representable radius
    line = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    terms = team_reward(line, line, UP, UP, [0.0, 0.25], False, spec)
    assert float(terms.goal) == 100.0
    assert episode_status(goal_distance(line, [0.0, 0.25]), False, 1, 9, spec) == \
        EpisodeStatus.SUCCESS
    outside = team_reward(line, line, UP, UP, [0.0, 0.25 + 1e-12], False, spec)
    assert float(outside.goal) == 0.0


def test_collision_penalty():
    assert_terms(reward(P0, collided=True), collision=-100.0, goal=0.0)
    w = SPEC.replace(w_c=2.5, r_collision=-40.0)
    terms = reward(P0, collided=np.bool_(True), spec=w)
    assert float(terms.collision) == -100.0


def test_connectivity_one_pair_beyond_range():
    # Pairs: (0,1) 4.5 m -> min(0, 3.5 - 4.5) = -1; (0,2), (1,2) sqrt(2.25^2 + 1) < 3.5 -> 0.
    p1 = np.array([[0.0, 0.0], [4.5, 0.0], [2.25, 1.0]])
    terms = reward(p1, pos_prev=p1, goal=[2.25, 5.0])
    assert_terms(terms, connectivity=10 * np.mean([-1.0, 0.0, 0.0]))
    # Two pairs over: a line 0 - 3 - 7: pairs 3, 7, 4 -> [0, -3.5, -0.5].
    line = np.array([[0.0, 0.0], [3.0, 0.0], [7.0, 0.0]])
    assert_terms(reward(line, pos_prev=line, goal=[10 / 3, 4.0]),
                 connectivity=10 * (-4.0 / 3))
    # Uses p_{t+1}: a stretched p_t does not matter.
    assert_terms(reward(P0, pos_prev=P0 * 10, goal=[1.0, 1.0] + np.array([0.0, 1.0])),
                 goal=10 * (math.hypot(9, 8) - 1.0))


def test_smoothness_turns():
    right = np.array([[0.5, 0.0]] * 3)
    left_turn = right.copy()
    left_turn[0] = [0.0, 0.5]                      # robot 0 turns 90 deg, others go straight
    assert_terms(reward(P0, vel_prev=right, vel_next=left_turn), smoothness=-5 * math.pi / 2 / 3)
    back = right.copy()
    back[1] = [-0.2, 0.0]                          # robot 1 reverses (180 deg)
    assert_terms(reward(P0, vel_prev=right, vel_next=back), smoothness=-5 * math.pi / 3)
    all_turn = np.array([[0.0, 0.3]] * 3)          # every robot turns 90 deg
    assert_terms(reward(P0, vel_prev=right, vel_next=all_turn), smoothness=-5 * math.pi / 2)
    # Speed changes alone cost nothing.
    assert_terms(reward(P0, vel_prev=right, vel_next=right * 0.1), smoothness=0.0)
    # 45 deg for one robot.
    diag = right.copy()
    diag[2] = [0.3, 0.3]
    assert_terms(reward(P0, vel_prev=right, vel_next=diag), smoothness=-5 * math.pi / 4 / 3)


def test_smoothness_zero_velocity_cases():
    right = np.array([[0.5, 0.0]] * 3)
    zero = np.zeros((3, 2))
    # Standing still before and after: no penalty.
    assert_terms(reward(P0, vel_prev=zero, vel_next=zero), smoothness=0.0)
    # Every robot starts from rest (first step after reset): pi/2 each.
    assert_terms(reward(P0, vel_prev=zero, vel_next=right), smoothness=-5 * math.pi / 2)
    # One robot stops; a speed below 1e-6 counts as stopped.
    stop = right.copy()
    stop[0] = [1e-7, 0.0]
    assert_terms(reward(P0, vel_prev=right, vel_next=stop), smoothness=-5 * math.pi / 2 / 3)
    # Just above the threshold it is a real direction again (here: straight on).
    slow = right.copy()
    slow[0] = [2e-6, 0.0]
    assert_terms(reward(P0, vel_prev=right, vel_next=slow), smoothness=0.0)


def test_turn_angles_cosine_is_clipped():
    v = np.array([0.1, 0.3]) * (1 + 1e-16)
    angles = turn_angles(np.array([v, -v, [0.3, 0.7]]), np.array([3 * v, 7 * v, [0.9, 2.1]]))
    assert np.isfinite(angles).all()
    np.testing.assert_allclose(angles, [0.0, math.pi, 0.0], atol=2e-8)


def test_total_is_sum_and_terms_combine():
    p1 = np.array([[0.0, 0.0], [4.5, 0.0], [2.25, 1.0]])
    vel_next = UP.copy()
    vel_next[2] = [0.7, 0.0]
    terms = reward(p1, vel_next=vel_next, collided=True)
    assert isinstance(terms, RewardTerms)
    parts = terms.efficiency + terms.goal + terms.collision + terms.connectivity + terms.smoothness
    np.testing.assert_allclose(terms.total, parts, rtol=1e-15)
    # Centroid (1, 1) -> (2.25, 1/3).
    progress = 4.0 - math.hypot(1.25, 5.0 - 1.0 / 3.0)
    assert_terms(terms, goal=10 * progress, collision=-100.0, connectivity=-10 / 3,
                 smoothness=-5 * math.pi / 6)


def slow_reward(p0, p1, v0, v1, goal, collided, spec):
    """Loop oracle written straight from the paper's equations (ordered pairs i != j)."""
    n = p0.shape[0]
    c0, c1 = p0.mean(axis=0), p1.mean(axis=0)
    d0, d1 = np.linalg.norm(c0 - goal), np.linalg.norm(c1 - goal)
    r_g = spec.r_goal if d1 <= spec.goal_eps else d0 - d1
    r_c = spec.r_collision if collided else 0.0
    pairs = [min(0.0, spec.comm_range - np.linalg.norm(p1[i] - p1[j]))
             for i in range(n) for j in range(n) if i != j]
    r_f = sum(pairs) / len(pairs) if pairs else 0.0
    angles = []
    for i in range(n):
        s0, s1 = np.linalg.norm(v0[i]), np.linalg.norm(v1[i])
        if s0 < 1e-6 and s1 < 1e-6:
            angles.append(0.0)
        elif s0 < 1e-6 or s1 < 1e-6:
            angles.append(math.pi / 2)
        else:
            cos = float(np.dot(v0[i], v1[i]) / (s0 * s1))
            angles.append(math.acos(max(-1.0, min(1.0, cos))))
    r_p = -sum(angles) / n
    return (spec.r_e + spec.w_g * r_g + spec.w_c * r_c + spec.w_f * r_f + spec.w_p * r_p,
            r_g, r_f, r_p)


def random_batch(rng, shape, n):
    p0 = rng.uniform(0, 8, shape + (n, 2))
    p1 = p0 + rng.uniform(-0.35, 0.35, shape + (n, 2))
    v0 = rng.uniform(-0.5, 0.5, shape + (n, 2))
    v1 = rng.uniform(-0.5, 0.5, shape + (n, 2))
    v0[..., 0, :] = 0.0                              # a robot starting from rest
    goal = p1.mean(axis=-2) + rng.uniform(-0.2, 0.2, shape + (2,))   # some reach the goal
    collided = rng.random(shape) < 0.3
    return p0, p1, v0, v1, goal, collided


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_batched_equals_loop_oracle(n):
    spec = SPEC.replace(n_robots=n)
    rng = np.random.default_rng(n)
    batch = random_batch(rng, (4, 6), n)
    terms = team_reward(*batch, spec)
    assert terms.total.shape == (4, 6)
    reached = 0
    for k in np.ndindex(4, 6):
        args = [a[k] for a in batch]
        total, r_g, r_f, r_p = slow_reward(*args, spec)
        np.testing.assert_allclose(terms.total[k], total, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(terms.goal[k], spec.w_g * r_g, atol=1e-12)
        np.testing.assert_allclose(terms.connectivity[k], spec.w_f * r_f, atol=1e-12)
        np.testing.assert_allclose(terms.smoothness[k], spec.w_p * r_p, atol=1e-12)
        single = team_reward(*args, spec)
        for name in RewardTerms._fields:
            np.testing.assert_allclose(getattr(single, name), getattr(terms, name)[k],
                                       rtol=1e-12, atol=1e-12)
        reached += float(single.goal) == spec.w_g * spec.r_goal
    assert reached > 0                               # the batch exercised the goal branch


def test_single_robot_has_no_connectivity_term():
    spec = SPEC.replace(n_robots=1)
    terms = team_reward([[0.0, 0.0]], [[10.0, 0.0]], [[0.5, 0]], [[0.5, 0]], [20.0, 0.0],
                        False, spec)
    assert float(terms.connectivity) == 0.0
    np.testing.assert_allclose(terms.goal, 100.0)


def test_dtype_follows_input():
    p0, p1, v0, v1, goal, collided = random_batch(np.random.default_rng(0), (5,), 3)
    t64 = team_reward(p0, p1, v0, v1, goal, collided, SPEC)
    f = np.float32
    t32 = team_reward(p0.astype(f), p1.astype(f), v0.astype(f), v1.astype(f), goal.astype(f),
                      collided, SPEC)
    for name in RewardTerms._fields:
        assert getattr(t64, name).dtype == np.float64
        assert getattr(t32, name).dtype == np.float32
        assert getattr(t32, name).shape == (5,)
        np.testing.assert_allclose(getattr(t32, name), getattr(t64, name), rtol=1e-4, atol=1e-4)
    one = reward(P0 + [0.0, 0.35])
    assert one.total.shape == () and isinstance(one.total, np.ndarray)


def test_goal_bonus_matches_episode_success():
    """The reward's 'reached' test and episode_status's success test are the same rule."""
    rng = np.random.default_rng(7)
    p0, p1, v0, v1, _, _ = random_batch(rng, (400,), 3)
    goal = p1.mean(axis=-2) + rng.uniform(-0.2, 0.2, (400, 2))
    terms = team_reward(p0, p1, v0, v1, goal, False, SPEC)
    status = episode_status(goal_distance(p1, goal), False, 1, 256, SPEC)
    bonus = terms.goal == SPEC.w_g * SPEC.r_goal
    np.testing.assert_array_equal(bonus, status == EpisodeStatus.SUCCESS)
    assert 0 < bonus.sum() < 400


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), phi=st.floats(-7, 7), dx=st.floats(-9, 9))
def test_reward_is_invariant_to_rigid_motions(seed, phi, dx):
    p0, p1, v0, v1, goal, collided = random_batch(np.random.default_rng(seed), (), 3)
    r = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    shift = np.array([dx, -dx])
    base = team_reward(p0, p1, v0, v1, goal, collided, SPEC)
    moved = team_reward(p0 @ r.T + shift, p1 @ r.T + shift, v0 @ r.T, v1 @ r.T,
                        goal @ r.T + shift, collided, SPEC)
    dist = float(goal_distance(p1, goal))
    if abs(dist - SPEC.goal_eps) > 1e-9:             # away from the goal-zone boundary
        for name in RewardTerms._fields:
            np.testing.assert_allclose(getattr(moved, name), getattr(base, name), atol=1e-8)


def test_shape_errors():
    with pytest.raises(ValueError, match=r"pos_prev must have shape \(\.\.\., 3, 2\)"):
        team_reward(P0[:2], P0[:2], UP[:2], UP[:2], GOAL, False, SPEC)
    with pytest.raises(ValueError, match="vel_next has shape"):
        team_reward(P0, P0, UP, UP[None].repeat(2, 0), GOAL, False, SPEC)
    with pytest.raises(ValueError, match="goal"):
        team_reward(P0, P0, UP, UP, [1.0, 2.0, 3.0], False, SPEC)
    with pytest.raises(ValueError, match="goal has batch shape"):
        team_reward(P0, P0, UP, UP, np.zeros((4, 2)), False, SPEC)
    with pytest.raises(ValueError, match="collided has batch shape"):
        team_reward(P0[None], P0[None], UP[None], UP[None], GOAL, [True, False], SPEC)
    with pytest.raises(ValueError, match="collided must be bool"):
        team_reward(P0, P0, UP, UP, GOAL, 0.5, SPEC)
    with pytest.raises(ValueError, match="numeric"):
        team_reward(P0.astype(str), P0, UP, UP, GOAL, False, SPEC)
