"""The numba kernels against the float64 numpy reference (mrnav_ros.core.lidar, .collision).

Oracles: ``core.lidar.lidar_scan`` / ``sector_ranges`` for the sector lidar,
``swept_circle_hits_obstacles`` / ``segment_segment_distance`` for obstacle collisions and
``swept_robots_collide`` for robot pairs, on generated random scenes and on hand-built cases
with known answers (thin walls, head-on crossings, exact touching).
"""

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mrnav_ros.core import collision, geometry, lidar
from mrnav_ros.core.random_scenes import random_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim import fused_step, geometry_kernels, packed_scenes

SPEC = TeamSpec()
ATOL = 1e-5


def pack(obstacle_sets):
    return packed_scenes.pack_scenes([(o.segments, o.seg_poly) for o in obstacle_sets])


def scan(spec, table, positions, headings, scene_of, serial=None):
    beams = geometry_kernels.beam_table(spec.n_beams, spec.beam_half_width)
    pos = np.ascontiguousarray(positions, dtype=np.float32)
    head = np.ascontiguousarray(headings, dtype=np.float32)
    sof = np.ascontiguousarray(scene_of, dtype=np.int32)
    if serial is None:
        return geometry_kernels.sector_lidar(pos, head, sof, table, beams,
                                             spec.beam_half_width, spec.lidar_range,
                                             spec.radius)
    kernel = (geometry_kernels._sector_lidar_serial if serial
              else geometry_kernels._sector_lidar_parallel)
    out = np.empty((*pos.shape[:2], spec.n_beams), np.float32)
    kernel(pos, head, sof, table.segments, table.groups, table.group_circle, table.group_poly,
           table.n_groups,
           beams, 2 * math.pi / spec.n_beams, spec.beam_half_width, spec.lidar_range,
           spec.radius, True, out)
    return out


@pytest.fixture(scope="module")
def random_scenes():
    """Four generated scenes (the training distribution) with their obstacle sets."""
    scenes = [random_scenario(seed, SPEC) for seed in (11, 12, 13, 14)]
    sets = [geometry.ObstacleSet.from_polygons(s.obstacles, SPEC) for s in scenes]
    return scenes, sets, pack(sets)


def random_polygons(rng, count):
    """Star-shaped (hence simple) random polygons anywhere in the arena, some overlapping."""
    polys = []
    for _ in range(count):
        k = int(rng.integers(3, 9))
        angles = (np.arange(k) + rng.uniform(0.0, 0.8, k)) * 2 * math.pi / k
        radii = rng.uniform(0.1, 1.2) * rng.uniform(0.4, 1.0, k)
        centre = rng.uniform(0.5, 9.5, 2)
        polys.append(centre + np.stack([radii * np.cos(angles), radii * np.sin(angles)], 1))
    return polys


# ------------------------------------------------------------------------------- lidar


def test_lidar_matches_reference_on_generated_scenes(random_scenes):
    scenes, sets, table = random_scenes
    rng = np.random.default_rng(0)
    b = 200
    scene_of = rng.integers(0, len(scenes), b)
    # Around the start formations (the states the world visits) and anywhere in the arena,
    # including states inside obstacles and overlapping robots.
    near = np.stack([scenes[j].starts for j in scene_of]) + rng.normal(0, 0.8, (b, 3, 2))
    anywhere = rng.uniform(-0.5, 10.5, (b, 3, 2))
    positions = np.where(rng.random((b, 1, 1)) < 0.5, near, anywhere).astype(np.float32)
    headings = rng.uniform(-math.pi, math.pi, (b, 3)).astype(np.float32)
    got = scan(SPEC, table, positions, headings, scene_of)
    assert got.dtype == np.float32 and got.shape == (b, 3, SPEC.n_beams)
    for e in range(b):
        want = lidar.lidar_scan(positions[e].astype(np.float64),
                                   headings[e].astype(np.float64), sets[scene_of[e]], SPEC)
        np.testing.assert_allclose(got[e], want, rtol=0, atol=ATOL, err_msg=f"env {e}")
    # Not vacuous: many beams see something, many see nothing.
    assert (got < SPEC.lidar_range - 1e-3).mean() > 0.2
    assert (got == np.float32(SPEC.lidar_range)).mean() > 0.2


