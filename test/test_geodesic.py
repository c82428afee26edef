"""Tests of the geodesic progress: sim.geodesic, core.reward.with_progress and the world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.guide import cost_to_go
from mrnav_ros.core.reward import RewardTerms, team_reward, with_progress
from mrnav_ros.core.scenarios import Scenario, validate_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.core.suites import evaluation_suite
from mrnav_ros.sim.geodesic import GeodesicFields, goal_field
from mrnav_ros.sim.world import BatchedWorld

SPEC = TeamSpec()
# A wall across the straight line from the start (x = 2) to the goal (x = 8).
WALL = np.array([[4.6, 2.5], [5.4, 2.5], [5.4, 7.5], [4.6, 7.5]])


def wall_scene() -> Scenario:
    starts = np.array([[2.0, 4.0], [2.0, 6.0], [1.2, 5.0]])
    return validate_scenario(Scenario("wall", (WALL,), starts, np.array([8.0, 5.0])), SPEC)


def test_field_matches_cost_to_go_on_the_free_cells():
    scene = evaluation_suite("random100", SPEC)[3]
    field = goal_field(scene, SPEC)
    grid = ClearanceGrid(scene.obstacles, SPEC, 0.1, 0.0)
    gi, gj = grid.cells(np.asarray(scene.goal))
    free = grid.free.copy()
    free[int(gi), int(gj)] = True
    want = cost_to_go(free, (int(gi), int(gj)), 0.1, neighbours=16)
    assert np.array_equal(np.isfinite(field[free]), np.isfinite(want[free]))
    reach = free & np.isfinite(want)
    np.testing.assert_allclose(field[reach], want[reach], rtol=0, atol=1e-9)


def test_field_goes_round_the_wall_and_fills_the_cells_near_it():
    scene = wall_scene()
    field = goal_field(scene, SPEC)
    res = 0.1
    cell = (int(2.0 / res), int(5.0 / res))  # the start centroid's side of the wall
    straight = 6.0
    # Round the wall's nearer end (y = 2.5) with R of clearance: at least this far.
    round_end = math.dist((2.05, 5.05), (5.0, 2.0)) + math.dist((5.0, 2.0), (8.0, 5.0))
    assert field[cell] > straight + 1.0
    assert round_end - 0.2 <= field[cell] <= round_end * 1.03 + 0.3
    # In the open, with the goal in sight, it is the straight line within the 16-neighbourhood.
    open_cell = (int(6.5 / res), int(2.0 / res))
    d = math.dist((6.55, 2.05), (8.0, 5.0))
    assert d - 0.15 <= field[open_cell] <= d * 1.03 + 0.15
    # Cells within R of the wall (no centroid path of their own) are finite and continuous.
    grid = ClearanceGrid(scene.obstacles, SPEC, res, 0.0)
    near = ~grid.free & np.isfinite(field)
    assert near.sum() > 0.9 * (~grid.free).sum()
    for axis in (0, 1):  # where the free region ends, the field does not jump
        a = np.moveaxis(field, axis, 0)
        f = np.moveaxis(grid.free, axis, 0)
        edge = f[:-1] != f[1:]
        assert np.abs(a[1:] - a[:-1])[edge].max() <= 2 * 0.1 * math.sqrt(5)
    # The band in front of the wall keeps the start side's cost (nearest, not cheapest).
    front, back = (int(4.35 / res), 50), (int(5.65 / res), 50)
    assert field[front] == pytest.approx(field[int(4.05 / res), 50] + 0.3, abs=0.05)
    assert field[front] > field[back] + 3.0


def test_goal_field_refuses_a_bad_goal():
    with pytest.raises(ValueError, match="goal"):
        goal_field(wall_scene(), SPEC, goal=np.array([np.nan, 1.0]))


def test_distance_is_bilinear_with_nearest_and_nan_fallbacks():
    fields = GeodesicFields(SPEC, 3)
    centres = (np.arange(fields.m) + 0.5) * fields.res
    fields.fields[:] = (2.0 * centres[:, None] + 0.5 * centres[None, :]).astype(np.float32)
    fields.fields[1, 29, 40] = np.inf  # a corner of the second point's, not its own cell
    fields.fields[2] = np.inf
    pts = np.array([[3.03, 4.07], [3.03, 4.07], [1.0, 1.0]])
    d = fields.distance(pts)
    assert d[0] == pytest.approx(2.0 * 3.03 + 0.5 * 4.07, abs=1e-4)
    assert d[1] == pytest.approx(2.0 * 3.05 + 0.5 * 4.05, abs=1e-4)  # its own cell's
    assert math.isnan(d[2])
    assert math.isnan(fields.distance(np.array([[np.nan, 1.0], [1, 1], [1, 1]]))[0])
    with pytest.raises(ValueError, match="shape"):
        fields.distance(np.zeros((2, 2)))


def test_fields_are_cached_per_scene_and_goal():
    fields = GeodesicFields(SPEC, 2, cache_size=2)
    calls = []

    def make():
        calls.append(1)
        return wall_scene()

    goal = np.array([8.0, 5.0], np.float32)
    fields.assign(0, 7, make, goal)
    fields.assign(1, 7, make, goal)
    assert len(calls) == 1 and np.array_equal(fields.fields[0], fields.fields[1])
    other = np.array([8.0, 4.0], np.float32)
    fields.assign(1, 7, make, other)  # another goal: a new field on the scene's cached cells
    assert len(calls) == 1 and fields.computed == 2
    np.testing.assert_array_equal(fields.fields[1],
                                  goal_field(wall_scene(), SPEC, other).astype(np.float32))
    fields.assign(0, None, make, goal)  # no key: never cached
    assert len(calls) == 2 and fields.computed == 3


def test_with_progress_replaces_only_the_progress():
    p0 = np.array([[[2.0, 4.0], [2.0, 6.0], [1.2, 5.0]], [[7.9, 4.0], [7.9, 6.0], [8.0, 5.0]]])
    p1 = p0 + np.array([0.0, 0.3])
    v = np.zeros_like(p0)
    goal = np.array([8.0, 5.3])
    terms = team_reward(p0, p1, v, v + [0.0, 0.6], goal, np.array([False, False]), SPEC)
    new = with_progress(terms, p1, goal, np.array([0.2, 0.2]), SPEC)
    assert new.goal[0] == pytest.approx(SPEC.w_g * 0.2)
    assert new.goal[1] == terms.goal[1] == SPEC.w_g * SPEC.r_goal  # reached: r_goal stays
    for name in ("efficiency", "collision", "connectivity", "smoothness"):
        assert np.array_equal(getattr(new, name), getattr(terms, name))
    parts = new.efficiency + new.goal + new.collision + new.connectivity + new.smoothness
    np.testing.assert_allclose(new.total, parts)
    kept = with_progress(terms, p1, goal, np.array([np.nan, 0.2]), SPEC)
    assert kept.goal[0] == terms.goal[0] and kept.total[0] == terms.total[0]
    assert isinstance(kept, RewardTerms)
    with pytest.raises(ValueError, match="progress"):
        with_progress(terms, p1, goal, np.zeros(3), SPEC)


@pytest.mark.parametrize("backend", ["core", "fused"])
def test_world_pays_the_geodesic_progress(backend):
    scene = wall_scene()
    geo = BatchedWorld(SPEC, 1, [scene], horizon=40, backend=backend, progress="geodesic")
    flat = BatchedWorld(SPEC, 1, [scene], horizon=40, backend=backend)
    geo.reset()
    flat.reset()
    field = GeodesicFields(SPEC, 1)
    field.assign(0, None, lambda: scene, scene.goal)
    start = field.distance(geo.positions.mean(axis=1))[0]
    # Head for the wall's lower end: along the shortest path, partly sideways to the goal.
    gains_geo, gains_flat, returns = [], [], []
    for _ in range(6):
        c = geo.positions.mean(axis=1)[0]
        world_dir = np.array([5.0, 1.6]) - c
        world_dir = 0.6 * world_dir / np.linalg.norm(world_dir)
        h = geo.headings[0]
        body = np.stack([np.cos(h) * world_dir[0] + np.sin(h) * world_dir[1],
                         -np.sin(h) * world_dir[0] + np.cos(h) * world_dir[1]], axis=-1)
        out_g = geo.step(body[None].astype(np.float32))
        out_f = flat.step(body[None].astype(np.float32))
        assert not out_g.done[0] and not out_f.done[0]
        gains_geo.append(out_g.terms["goal"][0])
        gains_flat.append(out_f.terms["goal"][0])
        returns.append(out_g.reward[0])
        np.testing.assert_array_equal(out_g.terms["efficiency"], out_f.terms["efficiency"])
    end = field.distance(geo.positions.mean(axis=1))[0]
    assert sum(gains_geo) == pytest.approx(SPEC.w_g * (start - end), rel=1e-4)
    # Along the path the geodesic progress is the distance moved (0.3 m per step, first one
    # from a standing start aside); the straight line pays much less of it.
    assert sum(gains_geo[1:]) == pytest.approx(SPEC.w_g * 0.3 * 5, rel=0.03)
    assert sum(gains_geo) > 1.5 * sum(gains_flat) > 0
    np.testing.assert_allclose(geo._return[0], sum(returns), rtol=1e-5)


def test_world_backends_agree_under_geodesic_progress():
    outs = {}
    for backend in ("core", "fused"):
        w = BatchedWorld(SPEC, 4, evaluation_suite("random100", SPEC)[:4], horizon=30,
                         backend=backend, progress="geodesic", seed=3)
        w.reset()
        rng = np.random.default_rng(0)
        rows = []
        for _ in range(40):
            out = w.step(rng.uniform(-0.5, 0.7, (4, 3, 2)).astype(np.float32))
            rows.append(out.reward.copy())
        outs[backend] = np.array(rows)
    np.testing.assert_allclose(outs["core"], outs["fused"], atol=1e-5)


def test_progress_setting_is_checked(tmp_path):
    with pytest.raises(ValueError, match="progress"):
        BatchedWorld(SPEC, 1, [wall_scene()], progress="manhattan")
    path = tmp_path / "sim.yaml"
    path.write_text("sim:\n  world:\n    progress: straight\n")
    with pytest.raises(ConfigError, match="field 'progress'"):
        BatchedWorld.from_config(SPEC, 1, path)
    path.write_text("sim:\n  world:\n    progress: geodesic\n    scenes: named:block\n")
    assert BatchedWorld.from_config(SPEC, 1, path).progress == "geodesic"


def test_with_progress_decides_the_goal_like_team_reward_at_the_boundary():
    rng = np.random.default_rng(5)
    k = 2000
    goal = np.array([5.0, 5.0], np.float32)
    angle = rng.uniform(0, 2 * math.pi, k)
    radius = SPEC.goal_eps + rng.uniform(-2e-6, 2e-6, k)
    centre = goal + np.stack([np.cos(angle), np.sin(angle)], axis=1) * radius[:, None]
    offsets = np.array([[0.0, 0.8], [0.7, -0.4], [-0.7, -0.4]])
    offsets -= offsets.mean(axis=0)
    p1 = (centre[:, None, :] + offsets[None]).astype(np.float32)
    p0 = p1 - np.float32(0.1)
    v = np.zeros_like(p1)
    terms = team_reward(p0, p1, v, v, goal, np.zeros(k, bool), SPEC)
    new = with_progress(terms, p1, goal, np.full(k, 0.05), SPEC)
    at_goal = terms.goal == np.float32(SPEC.w_g * SPEC.r_goal)
    assert 0 < at_goal.sum() < k  # both sides of the boundary are drawn
    np.testing.assert_array_equal(new.goal == np.float32(SPEC.w_g * SPEC.r_goal), at_goal)


def _reference_dijkstra(free, gi, gj, res, steps, weight):
    """The textbook search with Python's heapq on (cost, i, j) tuples, stale entries skipped."""
    import heapq

    m, n = free.shape
    cost = np.full((m, n), np.inf)
    cost[gi, gj] = 0.0
    done = np.zeros((m, n), bool)
    heap = [(0.0, gi, gj)]

    def ok(a, b):
        return 0 <= a < m and 0 <= b < n and free[a, b]

    while heap:
        c, i, j = heapq.heappop(heap)
        if done[i, j]:
            continue
        done[i, j] = True
        for di, dj, length, a1, b1, a2, b2, beside in steps:
            a, b = i + int(di), j + int(dj)
            if not ok(a, b) or done[a, b]:
                continue
            if beside > 0 and not (ok(i + int(a1), j + int(b1)) and ok(i + int(a2), j + int(b2))):
                continue
            nc = c + length * res * 0.5 * (weight[i, j] + weight[a, b])
            if nc < cost[a, b]:
                cost[a, b] = nc
                heapq.heappush(heap, (nc, a, b))
    return cost


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("spread", [3.0, 1e7])  # the bucket queue; weights too spread for it
def test_the_compiled_dijkstra_equals_the_textbook_search(seed, spread):
    from mrnav_ros.sim.geodesic import STEP_TABLE, weighted_dijkstra

    rng = np.random.default_rng(seed)
    free = rng.random((23, 31)) > 0.25
    weight = np.where(rng.random(free.shape) < 0.5, 1.0, rng.uniform(1.0, spread, free.shape))
    gi, gj = map(int, np.argwhere(free)[seed])
    cost = np.full(free.shape, np.inf)
    weighted_dijkstra(free, gi, gj, 0.1, STEP_TABLE, weight, cost)
    want = _reference_dijkstra(free, gi, gj, 0.1, STEP_TABLE, weight)
    np.testing.assert_array_equal(cost, want)
    assert np.isfinite(cost).sum() > 1


