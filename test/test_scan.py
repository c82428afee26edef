"""Tests for mrnav_ros.core.scan: dense RPLIDAR-shaped scans to the policy's sector beams.

The central check renders a dense A2 scan of a scene by exact ray casting
(``emulate_rplidar_scan``), resamples it, and compares with the simulated sector lidar
(``core.lidar.lidar_scan``) of the same scene.

Tolerance. With dense beam spacing delta, the resampled beam is the minimum over rays at
discrete bearings inside the sector, the simulated beam the minimum over the continuous sector:

- Lower bound (exact): every dense ray lies in the closed sector, so its hit is no closer than
  the sector minimum: ``resampled >= lidar_scan`` (up to float32 rounding of the ranges).
- Boundary subtlety: an obstacle that enters the sector only within the sliver between the
  sector edge and the outermost dense ray (narrower than delta) is in ``lidar_scan`` but in no
  dense ray; the resampled value can then be larger by anything up to lidar_range. It is never
  larger than the exact sector minimum over the sector shrunk by delta, up to the next term.
- Inside the sector, the nearest point p* (distance rho <= lidar_range) has a dense ray within
  delta of its bearing on the side where the surface continues; that ray's hit is farther by
  about rho * delta * cot(beta), beta the angle between surface and ray. With beta >= 27 deg
  (cot <= 2): ``TOL = 2 * lidar_range * delta`` (0.070 m at 360 beams, 0.017 m at 1440).
So: ``lidar_scan(hw + delta) <= resampled <= lidar_scan(hw - delta) + TOL``, and where the two
bounds coincide (no boundary sliver) ``|resampled - lidar_scan| <= TOL``.
"""

import array
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mrnav_ros.core.collision import circle_hits_obstacles
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.lidar import lidar_scan
from mrnav_ros.core.scan import (
    BOUNDARY_TOLERANCE,
    ResampledScan,
    ScanError,
    emulate_rplidar_scan,
    resample_scan,
)
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()
L = SPEC.lidar_range
A2_ANGLE_MIN = math.pi - math.radians(359)  # -3.1241, the driver's angle_min


# ------------------------------------------------------------------------------------------
# Slow loop reference of resample_scan's semantics
# ------------------------------------------------------------------------------------------


def loop_resample(ranges, angle_min, inc, range_min, range_max, spec, mount_yaw=0.0):
    """One output beam at a time, one dense beam at a time (REP-117 rules spelled out)."""
    n = spec.n_beams
    out = [math.inf] * n
    covered = [False] * n
    rmin = range_min if range_min == range_min and range_min >= 0 else 0.0
    rmax = range_max if range_max == range_max else math.inf
    for i, r in enumerate(ranges):
        r = float(r)
        if r == -math.inf:
            value = rmin
        elif r > rmax:
            value = math.inf
        elif r == r and r > 0 and r >= rmin:
            value = r
        else:
            continue  # invalid: NaN, zero, negative, below range_min
        theta = (angle_min + mount_yaw) + i * inc
        if not math.isfinite(theta):
            continue
        theta = float(np.mod(theta, 2 * math.pi))
        for k in range(n):
            diff = abs(math.remainder(theta - k * spec.beam_spacing, 2 * math.pi))
            if diff <= spec.beam_half_width + BOUNDARY_TOLERANCE:
                out[k] = min(out[k], value)
                covered[k] = True
    return np.minimum(np.array(out), spec.lidar_range), np.array(covered)


# ------------------------------------------------------------------------------------------
# Scenes
# ------------------------------------------------------------------------------------------


def star_polygon(rng, centre, k, r_lo, r_hi):
    """A random star-shaped simple polygon."""
    base = np.arange(k) * 2 * np.pi / k + rng.uniform(-0.4, 0.4, k) * np.pi / k
    rad = rng.uniform(r_lo, r_hi, k)
    return np.c_[centre[0] + rad * np.cos(base), centre[1] + rad * np.sin(base)]


