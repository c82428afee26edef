"""Occupancy-grid maps as guide-planner free cells (mrnav_ros.core.occupancy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.occupancy import OccupancyMap, free_from_map, map_from_scenario
from mrnav_ros.core.scenarios import load_scenario, named_scenarios
from mrnav_ros.core.spec import ConfigError, TeamSpec

SPEC = TeamSpec.load()
CFG = GuideConfig()
CELL = CFG.resolution * math.sqrt(2.0)  # one cell, diagonally


def _dense(path: np.ndarray) -> np.ndarray:
    t = np.linspace(0.0, 1.0, 9)[:, None]
    return np.vstack([a + (b - a) * t for a, b in zip(path[:-1], path[1:])] + [path[-1:]])


@pytest.mark.parametrize("name", named_scenarios())
def test_map_rendered_from_a_scenario_guides_like_the_scenario(name: str) -> None:
    sc = load_scenario(name, SPEC)
    free = free_from_map(map_from_scenario(sc, SPEC, 0.05), SPEC, CFG.resolution, CFG.margin)
    ref = GuideField(sc, SPEC, CFG)
    field = GuideField(sc, SPEC, CFG, free=free)
    assert field.reachable
    path = ref.path_from(sc.start_centroid, length=100.0)
    mine = field.path_from(sc.start_centroid, length=100.0)
    near = np.linalg.norm(mine[:, None] - _dense(path)[None], axis=-1).min(axis=1)
    assert near.max() <= CELL + 1e-9
    # Along the scenario's path, the map's guide points stay within a cell of that path.
    for c in path[::3]:
        g = field.guide_point(c)
        assert np.linalg.norm(_dense(path) - g, axis=1).min() <= CELL + 1e-9, c


def test_inflation_errs_on_the_safe_side() -> None:
    sc = load_scenario("narrow_passageway", SPEC)
    free = free_from_map(map_from_scenario(sc, SPEC, 0.05), SPEC, CFG.resolution, CFG.margin)
    ref = ClearanceGrid(sc.obstacles, SPEC, CFG.resolution, CFG.margin).free
    # A handful of cells on the rim may round either way; the map never frees a blocked band.
    assert (free & ~ref).sum() <= 0.001 * ref.size
    assert (ref & ~free).sum() < 0.05 * ref.sum()


def test_unknown_cells_and_threshold_and_origin() -> None:
    data = np.zeros((100, 100), np.int8)
    data[40:60, 40:60] = -1          # unknown block in the middle
    data[10:12, 80:82] = 50          # below the default threshold
    occ = OccupancyMap(data, 0.1, (0.0, 0.0, 0.0))
    free = free_from_map(occ, SPEC, 0.1, 0.1)
    assert not free[50, 50] and free[50, 50] != free_from_map(occ, SPEC, 0.1, 0.1,
                                                               unknown="free")[50, 50]
    assert free[81, 11]
    assert not free_from_map(occ, SPEC, 0.1, 0.1, threshold=50)[81, 11]
    # The same map shifted by its origin moves the blocked cells with it.
    shifted = OccupancyMap(data, 0.1, (1.0, 0.0, 0.0))
    moved = free_from_map(shifted, SPEC, 0.1, 0.1)
    assert not moved[60, 50] and free[60, 50] == free[60, 50]
    # Outside the map counts as unknown: occupied by default.
    small = OccupancyMap(np.zeros((50, 50), np.int8), 0.1, (0.0, 0.0, 0.0))
    assert not free_from_map(small, SPEC, 0.1, 0.1)[80, 80]
    assert free_from_map(small, SPEC, 0.1, 0.1, unknown="free")[80, 80]


def test_message_fields_are_checked() -> None:
    ok = dict(width=4, height=2, resolution=0.05, origin_x=0.0, origin_y=0.0, origin_yaw=0.0,
              data=[0] * 8)
    assert OccupancyMap.from_message_fields(**ok).data.shape == (2, 4)
    for bad in ({"data": [0] * 7}, {"resolution": 0.0}, {"origin_x": math.nan},
                {"width": 0}, {"data": [0] * 7 + [101]}):
        with pytest.raises(ConfigError, match="occupancy map"):
            OccupancyMap.from_message_fields(**{**ok, **bad})
    with pytest.raises(ConfigError, match="unknown"):
        free_from_map(OccupancyMap.from_message_fields(**ok), SPEC, 0.1, 0.1, unknown="maybe")