@pytest.mark.parametrize("spec", [
    TeamSpec(n_beams=7, beam_half_width_deg=20.0),  # overlapping wide sectors
    TeamSpec(n_beams=30, beam_half_width_deg=0.0),  # plain rays
    TeamSpec(n_robots=1, n_beams=12, lidar_range=4.0, arena_walls=False),
    TeamSpec(n_robots=5, n_beams=64, beam_half_width_deg=2.0, radius=0.3),
])
def test_lidar_matches_reference_for_other_specs(spec):
    rng = np.random.default_rng(1)
    sets = [geometry.ObstacleSet.from_polygons(random_polygons(rng, 10), spec) for _ in range(3)]
    table = pack(sets)
    b = 60
    scene_of = rng.integers(0, 3, b)
    positions = rng.uniform(0.0, 10.0, (b, spec.n_robots, 2)).astype(np.float32)
    headings = rng.uniform(-4.0, 4.0, (b, spec.n_robots)).astype(np.float32)
    got = scan(spec, table, positions, headings, scene_of)
    for e in range(b):
        want = lidar.lidar_scan(positions[e].astype(np.float64),
                                   headings[e].astype(np.float64), sets[scene_of[e]], spec)
        np.testing.assert_allclose(got[e], want, rtol=0, atol=ATOL, err_msg=f"env {e}")


@settings(max_examples=60)
@given(x=st.floats(1.0, 9.0), y=st.floats(1.0, 9.0), heading=st.floats(-7.0, 7.0),
       ax=st.floats(0.0, 10.0), ay=st.floats(0.0, 10.0), bx=st.floats(0.0, 10.0),
       by=st.floats(0.0, 10.0))
def test_single_segment_and_teammates_property(x, y, heading, ax, ay, bx, by):
    """Any wall segment, any robot pose: the kernel's reading is the reference's.

    A reading is discontinuous where the nearest point of a segment in a wedge sits exactly on
    the wedge's edge (hypothesis finds such integer-aligned poses): there either answer is
    right up to rounding of the edge direction. So the kernel is bracketed by the reference
    with the half-width narrowed and widened by 1e-9 rad (a wider wedge can only read less),
    which equals the plain reference within 1e-5 everywhere else. Excluded: a robot centre on
    the segment itself (the apex lies in every wedge; a state beyond a collision).
    """
    spec = TeamSpec(arena_walls=False)
    seg = np.array([[ax, ay, bx, by]])
    table = packed_scenes.pack_scenes([(seg, np.array([-1]))])
    positions = np.array([[[x, y], [x + 1.3, y - 0.4], [x - 0.2, y + 1.6]]], np.float32)
    headings = np.array([[heading, 0.3, -2.0]], np.float32)
    pos = positions[0].astype(np.float64)
    assume(collision.point_segment_distance(pos[0], seg)[0] > 1e-6)
    got = scan(spec, table, positions, headings, [0])[0]
    obstacles = geometry.ObstacleSet(seg, np.array([-1], np.int32), [], np.zeros((0, 3)))
    plain = lidar.lidar_scan(pos, headings[0].astype(np.float64), obstacles, spec)
    hw = spec.beam_half_width
    for i in range(3):
        directions = float(headings[0, i]) + spec.beam_angles()
        mates = np.array([[*pos[j], spec.radius] for j in range(3) if j != i])
        wide, narrow = (lidar.sector_ranges(pos[i], directions, hw + d, seg, mates,
                                               spec.lidar_range) for d in (1e-9, -1e-9))
        assert (got[i] >= wide - ATOL).all() and (got[i] <= narrow + ATOL).all(), (
            f"robot {i}: {got[i]} not within [{wide}, {narrow}]")
        tight = narrow - wide <= ATOL
        np.testing.assert_allclose(got[i][tight], plain[i][tight], rtol=0, atol=ATOL)


def test_lidar_hand_case_wall_ahead_and_teammate_behind():
    """Robot at (5, 5) facing +x, a wall x = 6.5 and a teammate 1.5 m behind: exact numbers."""
    spec = TeamSpec(n_robots=2, arena_walls=False)
    seg = np.array([[6.5, 0.0, 6.5, 10.0]])
    table = packed_scenes.pack_scenes([(seg, np.array([-1]))])
    positions = np.array([[[5.0, 5.0], [3.5, 5.0]]], np.float32)
    got = scan(spec, table, positions, np.zeros((1, 2), np.float32), [0])[0, 0]
    assert got[0] == pytest.approx(1.5, abs=1e-6)  # beam 0: perpendicular distance
    # Beam 1 (12 deg, sector 6..18 deg): nearest wall point at 6 deg -> 1.5 / cos(6 deg).
    assert got[1] == pytest.approx(1.5 / math.cos(math.radians(6.0)), abs=1e-6)
    assert got[15] == pytest.approx(1.0, abs=1e-6)  # beam 15 (180 deg): teammate |c| - R
    assert got[8] == pytest.approx(spec.lidar_range)  # 96 deg: nothing within 2 m


