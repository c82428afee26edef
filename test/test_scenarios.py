"""Tests of mrnav_ros.core.scenarios: named scenes, YAML validation, the random generator, suites.

Oracles: shapely (free space = arena shrunk by R minus obstacles grown by R; widths as chords of
that free space; distances), analytic widths from the scene files, and exact YAML round trips.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml
from hypothesis import given
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon, box

from mrnav_ros.core import geometry, random_scenes
from mrnav_ros.core.clearance import ClearanceGrid, team_can_reach_goal
from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.scenarios import (
    Scenario,
    ScenarioError,
    load_scenario,
    named_scenarios,
    save_scenario,
    validate_scenario,
)
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.core.suites import evaluation_suite
from mrnav_ros.resources import config_path, scenario_dir

SPEC = TeamSpec()
R = SPEC.radius
L = SPEC.arena_size
PARAMS = RandomSceneParams()
SEEDS = range(24)

# sha256 over the fingerprints of the random100 suite. It pins the benchmark: change it only
# on purpose (a generator change makes results incomparable with earlier evaluations).
RANDOM100_DIGEST = "00db63093f5c2368527945a5517f290d3e2ce18996ce3ee33a61080762d80114"


# --------------------------------------------------------------------------- oracle helpers


def free_space(scenario: Scenario, clearance: float) -> shapely.Geometry:
    """Centres where a disc of radius ``clearance`` touches no obstacle and no border."""
    region = box(clearance, clearance, L - clearance, L - clearance)
    if scenario.obstacles:
        grown = shapely.unary_union([Polygon(p).buffer(clearance) for p in scenario.obstacles])
        region = region.difference(grown)
    return region


def component_of(region: shapely.Geometry, point: np.ndarray) -> shapely.Geometry | None:
    """The connected piece of ``region`` that contains ``point`` (None if outside)."""
    pieces = getattr(region, "geoms", [region])
    for piece in pieces:
        if piece.covers(Point(point)):
            return piece
    return None


def shapely_connected(scenario: Scenario, clearance: float) -> bool:
    """Whether all starts and the goal lie in one component of the free space."""
    piece = component_of(free_space(scenario, clearance), scenario.starts[0])
    return piece is not None and all(
        piece.covers(Point(p)) for p in [*scenario.starts, scenario.goal])


def chord(scenario: Scenario, point: tuple[float, float], direction: tuple[float, float]) -> float:
    """Length of the obstacle-free segment through ``point`` along ``direction``."""
    free = box(0, 0, L, L).difference(shapely.unary_union([Polygon(p)
                                                             for p in scenario.obstacles]))
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    p = np.asarray(point, dtype=float)
    line = LineString([p - 2 * L * d, p + 2 * L * d]).intersection(free)
    for part in getattr(line, "geoms", [line]):
        if part.distance(Point(p)) < 1e-9:
            return float(part.length)
    raise AssertionError(f"{point} is not in free space")


def digest(scenes: list[Scenario]) -> str:
    """sha256 of the scenes' fingerprints in order."""
    return hashlib.sha256("".join(s.fingerprint() for s in scenes).encode()).hexdigest()


@pytest.fixture(scope="module")
def randoms() -> list[Scenario]:
    """A few generated scenes shared by the property tests."""
    return [random_scenario(seed, SPEC, PARAMS) for seed in SEEDS]


# --------------------------------------------------------------------------- named scenes


def test_named_scenarios_are_the_papers_five_and_have_files() -> None:
    assert named_scenarios() == ("block", "gear", "groove", "narrow_passageway",
                                 "corridor_with_corners")
    for name in named_scenarios():
        assert (scenario_dir() / f"{name}.yaml").is_file()


