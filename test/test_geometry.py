"""Tests for mrnav_ros.core.geometry against analytic answers, loop references and shapely."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, MultiLineString, Point, Polygon

from mrnav_ros.core.collision import (
    circle_hits_obstacles,
    point_segment_distance,
    robots_collide,
    segment_segment_distance,
    swept_circle_hits_obstacles,
    swept_robots_collide,
)
from mrnav_ros.core.geometry import (
    GeometryError,
    ObstacleSet,
    arena_wall_segments,
    point_in_polygon,
    polygon_signed_area,
    segments_intersect,
    validate_polygon,
)
from mrnav_ros.core.lidar import cast_rays, lidar_scan, sector_ranges
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()
NO_WALLS = SPEC.replace(arena_walls=False)
FAST = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

U_SHAPE = [(0, 0), (3, 0), (3, 3), (2, 3), (2, 1), (1, 1), (1, 3), (0, 3)]


# ------------------------------------------------------------------------------------------
# Scene generators
# ------------------------------------------------------------------------------------------


def star_polygon(rng, centre, k, r_lo=0.3, r_hi=1.5):
    """A random star-shaped (often concave) simple polygon: k vertices sorted by angle."""
    base = np.arange(k) * 2 * np.pi / k + rng.uniform(-0.45, 0.45, k) * 2 * np.pi / k
    rad = rng.uniform(r_lo, r_hi, k)
    return np.c_[centre[0] + rad * np.cos(base), centre[1] + rad * np.sin(base)]


@st.composite
def scenes(draw, max_polys=3):
    """Random polygons inside the arena (walls on) and a random origin."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n_polys = draw(st.integers(1, max_polys))
    polys = [star_polygon(rng, rng.uniform(2, 8, 2), int(rng.integers(3, 9)))
             for _ in range(n_polys)]
    origin = rng.uniform(0.5, 9.5, 2)
    return polys, origin, rng


def shapely_obstacles(obstacles):
    """All obstacle segments (edges and walls) as one shapely MultiLineString."""
    return MultiLineString([[(s[0], s[1]), (s[2], s[3])] for s in obstacles.segments])


def loop_cast_ray(origin, angle, segments, circles=()):
    """Slow reference: one ray against each segment (2x2 solve) and each circle (quadratic)."""
    d = np.array([math.cos(angle), math.sin(angle)])
    best = math.inf
    for x1, y1, x2, y2 in segments:
        e = np.array([x2 - x1, y2 - y1])
        m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
        if abs(np.linalg.det(m)) < 1e-14:
            continue
        t, s = np.linalg.solve(m, np.array([x1, y1]) - origin)
        if t >= 0 and 0 <= s <= 1:
            best = min(best, t)
    for cx, cy, r in circles:
        f = origin - np.array([cx, cy])
        b = f @ d
        c = f @ f - r * r
        if c <= 0:
            return 0.0
        disc = b * b - c
        if disc >= 0:
            t = -b - math.sqrt(disc)
            if t >= 0:
                best = min(best, t)
    return best


# ------------------------------------------------------------------------------------------
# Polygons
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("vertices", "message"), [
    ([(0, 0), (1, 0)], "at least 3"),
    ([(0, 0), (1, 0), (0, 0)], "at least 3"),
    ([(0, 0), (1, 0), (math.nan, 1)], "not finite"),
    ([(0, 0), (1, 0), (math.inf, 1)], "not finite"),
    ([(0, 0), (1, 1), (2, 2)], "zero area"),
    ([(0, 0), (1, 0), (2, 0), (3, 0)], "zero area"),
    ([(0, 0), (1, 0), (1, 0), (0, 1)], "coincide"),
    ([(0, 0), (2, 2), (2, 0), (0, 2)], "not simple"),  # bow-tie
    ([(0, 0), (2, 0), (1, 0), (1, 1)], "fold back"),  # spike back along an edge
    ([(0, 0), (4, 0), (4, 4), (2, 0), (0, 4)], "not simple"),  # vertex touches an edge
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], "shape"),
    ([1, 2, 3], "shape"),
    ([(0, 0), (1, "a"), (0, 1)], "numeric"),
    ("abc", "string"),
])
def test_validate_polygon_rejects(vertices, message):
    with pytest.raises(GeometryError, match=message) as info:
        validate_polygon(vertices, where="scene.yaml: obstacles[2]")
    assert "scene.yaml: obstacles[2]" in str(info.value)


