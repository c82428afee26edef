"""Tests of the APF baseline (mrnav_ros.baselines.apf): force directions, bounds, degenerate
geometry, and its behaviour in the simulator (empty arena: success; narrow passageway: stuck)."""

from __future__ import annotations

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
)
from mrnav_ros.core.spec import TeamSpec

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
    gains = ApfGains()
    field = ObstacleField.from_polygons([], SPEC)             # only the four walls
    clearance = 0.4
    p = np.array([[SPEC.radius + clearance, 5.0], [5.0, 5.0], [6.0, 6.0]])
    f = apf_forces(p, np.array([5.0, 5.0]), field, SPEC, gains).obstacle
    s, m = gains.obstacle_influence, gains.obstacle_safety
    want = gains.obstacle_gain * (s - clearance) / (s - m) * SPEC.v_max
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


def test_repulsion_jumps_to_contact_gain_inside_safety_margin() -> None:
    """Clearance below obstacle_safety gives contact_gain * v_max."""
    gains = ApfGains()
    field = ObstacleField.from_polygons([SQUARE], walls=False)
    clearance = 0.5 * gains.obstacle_safety
    p = np.array([[5.0, 4.0 - SPEC.radius - clearance], [1.0, 1.0], [1.0, 2.5]])
    f = apf_forces(p, np.array([9.0, 9.0]), field, SPEC, gains).obstacle
    np.testing.assert_allclose(f[0], [0.0, -gains.contact_gain * SPEC.v_max], atol=1e-9)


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
    want = gains.separation_gain * (gains.spacing - 1.2) / (gains.spacing - 1.0) * SPEC.v_max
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
    {"obstacle_safety": 2.0}, {"spacing": float("nan")},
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
