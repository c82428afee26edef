"""The map-aware distillation teacher (mrnav_ros.sim.teacher) and its evaluation controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.observation import body_to_world
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.core.suites import evaluation_suite
from mrnav_ros.sim.teacher import TeacherConfig, teacher_actions
from mrnav_ros.sim.teacher_fields import TeacherFields, clearance_grid, scene_fields

SPEC = TeamSpec()


@pytest.fixture(scope="module")
def scenes() -> list[Scenario]:
    return evaluation_suite("random100", SPEC)[:4]


def _open_scene(starts: np.ndarray, goal: tuple[float, float]) -> Scenario:
    return Scenario("open", (), np.asarray(starts, float), np.asarray(goal, float))


def test_labels_are_finite_and_within_v_max_anywhere(scenes: list[Scenario]) -> None:
    # Any state: robots inside obstacles, on top of each other, at the border, far apart.
    rng = np.random.default_rng(0)
    fields = TeacherFields(SPEC, len(scenes))
    for i, sc in enumerate(scenes):
        fields.assign(i, sc)
    for _ in range(50):
        pos = rng.uniform(0.0, SPEC.arena_size, (len(scenes), SPEC.n_robots, 2))
        pos[:, 1] = np.where(rng.random((len(scenes), 1)) < 0.2, pos[:, 0], pos[:, 1])
        head = rng.uniform(-math.pi, math.pi, (len(scenes), SPEC.n_robots))
        a = fields.actions(pos, head)
        assert a.shape == (len(scenes), SPEC.n_robots, 2) and a.dtype == np.float32
        assert np.isfinite(a).all()
        assert (np.linalg.norm(a, axis=-1) <= SPEC.v_max + 1e-5).all()


def test_labels_are_body_frame_commands() -> None:
    # The same world-frame command whatever the headings.
    sc = _open_scene([[2.0, 2.0], [3.5, 2.0], [2.75, 3.3]], (7.0, 7.0))
    fields = TeacherFields(SPEC, 1)
    fields.assign(0, sc)
    pos = np.asarray(sc.starts)[None]
    world = [body_to_world(fields.actions(pos, h[None]).astype(np.float64), h[None])
             for h in (np.zeros(3), np.array([0.3, -2.0, 3.0]))]
    np.testing.assert_allclose(world[0], world[1], atol=1e-5)


def test_open_space_team_drives_at_full_speed_towards_the_goal() -> None:
    sc = _open_scene([[2.0, 2.0], [3.5, 2.0], [2.75, 3.3]], (7.0, 7.0))
    fields = TeacherFields(SPEC, 1)
    fields.assign(0, sc)
    a = fields.actions(np.asarray(sc.starts)[None], np.zeros((1, 3)))[0]
    speed = np.linalg.norm(a, axis=-1)
    assert speed.max() == pytest.approx(SPEC.v_max, rel=1e-4)
    to_goal = np.asarray(sc.goal) - np.asarray(sc.starts)
    cos = (a * to_goal).sum(-1) / speed / np.linalg.norm(to_goal, axis=-1)
    assert (cos > math.cos(math.radians(45))).all()
    # The centroid (what the goal test watches) closes on the goal at >= 0.8 v_max.
    u = np.asarray(sc.goal) - np.asarray(sc.starts).mean(axis=0)
    assert a.mean(axis=0) @ (u / np.linalg.norm(u)) >= 0.8 * SPEC.v_max


def test_closed_loop_reaches_the_goal_without_collision_in_open_space() -> None:
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    sc = _open_scene([[2.0, 2.0], [3.5, 2.0], [2.75, 3.3]], (7.0, 7.5))
    world = BatchedWorld(SPEC, 1, scenes=SceneSource.from_scenarios([sc]), horizon=100,
                         auto_reset=False)
    world.reset(seed=0)
    fields = TeacherFields(SPEC, 1)
    fields.assign(0, sc)
    for _ in range(100):
        out = world.step(fields.actions(world.positions, world.headings))
        if out.done[0]:
            break
    assert out.done[0] and int(out.status[0]) == 1  # SUCCESS


def test_fields_keep_clearance_and_place_the_team_on_the_goal(scenes: list[Scenario]) -> None:
    for sc in scenes:
        f = scene_fields(sc, SPEC)
        m = f.clearance.shape[0]
        assert f.cost.shape == (SPEC.n_robots, m, m)
        np.testing.assert_allclose(f.slots.mean(axis=0), sc.goal, atol=1e-9)
        # Every place keeps the configured air (or all sit on the goal where none fits).
        idx = np.clip(np.floor(f.slots / 0.1).astype(int), 0, m - 1)
        air = f.clearance[idx[:, 0], idx[:, 1]]
        assert (air >= TeacherConfig().slot_clearance).all() or np.allclose(f.slots, sc.goal)
        # The start cells connect to every place.
        si = np.floor(np.asarray(sc.starts) / 0.1).astype(int)
        assert np.isfinite(f.cost[:, si[:, 0], si[:, 1]]).all()


def test_clearance_grid_is_the_distance_to_the_nearest_obstacle_less_r() -> None:
    box = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    sc = Scenario("box", (box,), np.array([[1.0, 1.0], [2.0, 1.0], [1.5, 2.0]]),
                  np.array([8.0, 8.0]))
    c = clearance_grid(sc, SPEC, 0.1)
    # Cell (30, 50) has centre (3.05, 5.05): 0.95 from the box, 3.05 from the border.
    assert c[30, 50] == pytest.approx(0.95 - SPEC.radius)
    assert c[50, 50] == pytest.approx(-SPEC.radius)  # inside
    assert c[0, 50] == pytest.approx(0.05 - SPEC.radius)  # at the border


def test_a_plan_fixes_places_and_assignment() -> None:
    sc = _open_scene([[2.0, 2.0], [3.5, 2.0], [2.75, 3.3]], (7.0, 7.0))
    # A plan that sends robot 0 to the place robot 2 would take by the cheapest assignment.
    plan = np.stack([np.asarray(sc.starts),
                     np.array([[7.6, 7.6], [6.7, 6.2], [6.7, 7.2]])])
    f = scene_fields(sc, SPEC, plan=plan)
    assert f.fixed
    np.testing.assert_allclose(f.slots, plan[-1])
    with pytest.raises(ValueError, match="plan"):
        scene_fields(sc, SPEC, plan=plan[:, :2])


def test_teacher_actions_checks_shapes(scenes: list[Scenario]) -> None:
    f = scene_fields(scenes[0], SPEC)
    with pytest.raises(ValueError, match="shapes"):
        teacher_actions(np.zeros((1, 2, 2)), np.zeros((1, 3)), f.slots[None], f.cost[None],
                        f.clearance[None], SPEC, TeacherConfig())


@pytest.mark.parametrize("override", [{"gain": 0.0}, {"spacing": -1.0},
                                      {"lookahead": float("nan")}, {"slot_sides": ()},
                                      {"resolution": 2.0}])
def test_config_rejects_meaningless_values(override: dict) -> None:
    with pytest.raises(ConfigError, match="TeacherConfig"):
        TeacherConfig(**override)


def test_field_cache_is_used_per_scene_key(scenes: list[Scenario]) -> None:
    fields = TeacherFields(SPEC, 2)
    fields.assign(0, scenes[0], key=7)
    fields.assign(1, scenes[0], key=7)
    assert fields.computed == 1
    np.testing.assert_array_equal(fields.cost[0], fields.cost[1])


def test_teacher_controller_runs_through_the_evaluator() -> None:
    from mrnav_ros.episodes.run import prepare_scenes, run_episodes
    from mrnav_ros.evaluation.controllers import TeacherController

    scenes = prepare_scenes(SPEC, [], ["block"], seed=0)
    results = run_episodes(TeacherController(SPEC), scenes, SPEC)
    assert [r.record.success for r in results] == [True]


# ------------------------------------------------------- the map-free reference (sensed map)
def _wall_scene() -> Scenario:
    """A wall across x in [6, 6.4], y in [2, 8]; the team starts near x = 2."""
    wall = np.array([[6.0, 2.0], [6.4, 2.0], [6.4, 8.0], [6.0, 8.0]])
    return Scenario("wall", (wall,), np.array([[1.0, 5.0], [2.0, 5.8], [2.0, 4.2]]),
                    np.array([8.5, 5.0]))


def test_sensed_teacher_reaches_the_goal_round_a_wall_it_discovers() -> None:
    from mrnav_ros.episodes.run import run_episodes
    from mrnav_ros.evaluation.seen_teacher import SensedTeacherController

    sc = _wall_scene()
    sc = Scenario(sc.name, sc.obstacles, sc.starts, sc.goal, headings=np.zeros(3))
    ctrl = SensedTeacherController(SPEC, sensing="seen")
    (result,) = run_episodes(ctrl, [("named", sc)], SPEC)
    assert result.record.success
    assert ctrl.recomputed >= 3  # fields rebuilt as the wall came into view
    straight = np.hypot(*(sc.goal - sc.starts.mean(axis=0))) / (SPEC.v_max * SPEC.dt)
    assert result.record.steps > straight + 2  # it had to go round what it found
    with pytest.raises(ValueError, match="sensing"):
        SensedTeacherController(SPEC, sensing="map")


@pytest.mark.parametrize("limit", [math.inf, 3.8, 0.4])
def test_route_distance_is_the_distance_to_the_nearest_route_sample(limit: float) -> None:
    from mrnav_ros.sim.teacher_fields import polyline_distance

    rng = np.random.default_rng(7)
    centres = (np.arange(40) + 0.5) * 0.25
    x, y = np.meshgrid(centres, centres, indexing="ij")
    routes = [rng.uniform(0, 10, (12, 2)),
              5.0 + np.cumsum(rng.choice([-0.25, 0.0, 0.25], (30, 2)), axis=0),  # grid steps
              np.repeat(rng.uniform(0, 10, (4, 2)), 2, axis=0),  # repeated points
              np.array([[3.0, 3.0], [3.0, 7.0]]), np.array([[1.0, 2.0]])]
    for route in routes:
        samples = [route[:1]]
        for a, b in zip(route[:-1], route[1:]):
            k = max(1, math.ceil(np.hypot(*(b - a)) / 0.1))
            samples.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
        want = np.full(x.shape, limit)
        for p in np.vstack(samples):
            want = np.minimum(want, np.hypot(x - p[0], y - p[1]))
        got = polyline_distance(centres, route, 0.1, limit)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert (got < limit).any()


def test_fields_are_those_of_full_searches_for_each_place(scenes: list[Scenario]) -> None:
    """The route search stops at the start and the places share one nearest-free search;
    neither changes a field."""
    from mrnav_ros.sim.geodesic import STEP_TABLE, fill_unfree, weighted_dijkstra
    from mrnav_ros.sim.teacher import descend
    from mrnav_ros.sim.teacher_fields import _nearest_cell, plan_fields, team_route

    cfg = TeacherConfig()
    res = cfg.resolution
    rng = np.random.default_rng(3)
    for scene in scenes:
        clear = clearance_grid(scene, SPEC, res)
        clear[rng.random(clear.shape) < 0.2] = 3.0  # a partly sensed map
        weight = 1.0 + rng.uniform(0.0, 2.0, clear.shape)
        m = clear.shape[0]
        free = clear >= 0.0
        gi, gj = np.clip(np.floor(scene.goal / res).astype(int), 0, m - 1)
        free[gi, gj] = True
        cost = np.full((m, m), np.inf)
        weighted_dijkstra(free, int(gi), int(gj), res, STEP_TABLE, weight, cost)
        near = _nearest_cell(np.isfinite(cost), scene.start_centroid, res)
        path = np.empty((m * m, 2))
        count, _ = descend(cost, clear, STEP_TABLE, (near[0] + 0.5) * res, (near[1] + 0.5) * res,
                           float(scene.goal[0]), float(scene.goal[1]), res, np.inf, path)
        route = team_route(scene.start_centroid, scene.goal, clear, weight, res)
        np.testing.assert_array_equal(route[1:], path[:count])
        np.testing.assert_array_equal(route[0], (near + 0.5) * res)

        fields = plan_fields(clear, scene.goal, scene.start_centroid, SPEC, cfg)
        assert len(fields.slots) == SPEC.n_robots
        for k, slot in enumerate(fields.slots):
            free = clear >= 0.0
            si, sj = np.clip(np.floor(slot / res).astype(int), 0, m - 1)
            free[si, sj] = True
            alone = np.full((m, m), np.inf)
            weighted_dijkstra(free, int(si), int(sj), res, STEP_TABLE,
                              _route_weight(clear, fields.route, cfg), alone)
            fill_unfree(free, res, STEP_TABLE, alone)
            np.testing.assert_array_equal(fields.cost[k], alone.astype(np.float32))


def _route_weight(clear: np.ndarray, route: np.ndarray, cfg: TeacherConfig) -> np.ndarray:
    from mrnav_ros.sim.teacher_fields import polyline_distance

    air = np.clip(clear / cfg.clearance_pref, 0.0, 1.0)
    weight = 1.0 + cfg.clearance_weight * (1.0 - air) ** 2
    centres = (np.arange(clear.shape[0]) + 0.5) * cfg.resolution
    away = polyline_distance(centres, route, 0.5 * cfg.resolution, cfg.route_width + cfg.route_cap)
    return weight * (1.0 + cfg.route_weight * np.clip(away - cfg.route_width, 0.0, cfg.route_cap))