def team_scene(seed):
    """Three robots, three polygons within lidar range of robot 0, none touching a robot."""

    rng = np.random.default_rng(seed)
    pos = np.array([[5.0, 5.0],
                    [5.0 + rng.uniform(1.1, 1.8), 5.0 + rng.uniform(-1, 1)],
                    [5.0 - rng.uniform(1.1, 1.8), 5.0 + rng.uniform(-1, 1)]])
    polys = []
    while len(polys) < 3:
        bearing, dist = rng.uniform(0, 2 * np.pi), rng.uniform(1.6, 2.6)
        centre = pos[0] + dist * np.array([math.cos(bearing), math.sin(bearing)])
        poly = star_polygon(rng, centre, int(rng.integers(3, 7)), 0.2, 0.7)
        one = ObstacleSet.from_polygons([poly], SPEC.replace(arena_walls=False))
        if not circle_hits_obstacles(pos, SPEC.radius, one).any():
            polys.append(poly)
    heading = rng.uniform(-np.pi, np.pi, 3)
    # No arena walls: they would be within the A2's 12 m everywhere, and the scan should
    # also hold +inf "no return" beams.
    return pos, heading, ObstacleSet.from_polygons(polys, SPEC.replace(arena_walls=False))


def mates_as_circles(pos, i=0):
    """The teammates of robot i as (C, 3) circles."""
    mates = np.delete(pos, i, axis=0)
    return np.c_[mates, np.full(len(mates), SPEC.radius)]


def resample(scan, spec=SPEC, mount_yaw=0.0):
    """resample_scan on an emulated LaserScan dict."""
    return resample_scan(scan["ranges"], scan["angle_min"], scan["angle_increment"],
                         scan["range_min"], scan["range_max"], spec, mount_yaw=mount_yaw)


def sim_beams(pos, heading, obs, hw_deg):
    """Robot 0's simulated lidar with another sector half-width."""
    spec = SPEC.replace(beam_half_width_deg=hw_deg)
    return lidar_scan(pos, heading, obs, spec)[0]


def assert_matches_sim_lidar(res, pos, heading, obs, delta):
    """The bracket derived in the module docstring."""
    tol = 2 * L * delta
    hw_deg = SPEC.beam_half_width_deg
    exact = lidar_scan(pos, heading, obs, SPEC)[0]
    lower = sim_beams(pos, heading, obs, hw_deg + math.degrees(delta))
    upper = sim_beams(pos, heading, obs, hw_deg - math.degrees(delta))
    assert np.all(res >= lower - 2e-7), (res - lower).min()
    assert np.all(res <= upper + tol), (res - upper).max()
    stable = np.abs(upper - lower) < 1e-9
    assert stable.sum() >= SPEC.n_beams // 2
    np.testing.assert_allclose(res[stable], exact[stable], atol=tol, rtol=0)
    assert np.sum(exact < L) >= 5  # the scene really puts obstacles in range


# ------------------------------------------------------------------------------------------
# Agreement with the simulated lidar
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [360, 720, 1080, 1440])
@pytest.mark.parametrize("angle_min", [A2_ANGLE_MIN, -math.pi])
@pytest.mark.parametrize("seed", range(3))
def test_resampled_rplidar_scan_matches_simulated_lidar(n, angle_min, seed):
    pos, heading, obs = team_scene(seed)
    scan = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=n,
                                angle_min=angle_min)
    assert scan["ranges"].dtype == np.float32 and scan["ranges"].shape == (n,)
    assert np.isinf(scan["ranges"]).any()  # RPLIDAR: +inf for no return
    res = resample(scan)
    assert isinstance(res, ResampledScan)
    assert res.ranges.dtype == np.float32 and res.ranges.shape == (SPEC.n_beams,)
    assert res.covered.all()
    assert_matches_sim_lidar(res.ranges, pos, heading, obs, scan["angle_increment"])