def test_validate_polygon_accepts_concave_u_and_returns_ccw():
    cw = U_SHAPE[::-1]
    out = validate_polygon(cw)
    assert out.dtype == np.float64 and out.shape == (8, 2)
    assert polygon_signed_area(out) == pytest.approx(7.0)
    assert polygon_signed_area(np.array(cw, float)) == pytest.approx(-7.0)
    # Same ring, opposite orientation: the output is the input reversed.
    np.testing.assert_array_equal(out, np.array(U_SHAPE, float)[::-1][::-1])
    ccw = validate_polygon(U_SHAPE)
    np.testing.assert_array_equal(ccw, np.array(U_SHAPE, float))


def test_validate_polygon_accepts_closed_ring_and_collinear_vertex():
    closed = validate_polygon([(0, 0), (1, 0), (1, 1), (0, 1), (0, 0)])
    assert closed.shape == (4, 2)
    straight = validate_polygon([(0, 0), (1, 0), (2, 0), (2, 2)])  # collinear, going forward
    assert straight.shape == (4, 2)


@FAST
@given(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=3, max_size=7))
def test_validate_polygon_agrees_with_shapely(vertices):
    """On an integer grid (exact arithmetic): accepted <=> shapely says valid with area."""
    v = np.array(vertices, float)
    nxt = np.roll(v, -1, axis=0)
    distinct = not np.any(np.all(v == nxt, axis=1))
    shp = Polygon(vertices)
    shapely_ok = shp.is_valid and shp.area > 0
    try:
        out = validate_polygon(vertices)
    except GeometryError:
        assert not (shapely_ok and distinct), vertices
    else:
        assert shapely_ok, vertices
        assert polygon_signed_area(out) > 0
        assert Polygon(out).equals(shp)


@FAST
@given(scenes(max_polys=1), st.lists(st.tuples(st.floats(0, 10), st.floats(0, 10)),
                                     min_size=1, max_size=30))
def test_point_in_polygon_agrees_with_shapely(scene, points):
    polys, _, _ = scene
    poly = validate_polygon(polys[0])
    pts = np.array(points)
    inside = point_in_polygon(pts, poly)
    shp = Polygon(poly)
    for p, got in zip(pts, inside):
        if shp.exterior.distance(Point(p)) > 1e-9:
            assert got == shp.contains(Point(p))


def test_point_in_polygon_concave_notch_and_batch_shape():
    poly = validate_polygon(U_SHAPE)
    pts = np.array([[[0.5, 2.0], [1.5, 2.0]], [[1.5, 0.5], [2.5, 2.5]]])
    np.testing.assert_array_equal(point_in_polygon(pts, poly), [[True, False], [True, True]])


def test_segments_intersect_cases():
    a = np.array([[0, 0], [0, 0], [0, 0], [0, 0]], float)
    b = np.array([[2, 2], [1, 0], [1, 0], [1, 1]], float)
    c = np.array([[0, 2], [1, 0], [2, 0], [2, 2]], float)
    d = np.array([[2, 0], [1, 1], [3, 0], [3, 3]], float)
    # crossing, touching at an end, disjoint collinear, collinear overlapping
    np.testing.assert_array_equal(segments_intersect(a, b, c, d), [True, True, False, False])
    assert segments_intersect([0, 0], [2, 0], [1, 0], [3, 0])


# ------------------------------------------------------------------------------------------
# Obstacle sets
# ------------------------------------------------------------------------------------------


