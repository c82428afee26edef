"""Occupancy-grid maps (nav_msgs/OccupancyGrid-shaped) as the guide planner's free cells.

A lab's map comes from map_server or slam_toolbox: a row-major grid of ``width x height`` cells
of ``resolution`` metres, its cell (0, 0) corner at ``origin`` (x, y, yaw) in the world frame,
values 0..100 (occupancy probability in percent) or -1 (unknown). :func:`free_from_map` turns
it into the cells of the guide planner's grid (:class:`core.clearance.ClearanceGrid`'s layout:
cell ``(i, j)`` has centre ``((i + 0.5) res, (j + 0.5) res)`` in the arena) whose centre is at
least ``R + margin`` from every blocked map cell and from the arena border, i.e. the map
inflated by the robot. :func:`map_from_scenario` renders a scenario's polygons into such a map
(scenario files stay one way to make a map, and the tests compare the two).

numpy only, like the rest of :mod:`mrnav_ros.core`; no ROS types: the guide node unpacks the
message into :class:`OccupancyMap`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from mrnav_ros.core.collision import point_polygon_distance
from mrnav_ros.core.geometry import point_in_polygon
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec

__all__ = ["UNKNOWN_CHOICES", "OccupancyMap", "free_from_map", "map_from_scenario"]

UNKNOWN_CHOICES = ("occupied", "free")
"""How unknown cells (-1) count: as obstacles (safe, the default) or as free space."""


@dataclasses.dataclass(frozen=True)
class OccupancyMap:
    """The fields of a nav_msgs/OccupancyGrid that the planner needs."""

    data: np.ndarray
    """``(height, width)`` int8 occupancy, row y, column x (the message's row-major order)."""
    resolution: float
    """Cell size [m]."""
    origin: tuple[float, float, float]
    """World pose ``(x, y, yaw)`` of cell (0, 0)'s outer corner."""
    frame_id: str = "world"

    @classmethod
    def from_message_fields(cls, width: int, height: int, resolution: float, origin_x: float,
                            origin_y: float, origin_yaw: float, data: Any,
                            frame_id: str = "world") -> OccupancyMap:
        """Build from an OccupancyGrid's info and data; ``ConfigError`` naming what is wrong."""
        if not (isinstance(width, int) and isinstance(height, int) and width > 0
                and height > 0):
            raise ConfigError(f"occupancy map: width and height must be positive, got "
                              f"{width!r} x {height!r}")
        values = (resolution, origin_x, origin_y, origin_yaw)
        if not all(math.isfinite(float(v)) for v in values) or not resolution > 0:
            raise ConfigError(f"occupancy map: resolution must be positive and the origin "
                              f"finite, got resolution {resolution!r}, origin "
                              f"({origin_x!r}, {origin_y!r}, yaw {origin_yaw!r})")
        flat = np.asarray(data, dtype=np.int16).reshape(-1)
        if flat.size != width * height:
            raise ConfigError(f"occupancy map: {flat.size} cells of data for a "
                              f"{width} x {height} map")
        if np.any((flat < -1) | (flat > 100)):
            raise ConfigError("occupancy map: cell values must be -1 (unknown) or 0..100")
        return cls(flat.reshape(height, width).astype(np.int8), float(resolution),
                   (float(origin_x), float(origin_y), float(origin_yaw)), frame_id)


def _blocked_map_cells(occ: OccupancyMap, threshold: int, unknown: str) -> np.ndarray:
    if unknown not in UNKNOWN_CHOICES:
        raise ConfigError(f"occupancy map: unknown cells count as one of {UNKNOWN_CHOICES}, "
                          f"got {unknown!r}")
    blocked = occ.data >= threshold
    if unknown == "occupied":
        blocked |= occ.data < 0
    return blocked


def _dilate(blocked: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells within ``radius_cells`` (centre to centre) of a blocked cell (disc dilation)."""
    r = int(math.floor(radius_cells))
    out = blocked.copy()
    h, w = blocked.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if (di == 0 and dj == 0) or di * di + dj * dj > radius_cells * radius_cells:
                continue
            src = blocked[max(0, -di):h - max(0, di), max(0, -dj):w - max(0, dj)]
            out[max(0, di):h - max(0, -di), max(0, dj):w - max(0, -dj)] |= src
    return out


def free_from_map(occ: OccupancyMap, spec: TeamSpec, resolution: float, margin: float,
                  threshold: int = 65, unknown: str = "occupied") -> np.ndarray:
    """``(m, m)`` bool: guide-grid cells whose centre keeps ``R + margin`` from the map.

    A map cell is blocked when its value is ``>= threshold`` (map_server's default
    occupied_thresh is 0.65) or, with ``unknown="occupied"``, when it is unknown; guide cells
    outside the map count as unknown. Blocked cells are inflated by ``R + margin`` plus half a
    map cell's diagonal (an obstacle may lie anywhere in its cell), and the arena border keeps
    ``R + margin`` as in :class:`core.clearance.ClearanceGrid`.
    """
    if not 0 < threshold <= 100:
        raise ConfigError(f"occupancy map: threshold must be in 1..100, got {threshold!r}")
    need = spec.radius + margin
    m = int(math.ceil(spec.arena_size / resolution - 1e-9))
    blocked = _blocked_map_cells(occ, threshold, unknown)
    inflated = _dilate(blocked, need / occ.resolution + 0.5)
    c = (np.arange(m) + 0.5) * resolution
    x, y = np.meshgrid(c, c, indexing="ij")
    ox, oy, yaw = occ.origin
    # World -> map frame, then map cell (column u along x, row v along y).
    dx, dy = x - ox, y - oy
    mx = math.cos(yaw) * dx + math.sin(yaw) * dy
    my = -math.sin(yaw) * dx + math.cos(yaw) * dy
    u = np.floor(mx / occ.resolution).astype(np.int64)
    v = np.floor(my / occ.resolution).astype(np.int64)
    h, w = occ.data.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    free = np.zeros((m, m), bool)
    free[inside] = ~inflated[v[inside], u[inside]]
    if unknown == "free":
        free[~inside] = True
    border = (x >= need) & (x <= spec.arena_size - need) & (y >= need) \
        & (y <= spec.arena_size - need)
    return free & border


def map_from_scenario(scenario: Scenario, spec: TeamSpec, resolution: float = 0.05,
                      frame_id: str = "world") -> OccupancyMap:
    """Render ``scenario``'s obstacles into an occupancy map covering the arena.

    A cell is occupied (100) when its centre lies inside an obstacle or the obstacle's edge
    passes within half a cell of it, else free (0); origin (0, 0, 0).
    """
    n = int(math.ceil(spec.arena_size / resolution - 1e-9))
    c = (np.arange(n) + 0.5) * resolution
    x, y = np.meshgrid(c, c, indexing="xy")  # rows y, columns x
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    occupied = np.zeros(pts.shape[0], bool)
    for poly in scenario.obstacles:
        poly = np.asarray(poly, dtype=np.float64)
        occupied |= point_in_polygon(pts, poly)
        occupied |= point_polygon_distance(pts, poly) <= 0.5 * resolution
    data = np.where(occupied, 100, 0).astype(np.int8).reshape(n, n)
    return OccupancyMap(data, float(resolution), (0.0, 0.0, 0.0), frame_id)
