"""The single definition of a robot's observation (paper Sec. III-A, contract "Observation").

One robot's observation is the float32 vector ``[o_v (2), o_g (2), o_m (2(N-1)), o_e (n_beams)]``
of length ``spec.obs_dim``, every vector expressed in the robot's body frame
(``v_b = R(-heading) @ v_w``):

- ``o_v``: the robot's current velocity (the last applied command),
- ``o_g``: goal minus robot position,
- ``o_m``: teammate positions minus robot position, teammates in increasing index order,
- ``o_e``: the beam readings [m].

Units are raw SI; normalisation belongs to the network. Every function accepts leading batch
dimensions ``...`` and is pure vectorised numpy, so the ROS policy node (one robot, unbatched
arrays) and the batched simulator (``(B, N, ...)`` arrays) call the same code.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from mrnav_ros.core.spec import TeamSpec

__all__ = [
    "ObsSlices",
    "action_description",
    "broadcasts_to",
    "body_to_world",
    "clip_action",
    "obs_slices",
    "observation_description",
    "observe_robot",
    "observe_team",
    "pad_teammates",
    "team_obs_dim",
    "teammate_indices",
    "world_to_body",
]


def _float_dtype(*arrays: np.ndarray) -> np.dtype:
    """Working float dtype: float32 if every input is float32 (or narrower), else float64."""
    return np.result_type(np.float32, *(a.dtype for a in arrays))


def _as_vectors(value: Any, name: str, where: str, trailing: tuple[int, ...]) -> np.ndarray:
    """Convert ``value`` to a float array whose last dimensions are ``trailing`` (-1: any)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{where}: {name} must be numeric, got dtype {arr.dtype}")
    ok = arr.ndim >= len(trailing)
    if ok:
        tail = arr.shape[arr.ndim - len(trailing):]
        ok = all(want in (-1, got) for want, got in zip(trailing, tail, strict=True))
    if not ok:
        want = ", ".join(["..."] + ["K" if t == -1 else str(t) for t in trailing])
        raise ValueError(f"{where}: {name} must have shape ({want}), got {arr.shape}")
    if arr.dtype.kind != "f":
        arr = arr.astype(np.float64)
    return arr


def _rotate(v: np.ndarray, heading: np.ndarray, sign: float, where: str) -> np.ndarray:
    """Rotate the vectors ``v (..., 2)`` by ``sign * heading`` (broadcast over ``...``)."""
    v = _as_vectors(v, "vectors", where, (2,))
    heading = _as_vectors(heading, "heading", where, ())
    dtype = _float_dtype(v, heading)
    try:
        shape = np.broadcast_shapes(v.shape[:-1], heading.shape)
    except ValueError:
        raise ValueError(
            f"{where}: heading shape {heading.shape} does not broadcast against vectors "
            f"{v.shape} (expected heading shape {v.shape[:-1]})"
        ) from None
    c = np.cos(heading.astype(dtype, copy=False))
    s = sign * np.sin(heading.astype(dtype, copy=False))
    x = v[..., 0].astype(dtype, copy=False)
    y = v[..., 1].astype(dtype, copy=False)
    out = np.empty((*shape, 2), dtype=dtype)
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out


def world_to_body(v_w: Any, heading: Any) -> np.ndarray:
    """Express world-frame vectors ``v_w (..., 2)`` in the body frame: ``R(-heading) @ v_w``.

    ``heading (...)`` broadcasts against ``v_w[..., 0]``. The result keeps float32 when every
    input is float32, otherwise it is float64.
    """
    return _rotate(v_w, heading, -1.0, "world_to_body")


def body_to_world(v_b: Any, heading: Any) -> np.ndarray:
    """Express body-frame vectors ``v_b (..., 2)`` in the world frame: ``R(heading) @ v_b``.

    The inverse of :func:`world_to_body`; same broadcasting and dtype rules.
    """
    return _rotate(v_b, heading, 1.0, "body_to_world")


