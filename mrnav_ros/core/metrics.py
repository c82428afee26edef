"""Episode rules and the paper's evaluation metrics (Sec. IV, "quantitative metrics").

One definition, used by the simulator, the evaluation CLI and the ROS team monitor:

- :func:`episode_status`: collision first (a collision on the step that reaches the goal is a
  failure), then success (team centroid within ``eps_g`` of the goal), then timeout
  (``t >= horizon``), else running.
- Connectivity of an episode: ``-(1/T') * sum_{t=1..T'} c_t`` with
  ``c_t = mean over pairs i<j of max(0, |p_t^i - p_t^j| - d)`` (the paper's pairwise rule;
  see "Connectivity rule" below for the other). ``T'`` is the number of steps
  taken and the sum runs over the states **after** each step, ``p_1 .. p_T'``; the start
  state ``p_0`` is not counted (it is set by the scenario, not by the policy). The simulator
  accumulates ``c`` on ``p_{t+1}`` after every step, which is the same sum.
- Efficiency of an episode: ``t_lb / t_travel`` with ``t_lb = |c_0 - g| / v_max`` (start
  centroid to goal) and ``t_travel = T' * dt``. It can slightly exceed 1 because the episode
  ends once the centroid is within ``eps_g`` of the goal.
- Efficiency factors (ours, a diagnostic; :func:`efficiency_factors`): efficiency is the
  product of the centroid's mean speed as a fraction of ``v_max``, ``L / (T' dt v_max)``, and
  the directness of its path, ``|c_0 - g| / L``, where ``L`` is the length of the centroid's
  path ``c_0 .. c_T'``.
- :func:`summarize`: success rate over all episodes; connectivity and efficiency averaged over
  successful episodes only (failures are neglected, as in the paper). With no successful
  episode those two are ``NaN``.

Unordered pairs ``i<j`` give the same average as the paper's ordered pairs ``i != j``.
A one-robot team has no pairs and its violation is defined as 0.

Connectivity rule (``TeamSpec.connectivity``, :func:`connection_lengths`): the paper's
``"pairwise"`` rule constrains every pair, so ``c_t`` averages over the N(N-1)/2 pair
distances. The ``"mst"`` rule (ours, for larger teams) asks only that the communication graph
(robots within d of each other are linked) be connected, which holds exactly when every edge of
the team's Euclidean minimum spanning tree is within d; ``c_t`` then averages
``max(0, |e| - d)`` over the N-1 tree edges. The multiset of tree edge lengths is the same for
every minimum spanning tree, so ``c_t`` is well defined with ties. For two robots both rules
measure the one pair.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from mrnav_ros.core.spec import CONNECTIVITY_RULES, TeamSpec

__all__ = [
    "EpisodeAccumulator",
    "EpisodeRecord",
    "EpisodeStatus",
    "centroid",
    "connection_lengths",
    "connectivity_violation",
    "efficiency_factors",
    "episode_connectivity",
    "episode_efficiency",
    "episode_status",
    "is_trapped",
    "mst_edge_lengths",
    "pair_distances",
    "pair_indices",
    "summarize",
]


class EpisodeStatus(enum.IntEnum):
    """State of an episode after a step (stored as int8 in batched arrays)."""

    RUNNING = 0
    SUCCESS = 1
    COLLISION = 2
    TIMEOUT = 3


def _positions(positions: Any, where: str) -> np.ndarray:
    """Validate team positions ``(..., N, 2)`` and return a float array."""
    arr = np.asarray(positions)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{where}: positions must be numeric, got dtype {arr.dtype}")
    if arr.ndim < 2 or arr.shape[-1] != 2 or arr.shape[-2] < 1:
        raise ValueError(f"{where}: positions must have shape (..., N, 2) with N >= 1, "
                         f"got {arr.shape}")
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    return arr


def _goal_eps(goal_eps: float | TeamSpec) -> float:
    """Accept either the goal radius or a spec carrying it."""
    eps = float(goal_eps.goal_eps) if isinstance(goal_eps, TeamSpec) else float(goal_eps)
    if not (math.isfinite(eps) and eps > 0):
        raise ValueError(f"goal_eps must be positive and finite, got {eps}")
    return eps


def centroid(positions: Any) -> np.ndarray:
    """Geometric centroid of the team: ``positions (..., N, 2) -> (..., 2)``."""
    return _positions(positions, "centroid").mean(axis=-2)


@functools.lru_cache(maxsize=64)
def pair_indices(n_robots: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of all unordered pairs ``i < j`` (read-only, cached)."""
    if n_robots < 1:
        raise ValueError(f"pair_indices: n_robots must be >= 1, got {n_robots}")
    i, j = np.triu_indices(n_robots, k=1)
    i = i.astype(np.intp)
    j = j.astype(np.intp)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


