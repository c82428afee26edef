"""Tests of the centralized reference planner (mrnav_ros.baselines.planner, ``--planner``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from mrnav_ros.baselines.planner import PlannerConfig, PlannerController, plan_team
from mrnav_ros.core.collision import robots_collide
from mrnav_ros.core.metrics import EpisodeStatus as Status
from mrnav_ros.core.scenarios import Scenario, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.episodes.run import run_episodes
from mrnav_ros.evaluation.bound import efficiency_bound
from mrnav_ros.evaluation.controllers import TeamController, TeamState
from mrnav_ros.evaluation.evaluate import main as eval_main

SPEC = TeamSpec()
STEP = SPEC.v_max * SPEC.dt


def triangle(centroid: tuple[float, float], side: float = 1.6) -> np.ndarray:
    tri = np.array([[0.0, 0.0], [side, 0.0], [side / 2, side * math.sqrt(3) / 2]])
    return tri - tri.mean(axis=0) + np.asarray(centroid)


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def check_plan_is_safe(plan, sc: Scenario) -> None:
    """Independent check with shapely: every robot's swept step keeps R, pairs keep 2R."""
    pos = plan.positions
    assert pos.shape[1:] == (SPEC.n_robots, 2)
    np.testing.assert_allclose(pos[0], sc.starts)
    moves = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
    assert moves.max() <= STEP + 1e-9
    obstacles = [shapely.Polygon(p) for p in sc.obstacles]
    arena = shapely.box(SPEC.radius, SPEC.radius, SPEC.arena_size - SPEC.radius,
                        SPEC.arena_size - SPEC.radius)
    for k in range(len(pos) - 1):
        for i in range(SPEC.n_robots):
            seg = shapely.LineString([pos[k, i], pos[k + 1, i]]) if moves[k, i] > 0 \
                else shapely.Point(pos[k, i])
            assert arena.covers(seg)
            for poly in obstacles:
                assert poly.distance(seg) >= SPEC.radius
        # pairs: sample the linear motion finely (the planner's own test is in closed form)
        for f in np.linspace(0.0, 1.0, 11):
            assert not robots_collide(pos[k] + f * (pos[k + 1] - pos[k]), SPEC.radius)
    centroid = pos[plan.steps].mean(axis=0)
    assert np.linalg.norm(centroid - sc.goal) <= SPEC.goal_eps
    before = np.linalg.norm(pos[1:plan.steps].mean(axis=1) - sc.goal, axis=-1)
    assert (before > SPEC.goal_eps - PlannerConfig().tolerance).all()


def test_open_arena_plan_drives_straight_at_full_speed() -> None:
    """No obstacles: every robot drives straight to its place at v_max."""
    start, goal = np.array([2.0, 5.0]), np.array([8.0, 5.0])
    sc = Scenario("open", (), triangle(tuple(start)), goal)
    plan = plan_team(sc, SPEC)
    assert plan is not None
    check_plan_is_safe(plan, sc)
    dist = 6.0
    # The places may differ from a pure translation by the placement; at most 2 steps lost.
    k_straight = math.ceil((dist - SPEC.goal_eps) / STEP - 1e-9)
    assert k_straight <= plan.steps <= k_straight + 2
    assert plan.efficiency(SPEC) == pytest.approx(dist / SPEC.v_max / (plan.steps * SPEC.dt))
    assert plan.violation == 0.0


def test_wall_plan_is_safe_tracked_exactly_and_never_beats_the_bound() -> None:
    """A wall across the line: the world runs the plan to a success in the planned steps."""
    sc = Scenario("wall", (box(4.6, 2.0, 5.4, 8.0),), triangle((2.2, 5.0), 1.3),
                  np.array([7.8, 5.0]), headings=np.array([0.3, -2.0, 1.5]))
    ctrl = PlannerController(SPEC)
    assert isinstance(ctrl, TeamController)
    (ep,) = run_episodes(ctrl, [("custom", sc)], SPEC, horizon=128)
    plan = ctrl.plans[0]
    assert plan is not None
    check_plan_is_safe(plan, sc)
    assert ep.record.status is Status.SUCCESS
    assert ep.record.steps == plan.steps
    np.testing.assert_allclose(ep.trajectory, plan.positions[:plan.steps + 1], atol=1e-4)
    bound = efficiency_bound(sc, SPEC)
    assert plan.steps >= bound.min_steps
    assert ctrl.efficiencies() == [pytest.approx(plan.efficiency(SPEC))]
    assert plan.efficiency(SPEC) < 0.95  # the wall costs a detour