@pytest.mark.parametrize("name", named_scenarios())
def test_named_scene_loads_and_is_a_fair_task(name: str) -> None:
    s = load_scenario(name, SPEC)
    assert s.name == name and s.source.endswith(f"{name}.yaml")
    assert s.n_robots == 3 and s.headings is None
    gaps = [np.linalg.norm(s.starts[i] - s.starts[j]) for i in range(3) for j in range(i + 1, 3)]
    assert all(2 * R + 0.1 <= g < SPEC.comm_range for g in gaps)
    assert np.linalg.norm(s.start_centroid - s.goal) >= 5.0
    # Obstacles crowd the straight line from the team to the goal: within R of it (across it)
    # or, for the passageway, within 2R (the triangle team cannot keep formation along it).
    line = LineString([s.start_centroid, s.goal])
    reach = 2 * R if name == "narrow_passageway" else R
    assert min(line.distance(Polygon(p)) for p in s.obstacles) <= reach
    # Independent solvability: one free component (clearance R) holds every start and the goal,
    # and the goal has room for a robot disc.
    assert shapely_connected(s, R)
    assert team_can_reach_goal(s, SPEC)
    assert all(Point(s.goal).distance(Polygon(p)) >= 2 * R for p in s.obstacles)


def test_gear_and_groove_are_concave_block_is_convex() -> None:
    hull_gap = {}
    for name in ("block", "gear", "groove"):
        poly = Polygon(load_scenario(name, SPEC).obstacles[0])
        hull_gap[name] = poly.convex_hull.area - poly.area
    assert hull_gap["block"] == pytest.approx(0.0, abs=1e-9)
    assert hull_gap["gear"] > 0.5 and hull_gap["groove"] > 4.0


def test_groove_opens_towards_the_team_and_the_team_fits_inside() -> None:
    s = load_scenario("groove", SPEC)
    poly = Polygon(s.obstacles[0])
    cavity = poly.convex_hull.difference(poly)
    # The cavity lies between the team and the goal, on the straight line, and the start
    # triangle (robot discs included) would fit inside it: straight in is a trap.
    line = LineString([s.start_centroid, s.goal])
    assert line.intersection(cavity).length > 1.5
    assert cavity.centroid.x < poly.centroid.x < s.goal[0]
    assert cavity.minimum_rotated_rectangle.area >= 2.0 * 2.8 - 1e-9
    assert chord(s, tuple(cavity.centroid.coords[0]), (0, 1)) > 2 * (2 * R)


def passage_widths(s: Scenario, xs: np.ndarray, y: float) -> np.ndarray:
    """Vertical free chords through (x, y)."""
    return np.array([chord(s, (x, y), (0, 1)) for x in xs])


def test_narrow_passageway_is_single_file_and_long() -> None:
    s = load_scenario("narrow_passageway", SPEC)
    y = s.goal[1]
    assert s.start_centroid[1] == pytest.approx(y)  # the team faces the passage's centre line
    xs = np.arange(0.05, L, 0.05)
    widths = passage_widths(s, xs, y)
    narrow = xs[widths < 2 * (2 * R)]  # where two robots cannot pass side by side
    assert narrow.size > 0
    assert narrow.max() - narrow.min() >= 3.0 - 1e-9
    assert np.all(np.diff(narrow) < 0.051)  # one contiguous passage
    inside = widths[(xs > narrow.min() + 0.01) & (xs < narrow.max() - 0.01)]
    assert np.all((inside >= 1.4) & (inside <= 1.8))
    # The passage is the only way, and it admits one robot but not two abreast.
    assert shapely_connected(s, R)
    assert not shapely_connected(s, 2 * R)
    # The team's entry and the goal are on the passage's centre line.
    assert s.starts[np.argmax(s.starts[:, 0]), 1] == pytest.approx(y)


def test_corridor_with_corners_has_two_corners_and_single_file_width() -> None:
    s = load_scenario("corridor_with_corners", SPEC)
    # Legs from the scene file: in along y = 2.5, up along x = 5.0, out along y = 7.5.
    legs = [((3.2, 4.0), 2.5, (0, 1)), ((3.5, 6.5), 5.0, (1, 0)), ((6.0, 6.8), 7.5, (0, 1))]
    for (a, b), c, direction in legs:
        for t in np.linspace(a, b, 9):
            point = (t, c) if direction == (0, 1) else (c, t)
            assert 1.4 <= chord(s, point, direction) <= 1.8, point
    # Walking the corridor's centre line changes direction twice (two corners) ...
    path = LineString([(3.0, 2.5), (5.0, 2.5), (5.0, 7.5), (7.0, 7.5)])
    free = free_space(s, R)
    assert free.covers(path)
    # ... it is the only way through, and two robots cannot pass side by side anywhere.
    assert shapely_connected(s, R)
    assert not shapely_connected(s, 2 * R)
    # The start is left of the corridor, the goal right of it.
    assert s.starts[:, 0].max() + R < 3.0 < 7.0 < s.goal[0] - R