def pair_distances(positions: Any) -> np.ndarray:
    """Distances of all unordered pairs: ``(..., N, 2) -> (..., N(N-1)/2)``.

    Pairs are in the order of :func:`pair_indices`.
    """
    pos = _positions(positions, "pair_distances")
    i, j = pair_indices(pos.shape[-2])
    diff = pos[..., i, :] - pos[..., j, :]
    return np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])


def mst_edge_lengths(positions: Any) -> np.ndarray:
    """Edge lengths of the team's Euclidean minimum spanning tree: ``(..., N, 2) -> (..., N-1)``.

    Prim's algorithm from robot 0, vectorised over the leading dimensions; the edges are in the
    order Prim adds them (the first of equal candidates by robot index), each computed as
    ``sqrt(dx*dx + dy*dy)`` in the positions' float precision, as :func:`pair_distances`.
    """
    pos = _positions(positions, "mst_edge_lengths")
    n = pos.shape[-2]
    diff = pos[..., :, None, :] - pos[..., None, :, :]
    dist = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
    batch = pos.shape[:-2]
    edges = np.empty((*batch, max(n - 1, 0)), dtype=dist.dtype)
    if n < 2:
        return edges
    best = dist[..., 0, :].copy()  # distance of each robot to the tree
    in_tree = np.zeros((*batch, n), dtype=bool)
    in_tree[..., 0] = True
    inf = dist.dtype.type(np.inf)
    for e in range(n - 1):
        cand = np.where(in_tree, inf, best)
        k = np.argmin(cand, axis=-1)[..., None]
        edges[..., e] = np.take_along_axis(cand, k, axis=-1)[..., 0]
        np.put_along_axis(in_tree, k, True, axis=-1)
        row = np.take_along_axis(dist, k[..., None], axis=-2)[..., 0, :]
        best = np.minimum(best, row)
    return edges


def connection_lengths(positions: Any, rule: str = "pairwise") -> np.ndarray:
    """The distances a connectivity rule constrains: ``(..., N, 2) -> (..., K)``.

    ``"pairwise"``: the K = N(N-1)/2 pair distances (:func:`pair_distances`); ``"mst"``: the
    K = N-1 minimum-spanning-tree edges (:func:`mst_edge_lengths`). The team is connected under
    the rule iff every one is within d, i.e. their maximum is.
    """
    if rule == "pairwise":
        return pair_distances(positions)
    if rule == "mst":
        return mst_edge_lengths(positions)
    raise ValueError(f"connectivity rule must be one of {CONNECTIVITY_RULES}, got {rule!r}")


def connectivity_violation(positions: Any, d: float | TeamSpec,
                           rule: str = "pairwise") -> np.ndarray:
    """``c_t``: mean of ``max(0, L - d)`` over the rule's lengths L: ``(..., N, 2) -> (...)``.

    ``d`` is the communication range ``spec.comm_range``, or the TeamSpec, which then also
    gives the rule (``spec.connectivity``). ``rule="pairwise"`` (the paper's) averages over
    every pair, ``"mst"`` over the minimum spanning tree's edges (:func:`connection_lengths`).
    Zero for a one-robot team.
    """
    if isinstance(d, TeamSpec):
        d, rule = d.comm_range, d.connectivity
    dist = connection_lengths(positions, rule)
    if dist.shape[-1] == 0:
        return np.zeros(dist.shape[:-1], dtype=dist.dtype)
    return np.maximum(dist - dist.dtype.type(d), 0).mean(axis=-1)


