"""Artificial potential field (APF) team controller: the paper's rule-based baseline (Sec. IV-C).

The paper compares its learned policy with "an APF-based method [balch2000social]" that has
*global* environment knowledge and "gets stuck at the entrance [of the narrow passageway]
since the repulsive forces from obstacles neutralize the attractive force from the goal".
This module is that baseline, built from Balch's motor schemas for robot formations (Balch &
Arkin, IEEE T-RA 1998, "Behavior-based formation control for multirobot teams"; Balch &
Hybinette, ICRA 2000, "Social potentials for scalable multi-robot formations"): every robot sums
three vector fields and the sum, norm-clipped to ``v_max``, is its velocity command.

1. **Move to goal** (attraction). The team task is that the *centroid* reaches the goal, so in
   the default ``"formation"`` mode robot i is attracted to ``goal + (p_i - centroid)``, its own
   place in the formation translated onto the goal; that vector equals ``goal - centroid`` for
   every robot, so attraction alone translates the team rigidly. In ``"goal"`` mode each robot
   is attracted to the goal point itself (the spacing field then keeps them apart). The
   magnitude is ``goal_gain * v_max`` beyond ``goal_slow_radius`` and falls linearly to zero at
   the target inside it (so the discrete-time controller settles instead of overshooting).
2. **Avoid static obstacles** (repulsion), with global knowledge: for every obstacle polygon
   and every arena wall the nearest point of its boundary (exact point-to-segment geometry over
   the full polygon list, not the lidar) pushes the robot straight away from it. With clearance
   ``c = |p - q| - R`` the magnitude follows Balch's avoid-static-obstacle schema: zero for
   ``c >= obstacle_influence``, rising linearly to ``obstacle_gain * v_max`` at
   ``c = obstacle_safety``, and ``contact_gain * v_max`` (Balch's "infinite") below that.
   One vector per obstacle (not per edge), so a convex corner does not count twice.
3. **Maintain spacing** (the social potential between teammates): for every teammate at
   distance r, a force along the line between them, repulsive below the desired spacing
   ``spacing`` (``separation_gain * v_max`` at contact distance 2R, linear in ``spacing - r``)
   and attractive above it (``cohesion_gain * v_max`` at the communication range d, linear in
   ``r - spacing``), which keeps pairs together within d.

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
]

_TINY = 1e-9


@dataclasses.dataclass(frozen=True)
class ApfGains:
    """Gains of the APF baseline; force magnitudes are in units of ``spec.v_max``.

    The defaults are the single gain set used for every scene (random and named). They were
    chosen by a small grid search that maximised the success rate on 200 random scenes of the
    training distribution whose seeds are disjoint from the ``random100`` evaluation suite;
    no named scene (in particular not ``narrow_passageway``) took part in the choice.
    """

    attraction: Literal["formation", "goal"] = "formation"
    """Attraction target: ``"formation"`` = goal + the robot's offset from the team centroid
    (every robot is pulled by ``goal - centroid``); ``"goal"`` = the goal point itself."""
    goal_gain: float = 1.0
    """Attraction magnitude far from the target [v_max]."""
    goal_slow_radius: float = 0.5
    """Inside this distance to its target the attraction falls linearly to zero [m]."""
    obstacle_influence: float = 1.0
    """Clearance (distance from the robot's disc to the obstacle) beyond which an obstacle
    exerts no force: Balch's sphere of influence S [m]."""
    obstacle_safety: float = 0.1
    """Clearance below which the repulsion jumps to ``contact_gain``: Balch's safety margin M
    [m]."""
    obstacle_gain: float = 1.5
    """Repulsion magnitude at clearance ``obstacle_safety`` (zero at ``obstacle_influence``,
    linear in between) [v_max]."""
    contact_gain: float = 100.0
    """Repulsion magnitude inside the safety margin, standing in for Balch's infinite gain
    (large enough that the obstacle term alone sets the direction) [v_max]."""
    spacing: float = 1.8
    """Desired distance between teammates' centres: repelled below, attracted above [m]."""
    separation_gain: float = 1.0
    """Repulsion between two teammates at contact distance 2R (zero at ``spacing``) [v_max]."""
    cohesion_gain: float = 1.0
    """Attraction between two teammates at the communication range d (zero at ``spacing``,
    growing linearly beyond d) [v_max]."""

    def __post_init__(self) -> None:
        """Reject meaningless gains with a message naming the field."""
        if self.attraction not in ("formation", "goal"):
            raise ValueError(f"ApfGains: attraction must be 'formation' or 'goal', "
                             f"got {self.attraction!r}")
        for name in ("goal_gain", "goal_slow_radius", "obstacle_influence", "obstacle_gain",
                     "contact_gain", "spacing", "separation_gain", "cohesion_gain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"ApfGains: {name} must be finite and >= 0, got {value!r}")
        if self.goal_slow_radius <= 0:
            raise ValueError(f"ApfGains: goal_slow_radius must be > 0, "
                             f"got {self.goal_slow_radius!r}")
        if not (np.isfinite(self.obstacle_safety)
                and 0 <= self.obstacle_safety < self.obstacle_influence):
            raise ValueError(f"ApfGains: need 0 <= obstacle_safety < obstacle_influence, got "
                             f"{self.obstacle_safety!r}, {self.obstacle_influence!r}")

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

    Attributes:
        segments: ``(E, 4)`` float64 ``[x1, y1, x2, y2]`` boundary segments.
        group: ``(E,)`` int, the obstacle each segment belongs to (``0 .. n_obstacles-1``);
            every arena wall is an obstacle of its own.
        centers: ``(n_obstacles, 2)`` float64, each obstacle's vertex centroid (the fallback
            direction of repulsion for a robot exactly on the boundary).
    """

    segments: np.ndarray
    group: np.ndarray
    centers: np.ndarray

    def __post_init__(self) -> None:
        """Validate shapes, finiteness and group indices."""
        seg = np.asarray(self.segments, dtype=np.float64)
        grp = np.asarray(self.group, dtype=np.int64).reshape(-1)
        cen = np.asarray(self.centers, dtype=np.float64)
        if seg.size == 0:
            seg = seg.reshape(0, 4)
        if cen.size == 0:
            cen = cen.reshape(0, 2)
        if seg.ndim != 2 or seg.shape[1] != 4:
            raise ValueError(f"ObstacleField: segments must have shape (E, 4), got {seg.shape}")
        if grp.shape != (seg.shape[0],):
            raise ValueError(f"ObstacleField: group must have shape ({seg.shape[0]},), "
                             f"got {grp.shape}")
        if cen.ndim != 2 or cen.shape[1] != 2:
            raise ValueError(f"ObstacleField: centers must have shape (G, 2), got {cen.shape}")
        if not (np.isfinite(seg).all() and np.isfinite(cen).all()):
            raise ValueError("ObstacleField: segments and centers must be finite")
        if grp.size and (grp.min() < 0 or grp.max() >= cen.shape[0]):
            raise ValueError(f"ObstacleField: group indices must lie in [0, {cen.shape[0]})")
        object.__setattr__(self, "segments", seg)
        object.__setattr__(self, "group", grp)
        object.__setattr__(self, "centers", cen)

    @property
    def n_obstacles(self) -> int:
        """Number of obstacles (polygons plus walls)."""
        return int(self.centers.shape[0])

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
        seg = np.asarray(obstacles.segments, dtype=np.float64).reshape(-1, 4)
        seg_poly = np.asarray(obstacles.seg_poly, dtype=np.int64).reshape(-1)
        return cls.from_segments(seg, seg_poly)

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
    """Move-to-goal."""
    obstacle: np.ndarray
    """Sum of the obstacle and wall repulsions."""
    spacing: np.ndarray
    """Sum of the teammate separation/cohesion forces."""
    total: np.ndarray
    """Sum of the three, before the norm clip to v_max."""


def nearest_obstacle_points(points: Any, field: ObstacleField) -> tuple[np.ndarray, np.ndarray]:
    """Nearest boundary point of every obstacle to every point.

    Args:
        points: ``(..., 2)`` query points.
        field: the obstacles.

    Returns:
        ``(nearest (..., G, 2), distance (..., G))`` with G = ``field.n_obstacles``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 2:
        raise ValueError(f"nearest_obstacle_points: points must have shape (..., 2), "
                         f"got {p.shape}")
    n_obs = field.n_obstacles
    if n_obs == 0:
        return np.zeros((*p.shape[:-1], 0, 2)), np.zeros((*p.shape[:-1], 0))
    a = field.segments[:, :2]
    ab = field.segments[:, 2:] - a
    length2 = np.einsum("ek,ek->e", ab, ab)
    rel = p[..., None, :] - a                                   # (..., E, 2)
    t = np.einsum("...ek,ek->...e", rel, ab) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(np.where(length2 > 0, t, 0.0), 0.0, 1.0)
    q = a + t[..., None] * ab                                   # (..., E, 2)
    d = np.hypot(p[..., None, 0] - q[..., 0], p[..., None, 1] - q[..., 1])   # (..., E)
    member = field.group[None, :] == np.arange(n_obs)[:, None]  # (G, E)
    d_group = np.where(member, d[..., None, :], np.inf)         # (..., G, E)
    idx = np.argmin(d_group, axis=-1)                           # (..., G)
    nearest = np.take_along_axis(q, idx[..., None], axis=-2)    # (..., G, 2)
    dist = np.take_along_axis(d, idx, axis=-1)                  # (..., G)
    return nearest, dist


def _unit(v: np.ndarray, norm: np.ndarray) -> np.ndarray:
    """``v / norm`` with zero where ``norm`` is (numerically) zero."""
    safe = np.where(norm > _TINY, norm, 1.0)
    return np.where((norm > _TINY)[..., None], v / safe[..., None], 0.0)


def _attraction(p: np.ndarray, goal: np.ndarray, spec: TeamSpec, gains: ApfGains) -> np.ndarray:
    """Move-to-goal field ``(..., N, 2)``."""
    if gains.attraction == "formation":
        to_target = np.broadcast_to((goal - p.mean(axis=-2))[..., None, :], p.shape)
    else:
        to_target = goal[..., None, :] - p
    dist = np.hypot(to_target[..., 0], to_target[..., 1])
    scale = gains.goal_gain * spec.v_max / np.maximum(dist, gains.goal_slow_radius)
    return to_target * scale[..., None]


def _obstacle_repulsion(p: np.ndarray, field: ObstacleField, spec: TeamSpec,
                        gains: ApfGains) -> np.ndarray:
    """Sum of the avoid-static-obstacle fields ``(..., N, 2)``."""
    if field.n_obstacles == 0:
        return np.zeros_like(p)
    nearest, dist = nearest_obstacle_points(p, field)          # (..., N, G, 2), (..., N, G)
    away = _unit(p[..., None, :] - nearest, dist)
    on_boundary = dist <= _TINY
    if on_boundary.any():
        from_center = p[..., None, :] - field.centers           # (..., N, G, 2)
        norm_c = np.hypot(from_center[..., 0], from_center[..., 1])
        away = np.where(on_boundary[..., None], _unit(from_center, norm_c), away)
    clearance = dist - spec.radius
    s, m = gains.obstacle_influence, gains.obstacle_safety
    ramp = np.clip((s - clearance) / (s - m), 0.0, 1.0) * gains.obstacle_gain
    magnitude = np.where(clearance < m, gains.contact_gain, ramp) * spec.v_max
    return np.sum(away * magnitude[..., None], axis=-2)


def _spacing(p: np.ndarray, spec: TeamSpec, gains: ApfGains) -> np.ndarray:
    """Sum of the teammate separation/cohesion fields ``(..., N, 2)``."""
    n = p.shape[-2]
    if n < 2:
        return np.zeros_like(p)
    diff = p[..., None, :, :] - p[..., :, None, :]              # [i, j] = p_j - p_i
    r = np.hypot(diff[..., 0], diff[..., 1])                    # (..., N, N)
    u = _unit(diff, r)
    idx = np.arange(n)
    order = np.sign(idx[None, :] - idx[:, None]).astype(np.float64)   # +1 if j > i
    fallback = np.stack([order, np.zeros_like(order)], axis=-1)       # along +x by index
    u = np.where((r <= _TINY)[..., None], fallback, u)
    s, d, contact = gains.spacing, spec.comm_range, 2.0 * spec.radius
    magnitude = np.where(
        r < s,
        -gains.separation_gain * (s - r) / (s - contact),
        gains.cohesion_gain * (r - s) / (d - s),
    ) * spec.v_max
    magnitude = np.where(np.eye(n, dtype=bool), 0.0, magnitude)
    return np.sum(u * magnitude[..., None], axis=-2)


def apf_forces(positions: Any, goal: Any, field: ObstacleField, spec: TeamSpec,
               gains: ApfGains | None = None) -> ApfForces:
    """The APF force terms for a team, in the world frame.

    Args:
        positions: ``(..., N, 2)`` robot positions.
        goal: ``(..., 2)`` the team goal.
        field: the obstacles (shared by all leading dimensions).
        spec: the team spec (R, v_max, d).
        gains: the gain set (default :class:`ApfGains`).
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
    attraction = _attraction(p, g, spec, gains)
    obstacle = _obstacle_repulsion(p, field, spec, gains)
    spacing = _spacing(p, spec, gains)
    total = attraction + obstacle + spacing
    return ApfForces(attraction, obstacle, spacing, total)


def apf_velocity(positions: Any, goal: Any, field: ObstacleField, spec: TeamSpec,
                 gains: ApfGains | None = None) -> np.ndarray:
    """World-frame velocity commands ``(..., N, 2)``: the force sum norm-clipped to v_max."""
    total = apf_forces(positions, goal, field, spec, gains).total
    return clip_action(total, spec.v_max)


def apf_actions(positions: Any, headings: Any, goal: Any, field: ObstacleField,
                spec: TeamSpec, gains: ApfGains | None = None) -> np.ndarray:
    """Body-frame actions ``(..., N, 2)`` (what a policy outputs) from the APF velocity."""
    velocity = apf_velocity(positions, goal, field, spec, gains)
    return world_to_body(velocity, np.asarray(headings, dtype=np.float64))