class ObsSlices(Mapping[str, slice]):
    """Named slices into one robot's observation vector (read-only mapping and attributes).

    ``vel`` (o_v), ``goal`` (o_g), ``mates`` (o_m, flattened ``(N-1)*2``), ``lidar`` (o_e).
    Use as ``obs[..., s.lidar]`` or ``obs[..., s["lidar"]]``.
    """

    __slots__ = ("dim", "goal", "lidar", "mates", "vel")

    vel: slice
    goal: slice
    mates: slice
    lidar: slice
    dim: int

    def __init__(self, n_robots: int, n_beams: int) -> None:
        """Lay out the vector for a team of ``n_robots`` with ``n_beams`` beams each."""
        if n_robots < 1 or n_beams < 1:
            raise ValueError(f"obs_slices: need n_robots >= 1 and n_beams >= 1, got "
                             f"{n_robots}, {n_beams}")
        m = 4 + 2 * (n_robots - 1)
        object.__setattr__(self, "vel", slice(0, 2))
        object.__setattr__(self, "goal", slice(2, 4))
        object.__setattr__(self, "mates", slice(4, m))
        object.__setattr__(self, "lidar", slice(m, m + n_beams))
        object.__setattr__(self, "dim", m + n_beams)

    def __setattr__(self, name: str, value: Any) -> None:
        """Refuse mutation: the layout is fixed by the team spec."""
        raise AttributeError("ObsSlices is read-only")

    def __getitem__(self, key: str) -> slice:
        """Return the slice named ``key`` (one of vel, goal, mates, lidar)."""
        if key not in ("vel", "goal", "mates", "lidar"):
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        """Iterate the names in vector order."""
        return iter(("vel", "goal", "mates", "lidar"))

    def __len__(self) -> int:
        """Return the number of named parts (4)."""
        return 4

    def __repr__(self) -> str:
        """Show the layout."""
        parts = ", ".join(f"{k}={v.start}:{v.stop}" for k, v in self.items())
        return f"ObsSlices({parts}, dim={self.dim})"


def obs_slices(spec: TeamSpec) -> ObsSlices:
    """Named slices (``vel``, ``goal``, ``mates``, ``lidar``) into the vector for ``spec``."""
    return ObsSlices(spec.n_robots, spec.n_beams)


def observation_description(spec: TeamSpec) -> dict[str, Any]:
    """The observation as a model's sidecar records it, and as the runtime checks it.

    Names, slices (and so their order), units, beam angles and widths: a model whose sidecar
    differs in any of these was trained on another observation.
    """
    layout = obs_slices(spec)
    return {
        "obs_dim": spec.obs_dim,
        "dtype": "float32",
        "frame": "body (world rotated by the robot's fixed heading, REP-103)",
        "layout": {name: [s.start, s.stop] for name, s in layout.items()},
        "units": {"vel": "m/s (last applied command)", "goal": "m (goal - robot)",
                  "mates": "m (teammate - robot, increasing teammate index)",
                  "lidar": "m (sector minimum, capped at lidar_range)"},
        "beam_angles_rad": [float(a) for a in spec.beam_angles()],
        "beam_half_width_rad": float(spec.beam_half_width),
        "beam_half_width_deg": float(spec.beam_half_width_deg),
        "lidar_range": float(spec.lidar_range),
    }


def action_description(spec: TeamSpec) -> dict[str, Any]:
    """The action as a model's sidecar records it, and as the runtime checks it."""
    return {
        "frame": "body", "units": "m/s", "shape": [2], "v_max": float(spec.v_max),
        "meaning": "deterministic Gaussian mean of the robot-level policy, unclipped",
        "clip": "the runtime norm-clips to v_max (core.observation.clip_action)",
    }


def team_obs_dim(spec: TeamSpec) -> int:
    """Length of the team's joint observation (all N robot vectors concatenated)."""
    return spec.n_robots * spec.obs_dim


@functools.lru_cache(maxsize=64)
def teammate_indices(n_robots: int) -> np.ndarray:
    """Index array ``(N, N-1)``: row i lists the teammates of robot i in increasing order.

    The array is cached and read-only.
    """
    if n_robots < 1:
        raise ValueError(f"teammate_indices: n_robots must be >= 1, got {n_robots}")
    all_idx = np.arange(n_robots)
    idx = np.array([np.delete(all_idx, i) for i in range(n_robots)], dtype=np.intp)
    idx = idx.reshape(n_robots, n_robots - 1)
    idx.flags.writeable = False
    return idx


def broadcasts_to(shape: tuple[int, ...], batch: tuple[int, ...]) -> bool:
    """Whether an array of leading shape ``shape`` broadcasts to ``batch`` without growing it."""
    try:
        return np.broadcast_shapes(batch, shape) == batch
    except ValueError:
        return False


