"""Occupancy mapping with known poses: the team's own scans as the guide planner's map.

A lab with motion capture knows every robot's pose exactly, and every robot carries a dense
lidar (an RPLIDAR A2: 720 beams of 12 m at 10 Hz). That is mapping with known poses, the easy
half of SLAM. :class:`ScanMapper` keeps a log-odds occupancy grid over the arena and folds in
one scan at a time (:meth:`ScanMapper.integrate`):

- A beam's cells from the lidar to its return are **free**, the cell of the return is
  **occupied**. The cells a beam crosses are those of the points ``(k + 1/2) res / 2``
  metres along it, ``k = 0, 1, ...``, while short of its extent (half-cell steps: no cell a
  beam crosses by more than a sliver is missed).
  Within one scan each cell counts once, and a cell holding a return counts as occupied even
  where other beams of that scan pass through it; then its log-odds moves by ``hit`` or
  ``miss``, clamped to ``[clamp_min, clamp_max]`` (slam_toolbox's and OctoMap's rule).
- A beam with **no return** (``+inf`` or beyond ``range_max``, REP-117) frees its cells up to
  ``no_return_range``. An RPLIDAR reads ``+inf`` where nothing lies within 12 m, but also on
  a dark or glancing surface and for a dropped sample, so a miss is trusted only that far;
  a wall the beam missed is still marked by the hits of its neighbours in the same scan,
  which win the cell. Invalid readings (NaN, ``-inf``, zero, below ``range_min``) change
  nothing.
- **Teammates are not walls.** Every scan sees the other robots. A return within
  ``R + mate_tolerance`` of a known team member's position is not marked (the beam's cells
  before it are still free), and the cells lying wholly inside a member's disc of radius R
  are set free: no obstacle can be where a robot stands.

:meth:`ScanMapper.occupancy_map` gives the grid as a :class:`core.occupancy.OccupancyMap`
(occupancy in percent, -1 for never observed; what the guide node publishes as
``nav_msgs/OccupancyGrid``), and :meth:`ScanMapper.free_cells` the guide planner's free cells
from it by :func:`core.occupancy.free_from_map`, the one inflation by R + margin that
map_server maps get too. Unknown cells count as free by default (optimistic planning in
unknown terrain: the route goes through what nobody has seen, and is re-planned when a scan
shows a wall there) or as occupied. A prior map (``prior``) starts the grid: its occupied
cells at ``clamp_max``, its free cells at ``clamp_min``, its unknown cells unobserved, so the
scans update it.

numpy only, like the rest of :mod:`mrnav_ros.core`: the guide node runs it as it is. The
batched evaluator (``mrnav-eval --guide-points sensed``) runs the same rule for many teams at
once in a numba kernel (:mod:`mrnav_ros.sim.mapping_kernels`), which the tests hold to this
module cell for cell. ``mrnav-map-bench`` prints the cost of an update.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.occupancy import UNKNOWN_CHOICES, OccupancyMap, free_from_map
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec

__all__ = ["SENSED_MARGIN", "MappedGuide", "MapperConfig", "ScanMapper", "beam_directions",
           "beam_samples", "classify_ranges", "disc_cells"]

SENSED_MARGIN = 0.2
"""The guide's ``margin`` on a sensed map: the clearance beyond R that the route keeps where the
map lets it [m] (:class:`MappedGuide` falls back to 0 where it does not). A map known in
advance keeps ``core.guide.GuideConfig.margin`` (0.1 m, the random-scene generator's
solvability margin, with no fallback). Measured with the shipped model and sensed guide
points: corridor_with_corners passes 20 of 20 heading draws at 0.2, 19 at 0.1; random100
0.980 at 0.2, 0.990 at 0.1 (docs/evaluation.md, "Guide points without a map")."""

OCCUPIED_PERCENT = 65
"""Occupancy [%] at or above which a cell is an obstacle for the planner (map_server's
default ``occupied_thresh`` 0.65, the guide node's ``map_occupied_threshold``)."""


@dataclasses.dataclass(frozen=True)
class MapperConfig:
    """Settings of the scan mapper (ours; the paper has no mapper)."""

    resolution: float = 0.05
    """Map cell size [m] (a map_server map's usual cell)."""
    hit: float = 0.85
    """Log-odds added to a cell holding a return (probability 0.7)."""
    miss: float = -0.4
    """Log-odds added to a cell a beam passes through (probability 0.4)."""
    clamp_min: float = -2.0
    """Lowest log-odds (probability 0.12): a free cell turns occupied after 4 scans' hits."""
    clamp_max: float = 3.5
    """Highest log-odds (probability 0.97): an occupied cell turns free after 8 scans' misses."""
    no_return_range: float = 2.0
    """How far a beam with no return frees its cells [m] (the policy's lidar range)."""
    mate_tolerance: float = 0.1
    """Returns within ``R + mate_tolerance`` of a team member's position are the member [m]
    (room for the mocap's noise and the time between the scan and the pose)."""
    unknown: str = "free"
    """How never-observed cells count for the planner: ``free`` (optimistic) or
    ``occupied``."""

    def __post_init__(self) -> None:
        """Reject values that cannot make a map, naming the field."""
        for name in ("resolution", "hit", "miss", "clamp_min", "clamp_max", "no_return_range",
                     "mate_tolerance"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ConfigError(f"mapper: {name} must be a finite number, got {value!r}")
        if not 0 < self.resolution <= 0.5:
            raise ConfigError(f"mapper: resolution must be in (0, 0.5] m, got "
                              f"{self.resolution!r}")
        if not (self.hit > 0 > self.miss):
            raise ConfigError(f"mapper: hit must be > 0 and miss < 0, got {self.hit!r}, "
                              f"{self.miss!r}")
        if not (self.clamp_min < 0 < self.clamp_max):
            raise ConfigError(f"mapper: need clamp_min < 0 < clamp_max, got "
                              f"{self.clamp_min!r}, {self.clamp_max!r}")
        if self.no_return_range < 0 or self.mate_tolerance < 0:
            raise ConfigError(f"mapper: no_return_range and mate_tolerance must be >= 0, got "
                              f"{self.no_return_range!r}, {self.mate_tolerance!r}")
        if self.unknown not in UNKNOWN_CHOICES:
            raise ConfigError(f"mapper: unknown must be one of {UNKNOWN_CHOICES}, got "
                              f"{self.unknown!r}")

    @property
    def step(self) -> float:
        """Distance between a beam's sample points [m] (half a cell)."""
        return 0.5 * self.resolution

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for results files)."""
        return dataclasses.asdict(self)


def beam_directions(yaw: float, n: int, angle_min: float, angle_increment: float,
                    mount_yaw: float = 0.0) -> np.ndarray:
    """World-frame unit vectors ``(n, 2)`` of a scan's beams.

    Beam ``k`` points at world angle ``yaw + mount_yaw + angle_min + k angle_increment``
    (the laser frame turned by the mount and the robot's yaw, as the sim node renders it).
    """
    angles = (float(yaw) + float(mount_yaw)) + (float(angle_min)
                                                + np.arange(int(n)) * float(angle_increment))
    return np.stack([np.cos(angles), np.sin(angles)], axis=-1)


def classify_ranges(ranges: Any, range_min: float, range_max: float,
                    no_return_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Each beam's free extent [m] and whether it holds a return (REP-117).

    A reading in ``[range_min, range_max]`` is a return at that range; ``+inf`` or one beyond
    ``range_max`` is no return, free up to ``no_return_range``; NaN, ``-inf`` and readings
    below ``range_min`` (zero, negative) are invalid: extent 0, no return.
    """
    r = np.asarray(ranges, dtype=np.float64)
    hit = (r >= range_min) & (r <= range_max)
    none = (r > range_max) & ~np.isnan(r)
    extent = np.where(hit, r, np.where(none, float(no_return_range), 0.0))
    return extent, hit


def beam_samples(origin: Any, directions: np.ndarray, extent: np.ndarray,
                 step: float) -> np.ndarray:
    """The points ``(S, 2)`` along the beams at ``(k + 1/2) step``, short of each extent."""
    counts = np.floor(np.asarray(extent, dtype=np.float64) / step).astype(np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros((0, 2))
    beam = np.repeat(np.arange(counts.size), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(total) - np.repeat(first, counts)
    t = (k + 0.5) * step
    o = np.asarray(origin, dtype=np.float64)
    return np.stack([o[0] + t * directions[beam, 0], o[1] + t * directions[beam, 1]], axis=-1)


def disc_cells(shape: tuple[int, int], resolution: float, centres: Any,
               radius: float) -> np.ndarray:
    """``(rows, cols)`` bool: cells lying wholly inside a disc of ``radius`` round a centre.

    A cell lies wholly inside when its centre is within ``radius`` less half its diagonal.
    """
    out = np.zeros(shape, dtype=bool)
    inner = radius - resolution * math.sqrt(0.5)
    if inner <= 0:
        return out
    ys = (np.arange(shape[0]) + 0.5) * resolution
    xs = (np.arange(shape[1]) + 0.5) * resolution
    for cx, cy in np.asarray(centres, dtype=np.float64).reshape(-1, 2):
        r0 = max(0, int(math.floor((cy - inner) / resolution)))
        r1 = min(shape[0], int(math.ceil((cy + inner) / resolution)) + 1)
        c0 = max(0, int(math.floor((cx - inner) / resolution)))
        c1 = min(shape[1], int(math.ceil((cx + inner) / resolution)) + 1)
        if r0 >= r1 or c0 >= c1:
            continue
        d2 = (ys[r0:r1, None] - cy) ** 2 + (xs[None, c0:c1] - cx) ** 2
        out[r0:r1, c0:c1] |= d2 <= inner * inner
    return out


class ScanMapper:
    """A log-odds occupancy grid of the arena, updated from scans at known poses.

    The grid covers ``[0, arena_size]^2`` in the world frame: ``logodds[row, col]`` is the
    cell of ``y`` in ``[row res, (row + 1) res)`` and ``x`` in ``[col res, (col + 1) res)``
    (nav_msgs/OccupancyGrid's row-major layout, origin (0, 0)). ``observed`` marks the cells
    some scan (or the prior) has spoken about.
    """

    def __init__(self, spec: TeamSpec, config: MapperConfig | None = None,
                 prior: OccupancyMap | None = None) -> None:
        """An empty map of ``spec``'s arena, or ``prior`` resampled onto it."""
        self.spec = spec
        self.config = config or MapperConfig()
        self.res = float(self.config.resolution)
        m = int(math.ceil(spec.arena_size / self.res - 1e-9))
        self.shape = (m, m)
        self.logodds = np.zeros(self.shape)
        """Log-odds of occupancy per cell (0: no evidence)."""
        self.observed = np.zeros(self.shape, dtype=bool)
        """Cells any scan or the prior has observed."""
        self.scans = 0
        """Scans integrated so far."""
        if prior is not None:
            self._load_prior(prior)

    def _load_prior(self, prior: OccupancyMap) -> None:
        """Start from ``prior``: occupied cells certain, free cells certain, unknown unseen."""
        c = (np.arange(self.shape[0]) + 0.5) * self.res
        x, y = np.meshgrid(c, c, indexing="xy")  # rows y, columns x
        ox, oy, yaw = prior.origin
        dx, dy = x - ox, y - oy
        u = np.floor((math.cos(yaw) * dx + math.sin(yaw) * dy) / prior.resolution)
        v = np.floor((-math.sin(yaw) * dx + math.cos(yaw) * dy) / prior.resolution)
        h, w = prior.data.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        value = np.full(self.shape, -1, dtype=np.int16)
        value[inside] = prior.data[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        self.observed = value >= 0
        self.logodds = np.where(value >= OCCUPIED_PERCENT, self.config.clamp_max,
                                np.where(value >= 0, self.config.clamp_min, 0.0))

    def cell_of(self, points: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows, columns and an inside-the-grid mask of world ``points (..., 2)``."""
        p = np.asarray(points, dtype=np.float64)
        col = np.floor(p[..., 0] / self.res).astype(np.int64)
        row = np.floor(p[..., 1] / self.res).astype(np.int64)
        inside = (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        return row, col, inside

    def integrate(self, origin: Any, directions: np.ndarray, ranges: Any, range_min: float,
                  range_max: float, team_positions: Any = None) -> int:
        """Fold in one scan taken at ``origin (2,)``; returns how many cells changed state.

        ``directions (K, 2)``: the beams' world-frame unit vectors (:func:`beam_directions`);
        ``ranges (K,)`` their readings; ``team_positions (M, 2)``: every team member's
        position now (returns near them are not walls, their discs are cleared). A cell
        changes state when it turns observed or crosses the planner's occupied threshold.
        """
        cfg = self.config
        o = np.asarray(origin, dtype=np.float64).reshape(2)
        dirs = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
        r = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if dirs.shape[0] != r.size:
            raise ValueError(f"ScanMapper.integrate: {dirs.shape[0]} directions for {r.size} "
                             f"ranges")
        if not np.isfinite(o).all():
            raise ValueError(f"ScanMapper.integrate: origin must be finite, got {o}")
        mates = np.zeros((0, 2)) if team_positions is None else \
            np.asarray(team_positions, dtype=np.float64).reshape(-1, 2)
        extent, hit = classify_ranges(r, range_min, range_max, cfg.no_return_range)
        with np.errstate(invalid="ignore"):  # inf * 0 where a reading is no return
            ends = o + r[:, None] * dirs
        if mates.size and hit.any():
            near = ((ends[hit, None, :] - mates[None]) ** 2).sum(-1).min(axis=1)
            keep = near > (self.spec.radius + cfg.mate_tolerance) ** 2
            hit[np.flatnonzero(hit)[~keep]] = False
        free = np.zeros(self.shape, dtype=bool)
        row, col, inside = self.cell_of(beam_samples(o, dirs, extent, cfg.step))
        free[row[inside], col[inside]] = True
        occupied = np.zeros(self.shape, dtype=bool)
        row, col, inside = self.cell_of(ends[hit])
        occupied[row[inside], col[inside]] = True
        free &= ~occupied
        discs = disc_cells(self.shape, self.res, mates, self.spec.radius)
        touched = np.flatnonzero(free | occupied | discs)
        before = self._state(touched)
        self.logodds[free] = np.maximum(self.logodds[free] + cfg.miss, cfg.clamp_min)
        self.logodds[occupied] = np.minimum(self.logodds[occupied] + cfg.hit, cfg.clamp_max)
        self.observed |= free | occupied
        self.logodds[discs] = cfg.clamp_min
        self.observed |= discs
        self.scans += 1
        return int((self._state(touched) != before).sum())

    def clear_discs(self, positions: Any) -> None:
        """Set free (and observed) the cells wholly inside the robots' discs at ``positions``."""
        inside = disc_cells(self.shape, self.res, positions, self.spec.radius)
        self.logodds[inside] = self.config.clamp_min
        self.observed |= inside

    def _state(self, cells: np.ndarray) -> np.ndarray:
        """Per flat cell index: 0 unobserved, 1 free, 2 occupied (for the planner)."""
        lo = self.logodds.reshape(-1)[cells]
        occupied = np.rint(100.0 / (1.0 + np.exp(-lo))) >= OCCUPIED_PERCENT
        return np.where(self.observed.reshape(-1)[cells], 1 + occupied, 0).astype(np.int8)

    def occupied_cells(self) -> np.ndarray:
        """``(rows, cols)`` bool: observed cells at or above the occupied threshold."""
        return self.observed & (self.percent() >= OCCUPIED_PERCENT)

    def percent(self) -> np.ndarray:
        """Occupancy probability per cell in percent (0..100, int16)."""
        return np.rint(100.0 / (1.0 + np.exp(-self.logodds))).astype(np.int16)

    def occupancy_map(self, frame_id: str = "world") -> OccupancyMap:
        """The grid as an occupancy map: percent where observed, -1 elsewhere; origin (0, 0)."""
        data = np.where(self.observed, self.percent(), -1).astype(np.int8)
        return OccupancyMap(data, self.res, (0.0, 0.0, 0.0), frame_id)

    def free_cells(self, resolution: float, margin: float) -> np.ndarray:
        """The guide planner's ``(m, m)`` free cells: the map inflated by ``R + margin``.

        :func:`core.occupancy.free_from_map` on :meth:`occupancy_map`, with this mapper's
        ``unknown`` rule and the occupied threshold :data:`OCCUPIED_PERCENT`.
        """
        return free_from_map(self.occupancy_map(), self.spec, resolution, margin,
                             OCCUPIED_PERCENT, self.config.unknown)

    def sensed_fraction(self) -> float:
        """Fraction of the arena's cells that some scan (or the prior) has observed."""
        return float(self.observed.mean())


class MappedGuide:
    """Guide points on a map that the scans keep changing (the guide node's and evaluator's).

    Holds the guide field of the mapper's current free cells towards the goal and decides
    when to re-plan (:meth:`refresh`): the cost-to-go is rebuilt (about 10 ms) when

    - there is no field yet, or the goal moved (:meth:`set_goal`);
    - a cell of the current route (the grid path from the centroid to the goal at the last
      plan, or the path from where the centroid is now) turned blocked even with no margin
      (closer than R to a wall that a scan has just shown): at once;
    - the route came within R + ``margin`` of a newly seen wall, or cells turned free (a
      shorter route may have opened), at most every ``replan_period`` seconds. As the scans
      refine a wall near the route, cells on the rim of its inflated band flip; re-planning
      at each flip made the guide point jump from tick to tick.

    Changes elsewhere leave the route as short as it was (blocking cells off the route only
    lengthens other paths), so they wait. :attr:`replans` counts the rebuilds.

    Where the team's cell does not connect to the goal with the guide's ``margin``, the plan
    is made again with ``fallback_margin`` (default 0: the route may pass as close as R plus
    the map's rounding). A sensed map is a little more conservative than the true one (an
    obstacle may lie anywhere in a map cell holding a return, so the inflation adds half a
    cell's diagonal), and that can close a passage the true map leaves open by a hair.
    """

    def __init__(self, mapper: ScanMapper, guide: GuideConfig | None = None,
                 replan_period: float = 2.0, fallback_margin: float | None = 0.0) -> None:
        """Plan on ``mapper``'s map with ``guide`` (a ``core.guide.GuideConfig``)."""
        self.mapper = mapper
        self.guide = guide or GuideConfig()
        self.fallback_margin = fallback_margin
        self.margin = self.guide.margin
        """The margin of the current plan (the guide's, or the fallback)."""
        if not (math.isfinite(replan_period) and replan_period >= 0):
            raise ConfigError(f"replan_period must be a finite number >= 0, got "
                              f"{replan_period!r}")
        self.replan_period = float(replan_period)
        self.goal: np.ndarray | None = None
        self.field: Any = None
        """The current ``core.guide.GuideField`` (None before the first plan)."""
        self.free: np.ndarray | None = None
        """The planner's free cells the field was built on."""
        self.route: np.ndarray = np.zeros((0, 2))
        """Cell centres of the grid route from the centroid at the last plan to the goal."""
        self.replans = 0
        self._blocked: np.ndarray | None = None
        self._planned_at = -math.inf
        self._opened = False
        """Cells opened since the last plan (a re-plan is due once the period has passed)."""
        self._near = False
        """The route came within the margin of a newly seen wall (a re-plan is due too)."""
        self.reason = ""
        """Why the last re-plan happened (new goal, a wall on the route, cells opened)."""

    def set_goal(self, goal: Any) -> None:
        """Head for ``goal (2,)``; the next :meth:`refresh` re-plans if it moved."""
        g = np.asarray(goal, dtype=np.float64).reshape(2)
        if self.goal is None or not np.allclose(g, self.goal, atol=1e-9):
            self.goal = g.copy()
            self.field = None

    def _blocked_now(self) -> np.ndarray:
        """The mapper's cells that block the planner (occupied, or unknown when they count)."""
        blocked = self.mapper.occupied_cells()
        if self.mapper.config.unknown == "occupied":
            blocked = blocked | ~self.mapper.observed
        return blocked

    def _cut(self, free: np.ndarray, points: np.ndarray) -> bool:
        """Whether any of ``points (K, 2)`` (not the goal's cell) lies in a blocked cell."""
        if points.size == 0:
            return False
        m = free.shape[0]
        idx = np.clip(np.floor(points / self.guide.resolution).astype(int), 0, m - 1)
        ok = free[idx[:, 0], idx[:, 1]]
        goal_cell = np.clip(np.floor(self.goal / self.guide.resolution).astype(int), 0, m - 1)
        ok |= (idx == goal_cell).all(axis=1)
        return not bool(ok.all())

    def refresh(self, centroid: Any, now: float) -> bool:
        """Re-plan for the team at ``centroid`` at time ``now`` [s] if the map asks.

        Returns whether it re-planned.
        """
        if self.goal is None:
            return False
        c = np.asarray(centroid, dtype=np.float64).reshape(2)
        blocked = self._blocked_now()
        replan = self.field is None
        if not replan and not np.array_equal(blocked, self._blocked):
            free = self.mapper.free_cells(self.guide.resolution, self.margin)
            self._opened |= bool((free & ~self.free).any())
            self.free = free
            here = self.field.path_from(c, length=math.inf) \
                if self.field.reaches(c) else np.zeros((0, 2))
            hard = free if self.margin <= 0 else \
                self.mapper.free_cells(self.guide.resolution, 0.0)
            replan = self._cut(hard, self.route) or self._cut(hard, here)
            if replan:
                self.reason = "a wall on the route"
            else:
                self._near |= self._cut(free, self.route) or self._cut(free, here)
        if not replan and (self._opened or self._near) \
                and now - self._planned_at >= self.replan_period:
            replan = True
            self.reason = "the route within the margin of a wall" if self._near \
                else "cells opened"
        elif self.field is None:
            self.reason = "new goal"
        self._blocked = blocked
        if not replan:
            return False
        n = self.mapper.spec.n_robots
        here = Scenario("sensed", (), np.repeat(c[None], n, axis=0), self.goal)
        margins = [self.guide.margin]
        if self.fallback_margin is not None and self.fallback_margin < self.guide.margin:
            margins.append(float(self.fallback_margin))
        for margin in margins:
            self.margin = margin
            self.free = self.mapper.free_cells(self.guide.resolution, margin)
            self.field = GuideField(here, self.mapper.spec, self.guide, free=self.free)
            if self.field.reachable:
                break
        self.route = self.field.path_from(c, length=math.inf) if self.field.reachable \
            else np.zeros((0, 2))
        self._planned_at = float(now)
        self._opened = self._near = False
        self.replans += 1
        return True

    def guide_point(self, centroid: Any) -> np.ndarray:
        """The guide point for ``centroid`` on the current field (the goal before a plan)."""
        if self.field is None:
            if self.goal is None:
                raise RuntimeError("MappedGuide.guide_point: no goal set")
            return self.goal.copy()
        return self.field.guide_point(centroid)


def benchmark(scene: str = "groove", scans: int = 30, beams: int = 720, rate: float = 10.0,
              seed: int = 0) -> dict[str, float]:
    """Time :meth:`ScanMapper.integrate` on a team's A2-shaped scans; a dict of the figures.

    Every robot of ``scene``'s team scans ``scans`` times from points along the straight line
    to the goal (``beams`` beams, 12 m, teammates as discs, rendered by
    :func:`core.scan.emulate_rplidar_scan`); the scans are rendered before the clock starts.
    Also times :meth:`ScanMapper.free_cells` and the guide field built on them.
    """
    import time

    from mrnav_ros.core.geometry import ObstacleSet
    from mrnav_ros.core.guide import GuideConfig, GuideField
    from mrnav_ros.core.scan import emulate_rplidar_scan
    from mrnav_ros.core.scenarios import load_scenario

    spec = TeamSpec.load()
    sc = load_scenario(scene, spec)
    obstacles = ObstacleSet.from_polygons(sc.obstacles, spec)
    rng = np.random.default_rng(seed)
    headings = rng.uniform(-math.pi, math.pi, spec.n_robots)
    n = spec.n_robots
    work = []
    for k in range(scans):
        pos = sc.starts + (k / max(scans - 1, 1)) * 0.5 * (sc.goal - sc.start_centroid)
        for i in range(n):
            others = [j for j in range(n) if j != i]
            circles = np.column_stack([pos[others], np.full(n - 1, spec.radius)])
            f = emulate_rplidar_scan(pos[i], float(headings[i]), obstacles, circles=circles,
                                     n=beams)
            dirs = beam_directions(headings[i], beams, f["angle_min"], f["angle_increment"])
            work.append((pos[i], dirs, f["ranges"], f["range_min"], f["range_max"], pos))
    mapper = ScanMapper(spec)
    times = []
    for args in work:
        start = time.perf_counter()
        mapper.integrate(*args)
        times.append(time.perf_counter() - start)
    guide = GuideConfig()
    start = time.perf_counter()
    free = mapper.free_cells(guide.resolution, guide.margin)
    t_free = time.perf_counter() - start
    start = time.perf_counter()
    GuideField(sc, spec, guide, free=free)
    t_field = time.perf_counter() - start
    per_scan = float(np.median(times))
    return {"scan_ms_median": 1e3 * per_scan, "scan_ms_p99": 1e3 * float(np.quantile(times, 0.99)),
            "team_cycle_ms": 1e3 * per_scan * n, "period_ms": 1e3 / rate,
            "period_fraction": per_scan * n * rate, "free_cells_ms": 1e3 * t_free,
            "field_ms": 1e3 * t_field, "sensed_fraction": mapper.sensed_fraction()}


def main(argv: list[str] | None = None) -> int:
    """``python -m mrnav_ros.core.mapping``: print the mapper's update cost."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mrnav_ros.core.mapping",
        description="Cost of the scan mapper's update: a team's RPLIDAR-A2-shaped scans "
        "folded into the log-odds grid, against the scan period.")
    parser.add_argument("--scene", default="groove", help="named scene or scenario file")
    parser.add_argument("--scans", type=int, default=30, help="scans per robot (default 30)")
    parser.add_argument("--beams", type=int, default=720, help="beams per scan (default 720)")
    parser.add_argument("--rate", type=float, default=10.0, help="scan rate [Hz]")
    args = parser.parse_args(argv)
    if args.scans < 1 or args.beams < 2 or not args.rate > 0:
        parser.error("--scans must be >= 1, --beams >= 2 and --rate > 0")
    r = benchmark(args.scene, args.scans, args.beams, args.rate)
    n = TeamSpec.load().n_robots
    print(f"scan mapper, {args.scene}: {n} robots x {args.beams} beams at {args.rate:g} Hz, "
          f"{args.scans} scans each")
    print(f"  one scan: median {r['scan_ms_median']:.2f} ms, p99 {r['scan_ms_p99']:.2f} ms")
    print(f"  the team's scans per period: {r['team_cycle_ms']:.1f} ms of {r['period_ms']:.0f} "
          f"ms ({100 * r['period_fraction']:.0f} % of one core)")
    print(f"  planner's free cells {r['free_cells_ms']:.1f} ms, guide field "
          f"{r['field_ms']:.1f} ms (on a change near the route); sensed "
          f"{100 * r['sensed_fraction']:.0f} % of the arena")
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main())