def test_back_face_culling_exact_for_either_orientation_and_from_inside():
    """Clockwise rings (mirrored scenes) and robots inside polygons read like the reference."""
    rng = np.random.default_rng(6)
    polys = random_polygons(rng, 12)
    obst = geometry.ObstacleSet.from_polygons(polys, SPEC)  # counter-clockwise rings
    cw = [p[::-1] for p in obst.polygons]
    segments = np.concatenate([np.concatenate([p, np.roll(p, -1, axis=0)], axis=1) for p in cw]
                              + [geometry.arena_wall_segments(SPEC.arena_size)])
    seg_poly = np.concatenate([np.full(len(p), j) for j, p in enumerate(cw)] + [np.full(4, -1)])
    table = packed_scenes.pack_scenes([(obst.segments, obst.seg_poly), (segments, seg_poly)])
    assert set(table.group_poly[0, :12]) == {1} and set(table.group_poly[1, :12]) == {-1}
    inside = np.stack([p.mean(axis=0) for p in obst.polygons])  # star centres: inside
    b = 120
    positions = np.concatenate([
        np.repeat(inside[None], 10, axis=0)[:, :3] + rng.normal(0, 0.05, (10, 3, 2)),
        rng.uniform(0, 10, (b - 10, 3, 2))]).astype(np.float32)
    headings = rng.uniform(-3, 3, (b, 3)).astype(np.float32)
    assert obst.inside_any_polygon(positions[:10].astype(np.float64)).mean() > 0.5
    for scene in (0, 1):
        got = scan(SPEC, table, positions, headings, np.full(b, scene))
        for e in range(b):
            want = lidar.lidar_scan(positions[e].astype(np.float64),
                                       headings[e].astype(np.float64), obst, SPEC)
            np.testing.assert_allclose(got[e], want, rtol=0, atol=ATOL,
                                       err_msg=f"scene {scene} env {e}")


def test_serial_and_parallel_kernels_agree(random_scenes):
    scenes, _, table = random_scenes
    rng = np.random.default_rng(2)
    positions = rng.uniform(0, 10, (40, 3, 2))
    headings = rng.uniform(-3, 3, (40, 3))
    scene_of = rng.integers(0, len(scenes), 40)
    serial = scan(SPEC, table, positions, headings, scene_of, serial=True)
    parallel = scan(SPEC, table, positions, headings, scene_of, serial=False)
    np.testing.assert_array_equal(serial, parallel)


def test_robot_inside_teammate_reads_zero():
    spec = TeamSpec(n_robots=2, arena_walls=False)
    table = packed_scenes.pack_scenes([(np.zeros((0, 4)), np.zeros(0))])
    positions = np.array([[[5.0, 5.0], [5.3, 5.0]]], np.float32)
    got = scan(spec, table, positions, np.zeros((1, 2)), [0])
    np.testing.assert_array_equal(got, 0.0)


# -------------------------------------------------------------------------- collisions


def clearance(table, p0, p1, scene_of, reach=SPEC.radius, arena=SPEC.arena_size):
    return geometry_kernels.swept_clearance(np.ascontiguousarray(p0, np.float32),
                                            np.ascontiguousarray(p1, np.float32),
                                            np.ascontiguousarray(scene_of, np.int32), table,
                                            reach, arena)


