"""A centralized reference planner: what a team that knows the map and plans jointly achieves.

Not the paper's method and not a robot-side controller. It has the whole map and every start,
and it plans all robots' motions together before the first step; the learned policy sees only
its own 2 m lidar and its teammates. It answers one question the learned results cannot: how
efficient can a real team (robots that collide with each other, on the paper's scenes and
episode rules) be, measured by the same evaluator? :mod:`mrnav_ros.evaluation.bound` gives an
upper bound that lets robots pass through each other; this planner gives a feasible plan, so
the attainable efficiency on a scene lies between the two.

The plan of one scene (:func:`plan_team`):

1. Each robot's shortest grid path from its start to every cell: :func:`core.guide.cost_to_go`
   over the 16-neighbourhood of :class:`core.clearance.ClearanceGrid` (cell centres at least
   R + ``margin`` from obstacles and the border).
2. Goal placements: :func:`core.formations.goal_formations` (N-gon, line and for N >= 4 two
   files, 12 rotations)
   for every side in ``sides``, keeping those whose discs stand clear. Each placement and each
   assignment of robots to its places is ranked by its longest grid path, then by the sum.
3. For the best ``candidates`` of them, each robot's grid path is shortened by string pulling
   against the exact obstacle geometry (every segment keeps R + ``clearance``), and timed:
   either all robots drive at v_max and wait at their places, or each drives at
   ``v_max * L_i / L_max`` so that all arrive together. A step whose straight chord would cut
   a corner of the path closer than R + ``clearance`` / 2 to an obstacle ends at the corner.
4. A timed plan is kept only if no two robots come closer than 2R + ``clearance`` during any
   step (the swept test of :func:`core.collision.swept_robots_collide`) and no robot touches an
   obstacle (:func:`core.collision.swept_circle_hits_obstacles`). Where robots meet, they wait
   at their starts: every combination of delays of 0..``max_delay`` steps with at least one
   robot not waiting, the shortest longest wait first, and the first that works is kept. Where
   there are more than 4096 combinations (N >= 4) one robot waits at a time, and last the
   delays of prioritized planning (each robot, shortest track first, waits the fewest steps
   that keep it clear of those before it; up to ``max_delay * (N - 1)``).
5. The plan chosen is the one whose centroid first comes within ``eps_g - tolerance`` of the
   goal, among those whose mean connectivity violation
   (:func:`core.metrics.connectivity_violation`) is at most ``max_violation``, or among all
   plans if none is; ties go to the smaller violation.

No plan (no placement reachable, or every timing collides): :func:`plan_team` returns None
and :class:`PlannerController` holds that team still, so the episode ends as a timeout.
Beyond that preference the plan ignores d; the evaluator reports the connectivity it reaches.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np

from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.collision import (
    circle_hits_obstacles,
    swept_circle_hits_obstacles,
    swept_robots_collide,
)
from mrnav_ros.core.formations import goal_formations
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.guide import cost_to_go, descend
from mrnav_ros.core.metrics import connectivity_violation
from mrnav_ros.core.observation import clip_action, world_to_body
from mrnav_ros.core.reward import goal_distance
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec

__all__ = ["PlannerConfig", "TeamPlan", "plan_team", "PlannerController"]

_NEIGHBOURS = 16
_MAX_DELAY_OPTIONS = 4096
_FLOAT32_SLACK = 1e-3
"""[m] the final check keeps this beyond R: the world steps float32 positions."""


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Settings of the reference planner (ours; the paper has no such planner)."""

    resolution: float = 0.1
    """Grid cell [m]."""
    margin: float = 0.05
    """Clearance beyond R that the grid's free cell centres keep [m]."""
    clearance: float = 0.02
    """Clearance beyond R (obstacles) and beyond 2R (robot pairs) that the timed plan keeps [m]."""
    sides: tuple[float, ...] = (1.1, 1.4, 1.8)
    """Sides of the goal placements tried [m]; placements whose robots would overlap are
    rejected by the plan's collision test."""
    candidates: int = 12
    """How many of the best-ranked placements and assignments are timed and checked."""
    max_delay: int = 8
    """Longest wait at the start [steps] that a robot may take to let another pass. Teams
    with more combinations than ``_MAX_DELAY_OPTIONS`` delay one robot at a time."""
    tolerance: float = 0.005
    """The plan's centroid must come this far inside the goal zone [m] (float32 positions)."""
    max_violation: float = 0.05
    """Plans whose mean connectivity violation (the episode's -connectivity) exceeds this [m]
    are taken only where no other plan is found."""

    def __post_init__(self) -> None:
        """Reject meaningless values with a message naming the field."""
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"PlannerConfig.{name}: {why}, got {getattr(self, name)!r}")

        for name, lo, hi in (("resolution", 0.02, 0.5), ("margin", 0.0, 1.0),
                             ("clearance", 0.0, 0.5), ("tolerance", 0.0, 0.1),
                             ("max_violation", 0.0, 10.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or not lo <= value <= hi:
                raise bad(name, f"must be a number in [{lo}, {hi}]")
        for name, lo in (("candidates", 1), ("max_delay", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise bad(name, f"must be an integer >= {lo}")
        sides = self.sides
        if isinstance(sides, list):  # from YAML or JSON
            sides = tuple(sides)
            object.__setattr__(self, "sides", sides)
        if not isinstance(sides, tuple) or not sides or any(
                isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s)
                or s <= 0 for s in sides):
            raise bad("sides", "must be a non-empty list of positive numbers")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for results files."""
        d = dataclasses.asdict(self)
        d["sides"] = list(self.sides)
        return d


@dataclasses.dataclass(frozen=True)
class TeamPlan:
    """A timed, checked plan of one team."""

    positions: np.ndarray
    """(K + 1, N, 2) planned positions after each step, ``positions[0]`` the starts."""
    steps: int
    """The step after which the centroid is first inside the goal zone (the episode's T')."""
    violation: float
    """Sum over steps 1..``steps`` of the connectivity violation c_t [m]."""
    mode: str
    """``"full_speed"`` or ``"together"`` (see the module text)."""
    start_dist: float
    """|c_0 - g| [m]."""

    def efficiency(self, spec: TeamSpec) -> float:
        """``(|c_0 - g| / v_max) / (steps dt)``: the paper's efficiency if tracked exactly."""
        return (self.start_dist / spec.v_max) / (self.steps * spec.dt)


def _clear(a: np.ndarray, b: np.ndarray, radius: float, obstacles: ObstacleSet) -> np.ndarray:
    """Whether discs moving a -> b (..., 2) stay clear of obstacles and walls."""
    return ~swept_circle_hits_obstacles(a, b, radius, obstacles)


def _string_pull(points: np.ndarray, radius: float, obstacles: ObstacleSet) -> np.ndarray:
    """Shorten a polyline: from each kept point jump to the farthest point it sees clear."""
    out = [points[0]]
    i, last = 0, len(points) - 1
    while i < last:
        rest = points[i + 1:]
        ok = _clear(np.broadcast_to(points[i], rest.shape), rest, radius, obstacles)
        # The farthest visible point; the next one is always visible (a grid step in free
        # space, or the exact end points next to their cells), so there is one.
        far = np.flatnonzero(ok)
        j = i + 1 + (int(far[-1]) if far.size else 0)
        out.append(points[j])
        i = j
    return np.asarray(out)


def _timed(path: np.ndarray, speed: float, dt: float, radius: float,
           obstacles: ObstacleSet) -> np.ndarray:
    """Positions after each step along ``path`` at ``speed``; steps end at corners they cut."""
    seg = np.diff(path, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = float(arc[-1])

    def point(s: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(seg) - 1))
        f = 0.0 if seg_len[k] == 0 else (s - arc[k]) / seg_len[k]
        return path[k] + min(max(f, 0.0), 1.0) * seg[k]

    out = [path[0]]
    s = 0.0
    step = speed * dt
    while s < total - 1e-9:
        s_next = min(s + step, total)
        p_next = point(s_next)
        if not _clear(out[-1], p_next, radius, obstacles):
            corners = arc[(arc > s + 1e-9) & (arc < s_next - 1e-9)]
            if corners.size:
                s_next = float(corners[0])
                p_next = point(s_next)
        out.append(p_next)
        s = s_next
    return np.asarray(out)


def _assemble(tracks: list[np.ndarray], delays: tuple[int, ...]) -> np.ndarray:
    """(K + 1, N, 2) from per-robot tracks, each robot starting ``delays[i]`` steps late."""
    lengths = [len(t) + d for t, d in zip(tracks, delays)]
    k = max(lengths)
    out = np.empty((k, len(tracks), 2))
    for i, (t, d) in enumerate(zip(tracks, delays)):
        out[:d, i] = t[0]
        out[d:d + len(t), i] = t
        out[d + len(t):, i] = t[-1]
    return out


def _delay_options(n: int, max_delay: int) -> list[tuple[int, ...]]:
    """Start delays of the robots, at least one zero, by longest then total delay.

    Every combination where there are at most ``_MAX_DELAY_OPTIONS`` of them (N = 3: 217 for
    8 steps), else one robot waiting at a time.
    """
    if (max_delay + 1) ** n <= _MAX_DELAY_OPTIONS:
        options = [d for d in itertools.product(range(max_delay + 1), repeat=n)
                   if min(d) == 0]
    else:
        options = [(0,) * n] + [tuple(w if k == r else 0 for k in range(n))
                                for w in range(1, max_delay + 1) for r in range(n)]
    return sorted(options, key=lambda d: (max(d), sum(d), d))


def _prioritized_delays(tracks: list[np.ndarray], spec: TeamSpec, cfg: PlannerConfig
                        ) -> tuple[int, ...] | None:
    """Start delays by prioritized planning, for teams too large to try every combination.

    The robots go in the order of their track lengths (the shortest, usually the one nearest
    its place, first); each waits the fewest steps, up to ``max_delay * (N - 1)``, at which its
    track keeps 2R + ``clearance`` from every robot placed before it over every step (swept).
    None: some robot finds no such delay.
    """
    order = sorted(range(len(tracks)), key=lambda i: (len(tracks[i]), i))
    delays = [0] * len(tracks)
    placed: list[int] = []
    radius = spec.radius + cfg.clearance / 2.0
    for i in order:
        for d in range(cfg.max_delay * (len(tracks) - 1) + 1):
            ok = True
            for j in placed:
                pair = _assemble([tracks[j], tracks[i]], (delays[j], d))
                if swept_robots_collide(pair[:-1], pair[1:], radius).any():
                    ok = False
                    break
            if ok:
                delays[i] = d
                break
        else:
            return None
        placed.append(i)
    return tuple(delays)


def _score(positions: np.ndarray, goal: np.ndarray, spec: TeamSpec, cfg: PlannerConfig
           ) -> tuple[int, float] | None:
    """(steps to the goal zone, violation sum); None: two robots meet, or it never arrives.

    The obstacle test is the caller's (it does not depend on the start delays).
    """
    if spec.n_robots > 1 and swept_robots_collide(
            positions[:-1], positions[1:], spec.radius + cfg.clearance / 2.0).any():
        return None
    dist = goal_distance(positions, goal)
    inside = np.flatnonzero(dist[1:] <= spec.goal_eps - cfg.tolerance)
    if not inside.size:
        return None
    steps = int(inside[0]) + 1
    violation = float(connectivity_violation(positions[1:steps + 1], spec).sum())
    return steps, violation


def plan_team(scenario: Scenario, spec: TeamSpec, config: PlannerConfig | None = None
              ) -> TeamPlan | None:
    """Plan the whole team's motion on ``scenario`` (see the module text); None if none found."""
    cfg = config or PlannerConfig()
    n = spec.n_robots
    obstacles = ObstacleSet.from_polygons(list(scenario.obstacles), spec)
    grid = ClearanceGrid(scenario.obstacles, spec, cfg.resolution, cfg.margin)
    starts = np.asarray(scenario.starts, dtype=np.float64)
    goal = np.asarray(scenario.goal, dtype=np.float64)
    si, sj = grid.cells(starts)
    roots = [(int(a), int(b)) for a, b in zip(si, sj)]
    fields = [cost_to_go(grid.free, root, cfg.resolution, neighbours=_NEIGHBOURS)
              for root in roots]
    r_plan = spec.radius + cfg.clearance
    start_dist = float(goal_distance(starts, goal))

    ranked = []
    for side in cfg.sides:
        for places in goal_formations(goal, spec, float(side)):
            if circle_hits_obstacles(places, r_plan, obstacles).any():
                continue
            pi, pj = grid.cells(places)
            cells = list(zip(pi.tolist(), pj.tolist()))
            for perm in itertools.permutations(range(n)):
                lengths = [fields[i][cells[perm[i]]] for i in range(n)]
                if not all(math.isfinite(x) for x in lengths):
                    continue
                ranked.append((max(lengths), sum(lengths), places, perm, cells))
    ranked.sort(key=lambda r: (r[0], r[1]))

    delay_options = _delay_options(n, cfg.max_delay)
    best: tuple[tuple[bool, int, float], TeamPlan] | None = None
    for _, _, places, perm, cells in ranked[:cfg.candidates]:
        paths = []
        for i in range(n):
            # Down robot i's field from its place to its start (a field rooted at the start).
            cell_path = descend(fields[i], cfg.resolution, cells[perm[i]], roots[i],
                                neighbours=_NEIGHBOURS)
            if cell_path[-1] != roots[i]:
                break
            centres = (np.asarray(cell_path[::-1], dtype=np.float64) + 0.5) * cfg.resolution
            pts = np.concatenate([starts[i:i + 1], centres, places[perm[i]][None]])
            paths.append(_string_pull(pts, r_plan, obstacles))
        if len(paths) < n:
            continue
        lengths = [float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in paths]
        longest = max(max(lengths), 1e-9)
        for mode in ("full_speed", "together"):
            speeds = [spec.v_max if mode == "full_speed"
                      else spec.v_max * max(length / longest, 0.05) for length in lengths]
            tracks = [_timed(p, v, spec.dt, spec.radius + cfg.clearance / 2.0, obstacles)
                      for p, v in zip(paths, speeds)]
            # Waiting at the start adds no motion, so the obstacle test does not depend on the
            # delays: once per track, with the world's float32 slack.
            if any(swept_circle_hits_obstacles(t[:-1], t[1:], spec.radius + _FLOAT32_SLACK,
                                               obstacles).any() for t in tracks):
                continue
            options = delay_options
            if (cfg.max_delay + 1) ** n > _MAX_DELAY_OPTIONS:  # N >= 4: also prioritized
                options = [*delay_options, _prioritized_delays(tracks, spec, cfg)]
            for delays in options:
                if delays is None:
                    continue
                positions = _assemble(tracks, delays)
                score = _score(positions, goal, spec, cfg)
                if score is None:
                    continue
                key = (score[1] / score[0] > cfg.max_violation, score[0], score[1])
                if best is None or key < best[0]:
                    best = (key, TeamPlan(positions, score[0], score[1], mode, start_dist))
                break  # the least delay that works for this timing
    return None if best is None else best[1]


class PlannerController:
    """:class:`TeamController` that tracks a :func:`plan_team` plan per environment.

    ``reset`` plans every scenario; each ``act`` is one world step: the command moves every
    robot from its current position to its planned position after this step (world frame,
    norm-clipped to v_max, turned into the body frame). After the plan ends, or where no plan
    was found, the command is zero. ``act`` counts its calls since ``reset``, one per step of
    the world, so it must be called exactly once per step (as ``run_episodes`` does).
    """

    deterministic = True

    def __init__(self, spec: TeamSpec, config: PlannerConfig | None = None) -> None:
        self.spec = spec
        self.config = config or PlannerConfig()
        self.name = "planner"
        self.safety = None
        self.plans: list[TeamPlan | None] = []
        self._t = 0
        self._single = False

    def reset(self, scenarios: Any) -> None:
        """Plan each scenario (one, or a sequence of B)."""
        self._single = isinstance(scenarios, Scenario)
        scenes = [scenarios] if self._single else list(scenarios)
        self.plans = [plan_team(sc, self.spec, self.config) for sc in scenes]
        self._t = 0

    def efficiencies(self) -> list[float]:
        """Planned efficiency of each scenario given to ``reset`` (NaN: no plan)."""
        return [math.nan if p is None else p.efficiency(self.spec) for p in self.plans]

    def act(self, observations: np.ndarray, state: Any = None) -> np.ndarray:
        """Body-frame commands ``(..., N, 2)`` that follow the plans (needs ``state``)."""
        if state is None:
            raise ValueError("PlannerController.act: needs the TeamState (positions, headings)")
        pos = np.asarray(state.positions, dtype=np.float64)
        heads = np.asarray(state.headings, dtype=np.float64)
        if self._single:
            pos, heads = pos[None], heads[None]
        if pos.shape[0] != len(self.plans):
            raise ValueError(f"PlannerController.act: {pos.shape[0]} teams for "
                             f"{len(self.plans)} plans; call reset first")
        v = np.zeros_like(pos)
        for b, plan in enumerate(self.plans):
            if plan is not None and self._t + 1 < len(plan.positions):
                v[b] = (plan.positions[self._t + 1] - pos[b]) / self.spec.dt
        self._t += 1
        out = world_to_body(clip_action(v, self.spec.v_max), heads)
        return out[0] if self._single else out