def test_circles_only_agree_closely_away_from_sector_boundaries():
    # Smooth obstacles (teammates) and far walls: only the boundary sliver differs.
    pos = np.array([[5.0, 5.0], [6.3, 5.4], [4.1, 3.9], [4.0, 6.2], [6.4, 3.7]])
    heading = np.array([0.4, 0.0, 0.0, 0.0, 0.0])
    obs = ObstacleSet.from_polygons([], SPEC)
    scan = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=1440)
    res = resample(scan).ranges
    delta = scan["angle_increment"]
    lower = sim_beams(pos, heading, obs, 6 + math.degrees(delta))
    upper = sim_beams(pos, heading, obs, 6 - math.degrees(delta))
    exact = lidar_scan(pos, heading, obs, SPEC)[0]
    stable = np.abs(upper - lower) < 1e-9
    assert np.sum(stable & (exact < L)) >= 2
    np.testing.assert_allclose(res[stable], exact[stable], atol=1e-3, rtol=0)


# ------------------------------------------------------------------------------------------
# Mounting yaw and angle order
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("yaw", [math.pi, -math.pi / 2, 0.7])
def test_mount_yaw_rotated_lidar_gives_the_same_beams(yaw):
    pos, heading, obs = team_scene(7)
    scan = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=1080,
                                mount_yaw=yaw)
    res = resample(scan, mount_yaw=yaw).ranges
    assert_matches_sim_lidar(res, pos, heading, obs, scan["angle_increment"])
    # Ignoring the mounting yaw rotates the beams: clearly wrong.
    wrong = resample(scan, mount_yaw=0.0).ranges
    assert np.abs(wrong - lidar_scan(pos, heading, obs, SPEC)[0]).max() > 0.3


def test_mount_yaw_by_whole_increments_is_a_relabelling():
    pos, heading, obs = team_scene(8)
    plain = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=720)
    yaw = 37 * plain["angle_increment"]
    turned = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=720,
                                  mount_yaw=yaw)
    a, b = resample(plain), resample(turned, mount_yaw=yaw)
    np.testing.assert_allclose(a.ranges, b.ranges, atol=1e-6, rtol=0)
    np.testing.assert_array_equal(a.covered, b.covered)


@pytest.mark.parametrize("n", [360, 1081])
def test_reversed_angle_order_gives_the_same_beams(n):
    pos, heading, obs = team_scene(9)
    scan = emulate_rplidar_scan(pos[0], heading[0], obs, mates_as_circles(pos), n=n,
                                angle_min=A2_ANGLE_MIN)
    forward = resample(scan)
    backward = resample_scan(scan["ranges"][::-1], scan["angle_max"],
                             -scan["angle_increment"], scan["range_min"], scan["range_max"],
                             SPEC)
    np.testing.assert_array_equal(forward.ranges, backward.ranges)
    np.testing.assert_array_equal(forward.covered, backward.covered)


# ------------------------------------------------------------------------------------------
# REP-117 values and odd scans
# ------------------------------------------------------------------------------------------


def a2_angles(n=720):
    """angle_min and increment of an n-beam A2 scan."""
    return -math.pi, 2 * math.pi / (n - 1)


def test_all_no_return_reads_full_range_and_is_covered():
    a0, inc = a2_angles()
    res = resample_scan(np.full(720, np.inf), a0, inc, 0.15, 12.0, SPEC)
    np.testing.assert_array_equal(res.ranges, np.float32(L))
    assert res.covered.all()
    beyond = resample_scan(np.full(720, 13.0), a0, inc, 0.15, 12.0, SPEC)  # > range_max
    np.testing.assert_array_equal(beyond.ranges, np.float32(L))
    assert beyond.covered.all()