def observe_robot(
    pos: Any,
    heading: Any,
    vel_world: Any,
    teammates: Any,
    goal: Any,
    ranges: Any,
    *,
    spec: TeamSpec | None = None,
    require_finite: bool = False,
) -> np.ndarray:
    """Build one robot's observation ``(..., obs_dim)`` float32: the single definition.

    Args:
        pos: robot position ``(..., 2)``, world frame [m].
        heading: robot heading ``(...)`` [rad].
        vel_world: current velocity ``(..., 2)`` (last applied command), world frame [m/s].
        teammates: teammate positions ``(..., N-1, 2)``, world frame, increasing index order.
        goal: goal position ``(..., 2)``, world frame.
        ranges: beam readings ``(..., n_beams)`` [m].
        spec: if given, ``N-1`` and ``n_beams`` are checked against it.
        require_finite: if true, a NaN/inf in any input raises ``ValueError`` (use on data that
            arrives from the network).

    ``pos`` fixes the leading (batch) dimensions; every other input's leading dimensions must
    broadcast to them. Raises ``ValueError`` naming the offending argument on a shape or dtype
    mismatch.
    """
    where = "observe_robot"
    pos = _as_vectors(pos, "pos", where, (2,))
    heading = _as_vectors(heading, "heading", where, ())
    vel_world = _as_vectors(vel_world, "vel_world", where, (2,))
    teammates = _as_vectors(teammates, "teammates", where, (-1, 2))
    goal = _as_vectors(goal, "goal", where, (2,))
    ranges = _as_vectors(ranges, "ranges", where, (-1,))
    n_mates = teammates.shape[-2]
    n_beams = ranges.shape[-1]
    if spec is not None:
        if n_mates != spec.n_robots - 1:
            raise ValueError(f"{where}: teammates must have shape (..., {spec.n_robots - 1}, 2) "
                             f"for a team of {spec.n_robots}, got {teammates.shape}")
        if n_beams != spec.n_beams:
            raise ValueError(f"{where}: ranges must have shape (..., {spec.n_beams}), "
                             f"got {ranges.shape}")
    named = {"pos": pos, "heading": heading, "vel_world": vel_world, "teammates": teammates,
             "goal": goal, "ranges": ranges}
    if require_finite:
        for name, arr in named.items():
            if not np.isfinite(arr).all():
                raise ValueError(f"{where}: {name} contains NaN or inf")
    batch = pos.shape[:-1]
    batch_shapes = {"heading": heading.shape, "vel_world": vel_world.shape[:-1],
                    "teammates": teammates.shape[:-2], "goal": goal.shape[:-1],
                    "ranges": ranges.shape[:-1]}
    for name, shape in batch_shapes.items():
        if not broadcasts_to(shape, batch):
            raise ValueError(f"{where}: {name} has leading (batch) dimensions {shape}, which do "
                             f"not broadcast to those of pos {batch}")
    dtype = _float_dtype(*named.values())
    pos = pos.astype(dtype, copy=False)
    layout = ObsSlices(n_mates + 1, n_beams)
    out = np.empty((*batch, layout.dim), dtype=np.float32)
    c = np.cos(heading.astype(dtype, copy=False))
    s = np.sin(heading.astype(dtype, copy=False))

    def to_body(dst: np.ndarray, vx: np.ndarray, vy: np.ndarray, cc: Any, ss: Any) -> None:
        dst[..., 0] = cc * vx + ss * vy
        dst[..., 1] = cc * vy - ss * vx

    vel_world = vel_world.astype(dtype, copy=False)
    to_body(out[..., layout.vel], vel_world[..., 0], vel_world[..., 1], c, s)
    rel_goal = goal.astype(dtype, copy=False) - pos
    to_body(out[..., layout.goal], rel_goal[..., 0], rel_goal[..., 1], c, s)
    if n_mates:
        rel = teammates.astype(dtype, copy=False) - pos[..., None, :]
        mates = np.empty((*batch, n_mates, 2), dtype=np.float32)
        to_body(mates, rel[..., 0], rel[..., 1], c[..., None], s[..., None])
        out[..., layout.mates] = mates.reshape((*batch, 2 * n_mates))
    out[..., layout.lidar] = ranges
    return out


