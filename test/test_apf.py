"""Tests of the APF baseline (mrnav_ros.baselines.apf): force directions, bounds, degenerate
geometry, and its behaviour in the simulator (empty arena: success; narrow passageway: stuck)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from mrnav_ros.baselines.apf import (
    ApfGains,
    ObstacleField,
    apf_actions,
    apf_forces,
    apf_velocity,
    nearest_obstacle_points,
    noise_directions,
)
from mrnav_ros.core import collision, geometry
from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import prepare_scenes, run_episodes
from mrnav_ros.evaluation.controllers import ApfController, TeamState

SPEC = TeamSpec()
EMPTY = ObstacleField.from_polygons([], walls=False)
SQUARE = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two 2-D vectors [rad]."""
    return abs(math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1]))


# --- attraction ---------------------------------------------------------------------------

def test_attraction_points_from_centroid_to_goal_in_formation_mode() -> None:
    """Every robot is pulled by goal - centroid, at v_max beyond the slow radius."""
    p = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 3.0]])
    goal = np.array([8.0, 5.0])
    f = apf_forces(p, goal, EMPTY, SPEC).attraction
    want = goal - p.mean(axis=0)
    for i in range(3):
        assert _angle(f[i], want) < 1e-9
        assert np.linalg.norm(f[i]) == pytest.approx(SPEC.v_max)


def test_attraction_points_at_goal_in_goal_mode() -> None:
    """In goal mode each robot is pulled towards the goal point itself."""
    p = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 3.0]])
    goal = np.array([8.0, 5.0])
    f = apf_forces(p, goal, EMPTY, SPEC, ApfGains(attraction="goal")).attraction
    for i in range(3):
        assert _angle(f[i], goal - p[i]) < 1e-9


def test_attraction_is_proportional_inside_slow_radius_and_zero_at_target() -> None:
    """Inside goal_slow_radius the magnitude is goal_gain*v_max*dist/radius."""
    gains = ApfGains(goal_slow_radius=0.5)
    goal = np.array([5.0, 5.0])
    p = np.array([[4.8, 5.0], [5.4, 5.0], [5.0, 5.3]])        # centroid (5.0667, 5.1)
    f = apf_forces(p, goal, EMPTY, SPEC, gains).attraction
    dist = np.linalg.norm(goal - p.mean(axis=0))
    assert np.linalg.norm(f[0]) == pytest.approx(SPEC.v_max * dist / 0.5)
    p0 = p - p.mean(axis=0) + goal
    assert np.abs(apf_forces(p0, goal, EMPTY, SPEC, gains).attraction).max() < 1e-12


# --- obstacle repulsion -------------------------------------------------------------------

def test_repulsion_points_away_from_a_wall() -> None:
    """A robot near the left arena wall is pushed in +x, with Balch's linear magnitude."""
    gains = ApfGains(obstacle_influence=1.0)
    field = ObstacleField.from_polygons([], SPEC)             # only the four walls
    clearance = 0.4
    p = np.array([[SPEC.radius + clearance, 5.0], [5.0, 5.0], [6.0, 6.0]])
    f = apf_forces(p, np.array([5.0, 5.0]), field, SPEC, gains).obstacle
    want = gains.obstacle_gain * (1.0 - clearance) / 1.0 * SPEC.v_max
    np.testing.assert_allclose(f[0], [want, 0.0], atol=1e-12)
    np.testing.assert_allclose(f[1:], 0.0, atol=1e-12)        # outside the influence distance


def test_repulsion_from_polygon_edge_and_corner_point_away_from_nearest_point() -> None:
    """Below the square's bottom edge: push in -y; off its corner: push along the diagonal."""
    field = ObstacleField.from_polygons([SQUARE], walls=False)
    p = np.array([[5.0, 3.2], [3.5, 3.5], [1.0, 1.0]])
    f = apf_forces(p, np.array([9.0, 9.0]), field, SPEC).obstacle
    assert _angle(f[0], np.array([0.0, -1.0])) < 1e-9
    assert _angle(f[1], np.array([-1.0, -1.0])) < 1e-9
    np.testing.assert_allclose(f[2], 0.0)


