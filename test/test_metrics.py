"""Tests for mrnav_ros.core.metrics on hand-built episodes."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrnav_ros.core.metrics import (
    EpisodeAccumulator,
    EpisodeRecord,
    EpisodeStatus,
    centroid,
    connectivity_violation,
    efficiency_factors,
    episode_connectivity,
    episode_efficiency,
    episode_status,
    pair_distances,
    pair_indices,
    summarize,
)
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()  # d = 3.5, v_max = 0.7, dt = 0.5, eps_g = 0.15
S, C, T, R = (EpisodeStatus.SUCCESS, EpisodeStatus.COLLISION, EpisodeStatus.TIMEOUT,
              EpisodeStatus.RUNNING)


def line_trajectory():
    """Robots on a horizontal line at x = 0, 2, x3, moving up 1/3 m per step for 3 steps.

    x3 per state: 4, 4.5, 5.6, 4. Pair distances (2, x3, x3 - 2) give
    c_0 = 0.5/3 (not counted), c_1 = 1/3, c_2 = (2.1 + 0.1)/3, c_3 = 0.5/3.
    The start centroid is (2, 0) and the goal (2, 1): 1 m away.
    """
    x3 = [4.0, 4.5, 5.6, 4.0]
    traj = np.array([[[0.0, t / 3], [2.0, t / 3], [x, t / 3]] for t, x in enumerate(x3)])
    return traj, np.array([2.0, 1.0])


VIOLATION_SUM = (1.0 + 2.2 + 0.5) / 3
CONNECTIVITY = -VIOLATION_SUM / 3
EFFICIENCY = (1.0 / 0.7) / (3 * 0.5)


def test_episode_status_priority():
    dist = np.array([0.1, 0.1, 0.1, 1.0, 1.0, 0.15, 1.0, 0.1])
    hit = np.array([True, False, False, True, False, False, False, False])
    t = np.array([5, 256, 5, 256, 256, 3, 255, 300])
    status = episode_status(dist, hit, t, 256, SPEC.goal_eps)
    assert status.dtype == np.int8 and status.shape == (8,)
    np.testing.assert_array_equal(status, [C, S, S, C, T, S, R, S])
    # A spec works in place of eps_g; scalars give a 0-d array.
    assert episode_status(0.2, False, 1, 10, SPEC) == R
    assert episode_status(0.2, False, 10, 10, SPEC) == T
    assert episode_status(0.2, False, 1, 10, 0.25) == S
    assert episode_status(0.0, True, 10, 10, SPEC) == C
    assert episode_status(0.2, False, 1, 10, SPEC).shape == ()
    # Per-env horizons broadcast.
    np.testing.assert_array_equal(
        episode_status(np.ones((2, 2)), np.zeros((2, 1), bool), [[3, 4]], [[4], [3]], SPEC),
        [[R, T], [T, T]])


def test_episode_status_bad_input():
    with pytest.raises(ValueError, match="broadcast"):
        episode_status(np.ones(3), np.zeros(2, bool), 0, 10, SPEC)
    with pytest.raises(ValueError, match="goal_eps"):
        episode_status(0.1, False, 0, 10, 0.0)
    assert EpisodeStatus(3) is T and int(C) == 2


def test_centroid_and_pairs():
    pos = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 6.0]])
    np.testing.assert_allclose(centroid(pos), [1.0, 2.0])
    i, j = pair_indices(3)
    np.testing.assert_array_equal(i, [0, 0, 1])
    np.testing.assert_array_equal(j, [1, 2, 2])
    np.testing.assert_allclose(pair_distances(pos), [3.0, 6.0, math.hypot(3, 6)])
    assert pair_indices(4)[0].shape == (6,) and pair_indices(1)[0].shape == (0,)
    with pytest.raises(ValueError):
        pair_indices(3)[0][0] = 2
    with pytest.raises(ValueError, match="positions"):
        centroid(np.zeros((3, 3)))


def test_connectivity_violation_hand_values():
    d = SPEC.comm_range
    traj, _ = line_trajectory()
    np.testing.assert_allclose(connectivity_violation(traj, d),
                               [0.5 / 3, 1.0 / 3, 2.2 / 3, 0.5 / 3], rtol=1e-12)
    # (0,1) 4.5 m: only that pair is over by 1 m.
    one = np.array([[0.0, 0.0], [4.5, 0.0], [2.25, 1.0]])
    np.testing.assert_allclose(connectivity_violation(one, d), 1.0 / 3)
    assert connectivity_violation(one, 5.0) == 0.0
    assert connectivity_violation([[1.0, 2.0]], d) == 0.0               # one robot, no pairs
    f32 = connectivity_violation(traj.astype(np.float32), d)
    assert f32.dtype == np.float32 and f32.shape == (4,)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 6))
def test_connectivity_violation_matches_ordered_pair_oracle(seed, n):
    pos = np.random.default_rng(seed).uniform(0, 10, (n, 2))
    ordered = [max(0.0, float(np.linalg.norm(pos[a] - pos[b])) - 3.5)
               for a in range(n) for b in range(n) if a != b]
    np.testing.assert_allclose(connectivity_violation(pos, 3.5), np.mean(ordered), atol=1e-12)


def test_record_from_hand_built_trajectory():
    traj, goal = line_trajectory()
    rec = EpisodeRecord.from_trajectory(traj, goal, S, SPEC)
    assert rec.status is S and rec.steps == 3 and rec.success
    np.testing.assert_allclose(rec.start_centroid_dist, 1.0, rtol=1e-12)
    np.testing.assert_allclose(rec.violation_sum, VIOLATION_SUM, rtol=1e-12)
    np.testing.assert_allclose(rec.connectivity, CONNECTIVITY, rtol=1e-12)
    np.testing.assert_allclose(rec.efficiency(SPEC), EFFICIENCY, rtol=1e-12)
    # dt and v_max come from the spec.
    np.testing.assert_allclose(rec.efficiency(SPEC.replace(dt=1.0, v_max=0.5)), 2.0 / 3)
    assert EpisodeRecord.from_trajectory(traj, goal, 2, SPEC).status is C


def test_record_validation():
    traj, goal = line_trajectory()
    with pytest.raises(ValueError, match="RUNNING"):
        EpisodeRecord(R, 3, 1.0, 0.0)
    with pytest.raises(ValueError, match="steps"):
        EpisodeRecord(S, 0, 1.0, 0.0)
    with pytest.raises(ValueError, match="steps"):
        EpisodeRecord(S, 2.5, 1.0, 0.0)
    with pytest.raises(ValueError, match="violation_sum"):
        EpisodeRecord(S, 2, 1.0, -1.0)
    with pytest.raises(ValueError, match="start_centroid_dist"):
        EpisodeRecord(S, 2, math.nan, 0.0)
    with pytest.raises(ValueError):
        EpisodeRecord(7, 2, 1.0, 0.0)
    with pytest.raises(ValueError, match="T' >= 1"):
        EpisodeRecord.from_trajectory(traj[:1], goal, S, SPEC)
    with pytest.raises(ValueError, match="robots"):
        EpisodeRecord.from_trajectory(traj[:, :2], goal, S, SPEC)
    with pytest.raises(ValueError, match="goal"):
        EpisodeRecord.from_trajectory(traj, goal[:1], S, SPEC)


def test_summarize_uses_only_successes_for_connectivity_and_efficiency():
    traj, goal = line_trajectory()
    records = [
        EpisodeRecord.from_trajectory(traj, goal, S, SPEC),
        EpisodeRecord(S, 10, 2.1, 0.0),       # connectivity 0, efficiency 3 s / 5 s = 0.6
        EpisodeRecord(C, 2, 0.1, 50.0),       # would wreck both averages if counted
        EpisodeRecord(T, 256, 9.0, 0.0),
    ]
    out = summarize(records, SPEC)
    assert (out["n_total"], out["n_success"], out["n_collision"], out["n_timeout"]) == (4, 2, 1, 1)
    assert out["success_rate"] == 0.5
    assert out["collision_rate"] == 0.25 and out["timeout_rate"] == 0.25
    np.testing.assert_allclose(out["connectivity"], (CONNECTIVITY + 0.0) / 2, rtol=1e-12)
    np.testing.assert_allclose(out["efficiency"], (EFFICIENCY + 0.6) / 2, rtol=1e-12)


def test_summarize_without_successes_or_records():
    out = summarize([EpisodeRecord(C, 4, 3.0, 1.0), EpisodeRecord(T, 9, 3.0, 0.0)], SPEC)
    assert out["success_rate"] == 0.0 and out["n_success"] == 0
    assert math.isnan(out["connectivity"]) and math.isnan(out["efficiency"])
    empty = summarize(iter([]), SPEC)
    assert empty["n_total"] == 0
    assert all(math.isnan(empty[k]) for k in ("success_rate", "collision_rate", "timeout_rate",
                                               "connectivity", "efficiency"))
    with pytest.raises(TypeError):
        summarize([{"status": 1}], SPEC)


def test_vectorised_episode_scores():
    np.testing.assert_allclose(episode_connectivity([2.0, 0.0, 1.0], [4, 5, 0]),
                               [-0.5, 0.0, np.nan])
    np.testing.assert_allclose(episode_efficiency([1.4, 0.7], [4, 0], SPEC), [1.0, np.nan])


def test_efficiency_factors_hand_values():
    """An L-shaped centroid path: 0.3 + 0.3 m along x, then 0.4 m along y, in 3 steps."""
    offsets = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]])
    offsets -= offsets.mean(axis=0)  # the centroid is the path point itself
    path = np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.0], [0.6, 0.4]])
    traj = path[:, None, :] + offsets[None]
    goal = np.array([0.6, 0.4])
    speed, direct = efficiency_factors(traj, goal, SPEC)
    assert speed == pytest.approx(1.0 / (3 * 0.5 * 0.7))
    assert direct == pytest.approx(math.hypot(0.6, 0.4) / 1.0)
    assert speed * direct == pytest.approx(float(episode_efficiency(math.hypot(0.6, 0.4), 3,
                                                                    SPEC)))
    still = np.repeat(traj[:1], 3, axis=0)
    speed, direct = efficiency_factors(still, goal, SPEC)
    assert speed == 0.0 and math.isnan(direct)
    speed, direct = efficiency_factors(traj[:1], goal, SPEC)
    assert math.isnan(speed) and math.isnan(direct)
    with pytest.raises(ValueError, match="efficiency_factors"):
        efficiency_factors(traj[None], goal, SPEC)


def test_accumulator_equals_batch_computation():
    traj, goal = line_trajectory()
    acc = EpisodeAccumulator(SPEC, goal, traj[0], horizon=256)
    statuses = [acc.update(p) for p in traj[1:]]
    assert statuses == [R, R, S] and acc.done
    rec = acc.record()
    ref = EpisodeRecord.from_trajectory(traj, goal, S, SPEC)
    assert rec.status == ref.status and rec.steps == ref.steps
    np.testing.assert_allclose(rec.start_centroid_dist, ref.start_centroid_dist, rtol=1e-12)
    np.testing.assert_allclose(rec.violation_sum, ref.violation_sum, rtol=1e-12)
    m = acc.metrics()
    assert m["status"] == "SUCCESS" and m["steps"] == 3 and m["elapsed"] == 1.5
    np.testing.assert_allclose(m["connectivity"], CONNECTIVITY, rtol=1e-12)
    np.testing.assert_allclose(m["efficiency"], EFFICIENCY, rtol=1e-12)
    np.testing.assert_allclose(m["violation"], 0.5 / 3, rtol=1e-12)
    with pytest.raises(RuntimeError, match="already ended"):
        acc.update(traj[3])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 12))
def test_accumulator_matches_record_on_random_walks(seed, steps):
    rng = np.random.default_rng(seed)
    traj = np.cumsum(rng.uniform(-0.35, 0.35, (steps + 1, 3, 2)), axis=0) * 3
    goal = np.array([50.0, 50.0])                      # never reached
    collide_at = int(rng.integers(1, steps + 1)) if rng.random() < 0.5 else None
    acc = EpisodeAccumulator(SPEC, goal, traj[0], horizon=steps)
    for t in range(1, steps + 1):
        status = acc.update(traj[t], collided=(t == collide_at))
        if acc.done:
            break
    expected = C if collide_at is not None else T
    assert status == expected
    rec = EpisodeRecord.from_trajectory(traj[:acc.steps + 1], goal, expected, SPEC)
    assert acc.record().steps == rec.steps
    np.testing.assert_allclose(acc.record().violation_sum, rec.violation_sum,
                               rtol=1e-12, atol=1e-12)


def test_accumulator_running_and_errors():
    traj, goal = line_trajectory()
    acc = EpisodeAccumulator(SPEC, goal, traj[0])             # no horizon: never times out
    for _ in range(1000):
        acc.update(traj[0])
    assert acc.status is R and not acc.done and acc.steps == 1000
    with pytest.raises(RuntimeError, match="still running"):
        acc.record()
    assert acc.update(traj[0], collided=True) is C
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        EpisodeAccumulator(SPEC, goal, traj[0, :2])
    fresh = EpisodeAccumulator(SPEC, goal, traj[0])
    with pytest.raises(ValueError, match="NaN"):
        fresh.update(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="goal"):
        EpisodeAccumulator(SPEC, [np.inf, 0.0], traj[0])
    assert math.isnan(fresh.metrics()["connectivity"]) and fresh.metrics()["steps"] == 0


def test_is_trapped_tells_circling_far_from_the_goal_from_slow_progress() -> None:
    from mrnav_ros.core.metrics import TRAP_WINDOW, is_trapped

    goal = np.array([9.0, 5.0])
    offsets = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    t = np.arange(2 * TRAP_WINDOW + 1)
    # circling with a 1 m radius round (4, 5): net motion < 2 m, 5 m from the goal
    circle = np.stack([4.0 + np.cos(0.3 * t), 5.0 + np.sin(0.3 * t)], axis=1)
    assert is_trapped(circle[:, None, :] + offsets, goal)
    # creeping 0.03 m per step towards the goal: 3 m of net motion in the window
    creep = np.stack([1.0 + 0.03 * t, np.full(t.shape, 5.0)], axis=1)
    assert not is_trapped(creep[:, None, :] + offsets, goal)
    # circling round (8.5, 5) with a 1 m radius stays within 1.5 m of the goal: not a trap
    near = circle + [4.5, 0.0]
    assert not is_trapped(near[:, None, :] + offsets, goal)
    with pytest.raises(ValueError, match="is_trapped"):
        is_trapped(np.zeros((5, 2)), goal)
