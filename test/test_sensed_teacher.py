"""The map-free teacher (mrnav_ros.sim.sensed_teacher) and its map (mrnav_ros.sim.sensed_map)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.lidar import cast_rays
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.sensed_map import CLEARANCE_CAP, RAYS, SensedMap
from mrnav_ros.sim.sensed_teacher import SensedTeacherFields, coarsened, refined

SPEC = TeamSpec()


def _scene(*obstacles: np.ndarray) -> Scenario:
    return Scenario("t", tuple(obstacles), np.array([[1.5, 5.0], [2.5, 5.6], [2.5, 4.4]]),
                    np.array([8.5, 5.0]))


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _hits(scenario: Scenario, positions: np.ndarray) -> np.ndarray:
    """The oracle: every robot's rays' first hits on obstacles (not teammates), ``(K, 2)``."""
    obstacles = ObstacleSet.from_polygons(scenario.obstacles, SPEC)
    angles = np.arange(RAYS) * (2 * math.pi / RAYS)
    out = []
    for i, p in enumerate(positions):
        mates = np.array([[*q, SPEC.radius] for j, q in enumerate(positions) if j != i])
        walls = cast_rays(p, angles, obstacles.segments, None, SPEC.lidar_range)
        both = cast_rays(p, angles, obstacles.segments, mates, SPEC.lidar_range)
        keep = np.isfinite(walls) & (walls <= both + 1e-9)
        out.append(p + walls[keep, None] * np.stack([np.cos(angles), np.sin(angles)], 1)[keep])
    return np.concatenate(out)


def test_clearance_is_the_distance_to_the_sensed_hits() -> None:
    """The incremental grid equals the brute-force distance to the rays' hits (or the border)."""
    sc = _scene(_box(4.5, 3.0, 5.0, 7.0), _box(5.5, 1.0, 6.0, 3.0))
    smap = SensedMap(SPEC, 1)
    smap.assign(0, sc)
    path = [sc.starts, sc.starts + [0.8, 0.3], sc.starts + [1.0, -1.5]]
    for pos in path:
        smap.sense(pos[None])
    hits = np.concatenate([_hits(sc, pos) for pos in path])
    res, m = smap.resolution, smap.m
    c = (np.arange(m) + 0.5) * res
    x, y = np.meshgrid(c, c, indexing="ij")
    border = np.minimum(np.minimum(x, 10 - x), np.minimum(y, 10 - y)) - SPEC.radius
    dist = np.hypot(x[..., None] - hits[:, 0], y[..., None] - hits[:, 1]).min(-1) - SPEC.radius
    want = np.minimum(np.minimum(border, dist), CLEARANCE_CAP)
    # A sub-cell's first hit stands for the others in it: within half a sub-cell's diagonal.
    assert np.abs(smap.clearance[0] - want).max() <= 0.5 * math.hypot(res / 2, res / 2) + 1e-6
    assert smap.clearance[0].min() < 0  # the boxes' faces were seen


def test_rays_stop_at_the_first_hit_and_teammates_hide_what_is_behind() -> None:
    front = _box(3.5, 4.0, 3.7, 6.0)
    behind = _box(4.2, 4.5, 4.4, 5.5)  # within 2 m of the robots, but behind the front box
    smap = SensedMap(SPEC, 1)
    smap.assign(0, _scene(front, behind))
    smap.sense(np.array([[[2.5, 5.0], [2.0, 6.5], [2.0, 3.5]]]))
    res = smap.resolution
    seen = np.argwhere(smap.seen[0]) * (res / 2) + res / 4
    assert (seen[:, 0] < 3.8).all() and (np.abs(seen[:, 0] - 3.5) < 0.1).any()
    # A teammate between a robot and the box hides it from that robot (one map per robot).
    box = slice(int(3.0 / (res / 2)), None)  # the sub-cells right of x = 3 m
    for shield, seen_by_0 in (([2.9, 5.0], False), ([0.5, 1.5], True)):
        own = SensedMap(SPEC, 1, mode="own")
        own.assign(0, _scene(front))
        own.sense(np.array([[[2.0, 5.0], shield, [0.5, 8.5]]]))
        assert own.seen[0][box].any() == seen_by_0
        assert own.seen[1][box].any() == (not seen_by_0)  # the shield itself sees it