def test_obstacle_set_packs_polygons_then_walls():
    square = [(3, 3), (3, 4), (4, 4), (4, 3)]  # clockwise: gets reoriented
    obs = ObstacleSet.from_polygons([square, U_SHAPE], SPEC)
    assert obs.segments.shape == (4 + 8 + 4, 4)
    np.testing.assert_array_equal(obs.seg_poly, [0] * 4 + [1] * 8 + [-1] * 4)
    assert obs.seg_poly.dtype == np.int32
    np.testing.assert_array_equal(obs.segments[-4:], arena_wall_segments(10.0))
    for i, poly in enumerate(obs.polygons):
        assert polygon_signed_area(poly) > 0
        edges = obs.segments[obs.seg_poly == i]
        np.testing.assert_array_equal(edges[:, :2], poly)
        np.testing.assert_array_equal(edges[:, 2:], np.roll(poly, -1, axis=0))
        cx, cy, r = obs.bounds[i]
        assert np.all(np.hypot(poly[:, 0] - cx, poly[:, 1] - cy) <= r + 1e-12)
    no_walls = ObstacleSet.from_polygons([square], NO_WALLS)
    assert len(no_walls.segments) == 4 and no_walls.arena_size is None
    empty = ObstacleSet.from_polygons([], NO_WALLS)
    assert empty.segments.shape == (0, 4) and empty.bounds.shape == (0, 3)


def test_obstacle_set_error_names_the_polygon():
    with pytest.raises(GeometryError, match=r"scene\[1\]"):
        ObstacleSet.from_polygons([U_SHAPE, [(0, 0), (1, 1), (2, 2)]], SPEC, where="scene")


# ------------------------------------------------------------------------------------------
# Ray casting
# ------------------------------------------------------------------------------------------


def test_cast_rays_walls_analytic():
    walls = arena_wall_segments(10.0)
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4])
    got = cast_rays([4.0, 5.0], angles, walls)
    np.testing.assert_allclose(got, [6.0, 5.0, 4.0, 5.0, 5.0 * math.sqrt(2)], rtol=1e-12)
    capped = cast_rays([4.0, 5.0], angles, walls, max_range=5.5)
    np.testing.assert_array_equal(np.isinf(capped), [True, False, False, False, True])


def test_cast_rays_circle_analytic():
    circle = [[3.0, 0.0, 1.0]]
    tangent = math.asin(1 / 3)
    angles = np.array([0.0, tangent - 1e-9, tangent + 1e-6, math.pi])
    got = cast_rays([0.0, 0.0], angles, None, circle)
    assert got[0] == pytest.approx(2.0, abs=1e-12)
    assert got[1] == pytest.approx(math.sqrt(8), abs=1e-3)
    assert np.isinf(got[2]) and np.isinf(got[3])
    # Origin inside or on the circle reads 0 in every direction.
    np.testing.assert_array_equal(cast_rays([3.2, 0.1], angles, None, circle), 0.0)
    np.testing.assert_array_equal(cast_rays([2.0, 0.0], angles, None, circle), 0.0)


def test_cast_rays_collinear_segment_and_batch_shapes():
    seg = [[2.0, 0.0, 5.0, 0.0]]
    assert cast_rays([0.0, 0.0], [0.0], seg)[0] == pytest.approx(2.0)
    assert np.isinf(cast_rays([0.0, 0.0], [math.pi], seg)[0])
    assert cast_rays([3.0, 0.0], [0.0], seg)[0] == 0.0  # starts on it
    origins = np.zeros((4, 3, 2)) + 5.0
    angles = np.zeros((4, 3, 7))
    assert cast_rays(origins, angles, arena_wall_segments(10.0)).shape == (4, 3, 7)
    assert cast_rays([5.0, 5.0], np.zeros((2, 7)), arena_wall_segments(10.0)).shape == (2, 7)
    with pytest.raises(GeometryError):
        cast_rays(np.zeros((4, 2)), np.zeros((3, 7)), arena_wall_segments(10.0))