def test_repulsion_magnitude_is_linear_in_clearance() -> None:
    """Zero at the influence distance, obstacle_gain*v_max at contact, linear between."""
    gains = ApfGains(obstacle_influence=0.8, obstacle_gain=2.5)
    field = ObstacleField.from_polygons([SQUARE], walls=False)
    for clearance in (0.0, 0.2, 0.5, 0.8, 1.0):
        p = np.array([[5.0, 4.0 - SPEC.radius - clearance], [1.0, 1.0], [1.0, 2.6]])
        f = apf_forces(p, np.array([9.0, 9.0]), field, SPEC, gains).obstacle[0]
        want = 2.5 * SPEC.v_max * max(0.0, 0.8 - clearance) / 0.8
        np.testing.assert_allclose(f, [0.0, -want], atol=1e-12)


def test_one_repulsion_per_obstacle_not_per_edge() -> None:
    """At a convex corner the two incident edges share a nearest point: count it once."""
    field = ObstacleField.from_polygons([SQUARE], walls=False)
    one = ObstacleField.from_polygons([SQUARE[:2]], walls=False)   # the bottom edge only
    p = np.array([[3.6, 3.6], [1.0, 1.0], [1.0, 2.5]])
    np.testing.assert_allclose(apf_forces(p, p[0], field, SPEC).obstacle[0],
                               apf_forces(p, p[0], one, SPEC).obstacle[0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-2.0, 12.0), st.floats(-2.0, 12.0))
def test_nearest_points_match_scalar_reference(x: float, y: float) -> None:
    """nearest_obstacle_points agrees with shapely's boundary distance (hypothesis)."""
    gear = np.array([[2.0, 2.0], [3.0, 2.5], [4.0, 2.0], [3.5, 3.0], [4.0, 4.0], [2.5, 3.5]])
    field = ObstacleField.from_polygons([SQUARE, gear], SPEC)
    q, d = nearest_obstacle_points(np.array([x, y]), field)
    p = np.array([x, y])
    for g in range(field.n_obstacles):
        segs = field.segments[field.group == g]
        boundary = shapely.MultiLineString([[s[:2], s[2:]] for s in segs])
        ref = boundary.distance(shapely.Point(x, y))
        assert d[g] == pytest.approx(ref, abs=1e-9)
        assert np.linalg.norm(q[g] - p) == pytest.approx(ref, abs=1e-9)
        assert boundary.distance(shapely.Point(q[g])) < 1e-9


def test_from_segments_keeps_polygons_and_splits_walls() -> None:
    """Packed ObstacleSet-style segments: polygon ids kept, each wall its own obstacle."""
    poly = ObstacleField.from_polygons([SQUARE], SPEC)
    seg_poly = np.array([0, 0, 0, 0, -1, -1, -1, -1])
    field = ObstacleField.from_segments(poly.segments, seg_poly)
    assert field.n_obstacles == 5
    np.testing.assert_array_equal(field.group, poly.group)
    np.testing.assert_allclose(field.centers, poly.centers)


# --- spacing ------------------------------------------------------------------------------

def test_spacing_pushes_close_robots_apart() -> None:
    """Two robots closer than the desired spacing repel along their line, equal and opposite."""
    spec = SPEC.replace(n_robots=2)
    gains = ApfGains()
    p = np.array([[4.0, 5.0], [5.2, 5.0]])
    f = apf_forces(p, p.mean(axis=0), EMPTY, spec, gains).spacing
    want = gains.separation_gain * (gains.spacing - 1.2) / (gains.spacing - 2 * SPEC.radius) \
        * SPEC.v_max
    np.testing.assert_allclose(f, [[-want, 0.0], [want, 0.0]], atol=1e-12)