# --------------------------------------------------------------------------- YAML validation


BASE = {
    "name": "probe",
    "obstacles": [{"vertices": [[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]]}],
    "starts": [[2.624, 5.0], [1.238, 5.8], [1.238, 4.2]],
    "goal": [8.3, 5.0],
}


def write(tmp_path: Path, data: object, name: str = "probe.yaml") -> Path:
    """Write a scene file (a str is written verbatim)."""
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def changed(**changes: object) -> dict:
    """BASE with top-level keys replaced (a value of None deletes the key)."""
    data = {k: v for k, v in BASE.items() if k not in changes or changes[k] is not None}
    data.update({k: v for k, v in changes.items() if v is not None})
    return data


def test_base_probe_scene_is_valid(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, BASE), SPEC)
    assert s.name == "probe" and len(s.obstacles) == 1


BAD_FILES = [
    ("start_in_obstacle", changed(starts=[[5.0, 5.0], [2.0, 6.0], [2.0, 4.0]]), "starts[0]",
     "obstacle 0"),
    ("start_grazing_obstacle", changed(starts=[[3.6, 5.0], [2.0, 6.0], [2.0, 4.0]]),
     "starts[0]", "obstacle 0"),
    ("start_in_wall", changed(starts=[[0.3, 5.0], [2.0, 6.0], [2.0, 4.0]]), "starts[0]", "wall"),
    ("goal_outside", changed(goal=[10.5, 5.0]), "goal", "arena"),
    ("goal_in_obstacle", changed(goal=[5.0, 5.0]), "goal", "inside obstacle 0"),
    ("goal_grazing_obstacle", changed(goal=[6.1, 5.0]), "goal", "goal_eps"),
    ("robots_overlap", changed(starts=[[2.0, 5.0], [2.9, 5.0], [1.238, 4.2]]), "starts[1]",
     "overlaps robot 0"),
    ("disconnected", changed(starts=[[2.0, 5.0], [2.0, 8.0], [2.0, 1.0]]), "starts[2]",
     "communication range"),
    ("centroid_at_goal", changed(goal=[1.7, 5.0]), "goal", "already in the goal zone"),
    ("wrong_n", changed(starts=[[2.0, 5.0], [2.0, 6.5]]), "starts", "expected 3"),
    ("no_starts", changed(starts=[]), "starts", "at least one"),
    ("bowtie", changed(obstacles=[{"vertices": [[4, 4], [6, 6], [6, 4], [4, 6]]}]),
     "obstacles[0].vertices", "not simple"),
    ("two_vertices", changed(obstacles=[{"vertices": [[4, 4], [6, 6]]}]),
     "obstacles[0].vertices", "at least 3"),
    ("collinear", changed(obstacles=[{"vertices": [[4, 4], [5, 5], [6, 6]]}]),
     "obstacles[0].vertices", "zero area"),
    ("outside_arena", changed(obstacles=[{"vertices": [[9, 4], [11, 4], [11, 6], [9, 6]]}]),
     "obstacles[0].vertices", "leaves the arena"),
    ("unknown_key", changed(goals=[1, 2]), None, "goals"),
    ("unknown_obstacle_key", changed(obstacles=[{"vertices": BASE["obstacles"][0]["vertices"],
                                                 "color": "red"}]), "obstacles[0]", "color"),
    ("obstacle_not_mapping", changed(obstacles=[[[4, 4], [6, 4], [6, 6]]]), "obstacles[0]",
     "mapping"),
    ("obstacle_no_vertices", changed(obstacles=[{}]), "obstacles[0].vertices", "missing"),
    ("obstacles_not_list", changed(obstacles={"vertices": [[4, 4]]}), "obstacles", "list"),
    ("goal_text", changed(goal=["east", 5.0]), "goal[0]", "number"),
    ("goal_scalar", changed(goal=3.0), "goal", "[x, y]"),
    ("goal_nan", changed(goal=[float("nan"), 5.0]), "goal[0]", "finite"),
    ("start_bool", changed(starts=[[True, 5.0], [2.0, 6.0], [2.0, 4.0]]), "starts[0][0]",
     "number"),
    ("vertex_text", changed(obstacles=[{"vertices": [[4, "x"], [6, 4], [6, 6]]}]),
     "obstacles[0].vertices[0][1]", "number"),
    ("vertex_short", changed(obstacles=[{"vertices": [[4], [6, 4], [6, 6]]}]),
     "obstacles[0].vertices[0]", "[x, y]"),
    ("headings_count", changed(headings=[0.0, 1.0]), "headings", "expected 3"),
    ("headings_text", changed(headings=[0.0, "north", 1.0]), "headings[1]", "number"),
    ("name_number", changed(name=5), "name", "string"),
    ("missing_goal", changed(goal=None), "goal", "missing"),
    ("empty_file", "", "obstacles", "missing"),
    ("comment_only", "# nothing here\n", "obstacles", "missing"),
    ("invalid_yaml", "starts: [[1, 2]\ngoal: [", None, "not valid YAML"),
    ("top_level_list", "- 1\n- 2\n", None, "mapping"),
]