@FAST
@given(scenes())
def test_cast_rays_matches_loop_reference(scene):
    polys, origin, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    circles = np.c_[rng.uniform(0, 10, (2, 2)), rng.uniform(0.2, 0.8, 2)]
    angles = rng.uniform(-np.pi, np.pi, 24)
    got = cast_rays(origin, angles, obs.segments, circles)
    want = [loop_cast_ray(origin, a, obs.segments, circles) for a in angles]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


@FAST
@given(scenes())
def test_cast_rays_matches_shapely(scene):
    polys, origin, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    boundary = shapely_obstacles(obs)
    angles = rng.uniform(-np.pi, np.pi, 16)
    got = cast_rays(origin, angles, obs.segments)
    for a, g in zip(angles, got):
        ray = LineString([origin, origin + 100.0 * np.array([math.cos(a), math.sin(a)])])
        hit = ray.intersection(boundary)
        want = math.inf if hit.is_empty else Point(origin).distance(hit)
        assert g == pytest.approx(want, abs=1e-9)


# ------------------------------------------------------------------------------------------
# Sector ranges
# ------------------------------------------------------------------------------------------


def shapely_sector(origin, direction, hw, boundary, max_range):
    """Exact oracle: distance from the origin to the obstacle boundary clipped to the wedge."""
    far = 1000.0
    lo, hi = direction - hw, direction + hw
    wedge = Polygon([tuple(origin),
                     tuple(origin + far * np.array([math.cos(lo), math.sin(lo)])),
                     tuple(origin + far * np.array([math.cos(hi), math.sin(hi)]))])
    part = wedge.intersection(boundary)
    if part.is_empty:
        return max_range
    return min(max_range, Point(origin).distance(part))


@FAST
@given(scenes(), st.floats(0.01, 1.5))
def test_sector_ranges_matches_shapely_wedge(scene, hw):
    polys, origin, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    boundary = shapely_obstacles(obs)
    directions = rng.uniform(-np.pi, np.pi, 8)
    max_range = float(rng.choice([2.0, 5.0, math.inf]))
    got = sector_ranges(origin, directions, hw, obs.segments, max_range=max_range)
    for d, g in zip(directions, got):
        want = shapely_sector(origin, d, hw, boundary, max_range)
        assert g == pytest.approx(want, abs=1e-7), (d, hw)


def brute_force_sector(origin, direction, hw, segments, circles, max_range, n_sub=2001):
    """Minimum of exact ray casts over n_sub sub-rays spanning the closed sector."""
    sub = np.linspace(direction - hw, direction + hw, n_sub)
    return min(max_range, float(np.min(cast_rays(origin, sub, segments, circles))))


@pytest.mark.parametrize("seed", range(6))
def test_sector_ranges_matches_brute_force_with_circles(seed):
    rng = np.random.default_rng(seed)
    polys = [star_polygon(rng, rng.uniform(2, 8, 2), int(rng.integers(3, 8))) for _ in range(3)]
    obs = ObstacleSet.from_polygons(polys, SPEC)
    circles = np.c_[rng.uniform(1, 9, (4, 2)), rng.uniform(0.2, 0.7, 4)]
    origins = rng.uniform(0.5, 9.5, (5, 2))
    directions = rng.uniform(-np.pi, np.pi, (5, 6))
    hw = 0.2
    got = sector_ranges(origins, directions, hw, obs.segments, circles, max_range=4.0)
    assert got.shape == (5, 6)
    n_seen = 0
    for i in range(5):
        for k in range(6):
            want = brute_force_sector(origins[i], directions[i, k], hw, obs.segments, circles,
                                      4.0)
            # Every sub-ray lies in the sector: the exact minimum can only be smaller.
            assert got[i, k] <= want + 1e-12
            assert want - got[i, k] <= 1e-3
            n_seen += want < 4.0
    assert n_seen > 0