def test_spacing_pulls_far_robots_together() -> None:
    """Two robots beyond the spacing attract; at d the magnitude is cohesion_gain*v_max."""
    spec = SPEC.replace(n_robots=2)
    gains = ApfGains()
    p = np.array([[3.0, 5.0], [3.0, 5.0 + SPEC.comm_range]])
    f = apf_forces(p, p.mean(axis=0), EMPTY, spec, gains).spacing
    want = gains.cohesion_gain * SPEC.v_max
    np.testing.assert_allclose(f, [[0.0, want], [0.0, -want]], atol=1e-12)


def test_spacing_is_zero_at_desired_spacing_and_sums_to_zero() -> None:
    """Pairwise forces are antisymmetric (no net team force); zero at the spacing."""
    gains = ApfGains()
    s = gains.spacing
    tri = np.array([[0.0, 0.0], [s, 0.0], [s / 2, s * math.sqrt(3) / 2]]) + 3.0
    f = apf_forces(tri, tri.mean(axis=0), EMPTY, SPEC, gains).spacing
    np.testing.assert_allclose(f, 0.0, atol=1e-12)
    rng = np.random.default_rng(1)
    p = rng.uniform(2, 8, size=(20, 3, 2))
    f = apf_forces(p, p.mean(axis=-2), EMPTY, SPEC, gains).spacing
    np.testing.assert_allclose(f.sum(axis=-2), 0.0, atol=1e-12)


# --- bounds, frames, degenerate inputs ----------------------------------------------------

@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 11.0), st.floats(-1.0, 11.0)), min_size=3,
                max_size=3),
       st.tuples(st.floats(0.0, 10.0), st.floats(0.0, 10.0)))
def test_velocity_never_exceeds_v_max_and_is_finite(pts: list, goal: tuple) -> None:
    """For any positions (also on/inside obstacles) the command is finite and <= v_max."""
    field = ObstacleField.from_polygons([SQUARE], SPEC)
    v = apf_velocity(np.array(pts), np.array(goal), field, SPEC)
    assert np.isfinite(v).all()
    assert (np.linalg.norm(v, axis=-1) <= SPEC.v_max * (1 + 1e-12)).all()


def test_robot_exactly_on_obstacle_corner_is_pushed_out_without_nan() -> None:
    """A centre exactly on a vertex: no NaN, pushed away from the obstacle's centre."""
    field = ObstacleField.from_polygons([SQUARE], walls=False)
    p = np.array([[4.0, 4.0], [1.0, 1.0], [1.0, 2.6]])
    f = apf_forces(p, np.array([9.0, 9.0]), field, SPEC)
    assert np.isfinite(f.total).all()
    assert _angle(f.obstacle[0], np.array([-1.0, -1.0])) < 1e-9


def test_coincident_robots_are_separated_without_nan() -> None:
    """All robots at one point: finite commands that separate them along the index axis."""
    p = np.full((3, 2), 5.0)
    f = apf_forces(p, np.array([5.0, 5.0]), EMPTY, SPEC)
    assert np.isfinite(f.total).all()
    assert f.spacing[0, 0] < 0 < f.spacing[2, 0]
    v = apf_velocity(p, np.array([5.0, 5.0]), EMPTY, SPEC)
    assert np.isfinite(v).all() and np.linalg.norm(v[0]) > 0


def test_actions_are_velocity_in_body_frame() -> None:
    """apf_actions = R(-heading) @ apf_velocity for each robot."""
    field = ObstacleField.from_polygons([SQUARE], SPEC)
    p = np.array([[2.0, 2.0], [3.0, 2.2], [2.4, 3.1]])
    headings = np.array([0.3, -2.0, 3.0])
    goal = np.array([8.0, 8.0])
    v = apf_velocity(p, goal, field, SPEC)
    a = apf_actions(p, headings, goal, field, SPEC)
    for i, h in enumerate(headings):
        rot = np.array([[math.cos(h), math.sin(h)], [-math.sin(h), math.cos(h)]])
        np.testing.assert_allclose(a[i], rot @ v[i], atol=1e-12)