def test_all_nan_reads_full_range_without_nan_and_is_not_covered():
    a0, inc = a2_angles()
    res = resample_scan(np.full(720, np.nan), a0, inc, 0.15, 12.0, SPEC)
    assert not np.isnan(res.ranges).any()
    np.testing.assert_array_equal(res.ranges, np.float32(L))
    assert not res.covered.any()  # nothing was measured


def test_invalid_values_are_ignored_and_too_close_reads_range_min():
    a0, inc = a2_angles(721)  # 0.5 deg beams; beam i at -180 + 0.5 i deg
    at = {deg: int(round((deg + 180) * 2)) for deg in (0, 24, 48, 72, 96)}
    r = np.full(721, np.inf)
    r[at[0] - 3: at[0] + 4] = 0.0       # zeros around beam 0: invalid, not an obstacle
    r[at[0]] = 1.2                       # one real return
    r[at[24]] = -np.inf                  # too close
    r[at[48]] = 0.1                      # below range_min: invalid
    r[at[72]] = -0.5                     # negative: invalid
    r[at[96]] = 1.5                      # > range_max of this driver: no return
    res = resample_scan(r, a0, inc, 0.15, 1.4, SPEC)
    assert res.ranges[0] == np.float32(1.2)
    assert res.ranges[2] == np.float32(0.15)
    assert res.ranges[4] == np.float32(L)
    assert res.ranges[6] == np.float32(L)
    assert res.ranges[8] == np.float32(L)
    others = np.delete(np.arange(SPEC.n_beams), [0, 2])
    np.testing.assert_array_equal(res.ranges[others], np.float32(L))
    assert res.covered.all()


def test_values_beyond_lidar_range_are_capped():
    a0, inc = a2_angles()
    res = resample_scan(np.full(720, 7.5), a0, inc, 0.15, 12.0, SPEC)
    np.testing.assert_array_equal(res.ranges, np.float32(L))
    res = resample_scan(np.full(720, 0.9), a0, inc, 0.15, 12.0, SPEC)
    np.testing.assert_array_equal(res.ranges, np.float32(0.9))


def test_partial_arc_reports_uncovered_sectors():
    n = 361  # 180 deg arc, 0.5 deg beams, from -90 to +90 deg
    inc = math.pi / (n - 1)
    res = resample_scan(np.full(n, 1.0), -math.pi / 2, inc, 0.15, 12.0, SPEC)
    # Sector k (centre 12k deg) overlaps [-90, 90] iff its centre is within 96 deg of 0.
    want = np.array([abs(math.remainder(math.radians(12 * k), 2 * math.pi))
                     <= math.radians(96) + 1e-12 for k in range(SPEC.n_beams)])
    np.testing.assert_array_equal(res.covered, want)
    assert 0 < want.sum() < SPEC.n_beams
    np.testing.assert_array_equal(res.ranges[want], np.float32(1.0))
    np.testing.assert_array_equal(res.ranges[~want], np.float32(L))


@pytest.mark.parametrize(("n", "inc_deg"), [(500, 0.5), (1000, 0.5), (7, 60.0), (1, 1.0)])
def test_any_count_matches_loop_reference(n, inc_deg):
    rng = np.random.default_rng(n)
    r = rng.uniform(0.2, 3.0, n)
    r[rng.random(n) < 0.2] = np.inf
    r[rng.random(n) < 0.1] = np.nan
    inc = math.radians(inc_deg)  # 1000 x 0.5 deg wraps past a full turn
    res = resample_scan(r, -2.0, inc, 0.15, 12.0, SPEC, mount_yaw=0.3)
    want, covered = loop_resample(r, -2.0, inc, 0.15, 12.0, SPEC, mount_yaw=0.3)
    np.testing.assert_array_equal(res.ranges, want.astype(np.float32))
    np.testing.assert_array_equal(res.covered, covered)