def test_named_narrow_passage_needs_single_file_and_the_world_agrees() -> None:
    """Free width under two diameters: robots meet unless one waits; the plan must not."""
    sc = load_scenario("narrow_passageway", SPEC)
    sc = Scenario(sc.name, sc.obstacles, sc.starts, sc.goal, headings=np.zeros(SPEC.n_robots))
    ctrl = PlannerController(SPEC)
    (ep,) = run_episodes(ctrl, [("named", sc)], SPEC, horizon=256)
    plan = ctrl.plans[0]
    check_plan_is_safe(plan, sc)
    assert ep.record.status is Status.SUCCESS and ep.record.steps == plan.steps


def test_unreachable_goal_gives_no_plan_and_a_still_team() -> None:
    """The goal is walled in: no plan, and the controller commands zero (a safe action)."""
    walls = (box(6.0, 3.0, 9.0, 3.4), box(6.0, 6.6, 9.0, 7.0), box(6.0, 3.4, 6.4, 6.6),
             box(8.6, 3.4, 9.0, 6.6))
    sc = Scenario("walled", walls, triangle((2.5, 5.0)), np.array([7.5, 5.0]),
                  headings=np.zeros(SPEC.n_robots))
    assert plan_team(sc, SPEC) is None
    ctrl = PlannerController(SPEC)
    ctrl.reset(sc)
    state = TeamState(np.asarray(sc.starts), np.zeros(3), np.asarray(sc.goal))
    act = ctrl.act(np.zeros((3, SPEC.obs_dim), np.float32), state)
    assert act.shape == (3, 2) and not act.any()
    assert math.isnan(ctrl.efficiencies()[0])
    (ep,) = run_episodes(PlannerController(SPEC), [("custom", sc)], SPEC, horizon=10)
    assert ep.record.status is Status.TIMEOUT


def test_commands_are_body_frame_and_clipped() -> None:
    """A robot pushed off its plan gets a v_max command towards its planned position."""
    sc = Scenario("open", (), triangle((2.0, 5.0)), np.array([8.0, 5.0]))
    ctrl = PlannerController(SPEC)
    ctrl.reset(sc)
    plan = ctrl.plans[0]
    pos = np.asarray(sc.starts, dtype=np.float64).copy()
    pos[0] -= np.array([3.0, 0.0])  # far behind: the command saturates
    heads = np.array([math.pi / 2, 0.0, -math.pi])
    act = ctrl.act(np.zeros((3, SPEC.obs_dim), np.float32), TeamState(pos, heads, sc.goal))
    assert np.linalg.norm(act, axis=-1)[0] == pytest.approx(SPEC.v_max)
    want = (plan.positions[1] - pos) / SPEC.dt
    for i in range(1, 3):  # on the plan: the exact step, turned into the body frame
        c, s = math.cos(heads[i]), math.sin(heads[i])
        world = np.array([c * act[i, 0] - s * act[i, 1], s * act[i, 0] + c * act[i, 1]])
        np.testing.assert_allclose(world, want[i], atol=1e-9)
    with pytest.raises(ValueError, match="TeamState"):
        ctrl.act(np.zeros((3, SPEC.obs_dim), np.float32))
    batch = TeamState(pos[None].repeat(2, 0), heads[None].repeat(2, 0), sc.goal[None])
    one = PlannerController(SPEC)
    one.reset([sc])
    with pytest.raises(ValueError, match="2 teams for 1 plans"):
        one.act(np.zeros((2, 3, SPEC.obs_dim)), batch)


@pytest.mark.parametrize("field,value", [
    ("resolution", 0.0), ("resolution", float("nan")), ("margin", -0.1), ("clearance", True),
    ("candidates", 0), ("candidates", 2.5), ("max_delay", -1), ("sides", ()),
    ("sides", (1.1, -1.0)), ("sides", "1.1"), ("max_violation", float("inf")),
])
def test_bad_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=f"PlannerConfig.{field}"):
        PlannerConfig(**{field: value})


def test_config_takes_a_list_of_sides() -> None:
    cfg = PlannerConfig(sides=[1.2, 1.5])
    assert cfg.sides == (1.2, 1.5) and cfg.to_dict()["sides"] == [1.2, 1.5]