def test_sector_ranges_wall_normal_inside_sector_reads_perpendicular_distance():
    walls = arena_wall_segments(10.0)
    hw = math.radians(15)
    # Wall y=10 at perpendicular distance 5 from (5, 5); its normal (90 deg) is in the sector.
    got = sector_ranges([5.0, 5.0], [math.radians(80), math.radians(100)], hw, walls)
    np.testing.assert_allclose(got, [5.0, 5.0], rtol=1e-12)
    # Normal outside the sector: the nearest point is on the sector edge at 75 deg.
    got = sector_ranges([5.0, 5.0], [math.radians(60)], hw, walls)
    assert got[0] == pytest.approx(5.0 / math.sin(math.radians(75)), rel=1e-12)
    # Beyond max_range: no return reads max_range.
    assert sector_ranges([5.0, 5.0], [math.radians(80)], hw, walls, max_range=2.0)[0] == 2.0
    assert np.isinf(sector_ranges([5.0, 5.0], [0.0], hw, None)[0])


def test_thin_segment_between_beams_is_seen_by_the_sector_not_by_the_centre_ray():
    # A 2.6 cm obstacle edge 1.5 m away spanning bearings 5.5..6.5 deg: between the beams at
    # 0 and 12 deg, across the 6 deg boundary of their sectors (closed: both see it).
    b0, b1 = math.radians(5.5), math.radians(6.5)
    seg = [[1.5 * math.cos(b0), 1.5 * math.sin(b0), 1.5 * math.cos(b1), 1.5 * math.sin(b1)]]
    beams = np.array([0.0, math.radians(12), math.radians(24)])
    rays = cast_rays([0.0, 0.0], beams, seg)
    assert np.all(np.isinf(rays))
    sectors = sector_ranges([0.0, 0.0], beams, math.radians(6), seg, max_range=2.0)
    chord_mid = 1.5 * math.cos(math.radians(0.5))  # nearest point, at bearing 6 deg
    np.testing.assert_allclose(sectors, [chord_mid, chord_mid, 2.0], rtol=1e-12)


def test_sector_circle_cases():
    circle = np.array([[2.0, 0.0, 0.5]])
    hw = math.radians(10)
    # Centre bearing inside the sector: |c| - r.
    assert sector_ranges([0, 0], [0.1], hw, None, circle)[0] == pytest.approx(1.5)
    # Centre outside the sector, disc partly inside: the edge ray hits it.
    d = math.radians(20)
    edge_hit = cast_rays([0, 0], [d - hw], None, circle)[0]
    assert np.isfinite(edge_hit)
    assert sector_ranges([0, 0], [d], hw, None, circle)[0] == pytest.approx(edge_hit)
    # Disc entirely outside the sector, and behind the origin.
    assert sector_ranges([0, 0], [math.radians(60)], hw, None, circle, max_range=3.0)[0] == 3.0
    assert sector_ranges([0, 0], [math.pi], hw, None, circle, max_range=3.0)[0] == 3.0
    # Origin inside the disc.
    assert sector_ranges([2.1, 0.0], [math.pi / 2], hw, None, circle)[0] == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_sector_ranges_zero_width_is_a_ray_cast(seed):
    rng = np.random.default_rng(100 + seed)
    polys = [star_polygon(rng, rng.uniform(2, 8, 2), 6) for _ in range(3)]
    obs = ObstacleSet.from_polygons(polys, SPEC)
    circles = np.c_[rng.uniform(1, 9, (3, 2)), rng.uniform(0.2, 0.7, 3)]
    origins = rng.uniform(0.5, 9.5, (4, 2))
    dirs = rng.uniform(-np.pi, np.pi, (4, 20))
    rays = np.minimum(cast_rays(origins, dirs, obs.segments, circles), 3.0)
    exact_zero = sector_ranges(origins, dirs, 0.0, obs.segments, circles, max_range=3.0)
    np.testing.assert_array_equal(exact_zero, rays)
    # The general wedge code with a vanishing width converges to the same ray cast.
    tiny = sector_ranges(origins, dirs, 1e-10, obs.segments, circles, max_range=3.0)
    np.testing.assert_allclose(tiny, rays, atol=1e-6)