@pytest.mark.parametrize(("case", "data", "field", "detail"), BAD_FILES,
                         ids=[c[0] for c in BAD_FILES])
def test_bad_scene_file_names_file_and_field(tmp_path: Path, case: str, data: object,
                                             field: str | None, detail: str) -> None:
    path = write(tmp_path, data, f"{case}.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, SPEC)
    message = str(info.value)
    assert message.startswith(str(path)), message
    if field is not None:
        assert f"field {field!r}" in message, message
    assert detail in message, message
    assert isinstance(info.value, ConfigError) and isinstance(info.value, ValueError)


def test_touching_is_not_overlap_for_robots_and_walls(tmp_path: Path) -> None:
    """geometry's rule: exactly touching (distance == R) is not a collision."""
    data = changed(starts=[[0.5, 5.0], [1.5, 5.0], [1.0, 5.0 + math.sqrt(3) / 2 + 1e-9]],
                   obstacles=[{"vertices": [[2.0, 4.0], [3.0, 4.0], [3.0, 6.0], [2.0, 6.0]]}])
    s = load_scenario(write(tmp_path, data), SPEC)
    assert s.starts[0, 0] == R


def test_unknown_named_scene_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match="no such named scenario.*narrow_passageway"):
        load_scenario("no_such_scene", SPEC)


def test_missing_file_is_a_scenario_error(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.yaml", SPEC)


def test_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, changed(name=None), "my_scene.yaml"), SPEC)
    assert s.name == "my_scene"


def test_spec_n_robots_is_what_counts(tmp_path: Path) -> None:
    path = write(tmp_path, BASE)
    with pytest.raises(ScenarioError, match="expected 4 robot starts"):
        load_scenario(path, SPEC.replace(n_robots=4))


def test_clockwise_polygons_are_stored_counter_clockwise(tmp_path: Path) -> None:
    cw = [[4.0, 4.0], [4.0, 6.0], [6.0, 6.0], [6.0, 4.0]]
    s = load_scenario(write(tmp_path, changed(obstacles=[{"vertices": cw}])), SPEC)
    x, y = s.obstacles[0][:, 0], s.obstacles[0][:, 1]
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0


# --------------------------------------------------------------------------- Scenario object