def episode_status(
    centroid_dist: Any,
    collided: Any,
    t: Any,
    horizon: Any,
    goal_eps: float | TeamSpec,
) -> np.ndarray:
    """Status after a step, vectorised: arrays ``(...)`` in, ``int8 (...)`` out.

    Args:
        centroid_dist: ``|c_t - g|`` of the state after the step [m].
        collided: whether the step had a collision.
        t: steps taken so far (after this step).
        horizon: episode length limit in steps (scalar or array); ``t >= horizon`` times out.
        goal_eps: ``eps_g`` (or the TeamSpec that holds it).

    Priority: COLLISION > SUCCESS > TIMEOUT > RUNNING. Success is ``centroid_dist <= eps_g``,
    the same test as the reward's goal term.
    """
    eps = _goal_eps(goal_eps)
    dist = np.asarray(centroid_dist)
    hit = np.asarray(collided, dtype=bool)
    t = np.asarray(t)
    horizon = np.asarray(horizon)
    try:
        shape = np.broadcast_shapes(dist.shape, hit.shape, t.shape, horizon.shape)
    except ValueError:
        raise ValueError(
            f"episode_status: shapes do not broadcast: centroid_dist {dist.shape}, collided "
            f"{hit.shape}, t {t.shape}, horizon {horizon.shape}"
        ) from None
    status = np.full(shape, EpisodeStatus.RUNNING, dtype=np.int8)
    status[np.broadcast_to(t >= horizon, shape)] = EpisodeStatus.TIMEOUT
    status[np.broadcast_to(dist <= eps, shape)] = EpisodeStatus.SUCCESS
    status[np.broadcast_to(hit, shape)] = EpisodeStatus.COLLISION
    return status