def test_batched_equals_unbatched() -> None:
    """Leading batch dimensions give the same result as one call per team."""
    field = ObstacleField.from_polygons([SQUARE], SPEC)
    rng = np.random.default_rng(0)
    p = rng.uniform(1, 9, size=(4, 3, 2))
    g = rng.uniform(1, 9, size=(4, 2))
    batched = apf_velocity(p, g, field, SPEC)
    for b in range(4):
        np.testing.assert_allclose(batched[b], apf_velocity(p[b], g[b], field, SPEC))


@pytest.mark.parametrize("kwargs", [
    {"attraction": "leader"}, {"goal_gain": -1.0}, {"goal_slow_radius": 0.0},
    {"obstacle_influence": 0.0}, {"spacing": float("nan")}, {"bubble_fraction": 1.0},
    {"noise_persistence": 0}, {"noise_gain": True},
])
def test_bad_gains_are_rejected(kwargs: dict) -> None:
    """Invalid gain values raise ValueError naming the field."""
    with pytest.raises(ValueError, match="ApfGains"):
        ApfGains(**kwargs)


def test_spacing_outside_contact_and_comm_range_is_rejected() -> None:
    """spacing must lie in (2R, d) for the team."""
    with pytest.raises(ValueError, match="spacing"):
        apf_forces(np.zeros((3, 2)), np.zeros(2), EMPTY, SPEC, ApfGains(spacing=0.9))


def test_bad_inputs_are_rejected() -> None:
    """Wrong shapes and non-finite positions raise ValueError."""
    with pytest.raises(ValueError, match="positions"):
        apf_forces(np.zeros(2), np.zeros(2), EMPTY, SPEC)
    with pytest.raises(ValueError, match="finite"):
        apf_forces(np.full((3, 2), np.nan), np.zeros(2), EMPTY, SPEC)
    with pytest.raises(ValueError, match="polygon 0"):
        ObstacleField.from_polygons([np.zeros((3, 3))])


def test_slot_attraction_points_at_goal_plus_formation_offset() -> None:
    """In slot mode robot i is pulled towards goal + offset_i (its formation slot)."""
    p = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 3.0]])
    offsets = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    goal = np.array([8.0, 5.0])
    f = apf_forces(p, goal, EMPTY, SPEC, ApfGains(attraction="slot"), formation=offsets)
    for i in range(3):
        assert _angle(f.attraction[i], goal + offsets[i] - p[i]) < 1e-9
    # Without a formation, slot mode falls back to the rigid formation pull.
    g = apf_forces(p, goal, EMPTY, SPEC, ApfGains(attraction="slot")).attraction
    np.testing.assert_allclose(g, apf_forces(p, goal, EMPTY, SPEC).attraction)