def test_scenario_is_immutable_and_checks_shapes() -> None:
    s = load_scenario("block", SPEC)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.goal = np.zeros(2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.starts[0, 0] = 1.0
    with pytest.raises(ValueError):
        s.obstacles[0][0, 0] = 1.0
    with pytest.raises(ScenarioError, match="field 'goal'"):
        Scenario("x", (), np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ScenarioError, match="field 'headings'"):
        Scenario("x", (), np.zeros((3, 2)), np.zeros(2), headings=np.zeros(2))
    with pytest.raises(ScenarioError, match="finite"):
        Scenario("x", (), np.full((3, 2), np.inf), np.zeros(2))


def test_validate_scenario_names_the_source_of_an_in_memory_scene() -> None:
    s = dataclasses.replace(load_scenario("block", SPEC), source="<test>",
                            goal=np.array([5.0, 5.0]))
    with pytest.raises(ScenarioError, match=r"^<test>: field 'goal': goal lies inside"):
        validate_scenario(s, SPEC)


def test_equality_and_fingerprint_follow_content_not_source() -> None:
    a = load_scenario("block", SPEC)
    b = dataclasses.replace(a, source="elsewhere")
    c = dataclasses.replace(a, goal=a.goal + np.array([0.0, 1e-12]))
    assert a == b and a.fingerprint() == b.fingerprint()
    assert a != c and a.fingerprint() != c.fingerprint()
    assert a != dataclasses.replace(a, headings=np.zeros(3))


# --------------------------------------------------------------------------- save / load


@pytest.mark.parametrize("name", named_scenarios())
def test_named_scene_round_trips(tmp_path: Path, name: str) -> None:
    s = load_scenario(name, SPEC)
    back = load_scenario(save_scenario(s, tmp_path / f"{name}.yaml"), SPEC)
    assert back == s and back.fingerprint() == s.fingerprint()
    assert back.source == str(tmp_path / f"{name}.yaml")


def test_random_scene_round_trips(tmp_path: Path, randoms: list[Scenario]) -> None:
    for s in randoms[:5]:
        back = load_scenario(save_scenario(s, tmp_path / "sub" / f"{s.name}.yaml"), SPEC)
        assert back == s


@given(yaw=st.lists(st.floats(-10.0, 10.0, allow_nan=False), min_size=3, max_size=3),
       goal=st.tuples(st.floats(7.0, 9.5), st.floats(0.5, 9.5)))
def test_round_trip_is_exact_for_any_floats(tmp_path_factory: pytest.TempPathFactory,
                                            yaw: list[float], goal: tuple[float, float]) -> None:
    s = dataclasses.replace(load_scenario("gear", SPEC), headings=np.array(yaw),
                            goal=np.array(goal))
    validate_scenario(s, SPEC)
    path = save_scenario(s, tmp_path_factory.mktemp("rt") / "s.yaml")
    back = load_scenario(path, SPEC)
    assert back == s
    assert np.array_equal(back.headings, np.array(yaw))


# --------------------------------------------------------------------------- random scenes


def test_random_scene_is_deterministic_per_seed(randoms: list[Scenario]) -> None:
    for seed in (0, 7):
        again = random_scenario(seed, SPEC, PARAMS)
        assert again == randoms[seed] and again.fingerprint() == randoms[seed].fingerprint()
    assert randoms[3].source == "generated:seed=3" and randoms[3].name == "random_3"


def test_random_scenes_differ_across_seeds(randoms: list[Scenario]) -> None:
    assert len({s.fingerprint() for s in randoms}) == len(randoms)
    assert len({tuple(np.round(s.goal, 3)) for s in randoms}) == len(randoms)


def test_random_scenes_obey_the_parameters(randoms: list[Scenario]) -> None:
    p = PARAMS
    for s in randoms:
        polys = [Polygon(q) for q in s.obstacles]
        assert p.n_obstacles_min <= len(polys) <= p.n_obstacles_max
        assert s.headings is None and s.n_robots == SPEC.n_robots
        for q, poly in zip(s.obstacles, polys):
            assert poly.is_valid and poly.exterior.is_ccw
            assert p.size_min - 1e-3 <= geometry.polygon_diameter(q) <= p.size_max + 1e-3
            # inside the arena with the wall gap
            assert q.min() >= p.wall_gap - 1e-9 and q.max() <= L - p.wall_gap + 1e-9
            assert poly.area == pytest.approx(geometry.polygon_area(q), rel=1e-9)
        coverage = sum(poly.area for poly in polys) / L ** 2
        assert p.coverage_min - 1e-3 <= coverage <= p.coverage_max + 1e-3
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert polys[i].distance(polys[j]) >= p.obstacle_gap - 1e-6
        obstacles = shapely.unary_union(polys)
        for start in s.starts:
            clear = min(obstacles.distance(Point(start)), *start, *(L - start))
            assert clear >= R + p.start_clearance - 1e-6
        goal_clear = min(obstacles.distance(Point(s.goal)), *s.goal, *(L - s.goal))
        assert goal_clear >= R + p.goal_clearance - 1e-6
        assert np.linalg.norm(s.start_centroid - s.goal) >= p.min_goal_distance
        pair = [np.linalg.norm(s.starts[a] - s.starts[b]) for a in range(3)
                for b in range(a + 1, 3)]
        assert min(pair) >= 2 * R + 0.05 and max(pair) <= SPEC.comm_range - 0.05
        # At least one robot-sized obstacle lies across the straight start-goal line.
        line = LineString([s.start_centroid, s.goal])
        assert any(line.distance(poly) <= p.blocker_distance + 1e-6
                   and geometry.polygon_diameter(q) >= p.blocker_size_min - 1e-3
                   for q, poly in zip(s.obstacles, polys))


def test_random_scenes_are_solvable_by_an_independent_oracle(randoms: list[Scenario]) -> None:
    for s in randoms:
        assert shapely_connected(s, R), s.name


def test_random_scenes_mix_convex_and_concave_shapes(randoms: list[Scenario]) -> None:
    kinds = set()
    for s in randoms:
        for q in s.obstacles:
            poly = Polygon(q)
            concave = poly.convex_hull.area - poly.area > 1e-6
            kinds.add((len(q), concave))
    assert (3, False) in kinds and (4, False) in kinds  # triangles, rectangles
    assert any(k >= 5 and not c for k, c in kinds)  # other convex polygons
    assert (6, True) in kinds and (8, True) in kinds and (12, True) in kinds  # L, groove, cross
    assert any(k >= 10 and c and k != 12 for k, c in kinds)  # stars (10-16 vertices)


def test_shape_weights_select_the_shapes() -> None:
    only_rect = dataclasses.replace(PARAMS, shape_weights={"rectangle": 1.0})
    for seed in range(3):
        for q in random_scenario(seed, SPEC, only_rect).obstacles:
            poly = Polygon(q)
            assert len(q) == 4  # 0.1 mm rounding: right angles to about 1e-4
            assert poly.minimum_rotated_rectangle.area == pytest.approx(poly.area, rel=1e-3)


def test_obstacle_count_parameter_is_exact() -> None:
    params = dataclasses.replace(PARAMS, n_obstacles_min=5, n_obstacles_max=5)
    assert all(len(random_scenario(seed, SPEC, params).obstacles) == 5 for seed in range(3))


def test_generator_follows_the_team_spec() -> None:
    spec = SPEC.replace(n_robots=4, radius=0.4)
    s = random_scenario(1, spec, PARAMS)
    assert s.n_robots == 4
    validate_scenario(s, spec)


def test_impossible_parameters_fail_clearly() -> None:
    params = dataclasses.replace(PARAMS, min_goal_distance=20.0, max_attempts=3)
    with pytest.raises(ScenarioError, match="generated:seed=5: no valid scene found in 3"):
        random_scenario(5, SPEC, params)


def test_default_params_come_from_the_documented_yaml() -> None:
    assert RandomSceneParams.load() == RandomSceneParams()
    data = yaml.safe_load(config_path("random_scenes.yaml").read_text())["random_scenes"]
    assert set(data) == {f.name for f in dataclasses.fields(RandomSceneParams)}
    assert set(data["shape_weights"]) == set(random_scenes.SHAPE_KINDS)
    # random_scenario without params uses that file
    assert random_scenario(2, SPEC) == random_scenario(2, SPEC, PARAMS)


@pytest.mark.parametrize(("text", "match"), [
    ("random_scenes: {sizes_min: 1.0}", "unknown random scene key"),
    ("random_scenes: {size_min: 3.0}", "size_max"),
    ("random_scenes: {size_min: big}", "'size_min' must be a number"),
    ("random_scenes: {n_obstacles_min: 2.5}", "must be an integer"),
    ("random_scenes: {shape_weights: {hexagon: 1.0}}", "unknown shape"),
    ("random_scenes: {shape_weights: {rectangle: -1.0}}", "shape_weights"),
    ("random_scenes: {path_margin: 0.01}", "path_margin"),
    ("random_scenes: {coverage_max: 1.5}", "coverage_max"),
])
def test_bad_random_scene_params(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "random.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        RandomSceneParams.load(path)
    assert str(path) in str(info.value)


# --------------------------------------------------------------------------- solvability


def passage_scene(width: float) -> Scenario:
    """Two walls across the arena leaving a straight passage of the given free width."""
    lo, hi = 5.0 - width / 2, 5.0 + width / 2
    return Scenario(
        name=f"passage_{width}",
        obstacles=(np.array([[4.0, 0.0], [6.0, 0.0], [6.0, lo], [4.0, lo]]),
                   np.array([[4.0, hi], [6.0, hi], [6.0, 10.0], [4.0, 10.0]])),
        starts=np.array([[2.624, 5.0], [1.238, 5.8], [1.238, 4.2]]),
        goal=np.array([8.3, 5.0]))


@pytest.mark.parametrize(("width", "solvable"), [(0.9, False), (1.0, False), (1.35, True),
                                                 (1.6, True), (3.0, True)])
def test_solvability_matches_the_passage_width(width: float, solvable: bool) -> None:
    s = passage_scene(width)
    assert team_can_reach_goal(s, SPEC) is solvable
    assert shapely_connected(s, R) is (width > 2 * R)


def test_goal_enclosed_by_walls_is_unsolvable() -> None:
    box_walls = (np.array([[7.0, 3.0], [9.5, 3.0], [9.5, 3.4], [7.0, 3.4]]),
                 np.array([[7.0, 6.6], [9.5, 6.6], [9.5, 7.0], [7.0, 7.0]]),
                 np.array([[7.0, 3.6], [7.4, 3.6], [7.4, 6.4], [7.0, 6.4]]),
                 np.array([[9.1, 3.6], [9.5, 3.6], [9.5, 6.4], [9.1, 6.4]]))
    s = dataclasses.replace(passage_scene(3.0), obstacles=box_walls)
    assert not shapely_connected(s, R)
    assert not team_can_reach_goal(s, SPEC)


def test_grid_solvability_is_sandwiched_by_the_exact_free_space() -> None:
    """On raw layouts (before the solvability filter): the grid is never optimistic, and it
    finds every connection that survives its margin plus half a cell diagonal."""
    rng = np.random.default_rng(123)
    res, margin = PARAMS.grid_resolution, PARAMS.path_margin
    checked = rejected = wide = 0
    while checked < 30:
        try:
            polys, starts, goal = random_scenes._attempt(rng, SPEC, PARAMS)
        except random_scenes._Attempt:
            continue
        checked += 1
        s = Scenario("raw", tuple(polys), starts, goal)
        solvable = team_can_reach_goal(s, SPEC, res, margin)
        if solvable:
            assert shapely_connected(s, R), "grid says solvable, exact free space is disconnected"
        rejected += not solvable
        if shapely_connected(s, R + margin + res / math.sqrt(2) + 1e-6):
            wide += 1
            grid = ClearanceGrid(s.obstacles, SPEC, res, margin)
            reach = grid.component(s.starts)
            i, j = grid.cells(np.vstack([s.starts, s.goal[None]]))
            assert reach[i, j].all(), "exact free space connects but the grid does not"
    assert rejected >= 3 and wide >= 10  # both directions were exercised


# --------------------------------------------------------------------------- suites


def test_random100_is_fixed_unique_and_valid() -> None:
    suite = evaluation_suite("random100", SPEC)
    assert len(suite) == 100
    assert [s.name for s in suite] == [f"random_{10_000 + i}" for i in range(100)]
    assert len({s.fingerprint() for s in suite}) == 100
    assert evaluation_suite("random100", SPEC) == suite  # same list content every call
    assert suite[0] == random_scenario(10_000, SPEC, RandomSceneParams())
    assert digest(suite) == RANDOM100_DIGEST


def test_named_suite_and_unknown_suite() -> None:
    assert [s.name for s in evaluation_suite("named", SPEC)] == list(named_scenarios())
    with pytest.raises(ScenarioError, match="'random1000'.*random100"):
        evaluation_suite("random1000", SPEC)


def test_validation_suite_is_disjoint_from_the_benchmark_and_the_training_pools() -> None:
    from mrnav_ros.core.suites import RANDOM100_SEEDS, VALIDATION200_SEEDS
    from mrnav_ros.sim.scene_bank import POOL_SEED_BASE

    assert len(set(VALIDATION200_SEEDS)) == 200
    assert not set(VALIDATION200_SEEDS) & set(RANDOM100_SEEDS)
    assert max(VALIDATION200_SEEDS) < POOL_SEED_BASE
    suite = evaluation_suite("validation200", SPEC)
    assert [s.name for s in suite[:3]] == ["random_20000", "random_20001", "random_20002"]
    assert suite[5] == random_scenario(20_005, SPEC, RandomSceneParams())
    benchmark = {s.fingerprint() for s in evaluation_suite("random100", SPEC)}
    assert len({s.fingerprint() for s in suite} - benchmark) == 200
