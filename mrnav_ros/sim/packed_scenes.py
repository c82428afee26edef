"""The obstacle table of the compiled kernels: S scenes packed in padded float64 arrays.

Obstacles are packed per scene in a :class:`PackedScenes` table: padded segments
``(S, Emax, 4)`` grouped into *groups* (one polygon, or one arena wall), each with a bounding
circle used to skip far-away geometry. Environment ``b`` of a batch uses scene
``scene_of[b]`` of the table, so a pool of scenes is packed once and shared. Plain numpy (no
numba): :mod:`mrnav_ros.sim.geometry_kernels` and :mod:`mrnav_ros.sim.fused_step` read it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

__all__ = ["PackedScenes", "empty_table", "pack_scenes"]


@dataclasses.dataclass(frozen=True)
class PackedScenes:
    """Obstacle geometry of S scenes in padded float64 arrays (the kernels' input).

    Group g of scene s is either one polygon (its edges in ring order) or one arena wall.
    Padding entries are never read.
    """

    segments: np.ndarray
    """``(S, Emax, 4)`` float64 ``[x1, y1, x2, y2]`` (world frame)."""
    n_segments: np.ndarray
    """``(S,)`` int32, segments in use per scene."""
    groups: np.ndarray
    """``(S, Gmax, 2)`` int32 ``[first, stop)`` segment index range of each group."""
    group_circle: np.ndarray
    """``(S, Gmax, 3)`` float64 bounding circle ``(cx, cy, r)`` of each group."""
    group_poly: np.ndarray
    """``(S, Gmax)`` int8: +1 a polygon whose edge ring runs counter-clockwise, -1 one running
    clockwise (used by the inside test and the lidar's back-face culling), 0 a wall."""
    n_groups: np.ndarray
    """``(S,)`` int32, groups in use per scene."""

    @property
    def n_scenes(self) -> int:
        """Number of scenes S in the table."""
        return int(self.segments.shape[0])

    def take(self, index: np.ndarray) -> "PackedScenes":
        """A new table holding the scenes ``index`` (in that order)."""
        index = np.asarray(index, dtype=np.intp)
        return PackedScenes(*(np.ascontiguousarray(getattr(self, f.name)[index])
                              for f in dataclasses.fields(self)))

    def assign(self, slot: int, other: "PackedScenes", index: int = 0) -> None:
        """Overwrite scene ``slot`` with scene ``index`` of ``other`` (sizes must fit)."""
        e = int(other.n_segments[index])
        g = int(other.n_groups[index])
        if e > self.segments.shape[1] or g > self.groups.shape[1]:
            raise ValueError(f"PackedScenes.assign: scene with {e} segments / {g} groups does "
                             f"not fit a table of {self.segments.shape[1]} / "
                             f"{self.groups.shape[1]}")
        self.segments[slot, :e] = other.segments[index, :e]
        self.n_segments[slot] = e
        self.groups[slot, :g] = other.groups[index, :g]
        self.group_circle[slot, :g] = other.group_circle[index, :g]
        self.group_poly[slot, :g] = other.group_poly[index, :g]
        self.n_groups[slot] = g

    def widened(self, max_segments: int, max_groups: int) -> "PackedScenes":
        """A copy whose padded capacity is at least ``max_segments`` / ``max_groups``."""
        s = self.n_scenes
        e = max(max_segments, self.segments.shape[1])
        g = max(max_groups, self.groups.shape[1])
        out = empty_table(s, e, g)
        out.segments[:, :self.segments.shape[1]] = self.segments
        out.groups[:, :self.groups.shape[1]] = self.groups
        out.group_circle[:, :self.groups.shape[1]] = self.group_circle
        out.group_poly[:, :self.groups.shape[1]] = self.group_poly
        out.n_segments[:] = self.n_segments
        out.n_groups[:] = self.n_groups
        return out


def empty_table(n_scenes: int, max_segments: int, max_groups: int) -> PackedScenes:
    """A zero-filled table with room for the given sizes (at least 1 each, for numba)."""
    e = max(1, max_segments)
    g = max(1, max_groups)
    return PackedScenes(
        segments=np.zeros((n_scenes, e, 4), np.float64),
        n_segments=np.zeros(n_scenes, np.int32),
        groups=np.zeros((n_scenes, g, 2), np.int32),
        group_circle=np.zeros((n_scenes, g, 3), np.float64),
        group_poly=np.zeros((n_scenes, g), np.int8),
        n_groups=np.zeros(n_scenes, np.int32),
    )


def _scene_groups(segments: np.ndarray, seg_poly: np.ndarray) -> list[tuple[int, int, bool]]:
    """Split a scene's segment list into groups ``(first, stop, is_polygon)``.

    Consecutive segments with the same polygon index ``>= 0`` form one polygon group; every
    segment with index ``< 0`` (an arena wall) is a group of its own.
    """
    groups: list[tuple[int, int, bool]] = []
    e = 0
    n = len(segments)
    while e < n:
        p = int(seg_poly[e])
        stop = e + 1
        if p >= 0:
            while stop < n and int(seg_poly[stop]) == p:
                stop += 1
        groups.append((e, stop, p >= 0))
        e = stop
    return groups


def pack_scenes(scenes: Sequence[tuple[np.ndarray, np.ndarray]]) -> PackedScenes:
    """Pack scenes given as ``(segments (E,4), seg_poly (E,))`` pairs into one table.

    ``segments``/``seg_poly`` are those of :class:`mrnav_ros.core.geometry.ObstacleSet`
    (walls have ``seg_poly == -1``); a polygon's edges must be consecutive. Bounding circles
    are computed here (centre = mean of the group's endpoints, radius = farthest endpoint).
    """
    parsed = []
    for k, (segments, seg_poly) in enumerate(scenes):
        segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        seg_poly = np.asarray(seg_poly).reshape(-1)
        if len(seg_poly) != len(segments):
            raise ValueError(f"pack_scenes: scene {k}: {len(segments)} segments but "
                             f"{len(seg_poly)} seg_poly entries")
        if not np.isfinite(segments).all():
            raise ValueError(f"pack_scenes: scene {k}: non-finite segment coordinates")
        parsed.append((segments, _scene_groups(segments, seg_poly)))
    table = empty_table(len(parsed), max((len(s) for s, _ in parsed), default=0),
                         max((len(g) for _, g in parsed), default=0))
    for k, (segments, groups) in enumerate(parsed):
        table.segments[k, :len(segments)] = segments
        table.n_segments[k] = len(segments)
        table.n_groups[k] = len(groups)
        for g, (first, stop, is_poly) in enumerate(groups):
            pts = segments[first:stop].reshape(-1, 2)
            centre = pts.mean(axis=0)
            radius = float(np.sqrt(((pts - centre) ** 2).sum(axis=1)).max())
            table.groups[k, g] = (first, stop)
            # Widen a little so rounding can never cull a real contact.
            table.group_circle[k, g] = (centre[0], centre[1], radius * (1 + 1e-9) + 1e-9)
            if is_poly:  # +1: counter-clockwise edge ring, -1: clockwise
                seg = segments[first:stop]
                area = float(np.sum(seg[:, 0] * seg[:, 3] - seg[:, 2] * seg[:, 1]))
                table.group_poly[k, g] = 1 if area > 0 else -1
    return table