def episode_connectivity(violation_sum: Any, steps: Any) -> np.ndarray:
    """Compute connectivity ``-(1/T') sum_{t=1..T'} c_t`` from the sum and T'; NaN if T' <= 0."""
    vsum = np.asarray(violation_sum, dtype=np.float64)
    steps = np.asarray(steps, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(steps > 0, -vsum / steps, np.nan)


def episode_efficiency(start_centroid_dist: Any, steps: Any, spec: TeamSpec) -> np.ndarray:
    """Compute efficiency ``t_lb / t_travel = (|c_0 - g| / v_max) / (T' dt)``; NaN if T' <= 0."""
    dist = np.asarray(start_centroid_dist, dtype=np.float64)
    steps = np.asarray(steps, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(steps > 0, (dist / spec.v_max) / (steps * spec.dt), np.nan)


def efficiency_factors(positions: Any, goal: Any, spec: TeamSpec) -> tuple[float, float]:
    """Split an episode's efficiency into ``(centroid speed / v_max, directness)``.

    ``positions`` is the trajectory ``(T'+1, N, 2)``, ``p_0 .. p_T'``. The speed factor is
    ``L / (T' dt v_max)`` and the directness ``|c_0 - g| / L``, with ``L`` the length of the
    centroid's path; their product is :func:`episode_efficiency`. NaN where undefined
    (``T' = 0``, or a centroid that never moved).
    """
    pos = _positions(positions, "efficiency_factors")
    if pos.ndim != 3:
        raise ValueError(f"efficiency_factors: positions must be (T'+1, N, 2), got {pos.shape}")
    c = centroid(pos)
    steps = pos.shape[0] - 1
    length = float(np.sqrt(((c[1:] - c[:-1]) ** 2).sum(axis=-1)).sum())
    start = float(np.linalg.norm(c[0] - np.asarray(goal, dtype=np.float64)))
    speed = length / (steps * spec.dt * spec.v_max) if steps > 0 else math.nan
    direct = start / length if length > 0 else math.nan
    return speed, direct


TRAP_WINDOW = 100
"""Steps at the end of an episode that :func:`is_trapped` looks at (50 s)."""
TRAP_MOTION = 2.0
"""Net centroid motion over ``TRAP_WINDOW`` below which a team counts as trapped [m]."""
TRAP_DISTANCE = 1.5
"""Final centroid distance to the goal beyond which a team counts as trapped [m]."""


def is_trapped(positions: Any, goal: Any) -> bool:
    """Whether an episode ended trapped: far from the goal and going nowhere (ours).

    ``positions`` is the trajectory ``(T'+1, N, 2)``. True when the final centroid is more
    than :data:`TRAP_DISTANCE` from ``goal`` and the centroid's net displacement over the last
    :data:`TRAP_WINDOW` steps (all of them, if fewer) is under :data:`TRAP_MOTION`: the team
    circles in a pocket rather than making slow progress. A diagnostic of timeouts, not one of
    the paper's metrics.
    """
    pos = _positions(positions, "is_trapped")
    if pos.ndim != 3:
        raise ValueError(f"is_trapped: positions must be (T'+1, N, 2), got {pos.shape}")
    c = centroid(pos)
    last = c[-(TRAP_WINDOW + 1):]
    far = float(np.linalg.norm(c[-1] - np.asarray(goal, dtype=np.float64))) > TRAP_DISTANCE
    return bool(far and float(np.linalg.norm(last[-1] - last[0])) < TRAP_MOTION)


@dataclasses.dataclass(frozen=True)
class EpisodeRecord:
    """What the metrics need from one finished episode."""

    status: EpisodeStatus
    """How the episode ended (SUCCESS, COLLISION or TIMEOUT)."""
    steps: int
    """T', the number of steps taken (>= 1)."""
    start_centroid_dist: float
    """|c_0 - g|, start centroid to goal [m] (gives t_lb)."""
    violation_sum: float
    """sum_{t=1..T'} c_t over the states after each step [m]."""

    def __post_init__(self) -> None:
        """Coerce the fields and reject impossible records."""
        status = EpisodeStatus(int(self.status))
        if status == EpisodeStatus.RUNNING:
            raise ValueError("EpisodeRecord: a record describes a finished episode, "
                             "status RUNNING is not allowed")
        steps = int(self.steps)
        if steps != self.steps or steps < 1:
            raise ValueError(f"EpisodeRecord: steps must be an integer >= 1, got {self.steps!r}")
        dist = float(self.start_centroid_dist)
        vsum = float(self.violation_sum)
        if not (math.isfinite(dist) and dist >= 0):
            raise ValueError(f"EpisodeRecord: start_centroid_dist must be finite and >= 0, "
                             f"got {self.start_centroid_dist!r}")
        if not (math.isfinite(vsum) and vsum >= 0):
            raise ValueError(f"EpisodeRecord: violation_sum must be finite and >= 0, "
                             f"got {self.violation_sum!r}")
        object.__setattr__(self, "status", status)
        object.__setattr__(self, "steps", steps)
        object.__setattr__(self, "start_centroid_dist", dist)
        object.__setattr__(self, "violation_sum", vsum)

    @property
    def success(self) -> bool:
        """Whether the team centroid reached the goal without a collision."""
        return self.status == EpisodeStatus.SUCCESS

    @property
    def connectivity(self) -> float:
        """This episode's connectivity ``-(1/T') sum c_t`` (<= 0; 0 is perfect)."""
        return float(episode_connectivity(self.violation_sum, self.steps))

    def efficiency(self, spec: TeamSpec) -> float:
        """Return this episode's efficiency ``t_lb / t_travel`` (meaningful for a success)."""
        return float(episode_efficiency(self.start_centroid_dist, self.steps, spec))

    @classmethod
    def from_trajectory(
        cls, positions: Any, goal: Any, status: int | EpisodeStatus, spec: TeamSpec
    ) -> EpisodeRecord:
        """Build a record from the positions ``(T'+1, N, 2)`` ``p_0 .. p_T'`` of an episode.

        ``status`` is how it ended (collisions cannot be recovered from positions alone).
        """
        pos = _positions(positions, "EpisodeRecord.from_trajectory")
        if pos.ndim != 3 or pos.shape[0] < 2:
            raise ValueError("EpisodeRecord.from_trajectory: positions must have shape "
                             f"(T'+1, N, 2) with T' >= 1, got {pos.shape}")
        if pos.shape[1] != spec.n_robots:
            raise ValueError(f"EpisodeRecord.from_trajectory: positions hold {pos.shape[1]} "
                             f"robots, the team has {spec.n_robots}")
        goal = np.asarray(goal, dtype=np.float64)
        if goal.shape != (2,):
            raise ValueError(f"EpisodeRecord.from_trajectory: goal must have shape (2,), "
                             f"got {goal.shape}")
        start = float(np.linalg.norm(centroid(pos[0]).astype(np.float64) - goal))
        vsum = float(connectivity_violation(pos[1:].astype(np.float64), spec).sum())
        return cls(EpisodeStatus(int(status)), pos.shape[0] - 1, start, vsum)


def summarize(records: Iterable[EpisodeRecord], spec: TeamSpec) -> dict[str, Any]:
    """Compute the paper's metrics over a set of finished episodes.

    Returns a dict with ``n_total``, ``n_success``, ``n_collision``, ``n_timeout``,
    ``success_rate`` (= n_success / n_total), ``collision_rate``, ``timeout_rate``, and
    ``connectivity`` and ``efficiency`` averaged over the successful episodes only. Rates are
    NaN for an empty set; connectivity and efficiency are NaN when no episode succeeded.
    """
    records = list(records)
    for rec in records:
        if not isinstance(rec, EpisodeRecord):
            raise TypeError(f"summarize: expected EpisodeRecord, got {type(rec).__name__}")
    counts = {s: sum(r.status == s for r in records) for s in EpisodeStatus}
    n_total = len(records)
    wins = [r for r in records if r.success]

    def rate(n: int) -> float:
        return n / n_total if n_total else math.nan

    def mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else math.nan

    return {
        "n_total": n_total,
        "n_success": counts[EpisodeStatus.SUCCESS],
        "n_collision": counts[EpisodeStatus.COLLISION],
        "n_timeout": counts[EpisodeStatus.TIMEOUT],
        "success_rate": rate(counts[EpisodeStatus.SUCCESS]),
        "collision_rate": rate(counts[EpisodeStatus.COLLISION]),
        "timeout_rate": rate(counts[EpisodeStatus.TIMEOUT]),
        "connectivity": mean([r.connectivity for r in wins]),
        "efficiency": mean([r.efficiency(spec) for r in wins]),
    }


class EpisodeAccumulator:
    """Streaming version of the episode rules and metrics for one episode (ROS team monitor).

    Create it with the start positions ``p_0`` and the goal, then call :meth:`update` once per
    control step (every ``spec.dt``) with the positions after the step. It applies the same
    functions as the batch path, so ``record()`` equals ``EpisodeRecord.from_trajectory`` of
    the same positions. ``horizon=None`` means no timeout.
    """

    def __init__(
        self, spec: TeamSpec, goal: Any, start_positions: Any, horizon: int | None = None
    ) -> None:
        """Start an episode at ``start_positions (N, 2)`` heading for ``goal (2,)``."""
        self.spec = spec
        self.goal = np.asarray(goal, dtype=np.float64)
        if self.goal.shape != (2,) or not np.isfinite(self.goal).all():
            raise ValueError(f"EpisodeAccumulator: goal must be 2 finite numbers, got {goal!r}")
        start = self._check(start_positions)
        self.horizon = horizon
        self.steps = 0
        self.violation_sum = 0.0
        self.last_violation = 0.0
        self.start_centroid_dist = float(np.linalg.norm(centroid(start) - self.goal))
        self.centroid_dist = self.start_centroid_dist
        self.status = EpisodeStatus.RUNNING

    def _check(self, positions: Any) -> np.ndarray:
        pos = _positions(positions, "EpisodeAccumulator").astype(np.float64)
        if pos.shape != (self.spec.n_robots, 2):
            raise ValueError(f"EpisodeAccumulator: positions must have shape "
                             f"({self.spec.n_robots}, 2), got {pos.shape}")
        if not np.isfinite(pos).all():
            raise ValueError("EpisodeAccumulator: positions contain NaN or inf")
        return pos

    @property
    def done(self) -> bool:
        """Whether the episode has ended."""
        return self.status != EpisodeStatus.RUNNING

    def update(self, positions: Any, collided: bool = False) -> EpisodeStatus:
        """Account one step ending at ``positions (N, 2)``; return the new status."""
        if self.done:
            raise RuntimeError(f"EpisodeAccumulator: episode already ended ({self.status.name})")
        pos = self._check(positions)
        self.steps += 1
        self.last_violation = float(connectivity_violation(pos, self.spec))
        self.violation_sum += self.last_violation
        self.centroid_dist = float(np.linalg.norm(centroid(pos) - self.goal))
        horizon = np.iinfo(np.int64).max if self.horizon is None else self.horizon
        self.status = EpisodeStatus(int(episode_status(
            self.centroid_dist, collided, self.steps, horizon, self.spec)))
        return self.status

    def metrics(self) -> dict[str, Any]:
        """Return the running metrics as a dict.

        Keys: status (name), steps, elapsed [s], centroid_dist, violation (c_t of the last
        step), connectivity so far, efficiency so far (the paper's value once SUCCESS).
        """
        return {
            "status": self.status.name,
            "steps": self.steps,
            "elapsed": self.steps * self.spec.dt,
            "centroid_dist": self.centroid_dist,
            "violation": self.last_violation,
            "connectivity": float(episode_connectivity(self.violation_sum, self.steps)),
            "efficiency": float(episode_efficiency(self.start_centroid_dist, self.steps,
                                                   self.spec)),
        }

    def record(self) -> EpisodeRecord:
        """Return the finished episode's record (raises RuntimeError while running)."""
        if not self.done:
            raise RuntimeError("EpisodeAccumulator: episode still running, no record yet")
        return EpisodeRecord(self.status, self.steps, self.start_centroid_dist,
                             self.violation_sum)