def test_an_obstacle_no_robot_has_sensed_does_not_change_the_label() -> None:
    """The teacher's labels depend only on what the team's rays have hit."""
    near = _box(4.0, 3.0, 4.5, 7.0)
    far = _box(7.0, 2.0, 7.5, 8.0)  # beyond every robot's 2 m
    labels = []
    for scene in (_scene(near), _scene(near, far)):
        teacher = SensedTeacherFields(SPEC, 1)
        teacher.assign(0, scene)
        pos = (scene.starts + [0.8, 0.0])[None]
        labels.append([teacher.actions(pos + k * np.array([0.2, 0.0]), np.zeros((1, 3)))
                       for k in range(3)])
    np.testing.assert_array_equal(np.array(labels[0]), np.array(labels[1]))
    assert np.abs(np.array(labels[0])).max() > 0.1  # the team is moving


def test_plans_again_only_when_new_surface_cuts_the_plan() -> None:
    teacher = SensedTeacherFields(SPEC, 1)
    empty = _scene()
    teacher.assign(0, empty)
    for _ in range(12):
        teacher.actions(empty.starts[None], np.zeros((1, 3)))
    assert teacher.replans[0] == 1  # nothing new is sensed: the first plan stands
    wall = _scene(_box(3.4, 2.0, 3.8, 8.0))
    teacher.assign(0, wall)
    teacher.actions(wall.starts[None], np.zeros((1, 3)))
    teacher.actions((wall.starts + [0.4, 0.0])[None], np.zeros((1, 3)))
    assert teacher.replans[0] == 1
    for k in range(1, 8):  # approach the wall: it cuts the straight route
        teacher.actions((wall.starts + [0.15 * k, 0.0])[None], np.zeros((1, 3)))
    assert teacher.replans[0] >= 2


def test_coarse_fields_keep_every_fine_gap_open() -> None:
    clear = np.full((10, 10), -1.0, np.float32)
    clear[4, :] = 0.05  # a one-cell corridor
    coarse = coarsened(clear, 2)
    assert coarse.shape == (5, 5) and (coarse[2, :] >= 0).all()
    cost = np.arange(25, dtype=np.float32).reshape(1, 5, 5)
    fine = refined(cost, 2)
    assert fine.shape == (1, 10, 10)
    assert fine[0, 0, 0] == pytest.approx(0.0) and fine[0, 9, 9] == pytest.approx(24.0)
    assert fine[0, 1, 1] == pytest.approx(0.75 * 0 + 0.25 * 5 + 0.25 * 1)  # bilinear
    cost[0, 4, 4] = np.inf
    assert np.isfinite(refined(cost, 2)[0, :8, :8]).all()


def test_sensing_refuses_a_wrong_shape_and_a_plan() -> None:
    teacher = SensedTeacherFields(SPEC, 2)
    with pytest.raises(ValueError, match="positions"):
        teacher.map.sense(np.zeros((1, 3, 2)))
    with pytest.raises(ValueError, match="needs the map"):
        teacher.assign(0, _scene(), plan=np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="sensing"):
        SensedTeacherFields(SPEC, 1, sensing="map")


def test_own_sensing_gives_each_robot_the_label_of_its_own_map() -> None:
    """With ``own``, robot i's label is the team teacher's for robot i on robot i's map."""
    scene = _scene(_box(3.6, 3.0, 4.0, 7.0))
    own = SensedTeacherFields(SPEC, 1, sensing="own")
    own.assign(0, scene)
    pos = (scene.starts + [0.5, 0.0])[None]
    out = own.actions(pos, np.zeros((1, 3)))
    assert out.shape == (1, 3, 2)
    for i in range(SPEC.n_robots):  # a team teacher fed robot i's map alone
        alone = SensedTeacherFields(SPEC, 1)
        alone.assign(0, scene)
        alone.map.sense(pos)  # fills the map, to be replaced by robot i's own
        alone.map.seen[0], alone.map.clearance[0] = own.map.seen[i], own.map.clearance[i]
        alone._plan(0, pos[0], place=True)
        from mrnav_ros.sim.teacher import teacher_actions

        ref = teacher_actions(pos, np.zeros((1, 3)), alone.slots, alone.cost,
                              alone.map.clearance, SPEC, alone.config, alone.fixed)
        np.testing.assert_allclose(out[0, i], ref[0, i], atol=1e-6)
    assert not np.array_equal(own.map.clearance[0], own.map.clearance[1])  # maps differ