def test_maintain_formation_pulls_towards_slot_around_centroid() -> None:
    """formation_gain adds a pull to centroid + offset_i (saturating beyond its radius)."""
    p = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 3.0]])
    offsets = np.array([[-2.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    goal = p.mean(axis=0)                                      # no move-to-goal pull
    gains = ApfGains(formation_gain=0.8, formation_slow_radius=0.5)
    f = apf_forces(p, goal, EMPTY, SPEC, gains, formation=offsets).attraction
    for i in range(3):
        to_slot = goal + offsets[i] - p[i]
        assert _angle(f[i], to_slot) < 1e-9
        want = 0.8 * SPEC.v_max * min(1.0, np.linalg.norm(to_slot) / 0.5)
        assert np.linalg.norm(f[i]) == pytest.approx(want)


def test_noise_schema_adds_scaled_directions_reproducibly() -> None:
    """noise adds noise_gain*v_max*direction; noise_directions is seeded and unit length."""
    d1 = noise_directions(np.random.default_rng(7), (4, 3))
    d2 = noise_directions(np.random.default_rng(7), (4, 3))
    np.testing.assert_array_equal(d1, d2)
    np.testing.assert_allclose(np.linalg.norm(d1, axis=-1), 1.0)
    p = np.array([[1.0, 1.0], [3.0, 1.0], [2.0, 3.0]])
    goal = np.array([8.0, 5.0])
    quiet = apf_forces(p, goal, EMPTY, SPEC).attraction
    loud = apf_forces(p, goal, EMPTY, SPEC, ApfGains(noise_gain=1.5), noise=d1[0]).attraction
    np.testing.assert_allclose(loud - quiet, 1.5 * SPEC.v_max * d1[0], atol=1e-12)
    with pytest.raises(ValueError, match="noise"):
        apf_forces(p, goal, EMPTY, SPEC, ApfGains(noise_gain=1.0), noise=d1[0, :2])


def test_stacked_fields_equal_per_scene_fields() -> None:
    """A batch of different obstacle sets (padded) gives the per-scene answers."""
    gear = np.array([[2.0, 2.0], [3.0, 2.5], [4.0, 2.0], [3.5, 3.0], [4.0, 4.0], [2.5, 3.5]])
    fields = [ObstacleField.from_polygons([SQUARE, gear], SPEC),
              ObstacleField.from_polygons([], SPEC),
              ObstacleField.from_polygons([gear], walls=False)]
    stacked = ObstacleField.stack(fields)
    assert stacked.batch_shape == (3,)
    rng = np.random.default_rng(3)
    p = rng.uniform(0.5, 9.5, size=(3, 3, 2))
    g = rng.uniform(1, 9, size=(3, 2))
    got = apf_velocity(p, g, stacked, SPEC)
    for b, field in enumerate(fields):
        np.testing.assert_allclose(got[b], apf_velocity(p[b], g[b], field, SPEC), atol=1e-12)
    with pytest.raises(ValueError, match="batch shape"):
        apf_forces(p[:2], g[:2], stacked, SPEC)


# --- the step limit -----------------------------------------------------------------------

GEAR = np.array([[2.0, 2.0], [3.0, 2.5], [4.0, 2.0], [3.5, 3.0], [4.0, 4.0], [2.5, 3.5]])


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 3.0))
def test_step_limit_never_lets_a_step_touch_anything(seed: int, noise_gain: float) -> None:
    """Oracle core.geometry: from any contact-free state the commanded step is contact-free."""
    rng = np.random.default_rng(seed)
    polys = [SQUARE, GEAR]
    obstacles = geometry.ObstacleSet.from_polygons(polys, SPEC)
    field = ObstacleField.from_polygons(polys, SPEC)
    while True:   # a random contact-free team, biased to be close to things
        p = rng.uniform(0.4, 9.6, size=(1, 2)) + rng.normal(0.0, 0.7, size=(3, 2))
        if not (collision.circle_hits_obstacles(p, SPEC.radius, obstacles).any()
                or collision.robots_collide(p, SPEC.radius)):
            break
    gains = ApfGains(noise_gain=noise_gain, obstacle_gain=0.5)   # weak repulsion: pushy
    noise = noise_directions(rng, (3,))
    v = apf_velocity(p, rng.uniform(1, 9, 2), field, SPEC, gains, noise=noise)
    q = p + SPEC.dt * v
    assert not collision.swept_circle_hits_obstacles(p, q, SPEC.radius, obstacles).any()
    assert not collision.swept_robots_collide(p, q, SPEC.radius)


def test_step_limit_scales_without_turning_and_spares_moving_away() -> None:
    """Towards a wall the command shrinks along its own direction; away from it, it does not."""
    gains = ApfGains(obstacle_gain=0.0, separation_gain=0.0, cohesion_gain=0.0)
    field = ObstacleField.from_polygons([], SPEC)
    p = np.array([[0.6, 5.0], [5.0, 2.0], [5.0, 8.0]])       # robot 0: clearance 0.1 to x=0
    toward = np.array([0.0, 5.3])                             # pulls every robot left-ish
    v = apf_velocity(p, toward, field, SPEC, gains)
    raw = apf_forces(p, toward, field, SPEC, gains).total
    assert _angle(v[0], raw[0]) < 1e-9
    allowed = gains.bubble_fraction * (0.1 - gains.bubble_margin)
    assert -SPEC.dt * v[0, 0] == pytest.approx(allowed)
    away = apf_velocity(p, np.array([9.5, 5.0]), field, SPEC, gains)
    assert np.linalg.norm(away[0]) == pytest.approx(SPEC.v_max)
    off = apf_velocity(p, toward, field, SPEC, dataclasses.replace(gains, bubble_fraction=0))
    assert np.linalg.norm(off[0]) == pytest.approx(SPEC.v_max)


# --- in the simulator ---------------------------------------------------------------------

def _scene(name: str, obstacles: tuple, starts: np.ndarray, goal: np.ndarray) -> tuple:
    """(set, Scenario) with fixed headings for run_episodes."""
    return ("test", Scenario(name, obstacles, starts, goal, headings=np.array([0.4, -1.0, 2.5])))


def test_apf_reaches_the_goal_in_an_empty_arena() -> None:
    """No obstacles: the team's centroid reaches the goal, no collision, efficiency near 1."""
    starts = np.array([[1.5, 1.5], [3.1, 1.5], [2.3, 2.886]])
    scenes = [_scene("empty", (), starts, np.array([8.0, 7.5])),
              _scene("empty2", (), starts + [5.0, 0.0], np.array([2.0, 8.0]))]
    for e in run_episodes(ApfController(SPEC), scenes, SPEC, horizon=256):
        assert e.record.status == EpisodeStatus.SUCCESS, e.scene
        assert e.record.efficiency(SPEC) > 0.8
        assert e.record.connectivity == 0.0


def test_apf_gets_stuck_at_the_narrow_passageway_entrance() -> None:
    """The paper's claim (Sec. IV-C): the APF does not get the team through the passage.

    Two robots stay in front of the walls (left of the entrance x = 3.5) for the whole
    horizon and the centroid stalls at the entrance: the walls' repulsion neutralises the
    attraction. The third robot enters and is held by the cohesion to its teammates.
    """
    scenes = prepare_scenes(SPEC, [], ["narrow_passageway"], seed=0)
    (e,) = run_episodes(ApfController(SPEC), scenes, SPEC, horizon=256)
    assert e.record.status != EpisodeStatus.SUCCESS
    assert e.record.status == EpisodeStatus.TIMEOUT
    x = e.trajectory[..., 0]
    assert (np.sort(x.max(axis=0))[:2] < 3.5).all()
    centroid = e.trajectory.mean(axis=1)
    late = centroid[128:]
    assert late[:, 0].max() - late[:, 0].min() < 0.5
    assert 3.0 < late[:, 0].mean() < 4.5
    # At the stall the blocked robots' obstacle force points back against the attraction.
    field = ObstacleField.from_polygons(scenes[0][1].obstacles, SPEC)
    pushed_back = False
    for t in range(200, 256):
        f = apf_forces(e.trajectory[t], scenes[0][1].goal, field, SPEC)
        blocked = np.argsort(e.trajectory[t, :, 0])[:2]
        if (f.obstacle[blocked, 0] < -f.attraction[blocked, 0]).all():
            pushed_back = True
    assert pushed_back


def test_apf_controller_noise_is_reproducible_across_resets() -> None:
    """With the noise schema on, a reset restarts the seeded noise: identical actions."""
    scenes = prepare_scenes(SPEC, [], ["block"], seed=0)
    gains = ApfGains(noise_gain=1.0, noise_persistence=2)
    ctrl = ApfController(SPEC, gains, seed=11)
    sc = scenes[0][1]
    obs = np.zeros((3, SPEC.obs_dim), np.float32)
    state = TeamState(sc.starts, sc.headings, sc.goal)
    runs = []
    for _ in range(2):
        ctrl.reset(sc)
        runs.append([ctrl.act(obs, state) for _ in range(5)])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))
    assert not np.allclose(runs[0][0], runs[0][2])            # a new direction every 2 steps