def test_cli_planner_method(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    assert eval_main(["--planner", "--scenes", "block", "--out", str(out), "--no-figures"]) == 0
    doc = json.loads((out / "results.json").read_text())
    (method,) = doc["methods"]
    assert method["kind"] == "planner" and method["planner"]["candidates"] == 12
    (ep,) = method["models"][0]["episodes"]
    assert ep["status"] == "SUCCESS"
    assert "centralized reference planner" in (out / "results.md").read_text()


def test_steps_round_a_corner_end_where_a_chord_would_cut_it() -> None:
    """A path wrapped round a box corner: no step's straight chord comes closer than R + c/2."""
    from mrnav_ros.baselines import planner
    from mrnav_ros.core.collision import swept_circle_hits_obstacles
    from mrnav_ros.core.geometry import ObstacleSet

    cfg = PlannerConfig()
    obstacles = ObstacleSet.from_polygons([box(4.0, 4.0, 6.0, 6.0)], SPEC)
    r = SPEC.radius + cfg.clearance
    angles = np.radians(np.arange(0.0, 91.0, 15.0))
    arc = np.array([6.0, 6.0]) + (r / math.cos(math.radians(7.5)) + 1e-6) * np.stack(
        [np.cos(angles), np.sin(angles)], axis=1)
    path = np.concatenate([[[6.0 + r, 3.0]], arc, [[3.0, 6.0 + r]]])
    assert not swept_circle_hits_obstacles(path[:-1], path[1:], r, obstacles).any()
    track = planner._timed(path, SPEC.v_max, SPEC.dt, SPEC.radius + cfg.clearance / 2,
                           obstacles)
    np.testing.assert_allclose(track[0], path[0])
    np.testing.assert_allclose(track[-1], path[-1])
    assert np.linalg.norm(np.diff(track, axis=0), axis=-1).max() <= STEP + 1e-9
    assert not swept_circle_hits_obstacles(track[:-1], track[1:],
                                           SPEC.radius + cfg.clearance / 2, obstacles).any()
    # The plain timing (no stop at corners) would cut the arc: the test has teeth.
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum())
    assert len(track) - 1 > math.ceil(length / STEP)


def test_cli_planner_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ev"
    assert eval_main(["--planner", "--planner-options", "candidates=4", "sides=1.2,1.5",
                      "--scenes", "narrow_passageway", "--out", str(out), "--no-figures"]) == 0
    (method,) = json.loads((out / "results.json").read_text())["methods"]
    assert method["planner"]["candidates"] == 4 and method["planner"]["sides"] == [1.2, 1.5]
    capsys.readouterr()
    for bad, why in (("candidates=0", "PlannerConfig.candidates"), ("speed=2", "KEY one of"),
                     ("sides=a,b", "sides needs a tuple"), ("margin", "KEY=VALUE")):
        assert eval_main(["--planner", "--planner-options", bad, "--scenes", "block",
                          "--out", str(out)]) == 2
        assert why in capsys.readouterr().err


def test_random100_plans_are_safe_and_never_beat_the_bound() -> None:
    """Two independent computations of the same scenes: a feasible plan vs. the upper bound."""
    from mrnav_ros.core.suites import evaluation_suite

    for sc in evaluation_suite("random100", SPEC)[:3]:
        plan = plan_team(sc, SPEC)
        assert plan is not None, sc.name
        check_plan_is_safe(plan, sc)
        assert plan.steps >= efficiency_bound(sc, SPEC).min_steps, sc.name


def test_parse_overrides_types() -> None:
    import dataclasses

    from mrnav_ros.core.spec import parse_overrides

    @dataclasses.dataclass(frozen=True)
    class Opts:
        flag: bool = True
        count: int = 1
        sides: tuple[float, ...] = (1.0,)

    got = parse_overrides(Opts(), ["flag=false", "count=3", "sides=1,2.5"], "--x")
    assert got == Opts(False, 3, (1.0, 2.5))
    assert parse_overrides(Opts(False), ["flag=1"], "--x").flag is True
    for bad in ("flag=no", "count=1.5"):
        with pytest.raises(ValueError, match="--x: "):
            parse_overrides(Opts(), [bad], "--x")


def test_one_robot_and_delay_options() -> None:
    """N = 1 plans round the wall; larger teams fall back to one waiting robot at a time."""
    from mrnav_ros.baselines.planner import _delay_options

    solo = TeamSpec(n_robots=1)
    sc = Scenario("solo", (box(4.6, 2.0, 5.4, 8.0),), np.array([[2.0, 5.0]]),
                  np.array([8.0, 5.0]))
    plan = plan_team(sc, solo)
    assert plan is not None and plan.positions.shape[1:] == (1, 2)
    assert plan.steps >= efficiency_bound(sc, solo).min_steps
    assert plan.efficiency(solo) < 0.9
    three = _delay_options(3, 8)
    assert len(three) == 9 ** 3 - 8 ** 3 and three[0] == (0, 0, 0)
    assert all(min(d) == 0 for d in three)
    assert [max(d) for d in three] == sorted(max(d) for d in three)
    six = _delay_options(6, 8)
    assert len(six) == 1 + 6 * 8 and all(sum(x > 0 for x in d) <= 1 for d in six)
