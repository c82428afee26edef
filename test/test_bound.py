"""Tests of the efficiency upper bound (mrnav_ros.evaluation.bound, ``mrnav-bound``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from mrnav_ros.core.guide import STRETCH, GuideConfig, cost_to_go
from mrnav_ros.core.scenarios import Scenario, load_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import prepare_scenes, run_episodes
from mrnav_ros.evaluation.bound import (
    efficiency_bound,
    main,
    robot_path_lengths,
    summarize_bounds,
)
from mrnav_ros.evaluation.controllers import GuidedController

SPEC = TeamSpec()
SOLO = TeamSpec(n_robots=1)
STEP = SPEC.v_max * SPEC.dt


def straight_steps(dist: float) -> int:
    """Steps of a team that drives its centroid straight at v_max (test_evaluate's closed form)."""
    return math.ceil((dist - SPEC.goal_eps) / STEP - 1e-9)


def triangle(centroid: tuple[float, float], side: float = 1.6) -> np.ndarray:
    tri = np.array([[0.0, 0.0], [side, 0.0], [side / 2, side * math.sqrt(3) / 2]])
    return tri - tri.mean(axis=0) + np.asarray(centroid)


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def test_sixteen_neighbours_stay_within_their_stretch_of_the_straight_line() -> None:
    free = np.ones((60, 60), dtype=bool)
    res = 0.1
    cost16 = cost_to_go(free, (0, 0), res, neighbours=16)
    cost8 = cost_to_go(free, (0, 0), res)
    i, j = np.meshgrid(np.arange(60), np.arange(60), indexing="ij")
    euclid = np.hypot(i, j) * res
    inside = euclid > 0
    for cost, n in ((cost16, 16), (cost8, 8)):
        ratio = cost[inside] / euclid[inside]
        assert ratio.min() >= 1.0 - 1e-9
        assert ratio.max() <= STRETCH[n] + 1e-9
        assert ratio.max() >= STRETCH[n] - 0.01  # the worst direction does occur
    assert cost16[2, 1] == pytest.approx(math.sqrt(5) * res)  # one knight move
    # A knight move needs the two cells its line crosses: with (1, 0) blocked, (2, 1) costs more.
    blocked = free.copy()
    blocked[1, 0] = False
    assert cost_to_go(blocked, (0, 0), res, neighbours=16)[2, 1] > math.sqrt(5) * res + 1e-9
    with pytest.raises(ValueError, match="neighbours"):
        cost_to_go(free, (0, 0), res, neighbours=4)


def test_open_arena_bound_is_the_straight_line_within_the_grid_slack() -> None:
    """No obstacles: straight at v_max is optimal; the bound may allow at most 2 steps fewer."""
    for start, goal in (((2.0, 5.0), (8.0, 5.0)), ((2.5, 2.5), (7.0, 7.3))):
        sc = Scenario("open", (), triangle(start), np.array(goal, dtype=float))
        b = efficiency_bound(sc, SPEC)
        dist = float(np.linalg.norm(np.array(start) - np.array(goal)))
        k = straight_steps(dist)
        assert b.start_dist == pytest.approx(dist)
        assert k - 2 <= b.min_steps <= k
        assert b.efficiency == pytest.approx(dist / SPEC.v_max / (b.min_steps * SPEC.dt))
        assert b.efficiency >= 1.0  # the straight-line lower bound of time is met or beaten


def test_wall_detour_matches_the_exact_shortest_path() -> None:
    """One robot, a wall across the line: the bound's steps bracket the exact detour's."""
    wall = box(4.9, 2.5, 5.1, 7.5)
    start, goal = np.array([2.0, 5.0]), np.array([8.0, 5.0])
    sc = Scenario("wall", (wall,), start[None, :], goal)
    # Exact shortest path of the disc's centre: round the wall grown by R, over the top (the
    # hull of start, goal and the grown wall has two equal chains by symmetry).
    grown = shapely.Polygon(wall).buffer(SOLO.radius, quad_segs=64)
    hull = shapely.MultiPoint([start, goal]).union(grown).convex_hull
    exact = hull.length / 2.0
    assert exact > 7.0  # a real detour (the straight line is 6 m)
    k_exact = math.ceil((exact - SOLO.goal_eps) / STEP - 1e-9)
    b = efficiency_bound(sc, SOLO)
    assert k_exact - 2 <= b.min_steps <= k_exact


def test_a_team_may_split_round_a_small_obstacle() -> None:
    """A 0.4 m post on the centroid's line: a wide team passes either side of it, so the
    bound equals the open arena's, while a path for the centroid itself must go round."""
    line = np.array([[2.0, 3.6], [2.0, 5.0], [2.0, 6.4]])
    goal = np.array([8.0, 5.0])
    post = box(4.8, 4.8, 5.2, 5.2)
    with_post = efficiency_bound(Scenario("post", (post,), line, goal), SPEC)
    without = efficiency_bound(Scenario("open", (), line, goal), SPEC)
    assert with_post.min_steps == without.min_steps
    # ... but robot 1 (in the middle) cannot go straight: its own path lengthens.
    _, lengths = robot_path_lengths(Scenario("post", (post,), line, goal), SPEC)
    _, open_lengths = robot_path_lengths(Scenario("open", (), line, goal), SPEC)
    cell = (int(goal[0] / 0.1), int(goal[1] / 0.1))
    assert lengths[1][cell] > open_lengths[1][cell] + 0.2


def test_unreachable_goal_has_no_bound() -> None:
    wall = box(4.9, 0.0, 5.1, 10.0)  # from border to border
    sc = Scenario("cut", (wall,), triangle((2.0, 5.0)), np.array([8.0, 5.0]))
    b = efficiency_bound(sc, SPEC)
    assert b.min_steps is None and math.isnan(b.efficiency)
    assert b.to_dict()["efficiency"] is None
    summary = summarize_bounds([b])
    assert math.isnan(summary["mean"])


def test_summary_best_share() -> None:
    from mrnav_ros.evaluation.bound import SceneBound

    bounds = [SceneBound(f"s{i}", 5.0, 20, e) for i, e in enumerate([0.5, 0.9, 1.0, 0.8])]
    s = summarize_bounds(bounds, keep=0.5)
    assert s["mean"] == pytest.approx(0.8)
    assert s["min"] == pytest.approx(0.5)
    assert s["best_share_mean"] == pytest.approx(0.95)  # the best 2 of 4


@pytest.mark.parametrize("kwargs", [{"resolution": 0.0}, {"resolution": float("nan")},
                                    {"resolution": True}, {"horizon": 0}, {"horizon": 2.5}])
def test_bad_settings_are_refused(kwargs: dict) -> None:
    sc = Scenario("open", (), triangle((2.0, 5.0)), np.array([8.0, 5.0]))
    with pytest.raises(ValueError, match="efficiency bound"):
        efficiency_bound(sc, SPEC, **kwargs)


def test_no_controller_beats_the_bound_on_the_named_scenes() -> None:
    """The shipped policy with guide points (it passes all five): each efficiency <= bound."""
    pytest.importorskip("onnxruntime")
    from mrnav_ros.evaluation.controllers import OnnxController

    scenes = prepare_scenes(SPEC, [], ["all"], seed=0)
    ctrl = GuidedController(OnnxController("models/mrnav_policy.onnx", SPEC), SPEC,
                            GuideConfig())
    episodes = run_episodes(ctrl, scenes, SPEC)
    wins = [e for e in episodes if e.record.status.name == "SUCCESS"]
    assert len(wins) >= 4
    for e, (_, sc) in zip(episodes, scenes, strict=True):
        if e in wins:
            b = efficiency_bound(sc, SPEC)
            assert e.record.steps >= b.min_steps, sc.name
            assert e.record.efficiency(SPEC) <= b.efficiency + 1e-12, sc.name


def test_cli_writes_bounds_and_compares_a_results_file(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    groove = load_scenario("groove", SPEC)
    results = {"methods": [{"name": "fake", "models": [{"name": "m", "episodes": [
        {"scene": "groove", "status": "SUCCESS", "efficiency": 0.5},
        {"scene": "groove", "status": "TIMEOUT", "efficiency": None},
        {"scene": "elsewhere", "status": "SUCCESS", "efficiency": 0.9}]}]}]}
    res_path = tmp_path / "results.json"
    res_path.write_text(json.dumps(results))
    assert main(["--scenes", "groove", "--results", str(res_path), "--out",
                 str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "groove" in out and "1 successes" in out
    doc = json.loads((tmp_path / "b" / "bound.json").read_text())
    expect = efficiency_bound(groove, SPEC)
    assert doc["scenes"][0]["min_steps"] == expect.min_steps
    (row,) = doc["comparison"]
    assert row["successes"] == 1 and row["efficiency"] == 0.5
    assert row["share"] == pytest.approx(0.5 / expect.efficiency)


@pytest.mark.parametrize("argv, message", [
    ([], "no scenes"),
    (["--scenes", "no_such_scene"], "no_such_scene"),
    (["--scenes", "groove", "--results", "/nonexistent/results.json"], "results.json"),
    (["--scenes", "groove", "--keep", "0"], "--keep"),
])
def test_cli_refuses_bad_input(argv: list[str], message: str,
                               capsys: pytest.CaptureFixture) -> None:
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_cli_refuses_a_corrupt_results_file(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "results.json"
    bad.write_text("{not json")
    assert main(["--scenes", "groove", "--results", str(bad)]) == 2
    assert "mrnav-bound" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["[1, 2]", '{"methods": [{"models": [{"episodes": [7]}]}]}'])
def test_cli_refuses_a_results_file_of_another_shape(text: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "results.json"
    bad.write_text(text)
    assert main(["--scenes", "groove", "--results", str(bad)]) == 2
    assert "not an mrnav-eval results file" in capsys.readouterr().err


def test_reachable_centroids_is_the_minkowski_sum_of_the_reachable_cells() -> None:
    from mrnav_ros.evaluation.bound import reachable_centroids

    lengths = np.full((2, 4, 4), np.inf)
    lengths[0, 0, 0], lengths[0, 1, 0] = 0.0, 0.3   # robot 0: (0, 0) now, (1, 0) after 0.3 m
    lengths[1, 3, 2], lengths[1, 3, 3] = 0.1, 0.5   # robot 1: (3, 2), then (3, 3)
    got = reachable_centroids(lengths, 0.3)
    assert got.shape == (7, 7)
    assert sorted(map(tuple, np.argwhere(got))) == [(3, 2), (4, 2)]
    got = reachable_centroids(lengths, 1.0)
    assert sorted(map(tuple, np.argwhere(got))) == [(3, 2), (3, 3), (4, 2), (4, 3)]
    assert not reachable_centroids(lengths, 0.05).any()  # robot 1 cannot stand anywhere yet
