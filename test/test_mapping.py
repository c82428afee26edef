"""The scan mapper (mrnav_ros.core.mapping) and its batched numba twin (sim.mapping_kernels)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.mapping import MapperConfig, ScanMapper, beam_directions, main
from mrnav_ros.core.occupancy import OccupancyMap, map_from_scenario
from mrnav_ros.core.scan import emulate_rplidar_scan
from mrnav_ros.core.scenarios import Scenario, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec

SPEC = TeamSpec.load()
CFG = MapperConfig()
WALL = np.array([[6.0, 2.0], [6.4, 2.0], [6.4, 8.0], [6.0, 8.0]])


def _scan(pos: np.ndarray, heading: float, obstacles: ObstacleSet, mates: np.ndarray,
          n: int = 720) -> tuple[np.ndarray, np.ndarray, dict]:
    circles = np.column_stack([mates, np.full(len(mates), SPEC.radius)]) if len(mates) \
        else None
    f = emulate_rplidar_scan(pos, heading, obstacles, circles=circles, n=n)
    return beam_directions(heading, n, f["angle_min"], f["angle_increment"]), f["ranges"], f


def _map_scene(sc: Scenario, positions: list[np.ndarray], heading: float = 0.4) -> ScanMapper:
    obstacles = ObstacleSet.from_polygons(sc.obstacles, SPEC)
    mapper = ScanMapper(SPEC)
    for pos in positions:
        for i in range(len(pos)):
            dirs, ranges, f = _scan(pos[i], heading, obstacles, np.delete(pos, i, axis=0))
            mapper.integrate(pos[i], dirs, ranges, f["range_min"], f["range_max"], pos)
    return mapper


def _cell(mapper: ScanMapper, x: float, y: float) -> tuple[int, int]:
    return int(y / mapper.res), int(x / mapper.res)


def test_a_wall_is_occupied_the_space_in_front_free_and_behind_unknown() -> None:
    team = np.array([[2.0, 5.0], [2.0, 3.5], [2.0, 6.5]])
    sc = Scenario("wall", (WALL,), team, np.array([9.0, 5.0]))
    mapper = _map_scene(sc, [team])
    occ = mapper.occupied_cells()
    for y in np.arange(2.5, 7.6, 0.5):
        assert occ[_cell(mapper, 6.02, y)], y          # the wall's face
        for x in (3.0, 4.0, 5.0, 5.8):                # in front of it
            assert mapper.observed[_cell(mapper, x, y)] and not occ[_cell(mapper, x, y)]
        assert not mapper.observed[_cell(mapper, 7.5, y)]  # in its shadow
    # Nothing but the wall's face (and the arena's walls) is occupied.
    rows, cols = np.nonzero(occ)
    x, y = (cols + 0.5) * mapper.res, (rows + 0.5) * mapper.res
    on_wall = (np.abs(x - 6.0) < 0.1) & (y > 1.9) & (y < 8.1)
    on_border = (x < 0.1) | (x > 9.9) | (y < 0.1) | (y > 9.9)
    assert np.all(on_wall | on_border)
    assert on_wall.sum() >= 100


def test_teammates_are_cleared_not_mapped_as_walls() -> None:
    team = np.array([[3.0, 5.0], [4.5, 5.0], [3.0, 6.4]])
    sc = Scenario("open", (), team, np.array([9.0, 5.0]))
    mapper = _map_scene(sc, [team, team + [0.3, -0.2]])
    occ = mapper.occupied_cells()
    rows, cols = np.nonzero(occ)
    pts = np.stack([(cols + 0.5) * mapper.res, (rows + 0.5) * mapper.res], axis=1)
    # Only the arena border is occupied: every teammate's surface was seen and left out.
    assert np.all((pts < 0.1).any(axis=1) | (pts > 9.9).any(axis=1))
    for p in team + [0.3, -0.2]:
        assert mapper.observed[_cell(mapper, *p)] and not occ[_cell(mapper, *p)]
    # Without the team's positions, the same scans map the robots as obstacles.
    obstacles = ObstacleSet.from_polygons((), SPEC)
    blind = ScanMapper(SPEC)
    for i in range(3):
        dirs, ranges, f = _scan(team[i], 0.4, obstacles, np.delete(team, i, axis=0))
        blind.integrate(team[i], dirs, ranges, f["range_min"], f["range_max"])
    assert blind.occupied_cells()[_cell(blind, 4.5 - SPEC.radius + 0.02, 5.0)]


def test_no_return_clears_to_its_range_and_invalid_readings_change_nothing() -> None:
    mapper = ScanMapper(SPEC)
    origin = np.array([2.0, 5.0])
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [math.sqrt(0.5)] * 2])
    ranges = np.array([np.inf, 13.0, np.nan, -np.inf, 0.0])
    changed = mapper.integrate(origin, dirs, ranges, 0.15, 12.0)
    free_x = (np.nonzero(mapper.observed[_cell(mapper, 2.0, 5.0)[0]])[0] + 0.5) * mapper.res
    assert free_x.min() == pytest.approx(2.025) and free_x.max() == pytest.approx(3.975)
    up = (np.nonzero(mapper.observed[:, _cell(mapper, 2.0, 5.0)[1]])[0] + 0.5) * mapper.res
    assert up.max() == pytest.approx(6.975)  # 13 m > range_max: no return, 2 m
    assert not mapper.occupied_cells().any()
    # 40 cells along each of the two 2 m beams, the robot's own cell shared.
    assert changed == mapper.observed.sum() == 79 and mapper.scans == 1
    with pytest.raises(ValueError, match="directions"):
        mapper.integrate(origin, dirs[:2], ranges, 0.15, 12.0)


def test_log_odds_accumulate_and_clamp() -> None:
    mapper = ScanMapper(SPEC)
    origin, d = np.array([1.0, 1.0]), np.array([[1.0, 0.0]])
    cell = _cell(mapper, 2.02, 1.0)
    for k in range(1, 7):
        mapper.integrate(origin, d, [1.02], 0.15, 12.0)
        assert mapper.logodds[cell] == pytest.approx(min(k * CFG.hit, CFG.clamp_max))
    for _ in range(30):
        mapper.integrate(origin, d, [3.0], 0.15, 12.0)
    assert mapper.logodds[cell] == CFG.clamp_min
    assert not mapper.occupied_cells()[cell] and mapper.observed[cell]


def test_mapped_scene_guides_like_the_map() -> None:
    sc = load_scenario("groove", SPEC)
    g = GuideConfig()
    path = GuideField(sc, SPEC, g).path_from(sc.start_centroid, length=100.0)
    # The team in single file along the planned path (every robot clear of the obstacles).
    stops = [path[[k, k + 10, k + 20]] for k in range(0, len(path) - 20, 10)]
    mapper = _map_scene(sc, stops)
    free = mapper.free_cells(g.resolution, g.margin)
    ref = ClearanceGrid(sc.obstacles, SPEC, g.resolution, g.margin).free
    field = GuideField(sc, SPEC, g, free=free)
    assert field.reachable
    # The map never frees what the true map blocks, except unseen cells (unknown = free).
    seen = mapper.free_cells(g.resolution, g.margin) == \
        ScanMapper(SPEC, MapperConfig(unknown="occupied"), prior=mapper.occupancy_map()) \
        .free_cells(g.resolution, g.margin)
    assert (free & ~ref & seen).sum() <= 0.002 * ref.size
    assert (ref & ~free).sum() <= 0.05 * ref.sum()
    assert 0.5 < mapper.sensed_fraction() < 1.0


def test_prior_map_is_updated_by_scans() -> None:
    prior_scene = Scenario("empty", (), np.zeros((3, 2)), np.array([9.0, 5.0]))
    prior = map_from_scenario(prior_scene, SPEC, 0.1)
    mapper = ScanMapper(SPEC, prior=prior)
    assert mapper.observed.all() and not mapper.occupied_cells().any()
    team = np.array([[2.0, 5.0], [2.0, 3.5], [2.0, 6.5]])
    obstacles = ObstacleSet.from_polygons((WALL,), SPEC)
    for _ in range(4):  # from clamp_min, 4 scans' hits make a cell occupied
        for i in range(3):
            dirs, ranges, f = _scan(team[i], 0.0, obstacles, np.delete(team, i, axis=0))
            mapper.integrate(team[i], dirs, ranges, f["range_min"], f["range_max"], team)
    assert mapper.occupied_cells()[_cell(mapper, 6.02, 5.0)]
    # The prior's unknown cells start unobserved; an occupied prior cell starts occupied.
    data = np.full((100, 100), -1, np.int8)
    data[50, 20] = 100
    m2 = ScanMapper(SPEC, prior=OccupancyMap(data, 0.1, (0.0, 0.0, 0.0)))
    assert m2.occupied_cells()[_cell(m2, 2.05, 5.05)] and m2.observed.sum() == 4


def test_unknown_cells_count_as_configured() -> None:
    mapper = ScanMapper(SPEC)
    empty = ClearanceGrid((), SPEC, 0.1, 0.1).free  # the arena less its border band
    assert np.array_equal(mapper.free_cells(0.1, 0.1), empty)
    closed = ScanMapper(SPEC, MapperConfig(unknown="occupied"))
    assert not closed.free_cells(0.1, 0.1).any()
    assert mapper.occupancy_map().data.min() == -1


@pytest.mark.parametrize("change", [{"resolution": 0.0}, {"hit": -1.0}, {"miss": 0.2},
                                    {"clamp_min": 1.0}, {"no_return_range": -1.0},
                                    {"unknown": "maybe"}, {"mate_tolerance": math.nan}])
def test_config_rejects_bad_values(change: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(change))):
        MapperConfig(**change)


def test_kernels_match_the_core_mapper_cell_for_cell() -> None:
    kernels = pytest.importorskip("mrnav_ros.sim.mapping_kernels")
    names = ["groove", "gear", "corridor_with_corners"]
    scenes = [load_scenario(n, SPEC) for n in names]
    obstacles = [ObstacleSet.from_polygons(s.obstacles, SPEC) for s in scenes]
    segs, start = kernels.pack_segments([o.segments for o in obstacles])
    rng = np.random.default_rng(3)
    pos = np.stack([s.starts for s in scenes]).astype(np.float64)
    head = rng.uniform(-math.pi, math.pi, (3, 3))
    dirs = np.stack([np.stack([beam_directions(head[b, i], 360, -math.pi, 2 * math.pi / 359)
                               for i in range(3)]) for b in range(3)])
    ranges = kernels.dense_scans(pos, dirs, segs, start, SPEC.radius, 0.15, 12.0)
    for b in range(3):
        for i in range(3):
            circles = np.column_stack([np.delete(pos[b], i, axis=0), np.full(2, SPEC.radius)])
            ref = emulate_rplidar_scan(pos[b, i], head[b, i], obstacles[b], circles=circles,
                                       n=360)["ranges"]
            assert np.array_equal(np.isfinite(ref), np.isfinite(ranges[b, i]))
            ok = np.isfinite(ref)
            np.testing.assert_allclose(ranges[b, i][ok], ref[ok], atol=1e-5)
    ranges[0, 0, ::7] = np.nan
    ranges[0, 1, ::11] = np.inf
    ranges[1, 2, ::5] = -np.inf
    ranges[2, 0, :3] = 0.05
    mappers, logodds, observed = kernels.batch_mappers(SPEC, CFG, 3)
    for step in range(2):
        kernels.integrate_scans(logodds, observed, pos + 0.1 * step, dirs, ranges, 0.15, 12.0,
                                CFG, SPEC.radius, active=np.array([True, True, step == 0]))
    for b in range(3):
        ref = ScanMapper(SPEC)
        for step in range(2 if b < 2 else 1):
            for i in range(3):
                ref.integrate(pos[b, i] + 0.1 * step, dirs[b, i], ranges[b, i], 0.15, 12.0,
                              pos[b] + 0.1 * step)
        assert np.array_equal(ref.logodds, logodds[b]) and np.array_equal(ref.observed,
                                                                          observed[b])
        assert np.shares_memory(mappers[b].logodds, logodds)


def test_benchmark_command_prints_the_cost(capsys: pytest.CaptureFixture) -> None:
    assert main(["--scans", "2", "--beams", "360"]) == 0
    out = capsys.readouterr().out
    assert "3 robots x 360 beams at 10 Hz" in out and "% of one core" in out