def test_input_container_types_give_the_same_result():
    a0, inc = a2_angles(360)
    r = np.random.default_rng(3).uniform(0.2, 3.0, 360).astype(np.float32)
    base = resample_scan(r, a0, inc, 0.15, 12.0, SPEC)
    for ranges in (r.tolist(), tuple(r.tolist()), array.array("f", r), r.astype(np.float64),
                   np.ascontiguousarray(r[::-1])[::-1]):
        got = resample_scan(ranges, a0, inc, 0.15, 12.0, SPEC)
        np.testing.assert_array_equal(got.ranges, base.ranges)
    ints = resample_scan([1] * 360, a0, inc, 0, 12, SPEC)
    np.testing.assert_array_equal(ints.ranges, np.float32(1.0))


def test_other_beam_layouts_match_loop_reference():
    rng = np.random.default_rng(11)
    r = rng.uniform(0.05, 3.0, 1080)
    a0, inc = A2_ANGLE_MIN, (math.pi - A2_ANGLE_MIN) / 1079
    for spec in (SPEC.replace(n_beams=36, beam_half_width_deg=2.0),   # gaps between sectors
                 SPEC.replace(n_beams=24, beam_half_width_deg=20.0),  # overlapping sectors
                 SPEC.replace(n_beams=1, beam_half_width_deg=45.0),
                 SPEC.replace(beam_half_width_deg=0.0)):
        res = resample_scan(r, a0, inc, 0.15, 12.0, spec)
        want, covered = loop_resample(r, a0, inc, 0.15, 12.0, spec)
        np.testing.assert_array_equal(res.ranges, want.astype(np.float32))
        np.testing.assert_array_equal(res.covered, covered)
    gaps = resample_scan(r, a0, inc, 0.15, 12.0, SPEC.replace(n_beams=36, beam_half_width_deg=2))
    assert gaps.covered.all()


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"ranges": []}, "empty"),
    ({"ranges": np.zeros((2, 360))}, "1-D"),
    ({"ranges": 3.0}, "1-D"),
    ({"ranges": ["a", "b"]}, "numeric"),
    ({"ranges": [1.0, None]}, "numeric"),
    ({"ranges": "1.0"}, "string"),
    ({"ranges": [True, False]}, "numeric"),
    ({"angle_min": math.nan}, "angle_min"),
    ({"angle_min": math.inf}, "angle_min"),
    ({"angle_min": "0.0"}, "angle_min"),
    ({"angle_increment": math.inf}, "angle_increment"),
    ({"angle_increment": 0.0}, "non-zero"),
    ({"mount_yaw": math.nan}, "mount_yaw"),
    ({"range_min": "x"}, "range_min"),
])
def test_structural_errors_raise_scan_error(kwargs, message):
    args = {"ranges": [1.0] * 360, "angle_min": -math.pi, "angle_increment": 0.0175,
            "range_min": 0.15, "range_max": 12.0, "mount_yaw": 0.0}
    args.update(kwargs)
    with pytest.raises(ScanError, match=message):
        resample_scan(args["ranges"], args["angle_min"], args["angle_increment"],
                      args["range_min"], args["range_max"], SPEC, mount_yaw=args["mount_yaw"])


def test_nan_range_limits_fall_back_to_no_limit():
    a0, inc = a2_angles(360)
    res = resample_scan([0.05] * 360, a0, inc, math.nan, math.nan, SPEC)
    np.testing.assert_array_equal(res.ranges, np.float32(0.05))


def test_overflowing_angles_are_dropped_not_nan():
    res = resample_scan([1.0, 1.0, 1.0], 1e308, 1e308, 0.15, 12.0, SPEC)
    assert not np.isnan(res.ranges).any()
    assert res.covered.sum() >= 1  # the first beam is at a finite angle


finite_or_special = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, -0.0, math.inf, -math.inf, math.nan, 0.15, 12.0, 2.0]),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(finite_or_special, min_size=1, max_size=80),
       st.floats(-1e6, 1e6), st.floats(-10.0, 10.0), st.floats(-10.0, 10.0),
       st.floats(0.0, 1.0), st.floats(0.5, 20.0))
