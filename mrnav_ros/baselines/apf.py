"""Artificial potential field (APF) team controller: the paper's rule-based baseline (Sec. IV-C).

The paper compares its learned policy with "an APF-based method [balch2000social]" that has
*global* environment knowledge and "gets stuck at the entrance [of the narrow passageway]
since the repulsive forces from obstacles neutralize the attractive force from the goal".
This module is that baseline, built from Balch's motor schemas for robot formations (Balch &
Arkin, IEEE T-RA 1998, "Behavior-based formation control for multirobot teams"; Balch &
Hybinette, ICRA 2000, "Social potentials for scalable multi-robot formations"): every robot sums
vector fields and the sum, norm-clipped to ``v_max``, is its velocity command.

1. **Move to goal** (attraction), magnitude ``goal_gain * v_max`` beyond ``goal_slow_radius``
   from the target, falling linearly to zero inside it. The target is chosen by
   ``ApfGains.attraction``:

   - ``"formation"`` (default): every robot is pulled by ``goal - centroid``, i.e. towards
     the goal plus the robot's *current* offset from the team centroid, which translates the
     team rigidly towards the goal (the team task is about the centroid);
   - ``"slot"``: robot i goes to ``goal + offset_i``, its own place in the team's start
     formation (offsets from the start centroid) translated onto the goal;
   - ``"goal"``: every robot is pulled towards the goal point itself.
2. **Maintain formation** (optional, ``formation_gain``): attraction of each robot to its slot
   ``centroid + offset_i`` (Balch & Arkin's unit-center-referenced formation).
3. **Avoid static obstacles** (repulsion) with global knowledge: for every obstacle polygon
   and every arena wall the nearest point of its boundary (exact point-to-segment geometry over
   the full polygon list, not the lidar) pushes the robot straight away from it. With clearance
   ``c = |p - q| - R`` the magnitude is Balch's linear ramp ``obstacle_gain * v_max *
   (S - c) / S`` for ``c < S = obstacle_influence`` (zero beyond, ``obstacle_gain * v_max`` at
   contact). One vector per obstacle (not per edge), so a convex corner does not count twice.
4. **Maintain spacing** (the social potential between teammates): for every teammate at
   distance r, a force along the line between them, repulsive below the desired spacing
   ``s = spacing`` (``separation_gain * v_max * (s - r) / (s - 2R)``, i.e. the full gain at
   contact) and attractive above it (``cohesion_gain * v_max * (r - s) / (d - s)``, the full
   gain at the communication range d), which keeps every pair together within d.
5. **Noise** (optional, ``noise_gain``; off by default): Balch & Arkin's noise schema, a
   random direction held for ``noise_persistence`` steps, to shake robots out of local minima.
   The caller supplies the directions (:func:`noise_directions` with a seeded generator).

**Step limit** (``bubble_fraction``). Balch's schemas are continuous-time fields; stepped at the
paper's ``dt = 0.5 s`` (0.35 m per step at full speed, between robots 1 m wide that start
0.4-0.7 m apart) they overshoot into obstacles and teammates. So each robot's command is scaled
down (never turned) until its step closes at most ``bubble_fraction`` of the free distance
towards every obstacle edge and wall (less ``bubble_margin``) and of half the free gap towards
every teammate. Distances to a segment and between two points are convex along a straight
step, so this guarantees that no swept step touches an obstacle or a teammate; moving away or
sideways is never limited. It changes how far a robot moves, not where the field points, so
it cannot pull a robot out of a local minimum of the field (the narrow passageway entrance
stays one).

The command is converted to the body frame (``v_b = R(-heading) v_w``) like any policy action.
Nothing here is tuned per scene: one :class:`ApfGains` set is used everywhere; how the default
was chosen is documented on the class. Degenerate geometry never produces NaN: a robot exactly
on an obstacle point is pushed away from the obstacle's vertex centroid, coincident robots are
separated along a fixed axis by index order, and every division is guarded.
A robot whose centre is already inside a polygon has collided (the episode has ended), so the
field does not treat that case specially.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import numpy as np

from mrnav_ros.core.observation import clip_action, world_to_body
from mrnav_ros.core.spec import TeamSpec

__all__ = [
    "ApfForces",
    "ApfGains",
    "ObstacleField",
    "apf_actions",
    "apf_forces",
    "apf_velocity",
    "nearest_obstacle_points",
    "nearest_segment_points",
    "noise_directions",
]

_TINY = 1e-9


@dataclasses.dataclass(frozen=True)
class ApfGains:
    """Gains of the APF baseline; force magnitudes are in units of ``spec.v_max``.

    The defaults are the single gain set used for every scene (random and named). They were
    chosen by grid search for the highest success rate on random scenes of the training
    distribution (``random_scenario`` seeds 0..199, disjoint from the ``random100`` suite's
    10000..10099; first 50 scenes for the grid, the best six re-run on all 200); no named scene
    (in particular not ``narrow_passageway``) took part. Grid: attraction formation/slot/goal,
    obstacle_influence 0.3-1.5 m, obstacle_gain 1.5-5, spacing 1.4-2.2 m, separation_gain
    0.4-1, cohesion_gain 0.5-1, noise_gain 0-2, bubble_fraction 0.5/0.9. The chosen set
    succeeded in 23 % of those 200 scenes (the pure field gets stuck in front of the obstacle
    that every random scene places across the start-goal line: the classic local minimum).
    The noise schema is off by default, so the baseline is the deterministic field whose
    equilibria the paper describes; with ``noise_gain=1.5`` (and ``obstacle_influence=0.5``,
    ``spacing=1.6``, ``cohesion_gain=1.0``) the success rate on the same 200 scenes rose to
    56 %, at the cost of a random walk (efficiency 0.17 instead of 0.43).
    """

    attraction: Literal["slot", "formation", "goal"] = "formation"
    """Move-to-goal target: ``"slot"`` = goal + the robot's offset from the centroid in the
    given formation; ``"formation"`` = goal + its current offset (every robot is pulled by
    ``goal - centroid``); ``"goal"`` = the goal point itself. Without a formation ``"slot"``
    behaves as ``"formation"``."""
    goal_gain: float = 1.0
    """Attraction magnitude far from the target [v_max]."""
    goal_slow_radius: float = 0.5
    """Inside this distance to its target the attraction falls linearly to zero [m]."""
    formation_gain: float = 0.0
    """Maintain-formation: attraction of each robot to its slot ``centroid + offset`` [v_max];
    0 disables it."""
    formation_slow_radius: float = 0.5
    """Inside this distance to its slot the formation attraction falls linearly to zero [m]."""
    obstacle_influence: float = 0.3
    """Clearance (distance from the robot's disc to the obstacle) beyond which an obstacle
    exerts no force: Balch's sphere of influence S [m]."""
    obstacle_gain: float = 3.0
    """Repulsion magnitude at contact (clearance 0), linear in the clearance [v_max]."""
    spacing: float = 1.8
    """Desired distance between teammates' centres: repelled below, attracted above [m]."""
    separation_gain: float = 1.0
    """Repulsion between two teammates at contact distance 2R (zero at ``spacing``) [v_max]."""
    cohesion_gain: float = 0.5
    """Attraction between two teammates at the communication range d (zero at ``spacing``,
    growing linearly beyond d) [v_max]."""
    noise_gain: float = 0.0
    """Balch & Arkin's noise schema: magnitude of a random direction added to each robot's
    force to shake it out of local minima of the field [v_max]; 0 disables it. The directions
    come from the caller (:func:`noise_directions`, seeded), so runs stay reproducible."""
    noise_persistence: int = 8
    """Steps for which one random direction of the noise schema persists."""
    bubble_fraction: float = 0.9
    """Step limit: the fraction of the free distance towards each obstacle edge (and of half
    the gap to each teammate) one step may close (see the module docstring); 0 disables the
    limit. Must be < 1."""
    bubble_margin: float = 0.01
    """Clearance the step limit keeps in reserve [m] (so float32 positions never touch)."""

    def __post_init__(self) -> None:
        """Reject meaningless gains with a message naming the field."""
        if self.attraction not in ("slot", "formation", "goal"):
            raise ValueError(f"ApfGains: attraction must be 'slot', 'formation' or 'goal', "
                             f"got {self.attraction!r}")
        for name in ("goal_gain", "goal_slow_radius", "formation_gain",
                     "formation_slow_radius", "obstacle_influence", "obstacle_gain", "spacing",
                     "separation_gain", "cohesion_gain", "noise_gain", "bubble_fraction",
                     "bubble_margin"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float))
                                               and np.isfinite(value) and value >= 0):
                raise ValueError(f"ApfGains: {name} must be finite and >= 0, got {value!r}")
        for name in ("goal_slow_radius", "formation_slow_radius", "obstacle_influence"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ApfGains: {name} must be > 0, got {getattr(self, name)!r}")
        if isinstance(self.noise_persistence, bool) or not isinstance(
                self.noise_persistence, (int, np.integer)) or self.noise_persistence < 1:
            raise ValueError(f"ApfGains: noise_persistence must be an integer >= 1, "
                             f"got {self.noise_persistence!r}")
        if self.bubble_fraction >= 1:
            raise ValueError(f"ApfGains: bubble_fraction must be < 1, "
                             f"got {self.bubble_fraction!r}")

    def check(self, spec: TeamSpec) -> None:
        """Raise ``ValueError`` unless ``2R < spacing < d`` for this team."""
        if not (2.0 * spec.radius < self.spacing < spec.comm_range):
            raise ValueError(f"ApfGains: spacing must lie in (2R, d) = ({2 * spec.radius}, "
                             f"{spec.comm_range}), got {self.spacing}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all gains (for results files)."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class ObstacleField:
    """The obstacles as the APF sees them: boundary segments grouped by obstacle.

    A field may carry leading batch dimensions ``F`` (one obstacle set per environment, built
    with :meth:`stack`); padding entries have ``group == -1`` and are ignored.

    Attributes:
        segments: ``(*F, E, 4)`` float64 ``[x1, y1, x2, y2]`` boundary segments.
        group: ``(*F, E)`` int, the obstacle each segment belongs to (``0 .. G-1``; -1 =
            padding); every arena wall is an obstacle of its own.
        centers: ``(*F, G, 2)`` float64, each obstacle's vertex centroid (the fallback
            direction of repulsion for a robot exactly on the boundary).
    """

    segments: np.ndarray
    group: np.ndarray
    centers: np.ndarray

    def __post_init__(self) -> None:
        """Validate shapes, finiteness and group indices."""
        seg = np.asarray(self.segments, dtype=np.float64)
        grp = np.asarray(self.group, dtype=np.int64)
        cen = np.asarray(self.centers, dtype=np.float64)
        if seg.size == 0 and seg.ndim < 2:
            seg = seg.reshape(0, 4)
        if grp.size == 0 and grp.ndim < 1:
            grp = grp.reshape(0)
        if cen.size == 0 and cen.ndim < 2:
            cen = cen.reshape(0, 2)
        if seg.ndim < 2 or seg.shape[-1] != 4:
            raise ValueError(f"ObstacleField: segments must have shape (..., E, 4), "
                             f"got {seg.shape}")
        if grp.shape != seg.shape[:-1]:
            raise ValueError(f"ObstacleField: group must have shape {seg.shape[:-1]}, "
                             f"got {grp.shape}")
        if cen.ndim != seg.ndim or cen.shape[-1] != 2 or cen.shape[:-2] != seg.shape[:-2]:
            raise ValueError(f"ObstacleField: centers must have shape "
                             f"({', '.join(map(str, seg.shape[:-2] + ('G', 2)))}), "
                             f"got {cen.shape}")
        if not (np.isfinite(seg).all() and np.isfinite(cen).all()):
            raise ValueError("ObstacleField: segments and centers must be finite")
        if grp.size and (grp.min() < -1 or grp.max() >= cen.shape[-2]):
            raise ValueError(f"ObstacleField: group indices must lie in [-1, {cen.shape[-2]})")
        for arr in (seg, grp, cen):
            arr.setflags(write=False)
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "group", grp)
        object.__setattr__(self, "centers", cen)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch dimensions ``F`` (``()`` for a single obstacle set)."""
        return tuple(self.segments.shape[:-2])

    @property
    def n_obstacles(self) -> int:
        """Number of obstacle slots G (polygons plus walls; padded slots included)."""
        return int(self.centers.shape[-2])

    @classmethod
    def stack(cls, fields: Sequence[ObstacleField]) -> ObstacleField:
        """Stack unbatched fields into one field with batch shape ``(len(fields),)``."""
        if not fields:
            raise ValueError("ObstacleField.stack: need at least one field")
        if any(f.batch_shape for f in fields):
            raise ValueError("ObstacleField.stack: fields must be unbatched")
        n_seg = max(1, max(f.segments.shape[0] for f in fields))
        n_obs = max(1, max(f.n_obstacles for f in fields))
        seg = np.zeros((len(fields), n_seg, 4))
        grp = np.full((len(fields), n_seg), -1, dtype=np.int64)
        cen = np.zeros((len(fields), n_obs, 2))
        for b, f in enumerate(fields):
            seg[b, :f.segments.shape[0]] = f.segments
            grp[b, :f.group.shape[0]] = f.group
            cen[b, :f.n_obstacles] = f.centers
        return cls(seg, grp, cen)

    @classmethod
    def from_polygons(cls, polygons: Sequence[Any], spec: TeamSpec | None = None,
                      walls: bool | None = None) -> ObstacleField:
        """Build the field from polygon vertex arrays ``(K, 2)`` (closed implicitly).

        The four arena walls of ``[0, arena_size]^2`` are appended (one obstacle each) when
        ``walls`` is true, or, if ``walls`` is None, when ``spec.arena_walls`` is true.
        """
        segments: list[np.ndarray] = []
        group: list[np.ndarray] = []
        centers: list[np.ndarray] = []
        for k, poly in enumerate(polygons):
            v = np.asarray(poly, dtype=np.float64)
            if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 1:
                raise ValueError(f"ObstacleField: polygon {k} must have shape (K, 2), "
                                 f"got {v.shape}")
            if not np.isfinite(v).all():
                raise ValueError(f"ObstacleField: polygon {k} has non-finite vertices")
            w = np.roll(v, -1, axis=0)
            segments.append(np.concatenate([v, w], axis=1))
            group.append(np.full(v.shape[0], len(centers), dtype=np.int64))
            centers.append(v.mean(axis=0))
        use_walls = (spec is not None and spec.arena_walls) if walls is None else walls
        if use_walls:
            if spec is None:
                raise ValueError("ObstacleField.from_polygons: walls need a spec (arena_size)")
            s = float(spec.arena_size)
            corners = np.array([[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]])
            for i in range(4):
                a, b = corners[i], corners[(i + 1) % 4]
                segments.append(np.concatenate([a, b])[None, :])
                group.append(np.array([len(centers)], dtype=np.int64))
                centers.append(0.5 * (a + b))
        if not segments:
            return cls(np.zeros((0, 4)), np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
        return cls(np.concatenate(segments), np.concatenate(group), np.stack(centers))

    @classmethod
    def from_obstacle_set(cls, obstacles: Any) -> ObstacleField:
        """Build the field from a ``core.geometry.ObstacleSet`` (``segments``, ``seg_poly``).

        Polygon edges keep their polygon; each wall segment (``seg_poly == -1``) becomes an
        obstacle of its own.
        """
        return cls.from_segments(obstacles.segments, obstacles.seg_poly)

    @classmethod
    def from_segments(cls, segments: Any, seg_poly: Any) -> ObstacleField:
        """Build the field from packed segments ``(E, 4)`` and polygon ids ``(E,)`` (-1: wall)."""
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        seg_poly = np.asarray(seg_poly, dtype=np.int64).reshape(-1)
        if seg_poly.shape[0] != seg.shape[0]:
            raise ValueError(f"ObstacleField: seg_poly has {seg_poly.shape[0]} entries for "
                             f"{seg.shape[0]} segments")
        polys = sorted(set(seg_poly[seg_poly >= 0].tolist()))
        remap = {p: i for i, p in enumerate(polys)}
        group = np.empty(seg.shape[0], dtype=np.int64)
        centers = [seg[seg_poly == p, :2].mean(axis=0) for p in polys]
        for e in range(seg.shape[0]):
            if seg_poly[e] >= 0:
                group[e] = remap[int(seg_poly[e])]
            else:
                group[e] = len(centers)
                centers.append(0.5 * (seg[e, :2] + seg[e, 2:]))
        cen = np.stack(centers) if centers else np.zeros((0, 2))
        return cls(seg, group, cen)


class ApfForces(NamedTuple):
    """The APF's world-frame force terms per robot, ``(..., N, 2)`` each, in m/s."""

    attraction: np.ndarray
    """Move-to-goal, plus maintain-formation and noise when enabled."""
    obstacle: np.ndarray
    """Sum of the obstacle and wall repulsions."""
    spacing: np.ndarray
    """Sum of the teammate separation/cohesion forces."""
    total: np.ndarray
    """Sum of the three, before the norm clip to v_max and the step limit."""


def nearest_segment_points(points: Any, field: ObstacleField) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of every boundary segment to every point.

    Args:
        points: ``(..., 2)`` query points for an unbatched field; for a field with batch
            shape ``F`` they are ``(*F, M, 2)`` (M points per obstacle set).
        field: the obstacles.

    Returns:
        ``(nearest (..., E, 2), distance (..., E))``; a padding segment reads distance ``inf``.
    """
    p = np.asarray(points, dtype=np.float64)
    batched = bool(field.batch_shape)
    if p.ndim < 1 + batched or p.shape[-1] != 2:
        raise ValueError(f"nearest_segment_points: points must have shape "
                         f"{'(*F, M, 2)' if batched else '(..., 2)'}, got {p.shape}")
    seg = field.segments[..., None, :, :] if batched else field.segments   # (*F, 1, E, 4)
    a = seg[..., :2]
    ab = seg[..., 2:] - a
    length2 = np.sum(ab * ab, axis=-1)
    rel = p[..., None, :] - a                                   # (..., M, E, 2)
    t = np.sum(rel * ab, axis=-1) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(np.where(length2 > 0, t, 0.0), 0.0, 1.0)
    q = a + t[..., None] * ab                                   # (..., M, E, 2)
    d = np.hypot(p[..., None, 0] - q[..., 0], p[..., None, 1] - q[..., 1])   # (..., M, E)
    valid = field.group >= 0
    if batched:
        valid = valid[..., None, :]
    return q, np.where(valid, d, np.inf)


def nearest_obstacle_points(points: Any, field: ObstacleField) -> tuple[np.ndarray, np.ndarray]:
    """Nearest boundary point of every obstacle to every point.

    Args:
        points: as in :func:`nearest_segment_points`.
        field: the obstacles.

    Returns:
        ``(nearest (..., G, 2), distance (..., G))`` with G = ``field.n_obstacles``; a padded
        obstacle slot reads distance ``inf``.
    """
    q, d = nearest_segment_points(points, field)
    return _group_nearest(q, d, field)


def _group_nearest(q: np.ndarray, d: np.ndarray,
                   field: ObstacleField) -> tuple[np.ndarray, np.ndarray]:
    """Per-obstacle minimum of per-segment nearest points ``q (..., M, E, 2)``, ``d``."""
    n_obs = field.n_obstacles
    lead = d.shape[:-1]
    if n_obs == 0 or d.shape[-1] == 0:
        return np.zeros((*lead, n_obs, 2)), np.full((*lead, n_obs), np.inf)
    member = field.group[..., None, :] == np.arange(n_obs)[:, None]  # (*F, G, E)
    if field.batch_shape:
        member = member[..., None, :, :]                         # (*F, 1, G, E)
    d_group = np.where(member, d[..., None, :], np.inf)         # (..., M, G, E)
    idx = np.argmin(d_group, axis=-1)                           # (..., M, G)
    q_full = np.broadcast_to(q, (*d_group.shape[:-2], *q.shape[-2:]))
    nearest = np.take_along_axis(q_full, idx[..., None], axis=-2)       # (..., M, G, 2)
    dist = np.take_along_axis(d_group, idx[..., None], axis=-1)[..., 0]  # inf if padded
    return nearest, dist


def _unit(v: np.ndarray, norm: np.ndarray) -> np.ndarray:
    """``v / norm`` with zero where ``norm`` is (numerically) zero."""
    safe = np.where(norm > _TINY, norm, 1.0)
    return np.where((norm > _TINY)[..., None], v / safe[..., None], 0.0)


def _saturated(vec: np.ndarray, gain: float, radius: float, v_max: float) -> np.ndarray:
    """``vec`` scaled to ``gain * v_max`` beyond ``radius``, linearly to zero inside it."""
    dist = np.hypot(vec[..., 0], vec[..., 1])
    return vec * (gain * v_max / np.maximum(dist, radius))[..., None]


def _attraction(p: np.ndarray, goal: np.ndarray, formation: np.ndarray | None,
                spec: TeamSpec, gains: ApfGains) -> np.ndarray:
    """Move-to-goal plus maintain-formation fields ``(..., N, 2)``."""
    centroid = p.mean(axis=-2)
    if gains.attraction == "slot" and formation is not None:
        to_target = goal[..., None, :] + formation - p
    elif gains.attraction in ("formation", "slot"):
        to_target = np.broadcast_to((goal - centroid)[..., None, :], p.shape)
    else:
        to_target = goal[..., None, :] - p
    force = _saturated(to_target, gains.goal_gain, gains.goal_slow_radius, spec.v_max)
    if formation is not None and gains.formation_gain > 0:
        to_slot = centroid[..., None, :] + formation - p
        force = force + _saturated(to_slot, gains.formation_gain, gains.formation_slow_radius,
                                   spec.v_max)
    return force


def _obstacle_repulsion(p: np.ndarray, seg_q: np.ndarray, seg_d: np.ndarray,
                        field: ObstacleField, spec: TeamSpec, gains: ApfGains) -> np.ndarray:
    """Sum of the avoid-static-obstacle fields ``(..., N, 2)``."""
    nearest, dist = _group_nearest(seg_q, seg_d, field)         # (..., N, G, 2), (..., N, G)
    if dist.shape[-1] == 0:
        return np.zeros(np.broadcast_shapes(p.shape, field.batch_shape + (1, 1)))
    away = _unit(p[..., None, :] - nearest, dist)
    on_boundary = dist <= _TINY
    if on_boundary.any():
        centers = field.centers[..., None, :, :] if field.batch_shape else field.centers
        from_center = p[..., None, :] - centers                 # (..., N, G, 2)
        norm_c = np.hypot(from_center[..., 0], from_center[..., 1])
        away = np.where(on_boundary[..., None], _unit(from_center, norm_c), away)
    clearance = dist - spec.radius
    influence = gains.obstacle_influence
    ramp = np.maximum(influence - clearance, 0.0) / influence  # 0 at S, 1 at contact
    magnitude = gains.obstacle_gain * spec.v_max * ramp
    return np.sum(away * magnitude[..., None], axis=-2)


def _spacing(p: np.ndarray, spec: TeamSpec,
             gains: ApfGains) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the teammate separation/cohesion fields ``(..., N, 2)``, and gaps.

    The gap ``(..., N)`` is the smallest distance between the robot's disc and a teammate's
    (``inf`` for a one-robot team).
    """
    n = p.shape[-2]
    if n < 2:
        return np.zeros_like(p), np.full(p.shape[:-1], np.inf)
    diff = p[..., None, :, :] - p[..., :, None, :]              # [i, j] = p_j - p_i
    r = np.hypot(diff[..., 0], diff[..., 1])                    # (..., N, N)
    u = _unit(diff, r)
    idx = np.arange(n)
    order = np.sign(idx[None, :] - idx[:, None]).astype(np.float64)   # +1 if j > i
    fallback = np.stack([order, np.zeros_like(order)], axis=-1)       # along +x by index
    u = np.where((r <= _TINY)[..., None], fallback, u)
    s, d, contact = gains.spacing, spec.comm_range, 2.0 * spec.radius
    magnitude = np.where(r < s, -gains.separation_gain * (s - r) / (s - contact),
                         gains.cohesion_gain * (r - s) / (d - s)) * spec.v_max
    magnitude = np.where(np.eye(n, dtype=bool), 0.0, magnitude)
    return np.sum(u * magnitude[..., None], axis=-2)


def _step_scale(p: np.ndarray, velocity: np.ndarray, seg_q: np.ndarray, seg_d: np.ndarray,
                spec: TeamSpec, gains: ApfGains) -> np.ndarray:
    """Factor ``(..., N)`` in [0, 1] on each robot's velocity that enforces the step limit.

    For every boundary segment (distance d, unit vector n from the robot towards its nearest
    point) the approach ``dt * v . n`` may use at most ``bubble_fraction * (d - R -
    bubble_margin)``; for every teammate (distance r, unit vector u towards it)
    ``dt * v . u`` may use at most ``bubble_fraction * ((r - 2R) / 2 - bubble_margin)``.
    Distance to a segment and between two moving points are convex along the step, so their
    first-order bound holds over the whole swept step: no contact, whatever the teammates do
    within their own limits. Moving away or sideways is never limited.
    """
    frac, margin, dt = gains.bubble_fraction, gains.bubble_margin, spec.dt
    toward = _unit(seg_q - p[..., None, :], seg_d)              # (..., N, E, 2)
    approach = dt * np.sum(velocity[..., None, :] * toward, axis=-1)
    allowed = frac * np.maximum(seg_d - spec.radius - margin, 0.0)
    with np.errstate(invalid="ignore"):
        ratio = np.where(approach > _TINY, allowed / np.maximum(approach, _TINY), np.inf)
    scale = np.min(ratio, axis=-1, initial=np.inf)
    n = p.shape[-2]
    if n > 1:
        diff = p[..., None, :, :] - p[..., :, None, :]          # [i, j] = p_j - p_i
        r = np.hypot(diff[..., 0], diff[..., 1])
        approach = dt * np.sum(velocity[..., :, None, :] * _unit(diff, r), axis=-1)
        allowed = frac * np.maximum(0.5 * (r - 2.0 * spec.radius) - margin, 0.0)
        ratio = np.where((approach > _TINY) & ~np.eye(n, dtype=bool),
                         allowed / np.maximum(approach, _TINY), np.inf)
        scale = np.minimum(scale, ratio.min(axis=-1))
    return np.minimum(scale, 1.0)


def noise_directions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random unit vectors ``(*shape, 2)``, uniform in direction (the noise schema's input)."""
    angle = rng.uniform(-np.pi, np.pi, size=shape)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def apf_forces(positions: Any, goal: Any, field: ObstacleField, spec: TeamSpec,
               gains: ApfGains | None = None, formation: Any = None,
               noise: Any = None) -> ApfForces:
    """The APF force terms for a team, in the world frame.

    Args:
        positions: ``(..., N, 2)`` robot positions.
        goal: ``(..., 2)`` the team goal.
        field: the obstacles: unbatched (shared by all leading dimensions) or with batch shape
            ``positions.shape[:-2]`` (one obstacle set per team, see ``ObstacleField.stack``).
        spec: the team spec (R, v_max, d).
        gains: the gain set (default :class:`ApfGains`).
        formation: optional ``(..., N, 2)`` formation offsets of the robots from the team
            centroid (e.g. the start formation): the "slot" targets and the
            maintain-formation field use them.
        noise: optional ``(..., N, 2)`` unit directions of the noise schema (scaled by
            ``gains.noise_gain``), e.g. from :func:`noise_directions`.
    """
    gains = ApfGains() if gains is None else gains
    gains.check(spec)
    p = np.asarray(positions, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    if p.ndim < 2 or p.shape[-1] != 2:
        raise ValueError(f"apf_forces: positions must have shape (..., N, 2), got {p.shape}")
    if g.shape[-1:] != (2,):
        raise ValueError(f"apf_forces: goal must have shape (..., 2), got {g.shape}")
    if not (np.isfinite(p).all() and np.isfinite(g).all()):
        raise ValueError("apf_forces: positions and goal must be finite")
    if field.batch_shape and field.batch_shape != p.shape[:-2]:
        raise ValueError(f"apf_forces: field batch shape {field.batch_shape} does not match "
                         f"positions {p.shape} (expected {p.shape[:-2]})")
    offsets = None
    if formation is not None:
        offsets = np.asarray(formation, dtype=np.float64)
        if offsets.shape[-2:] != p.shape[-2:] or not np.isfinite(offsets).all():
            raise ValueError(f"apf_forces: formation must be finite with shape (..., "
                             f"{p.shape[-2]}, 2), got {offsets.shape}")
    attraction = _attraction(p, g, offsets, spec, gains)
    if noise is not None and gains.noise_gain > 0:
        n = np.asarray(noise, dtype=np.float64)
        if n.shape[-2:] != p.shape[-2:] or not np.isfinite(n).all():
            raise ValueError(f"apf_forces: noise must be finite with shape (..., "
                             f"{p.shape[-2]}, 2), got {n.shape}")
        attraction = attraction + gains.noise_gain * spec.v_max * n
    seg_q, seg_d = nearest_segment_points(p, field)
    obstacle = _obstacle_repulsion(p, seg_q, seg_d, field, spec, gains)
    spacing = _spacing(p, spec, gains)
    total = attraction + obstacle + spacing
    return ApfForces(attraction, obstacle, spacing, total)


def apf_velocity(positions: Any, goal: Any, field: ObstacleField, spec: TeamSpec,
                 gains: ApfGains | None = None, formation: Any = None,
                 noise: Any = None) -> np.ndarray:
    """World-frame velocity commands ``(..., N, 2)``.

    The force sum, norm-clipped to v_max and then to the step limit
    step limit (see ``_step_scale``; none when ``bubble_fraction`` is 0), which scales the
    command without turning it.
    """
    gains = ApfGains() if gains is None else gains
    forces = apf_forces(positions, goal, field, spec, gains, formation, noise)
    velocity = clip_action(forces.total, spec.v_max)
    if gains.bubble_fraction > 0:
        p = np.asarray(positions, dtype=np.float64)
        seg_q, seg_d = nearest_segment_points(p, field)
        velocity = velocity * _step_scale(p, velocity, seg_q, seg_d, spec, gains)[..., None]
    return velocity


def apf_actions(positions: Any, headings: Any, goal: Any, field: ObstacleField,
                spec: TeamSpec, gains: ApfGains | None = None, formation: Any = None,
                noise: Any = None) -> np.ndarray:
    """Body-frame actions ``(..., N, 2)`` (what a policy outputs) from the APF velocity."""
    velocity = apf_velocity(positions, goal, field, spec, gains, formation, noise)
    return world_to_body(velocity, np.asarray(headings, dtype=np.float64))