def observe_team(
    positions: Any,
    headings: Any,
    velocities: Any,
    goal: Any,
    ranges: Any,
    *,
    spec: TeamSpec | None = None,
    require_finite: bool = False,
) -> np.ndarray:
    """Build every robot's observation ``(..., N, obs_dim)`` float32 via :func:`observe_robot`.

    Args:
        positions: ``(..., N, 2)`` world frame.
        headings: ``(..., N)``.
        velocities: ``(..., N, 2)`` world frame (last applied commands).
        goal: ``(..., 2)``, shared by the team.
        ranges: ``(..., N, n_beams)``.
        spec: as in :func:`observe_robot`; N is checked too.
        require_finite: as in :func:`observe_robot`.

    Row i equals ``observe_robot`` of robot i with its teammates in increasing index order.
    """
    where = "observe_team"
    positions = _as_vectors(positions, "positions", where, (-1, 2))
    n = positions.shape[-2]
    if n < 1:
        raise ValueError(f"{where}: positions must hold at least one robot, got {positions.shape}")
    if spec is not None and n != spec.n_robots:
        raise ValueError(f"{where}: positions must have shape (..., {spec.n_robots}, 2), "
                         f"got {positions.shape}")
    headings = _as_vectors(headings, "headings", where, (n,))
    velocities = _as_vectors(velocities, "velocities", where, (n, 2))
    goal = _as_vectors(goal, "goal", where, (2,))
    ranges = _as_vectors(ranges, "ranges", where, (n, -1))
    teammates = positions[..., teammate_indices(n), :]
    return observe_robot(positions, headings, velocities, teammates, goal[..., None, :], ranges,
                         spec=spec, require_finite=require_finite)


def clip_action(a: Any, v_max: float) -> np.ndarray:
    """Norm-clip actions ``(..., 2)`` to ``v_max``; any action with a NaN/inf becomes zero.

    A vector no longer than ``v_max`` is returned unchanged; a longer one is scaled to length
    ``v_max`` keeping its direction (also for huge finite values). The result keeps float32
    for float32 input, else float64.
    """
    where = "clip_action"
    a = _as_vectors(a, "a", where, (2,))
    v_max = float(v_max)
    if not (np.isfinite(v_max) and v_max > 0):
        raise ValueError(f"{where}: v_max must be positive and finite, got {v_max}")
    dtype = _float_dtype(a)
    a64 = a.astype(np.float64)
    finite = np.isfinite(a64).all(axis=-1)
    a64 = np.where(finite[..., None], a64, 0.0)
    # hypot of the pre-scaled vector avoids overflow for huge finite components.
    big = np.maximum(np.abs(a64).max(axis=-1, initial=0.0), 1e-300)
    norm = np.hypot(a64[..., 0] / big, a64[..., 1] / big) * big
    scale = np.where(norm > v_max, v_max / np.maximum(norm, 1e-300), 1.0)
    return (a64 * scale[..., None]).astype(dtype)


def pad_teammates(obs: np.ndarray, spec: TeamSpec, n_mates: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Observations of ``spec``'s team in the layout of a team with ``n_mates`` teammates.

    ``obs (..., spec.obs_dim)`` -> ``(obs (..., 4 + 2 * n_mates + n_beams), mask (...,
    n_mates))``: the teammate block is followed by zero slots up to ``n_mates`` and ``mask``
    is 1 for the slots that hold a teammate, 0 for the padding. A model built for teams of up
    to ``n_mates + 1`` robots reads every smaller team this way (its teammate layer is
    averaged over the slots the mask keeps). ``ValueError`` when the team has more teammates
    than ``n_mates``.
    """
    x = np.asarray(obs, dtype=np.float32)
    have = spec.n_robots - 1
    if x.shape[-1] != spec.obs_dim:
        raise ValueError(f"pad_teammates: observations must end in {spec.obs_dim}, got "
                         f"{x.shape}")
    if have > n_mates:
        raise ValueError(f"pad_teammates: a team of {spec.n_robots} does not fit "
                         f"{n_mates} teammate slots")
    mask = np.zeros(x.shape[:-1] + (n_mates,), np.float32)
    mask[..., :have] = 1.0
    if have == n_mates:
        return x, mask
    lay = obs_slices(spec)
    pad = np.zeros(x.shape[:-1] + (2 * (n_mates - have),), np.float32)
    out = np.concatenate([x[..., :lay["mates"].stop], pad, x[..., lay["lidar"]]], axis=-1)
    return out, mask