@pytest.mark.parametrize("seed", range(4))
def test_a_search_stopped_at_a_cell_has_settled_every_cheaper_cell(seed):
    from mrnav_ros.sim.geodesic import STEP_TABLE, weighted_dijkstra

    rng = np.random.default_rng(seed)
    free = rng.random((23, 31)) > 0.1
    weight = rng.uniform(1.0, 3.0, free.shape)
    gi, gj = map(int, np.argwhere(free)[seed])
    full = np.full(free.shape, np.inf)
    assert not weighted_dijkstra(free, gi, gj, 0.1, STEP_TABLE, weight, full)
    reached = np.argwhere(np.isfinite(full))
    assert len(reached) > 100
    si, sj = reached[np.argsort(full[np.isfinite(full)])[len(reached) // 2]]
    part = np.full(free.shape, np.inf)
    assert weighted_dijkstra(free, gi, gj, 0.1, STEP_TABLE, weight, part,
                             int(si) * free.shape[1] + int(sj))
    cheaper = full < full[si, sj]
    np.testing.assert_array_equal(part[cheaper], full[cheaper])
    assert part[si, sj] == full[si, sj]
    assert np.all(part[~cheaper] >= full[si, sj])  # unsettled: inf or not yet final
    assert np.isinf(part).sum() > np.isinf(full).sum()  # it did stop early
    # A cell that does not connect to the goal never stops the search.
    (ui, uj), = np.argwhere(~free)[:1]
    again = np.full(free.shape, np.inf)
    assert not weighted_dijkstra(free, gi, gj, 0.1, STEP_TABLE, weight, again,
                                 int(ui) * free.shape[1] + int(uj))
    np.testing.assert_array_equal(again, full)


def _reference_fill_unfree(free, cost, res, steps):
    """Each non-free cell: the cost of the grid-nearest free cell of finite cost, plus the
    grid distance, searched through non-free cells in (distance, row, column) order."""
    import heapq

    m, n = free.shape
    out = cost.copy()
    dist = np.full((m, n), np.inf)
    base = np.zeros((m, n))
    heap = []
    for i, j in np.argwhere(free & np.isfinite(cost)):
        if any(0 <= i + int(s[0]) < m and 0 <= j + int(s[1]) < n
               and not free[i + int(s[0]), j + int(s[1])] for s in steps):
            dist[i, j], base[i, j] = 0.0, cost[i, j]
            heap.append((0.0, int(i), int(j)))
    heapq.heapify(heap)
    done = free.copy()
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > dist[i, j] or (not free[i, j] and np.isfinite(out[i, j])):
            continue
        if not free[i, j]:
            done[i, j] = True
            out[i, j] = base[i, j] + d
        for s in steps:
            a, b = i + int(s[0]), j + int(s[1])
            if not (0 <= a < m and 0 <= b < n) or done[a, b]:
                continue
            nd = d + s[2] * res
            if nd < dist[a, b]:
                dist[a, b], base[a, b] = nd, base[i, j]
                heapq.heappush(heap, (nd, a, b))
    return out


@pytest.mark.parametrize("seed", range(4))
def test_fill_unfree_gives_each_blocked_cell_its_nearest_free_cells_cost(seed):
    from mrnav_ros.sim.geodesic import STEP_TABLE, fill_unfree, weighted_dijkstra

    rng = np.random.default_rng(seed)
    free = rng.random((23, 31)) > 0.35
    gi, gj = map(int, np.argwhere(free)[seed])
    cost = np.full(free.shape, np.inf)
    weighted_dijkstra(free, gi, gj, 0.1, STEP_TABLE, np.ones(free.shape), cost)
    want = _reference_fill_unfree(free, cost, 0.1, STEP_TABLE)
    fill_unfree(free, 0.1, STEP_TABLE, cost)
    np.testing.assert_array_equal(cost, want)
    assert np.isfinite(cost[~free]).any()