@FAST
@given(scenes(), st.floats(0.0, 0.6), st.floats(0.0, 0.6))
def test_sector_ranges_monotone_in_width(scene, hw_a, hw_b):
    polys, origin, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    dirs = rng.uniform(-np.pi, np.pi, 10)
    narrow, wide = sorted([hw_a, hw_b])
    r_narrow = sector_ranges(origin, dirs, narrow, obs.segments, max_range=3.0)
    r_wide = sector_ranges(origin, dirs, wide, obs.segments, max_range=3.0)
    assert np.all(r_wide <= r_narrow + 1e-12)


@pytest.mark.parametrize("hw", [-0.1, math.pi / 2, 2.0, math.nan])
def test_sector_ranges_rejects_bad_half_width(hw):
    with pytest.raises(GeometryError, match="half_width"):
        sector_ranges([0, 0], [0.0], hw, arena_wall_segments(10.0))


# ------------------------------------------------------------------------------------------
# Lidar scan
# ------------------------------------------------------------------------------------------


def test_lidar_sees_teammate_as_circle_not_itself():
    pos = np.array([[5.0, 5.0], [6.5, 5.0]])
    head = np.array([0.0, 0.0])
    obs = ObstacleSet.from_polygons([], SPEC)  # walls 5 m away: out of range
    scan = lidar_scan(pos, head, obs, SPEC)
    assert scan.shape == (2, SPEC.n_beams)
    assert scan[0, 0] == pytest.approx(1.0)  # |c| - R
    assert scan[1, 15] == pytest.approx(1.0)  # robot 1 sees robot 0 behind it (180 deg)
    # Beams whose sector does not reach the teammate read the full range (no self-return).
    far = np.ones(SPEC.n_beams, bool)
    far[[0, 1, 2, 28, 29]] = False
    assert np.all(scan[0, far] == SPEC.lidar_range)
    alone = lidar_scan(pos[:1], head[:1], obs, SPEC)
    np.testing.assert_array_equal(alone, SPEC.lidar_range)


def test_lidar_beams_are_in_the_body_frame():
    pos = np.array([[5.0, 5.0], [5.0, 6.5]])  # teammate at world bearing 90 deg
    head = np.array([math.pi / 2, 0.0])
    obs = ObstacleSet.from_polygons([], SPEC)
    scan = lidar_scan(pos, head, obs, SPEC)
    assert scan[0, 0] == pytest.approx(1.0)  # robot 0 faces the teammate
    # Heading 30 deg: the teammate is at body angle 60 deg = beam 5.
    scan = lidar_scan(pos, np.array([math.radians(30), 0.0]), obs, SPEC)
    assert int(np.argmin(scan[0])) == 5 and scan[0, 5] == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(3))
def test_lidar_scan_matches_sector_ranges_per_robot(seed):
    rng = np.random.default_rng(seed)
    polys = [star_polygon(rng, rng.uniform(2, 8, 2), 5) for _ in range(3)]
    obs = ObstacleSet.from_polygons(polys, SPEC)
    pos = rng.uniform(2, 8, (4, 3, 2))  # batch of 4 teams
    head = rng.uniform(-np.pi, np.pi, (4, 3))
    scan = lidar_scan(pos, head, obs, SPEC)
    assert scan.shape == (4, 3, SPEC.n_beams)
    for b in range(4):
        for i in range(3):
            mates = np.delete(pos[b], i, axis=0)
            circles = np.c_[mates, np.full(len(mates), SPEC.radius)]
            want = sector_ranges(pos[b, i], head[b, i] + SPEC.beam_angles(),
                                 SPEC.beam_half_width, obs.segments, circles, SPEC.lidar_range)
            np.testing.assert_allclose(scan[b, i], want, rtol=0, atol=1e-12)
    assert np.all((scan >= 0) & (scan <= SPEC.lidar_range))


