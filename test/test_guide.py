"""Tests of the guide-point planner (mrnav_ros.core.guide) and the guided evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mrnav_ros.core.guide import GuideConfig, GuideField, GuidePlanner, cost_to_go, with_goal
from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import obs_slices, observe_team, world_to_body
from mrnav_ros.core.scenarios import Scenario, load_scenario, validate_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.episodes.run import run_episodes
from mrnav_ros.evaluation.controllers import GuidedController, TeamState
from mrnav_ros.evaluation.evaluate import main

SPEC = TeamSpec()
SOLO = TeamSpec(n_robots=1)
R2 = math.sqrt(2.0)
# The paper's groove (U open towards the start, goal behind its closed end), for one robot.
GROOVE = np.array([[4.5, 3.2], [7.0, 3.2], [7.0, 6.8], [4.5, 6.8], [4.5, 6.4], [6.6, 6.4],
                   [6.6, 3.6], [4.5, 3.6]])


def solo_groove() -> Scenario:
    return validate_scenario(Scenario("solo_groove", (GROOVE,), np.array([[1.7, 5.0]]),
                                      np.array([8.5, 5.0]), headings=np.array([0.7])), SOLO)


def test_cost_to_go_matches_hand_computed_grid():
    free = np.ones((5, 5), dtype=bool)
    cost = cost_to_go(free, (0, 0), 0.5)
    assert cost[0, 0] == 0.0
    assert cost[2, 2] == pytest.approx(2 * R2 * 0.5)
    assert cost[4, 1] == pytest.approx((3 + R2) * 0.5)
    # A wall in row 2 with one gap at column 4: going around costs the detour.
    free[2, :4] = False
    cost = cost_to_go(free, (0, 0), 1.0)
    assert np.isinf(cost[2, :4]).all()
    # Through the gap: (0,0) -> (1,4) is 1 diagonal + 3 straight steps, then down to (2,4).
    # The diagonal (1,3) -> (2,4) would cut past the blocked (2,3): not allowed.
    assert cost[2, 4] == pytest.approx(4 + R2)
    # Then (3,4), and (3,4) -> (4,0) is again 1 diagonal + 3 straight.
    assert cost[4, 0] == pytest.approx(cost[2, 4] + 4 + R2)
    # Two free cells that touch only at a corner between blocked cells are not connected.
    diag = np.array([[True, False], [False, True]])
    assert np.isinf(cost_to_go(diag, (0, 0), 1.0)[1, 1])


def test_groove_path_keeps_clearance_and_avoids_the_dead_end():
    sc = load_scenario("groove", SPEC)
    field = GuideField(sc, SPEC)
    path = field.path_from(sc.start_centroid, length=100.0)
    assert np.array_equal(path[-1], sc.goal)
    poly = shapely.Polygon(sc.obstacles[0])
    clearance = shapely.distance(shapely.points(path[:-1]), poly)
    assert clearance.min() >= SPEC.radius + field.config.margin - 1e-9
    # The path goes round the groove, never into its cavity (x 4.5-6.6, y 3.6-6.4).
    inside = (path[:, 0] > 4.5) & (path[:, 0] < 6.6) & (np.abs(path[:, 1] - 5.0) < 1.4)
    assert not inside.any()
    # Its length is the field's cost-to-go, longer than the straight line.
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    start = field._start_cell(sc.start_centroid)
    # (its last cell centre is replaced by the goal itself, within the goal's cell)
    assert abs(length - field.cost[start]) <= field.res * R2 / 2
    assert length > np.linalg.norm(sc.start_centroid - sc.goal) + 1.0


def test_guide_point_is_lookahead_along_the_path_or_the_goal():
    sc = load_scenario("groove", SPEC)
    cfg = GuideConfig(lookahead=2.0, line_of_sight=False)
    field = GuideField(sc, SPEC, cfg)
    path = field.path_from(sc.start_centroid)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert 2.0 <= steps.sum() < 2.0 + R2 * cfg.resolution + 1e-9
    assert np.array_equal(field.guide_point(sc.start_centroid), path[-1])
    near = sc.goal + np.array([1.0, 0.5])
    assert np.array_equal(field.guide_point(near), sc.goal)
    # A centroid inside the obstacle starts from the nearest cell that reaches the goal.
    inside = np.array([6.8, 5.0])
    i, j = field._start_cell(inside)
    assert np.isfinite(field.cost[i, j])
    assert np.linalg.norm((np.array([i, j]) + 0.5) * field.res - inside) < 0.9
    with pytest.raises(ValueError, match="finite"):
        field.guide_point([np.nan, 1.0])


def test_line_of_sight_guide_points_never_cut_a_corner():
    sc = load_scenario("corridor_with_corners", SPEC)
    seeing = GuideField(sc, SPEC)
    blind = GuideField(sc, SPEC, GuideConfig(line_of_sight=False))
    assert seeing.config.line_of_sight
    path = seeing.path_from(sc.start_centroid, length=100.0)
    cut = 0
    for c in path[:-1:3]:
        g = seeing.guide_point(c)
        start = (np.array(seeing._start_cell(c)) + 0.5) * seeing.res
        # Visible from the start cell, unless every visible point lay inside 2 eps_g of the
        # centroid: then it is the first path point beyond that.
        assert seeing.visible(start, g) or \
            np.linalg.norm(g - c) < 2 * SPEC.goal_eps + R2 * seeing.res
        # It lies on the lookahead stretch of the path.
        stretch = seeing.path_from(c)
        assert np.min(np.linalg.norm(stretch - g, axis=1)) < 1e-9
        cut += not blind.visible(start, blind.guide_point(c))
    assert cut > 0  # without it, some guide points lie behind a corner
    # visible() itself: through the corridor's wall is not visible, along free cells is.
    assert not seeing.visible([1.4, 2.5], [8.5, 7.5])
    assert seeing.visible(path[0], path[1])


def test_guide_point_is_the_goal_or_outside_the_goal_zone():
    rng = np.random.default_rng(0)
    for name in ("corridor_with_corners", "gear", "narrow_passageway"):
        sc = load_scenario(name, SPEC)
        field = GuideField(sc, SPEC)
        for c in rng.uniform(0.3, 9.7, (300, 2)):
            g = field.guide_point(c)
            assert np.array_equal(g, sc.goal) or \
                np.linalg.norm(g - c) >= 2 * SPEC.goal_eps - 1e-12, (name, c, g)


def test_unreachable_goal_falls_back_to_the_goal():
    # Four overlapping walls enclose the goal: the grid cannot reach it from outside.
    walls = tuple(np.array(w, dtype=float) for w in (
        [[6.0, 6.0], [9.0, 6.0], [9.0, 6.3], [6.0, 6.3]], [[6.0, 8.7], [9.0, 8.7], [9.0, 9.0],
                                                           [6.0, 9.0]],
        [[6.0, 6.0], [6.3, 6.0], [6.3, 9.0], [6.0, 9.0]], [[8.7, 6.0], [9.0, 6.0], [9.0, 9.0],
                                                           [8.7, 9.0]]))
    sc = Scenario("walled", walls, np.array([[2.0, 2.0]]), np.array([7.5, 7.5]))
    field = GuideField(sc, SOLO)
    assert not field.reachable
    assert np.array_equal(field.guide_point([2.0, 2.0]), sc.goal)
    assert field.reaches([7.3, 7.6])  # inside, the goal is a short path away
    assert np.array_equal(field.guide_point([7.3, 7.6]), sc.goal)
    assert load_scenario("groove", SPEC).name == "groove"
    assert GuideField(load_scenario("groove", SPEC), SPEC).reachable


def test_guide_config_refuses_bad_values():
    for kwargs in ({"lookahead": 0.0}, {"lookahead": math.nan}, {"margin": -0.1},
                   {"resolution": 0.0}, {"resolution": 2.0}, {"lookahead": True},
                   {"line_of_sight": 1}):
        with pytest.raises(ConfigError, match="guide points"):
            GuideConfig(**kwargs)


def test_with_goal_matches_the_observation_definition():
    rng = np.random.default_rng(3)
    pos = rng.uniform(1, 9, (4, 3, 2))
    head = rng.uniform(-math.pi, math.pi, (4, 3))
    vel = rng.uniform(-0.5, 0.5, (4, 3, 2))
    ranges = rng.uniform(0.3, 2.0, (4, 3, SPEC.n_beams))
    goal, guide = rng.uniform(1, 9, (4, 2)), rng.uniform(1, 9, (4, 2))
    obs = observe_team(pos, head, vel, goal, ranges, spec=SPEC)
    out = with_goal(obs, pos, head, guide, SPEC)
    want = observe_team(pos, head, vel, guide, ranges, spec=SPEC)
    np.testing.assert_allclose(out, want, atol=1e-5)
    g = obs_slices(SPEC).goal
    keep = np.ones(SPEC.obs_dim, bool)
    keep[g] = False
    assert np.array_equal(out[..., keep], obs[..., keep])
    assert not np.allclose(out[..., g], obs[..., g])
    with pytest.raises(ValueError, match="with_goal"):
        with_goal(obs, pos, head, guide[:2], SPEC)


class GoalSeeker:
    """Test oracle: each robot drives at v_max straight at the goal it observes (o_g)."""

    name = "seeker"
    deterministic = True
    safety = None

    def __init__(self, spec: TeamSpec) -> None:
        self.spec = spec

    def reset(self, scenarios):
        pass

    def act(self, observations, state=None):
        g = np.asarray(observations)[..., obs_slices(self.spec).goal].astype(np.float64)
        norm = np.linalg.norm(g, axis=-1, keepdims=True)
        return g / np.maximum(norm, 1e-9) * np.minimum(norm / self.spec.dt, self.spec.v_max)


def test_guided_seeker_passes_the_groove_that_traps_it_alone():
    sc = solo_groove()
    scenes = [("test", sc)]
    alone = run_episodes(GoalSeeker(SOLO), scenes, SOLO, horizon=120)[0]
    assert alone.record.status == EpisodeStatus.COLLISION  # straight into the closed end
    guided_ctl = GuidedController(GoalSeeker(SOLO), SOLO, GuideConfig(lookahead=0.5, margin=0.3))
    guided = run_episodes(guided_ctl, scenes, SOLO, horizon=120)[0]
    assert guided.record.status == EpisodeStatus.SUCCESS
    assert np.linalg.norm(guided.trajectory[-1].mean(axis=0) - sc.goal) <= SOLO.goal_eps
    assert guided_ctl.last_guide.shape == (1, 2)


def test_guided_controller_single_team_and_errors():
    sc = solo_groove()
    ctl = GuidedController(GoalSeeker(SOLO), SOLO)
    obs = np.zeros((1, SOLO.obs_dim), np.float32)
    state = TeamState(sc.starts.copy(), sc.headings.copy(), sc.goal.copy())
    with pytest.raises(RuntimeError, match="reset"):
        ctl.act(obs, state)
    ctl.reset(sc)
    with pytest.raises(ValueError, match="team state"):
        ctl.act(obs, None)
    a = ctl.act(obs, state)
    assert a.shape == (1, 2)
    want = world_to_body(ctl.last_guide - sc.starts[0], sc.headings[0])
    np.testing.assert_allclose(a[0] / np.linalg.norm(a[0]), want / np.linalg.norm(want),
                               atol=1e-6)
    assert GuidePlanner([sc], SOLO).guide_points(sc.starts[None]).shape == (1, 2)


def test_eval_cli_records_guide_points(tmp_path):
    out = tmp_path / "ev"
    assert main(["--policy", "models/mrnav_policy.onnx", "--scenes", "groove", "--guide-points",
                 "--guide-lookahead", "1.5", "--no-figures", "--out", str(out)]) == 0
    import json
    doc = json.loads((out / "results.json").read_text())
    assert doc["methods"][0]["guide_points"] == {"lookahead": 1.5, "margin": 0.1,
                                                 "resolution": 0.1, "line_of_sight": True,
                                                 "source": "map"}
    assert "guide points from a planner" in (out / "results.md").read_text()
    assert main(["--policy", "models/mrnav_policy.onnx", "--scenes", "groove",
                 "--no-figures", "--out", str(tmp_path / "plain")]) == 0
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())
    assert plain["methods"][0]["guide_points"] is None
    assert main(["--policy", "models/mrnav_policy.onnx", "--scenes", "groove", "--guide-points",
                 "--guide-lookahead", "0", "--out", str(tmp_path / "bad")]) == 2


def test_guided_trajectory_figures_draw_the_plan(tmp_path):
    from mrnav_ros.core.figures import render_scene

    out = tmp_path / "ev"
    assert main(["--policy", "models/mrnav_policy.onnx", "--scenes", "groove", "--guide-points",
                 "--out", str(out)]) == 0
    png = out / "figures" / "traj_policy_mrnav_policy_groove.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
    sc = load_scenario("groove", SPEC)
    plan = GuideField(sc, SPEC).path_from(sc.start_centroid, length=math.inf)
    assert np.array_equal(plan[-1], sc.goal)
    assert render_scene(tmp_path / "p.png", sc, SPEC, plan=plan).is_file()
    with pytest.raises(ValueError, match="plan"):
        render_scene(tmp_path / "bad.png", sc, SPEC, plan=np.zeros((3, 3)))