def test_swept_obstacle_collisions_match_reference(random_scenes):
    scenes, sets, table = random_scenes
    rng = np.random.default_rng(3)
    b = 400
    scene_of = rng.integers(0, len(scenes), b)
    p0 = np.where(rng.random((b, 1, 1)) < 0.5,
                  np.stack([scenes[j].starts for j in scene_of]) + rng.normal(0, 1.0, (b, 3, 2)),
                  rng.uniform(-0.3, 10.3, (b, 3, 2))).astype(np.float32)
    step = rng.normal(0, 0.6, (b, 3, 2)) * rng.choice([0.0, 1.0, 4.0], (b, 1, 1))
    p1 = (p0 + step).astype(np.float32)
    got = clearance(table, p0, p1, scene_of) < SPEC.radius
    want = np.stack([collision.swept_circle_hits_obstacles(
        p0[e].astype(np.float64), p1[e].astype(np.float64), SPEC.radius, sets[scene_of[e]])
        for e in range(b)])
    np.testing.assert_array_equal(got, want)
    assert 0.2 < want.mean() < 0.8  # both outcomes well represented


def test_clearance_is_the_exact_distance_below_reach(random_scenes):
    scenes, sets, table = random_scenes
    rng = np.random.default_rng(4)
    p0 = rng.uniform(0.5, 9.5, (100, 1, 2)).astype(np.float32)
    p1 = (p0 + rng.normal(0, 0.3, p0.shape)).astype(np.float32)
    scene_of = rng.integers(0, len(scenes), 100)
    reach = 1.5
    got = clearance(table, p0, p1, scene_of, reach=reach)[:, 0]
    for e in range(100):
        obst = sets[scene_of[e]]
        a, b = p0[e, 0].astype(np.float64), p1[e, 0].astype(np.float64)
        want = collision.segment_segment_distance(a, b, obst.segments).min()
        if obst.inside_any_polygon(np.stack([a, b])).any() or obst.outside_arena(
                np.stack([a, b])).any():
            want = 0.0
        if want < reach:
            assert got[e] == pytest.approx(want, abs=1e-12)
        else:
            assert got[e] >= reach - 1e-12


def thin_wall():
    """A 2 cm thick wall from (5, 2) to (5.02, 8): one polygon, no arena walls."""
    spec = TeamSpec(arena_walls=False)
    wall = np.array([[5.0, 2.0], [5.02, 2.0], [5.02, 8.0], [5.0, 8.0]])
    obst = geometry.ObstacleSet.from_polygons([wall], spec)
    return spec, obst, pack([obst])


@pytest.mark.parametrize("dt", [0.5, 5.0])
def test_no_tunnelling_through_a_thin_wall(dt):
    """A robot whose end point lies past the wall still collides: the motion is swept."""
    spec, obst, table = thin_wall()
    p0 = np.array([[[3.9, 5.0]]], np.float32)
    p1 = p0 + dt * np.array([[[2.5 / dt * 1.0, 0.0]]], np.float32)  # ends at x = 6.4
    assert not collision.circle_hits_obstacles(p1[0, 0].astype(np.float64), 0.5, obst)
    assert not collision.circle_hits_obstacles(p0[0, 0].astype(np.float64), 0.5, obst)
    got = clearance(table, p0, p1, [0], arena=0.0)
    assert got[0, 0] == 0.0
    assert collision.swept_circle_hits_obstacles(p0[0], p1[0], 0.5, obst).all()
    # Passing beside the wall's end is no collision; grazing closer than R is.
    assert clearance(table, p0 + [0, 3.6], p1 + [0, 3.6], [0], arena=0.0)[0, 0] > 0.5
    assert clearance(table, p0 + [0, 3.4], p1 + [0, 3.4], [0], arena=0.0)[0, 0] < 0.5


def test_exact_touching_is_not_a_collision():
    spec, obst, table = thin_wall()
    p = np.array([[[4.5, 5.0]]], np.float32)  # exactly R from the face x = 5
    assert clearance(table, p, p, [0], arena=0.0)[0, 0] == 0.5
    assert not (clearance(table, p, p, [0], arena=0.0) < 0.5).any()


def test_inside_polygon_and_outside_arena_are_collisions():
    big = np.array([[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]])
    obst = geometry.ObstacleSet.from_polygons([big], SPEC)
    table = pack([obst])
    inside = np.array([[[5.0, 5.0]]], np.float32)  # far (3 m) from every edge, but inside
    assert clearance(table, inside, inside, [0])[0, 0] == 0.0
    outside = np.array([[[-3.0, 5.0]]], np.float32)
    assert clearance(table, outside, outside, [0])[0, 0] == 0.0
    no_walls = clearance(table, outside, outside, [0], reach=10.0, arena=0.0)[0, 0]
    assert no_walls == pytest.approx(3.0)  # walls are still segments: distance to x = 0