# ------------------------------------------------------------------------------------------
# Distances and collisions
# ------------------------------------------------------------------------------------------


@FAST
@given(scenes())
def test_point_and_segment_distances_match_shapely(scene):
    polys, origin, rng = scene
    seg = ObstacleSet.from_polygons(polys, NO_WALLS).segments
    d = point_segment_distance(origin, seg)
    p1 = origin + rng.uniform(-2, 2, 2)
    dd = segment_segment_distance(origin, p1, seg)
    path = LineString([origin, p1])
    for s, got_p, got_s in zip(seg, d, dd):
        line = LineString([s[:2], s[2:]])
        assert got_p == pytest.approx(line.distance(Point(origin)), abs=1e-12)
        assert got_s == pytest.approx(line.distance(path), abs=1e-12)


@FAST
@given(scenes(), st.floats(0.05, 1.0))
def test_circle_hits_obstacles_matches_shapely(scene, radius):
    polys, _, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    shp = shapely.union_all([Polygon(p) for p in obs.polygons])
    walls = shapely_obstacles(ObstacleSet.from_polygons([], SPEC))
    centres = rng.uniform(0.0, 10.0, (20, 2))
    got = circle_hits_obstacles(centres, radius, obs)
    for c, g in zip(centres, got):
        dist = min(shp.distance(Point(c)), walls.distance(Point(c)))
        if abs(dist - radius) < 1e-9:
            continue
        assert g == (dist < radius)
        if abs(dist - radius) > 0.02 * radius:  # buffer() is a polygonal approximation
            assert g == (Point(c).buffer(radius).intersects(shp) or dist < radius)


def test_circle_collision_touching_is_not_a_collision():
    obs = ObstacleSet.from_polygons([[(3, 3), (4, 3), (4, 4), (3, 4)]], SPEC)
    centres = np.array([[2.5, 3.5], [2.5625, 3.5], [3.5, 3.5], [0.5, 5.0], [0.4375, 5.0],
                        [-3.0, 5.0], [5.0, 5.0]])
    np.testing.assert_array_equal(circle_hits_obstacles(centres, 0.5, obs),
                                  [False, True, True, False, True, True, False])
    no_walls = ObstacleSet.from_polygons([[(3, 3), (4, 3), (4, 4), (3, 4)]], NO_WALLS)
    assert not circle_hits_obstacles([-3.0, 5.0], 0.5, no_walls)
    # Deep inside a big polygon, far from every edge: still a collision.
    big = ObstacleSet.from_polygons([[(1, 1), (9, 1), (9, 9), (1, 9)]], SPEC)
    assert circle_hits_obstacles([5.0, 5.0], 0.5, big)
    assert circle_hits_obstacles(np.full((2, 3, 2), 5.0), 0.5, big).shape == (2, 3)


def test_swept_collision_catches_thin_wall_that_endpoint_checks_miss():
    wall = [(4.995, 3.0), (5.005, 3.0), (5.005, 7.0), (4.995, 7.0)]  # 1 cm thick
    obs = ObstacleSet.from_polygons([wall], SPEC)
    p0, p1 = np.array([4.0, 5.0]), np.array([6.0, 5.0])
    assert not circle_hits_obstacles(np.stack([p0, p1]), 0.3, obs).any()
    assert swept_circle_hits_obstacles(p0, p1, 0.3, obs)
    # Passing beside the wall end: clear by 0.5 - 0.3 = 0.2 m.
    assert not swept_circle_hits_obstacles([4.0, 7.5], [6.0, 7.5], 0.3, obs)
    # Grazing exactly (distance == radius) is not a collision.
    assert not swept_circle_hits_obstacles([4.0, 7.25], [6.0, 7.25], 0.25, obs)
    # Leaving the arena through a wall.
    assert swept_circle_hits_obstacles([9.0, 5.0], [11.0, 5.0], 0.3, obs)