def test_arbitrary_scans_never_nan_and_stay_in_range(ranges, a0, inc, yaw, rmin, rmax):
    assume(inc != 0.0)
    res = resample_scan(ranges, a0, inc, rmin, rmax, SPEC, mount_yaw=yaw)
    assert res.ranges.dtype == np.float32 and res.ranges.shape == (SPEC.n_beams,)
    assert not np.isnan(res.ranges).any()
    assert np.all((res.ranges >= 0) & (res.ranges <= np.float32(L)))
    want, covered = loop_resample(ranges, a0, inc, rmin, rmax, SPEC, mount_yaw=yaw)
    np.testing.assert_array_equal(res.ranges, want.astype(np.float32))
    np.testing.assert_array_equal(res.covered, covered)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(width=32), min_size=1, max_size=40), st.floats(width=64),
       st.floats(width=64))
def test_any_finite_angles_any_values_no_nan(ranges, a0, inc):
    assume(math.isfinite(a0) and math.isfinite(inc) and inc != 0.0)
    res = resample_scan(ranges, a0, inc, 0.15, 12.0, SPEC)
    assert not np.isnan(res.ranges).any()
    assert np.all((res.ranges >= 0) & (res.ranges <= np.float32(L)))


# ------------------------------------------------------------------------------------------
# The emulated A2 scan itself
# ------------------------------------------------------------------------------------------


def test_emulated_scan_fields_and_analytic_walls():
    obs = ObstacleSet.from_polygons([], SPEC)
    scan = emulate_rplidar_scan([3.0, 5.0], 0.0, obs, None, n=361)
    assert scan["angle_min"] == -math.pi and scan["angle_max"] == math.pi
    assert scan["angle_increment"] == pytest.approx(math.radians(1.0))
    assert scan["range_min"] == 0.15 and scan["range_max"] == 12.0
    r = scan["ranges"]
    assert r[180] == pytest.approx(7.0)  # laser angle 0: wall x = 10
    assert r[0] == pytest.approx(3.0) and r[360] == pytest.approx(3.0)  # +-180 deg: x = 0
    assert r[270] == pytest.approx(5.0)  # +90 deg: y = 10
    turned = emulate_rplidar_scan([3.0, 5.0], 0.0, obs, None, n=361, mount_yaw=math.pi)
    assert turned["ranges"][180] == pytest.approx(3.0)  # laser +x points along world -x
    headed = emulate_rplidar_scan([3.0, 5.0], math.pi / 2, obs, None, n=361)
    assert headed["ranges"][180] == pytest.approx(5.0)


def test_emulated_scan_no_return_and_too_close_read_inf():
    obs = ObstacleSet.from_polygons([], SPEC.replace(arena_walls=False))
    assert np.all(np.isinf(emulate_rplidar_scan([0, 0], 0.0, obs, None, n=100)["ranges"]))
    near = emulate_rplidar_scan([0, 0], 0.0, obs, [[0.6, 0.0, 0.5]], n=361)["ranges"]
    assert np.isinf(near[180])  # hit at 0.1 m < range_min 0.15: the driver publishes inf
    far = emulate_rplidar_scan([0, 0], 0.0, obs, [[13.0, 0.0, 0.5]], n=361)["ranges"]
    assert np.isinf(far[180])  # beyond range_max 12 m
    assert emulate_rplidar_scan([0, 0], 0.0, obs, [[3.0, 0.0, 0.5]], n=361)["ranges"][180] \
        == pytest.approx(2.5)


@pytest.mark.parametrize("n", [0, 1, 2.5, True])
def test_emulated_scan_rejects_bad_count(n):
    with pytest.raises(ScanError):
        emulate_rplidar_scan([0, 0], 0.0, ObstacleSet.from_polygons([], SPEC), None, n=n)