def test_robot_pairs_match_reference():
    rng = np.random.default_rng(5)
    b = 2000
    p0 = rng.uniform(0, 4, (b, 3, 2)).astype(np.float32)
    p1 = (p0 + rng.normal(0, 1.0, (b, 3, 2))).astype(np.float32)
    got = geometry_kernels.swept_pair_distance(p0, p1) < 2 * SPEC.radius
    want = collision.swept_robots_collide(p0.astype(np.float64), p1.astype(np.float64),
                                         SPEC.radius)
    np.testing.assert_array_equal(got, want)
    assert 0.2 < want.mean() < 0.95


def test_robots_crossing_head_on_collide_although_end_points_are_apart():
    p0 = np.array([[[2.0, 5.0], [4.0, 5.0]]], np.float32)
    p1 = np.array([[[4.0, 5.0], [2.0, 5.0]]], np.float32)  # swap places through each other
    assert not collision.robots_collide(p1.astype(np.float64), 0.5).any()
    assert geometry_kernels.swept_pair_distance(p0, p1)[0] == 0.0
    # Side by side, 1.2 m apart, moving in parallel: closest distance stays 1.2.
    q0 = np.array([[[2.0, 5.0], [2.0, 6.2]]], np.float32)
    q1 = q0 + np.float32(0.35)
    assert geometry_kernels.swept_pair_distance(q0, q1)[0] == pytest.approx(1.2, abs=1e-6)
    # Perpendicular paths: relative position (2t - 1, 1.5 - 2t) is closest at t = 0.625, where
    # it is (0.25, 0.25); the end points are 1.1 m apart.
    r0 = np.array([[[0.0, 0.0], [1.0, -1.5]]], np.float32)
    r1 = np.array([[[2.0, 0.0], [1.0, 0.5]]], np.float32)
    assert (geometry_kernels.swept_pair_distance(r0, r1)[0]
            == pytest.approx(math.sqrt(0.125), abs=1e-7))


def test_single_robot_has_no_pairs():
    p = np.zeros((3, 1, 2), np.float32)
    assert np.isinf(geometry_kernels.swept_pair_distance(p, p)).all()


# ---------------------------------------------------------------------------- packing


def test_pack_scenes_groups_polygons_and_walls():
    sq = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])
    tri = np.array([[5.0, 5.0], [6.0, 5.0], [5.5, 6.0]])
    obst = geometry.ObstacleSet.from_polygons([sq, tri], SPEC)
    table = pack([obst, geometry.ObstacleSet.from_polygons([], SPEC)])
    assert table.n_scenes == 2
    assert list(table.n_segments) == [11, 4]
    assert list(table.n_groups) == [6, 4]  # 2 polygons + 4 walls; 4 walls
    assert table.groups[0, :6].tolist() == [[0, 4], [4, 7], [7, 8], [8, 9], [9, 10], [10, 11]]
    assert table.group_poly[0, :6].tolist() == [1, 1, 0, 0, 0, 0]
    # Bounding circles contain their segments.
    for g in range(6):
        first, stop = table.groups[0, g]
        cx, cy, r = table.group_circle[0, g]
        pts = table.segments[0, first:stop].reshape(-1, 2)
        assert (np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) <= r).all()
    sub = table.take([1, 1, 0])
    assert list(sub.n_segments) == [4, 4, 11]


def test_pack_scenes_rejects_bad_input():
    with pytest.raises(ValueError, match="seg_poly"):
        packed_scenes.pack_scenes([(np.zeros((3, 4)), np.zeros(2))])
    with pytest.raises(ValueError, match="non-finite"):
        packed_scenes.pack_scenes([(np.full((1, 4), np.nan), np.zeros(1))])
    with pytest.raises(ValueError, match="n_beams"):
        geometry_kernels.beam_table(0, 0.1)
    with pytest.raises(ValueError, match="half_width"):
        geometry_kernels.beam_table(30, math.pi / 2)


def test_fused_step_records_the_geometry_kernels_it_compiles_in():
    # numba's cache sees only the defining file: the fused step's cached code holds compiled
    # copies of the geometry kernels, so their file's digest is recorded in fused_step.py.
    path = Path(geometry_kernels.__file__)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert fused_step.GEOMETRY_KERNELS_SHA256 == digest, (
        f"{path.name} changed: set fused_step.GEOMETRY_KERNELS_SHA256 = {digest!r}")