@FAST
@given(scenes(), st.floats(0.05, 0.8))
def test_swept_circle_matches_shapely(scene, radius):
    polys, _, rng = scene
    obs = ObstacleSet.from_polygons(polys, SPEC)
    shp = shapely.union_all([Polygon(p) for p in obs.polygons])
    walls = shapely_obstacles(ObstacleSet.from_polygons([], SPEC))
    p0 = rng.uniform(0.5, 9.5, (15, 2))
    p1 = np.clip(p0 + rng.uniform(-1.5, 1.5, (15, 2)), 0.0, 10.0)
    got = swept_circle_hits_obstacles(p0, p1, radius, obs)
    for a, b, g in zip(p0, p1, got):
        path = LineString([a, b])
        dist = min(shp.distance(path), walls.distance(path))
        if abs(dist - radius) > 1e-9:
            assert g == (dist < radius)


def test_robots_collide_and_touching():
    assert not robots_collide([[0.0, 0.0], [1.0, 0.0]], 0.5)  # exactly 2R apart
    assert robots_collide([[0.0, 0.0], [0.999, 0.0]], 0.5)
    assert not robots_collide([[0.0, 0.0]], 0.5)
    batch = np.array([[[0, 0], [3, 0], [0, 3]], [[0, 0], [3, 0], [2.5, 0.5]]], float)
    np.testing.assert_array_equal(robots_collide(batch, 0.5), [False, True])


def test_swept_robots_passing_through_each_other_collide():
    p0 = np.array([[0.0, 0.0], [2.0, 0.0]])
    p1 = np.array([[2.0, 0.0], [0.0, 0.0]])
    assert not robots_collide(p0, 0.5) and not robots_collide(p1, 0.5)
    assert swept_robots_collide(p0, p1, 0.5)
    # Parallel motion at 1 m spacing: exactly 2R, never closer.
    assert not swept_robots_collide(p0 * [1, 0] + [0, 0], p0 * [1, 0] + [1.0, 0], 0.5)
    # Crossing paths at different times: a passes the crossing before b arrives.
    a0, a1 = [0.0, 5.0], [4.0, 5.0]
    b0, b1 = [2.0, 0.0], [2.0, 3.0]
    assert not swept_robots_collide([a0, b0], [a1, b1], 0.5)


@FAST
@given(st.integers(0, 2**32 - 1))
def test_swept_robots_matches_dense_time_sampling(seed):
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(0, 4, (6, 3, 2))
    p1 = p0 + rng.uniform(-2, 2, (6, 3, 2))
    got = swept_robots_collide(p0, p1, 0.5)
    t = np.linspace(0, 1, 20001)[:, None, None, None]
    path = p0 + t * (p1 - p0)  # (T, B, N, 2)
    dmin = np.full(6, np.inf)
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        d = np.hypot(*np.moveaxis(path[:, :, i] - path[:, :, j], -1, 0))
        dmin = np.minimum(dmin, d.min(axis=0))
    for b in range(6):
        if abs(dmin[b] - 1.0) > 1e-4:  # sampling resolution around the threshold
            assert got[b] == (dmin[b] < 1.0)
    # Not moving: the swept test is the static test.
    np.testing.assert_array_equal(swept_robots_collide(p0, p0, 0.5), robots_collide(p0, 0.5))


@pytest.mark.parametrize("radius", [-0.1, math.nan, math.inf])
def test_collision_functions_reject_bad_radius(radius):
    obs = ObstacleSet.from_polygons([], SPEC)
    with pytest.raises(GeometryError, match="radius"):
        circle_hits_obstacles([5.0, 5.0], radius, obs)
    with pytest.raises(GeometryError, match="radius"):
        robots_collide([[0.0, 0.0], [1.0, 0.0]], radius)
