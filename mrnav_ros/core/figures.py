"""Scene figures in the paper's visual language (Fig. "Avoid obstacles of different shapes").

The paper's caption defines the style, which applies to all its simulation figures: robots are
pink, brown and blue circles; obstacles are grey polygons; the goal is a dark red circle;
shaded discs are the lidar measurements; a green circle is the team centroid; coloured dashed
lines are the robots' trajectories in the robots' colours. Here each robot's lidar is drawn as
one translucent wedge per beam (the beam's sector, ``+-beam_half_width`` around its direction,
out to the reading), so with the default 30 beams of +-6 deg the wedges tile a shaded disc
that is cut back wherever an obstacle or teammate is in range.

matplotlib is imported inside the functions (``mrnav_ros.core`` stays numpy-only to import) and
only its object API is used (``Figure``, no pyplot state), so rendering is headless-safe.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec

__all__ = [
    "CENTROID_COLOR",
    "GOAL_COLOR",
    "OBSTACLE_COLOR",
    "ROBOT_COLORS",
    "draw_scene",
    "render_scene",
    "robot_color",
    "scene_ranges",
]

ROBOT_COLORS: tuple[str, ...] = (
    "#f06eaa",  # pink
    "#8b5a2b",  # brown
    "#3a6fd8",  # blue
    "#f28e2b",  # further robots (the paper has three): orange, purple, teal, olive
    "#8e44ad",
    "#17a2a2",
    "#8c9a2b",
)
"""Robot colours in index order: pink, brown, blue (paper), then extra colours for N > 3."""
OBSTACLE_COLOR = "#9a9a9a"
"""Grey obstacle fill."""
OBSTACLE_EDGE = "#5a5a5a"
GOAL_COLOR = "#8b0000"
"""Dark red goal."""
CENTROID_COLOR = "#1fa12e"
"""Green team centroid."""
LIDAR_ALPHA = 0.22


def robot_color(i: int) -> str:
    """Colour of robot ``i`` (cycles after the listed colours)."""
    return ROBOT_COLORS[i % len(ROBOT_COLORS)]


def _check_positions(array: Any, n: int, name: str) -> np.ndarray:
    """(T, N, 2) float array of finite values, or ValueError naming ``name``."""
    arr = np.asarray(array, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (n, 2) or arr.shape[0] < 1:
        raise ValueError(f"{name} must have shape (T >= 1, {n}, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def scene_ranges(scenario: Scenario, spec: TeamSpec, positions: np.ndarray | None = None,
                 headings: np.ndarray | None = None) -> np.ndarray:
    """(N, n_beams) lidar readings (``core.lidar.lidar_scan``) at ``positions`` (default: starts).

    ``headings`` default to the scenario's, or 0 when the scenario leaves them random.
    """
    from mrnav_ros.core import geometry, lidar

    pos = scenario.starts if positions is None else np.asarray(positions, dtype=np.float64)
    if headings is None:
        headings = scenario.headings if scenario.headings is not None else np.zeros(len(pos))
    obstacles = geometry.ObstacleSet.from_polygons(list(scenario.obstacles), spec)
    return np.asarray(lidar.lidar_scan(pos, np.asarray(headings, dtype=np.float64),
                                       obstacles, spec))


def draw_scene(ax: Any, scenario: Scenario, spec: TeamSpec, trajectory: Any = None,
               ranges: Any = None, title: str | None = None,
               headings: Any = None, plan: Any = None) -> Any:
    """Draw a scene on a matplotlib Axes in the paper's style; return ``ax``.

    ``trajectory`` (T, N, 2): robot positions over time, drawn as dashed lines, with the robots
    at the last row and faint outlines at the first (default: the robots at the starts).
    ``ranges`` (N, n_beams): beam readings of the drawn robots, drawn as translucent wedges.
    ``headings`` (N,): yaws of the beams' body frames (default: the scenario's, else 0).
    ``plan`` (K, 2): a planned centroid path (e.g. ``core.guide``'s), drawn as a grey dotted
    line.
    """
    from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

    n = scenario.n_robots
    size = spec.arena_size
    radius = spec.radius
    if trajectory is not None:
        traj = _check_positions(trajectory, n, "trajectory")
    else:
        traj = scenario.starts[None]
    positions = traj[-1]
    if headings is None:
        headings = scenario.headings if scenario.headings is not None else np.zeros(n)
    headings = np.asarray(headings, dtype=np.float64).reshape(n)

    ax.add_patch(Rectangle((0.0, 0.0), size, size, fill=False, edgecolor="black",
                           linewidth=1.5 if spec.arena_walls else 0.8,
                           linestyle="-" if spec.arena_walls else ":", zorder=1))
    for poly in scenario.obstacles:
        ax.add_patch(Polygon(poly, closed=True, facecolor=OBSTACLE_COLOR,
                             edgecolor=OBSTACLE_EDGE, linewidth=0.8, zorder=2))

    if ranges is not None:
        readings = np.asarray(ranges, dtype=np.float64)
        if readings.shape != (n, spec.n_beams):
            raise ValueError(f"ranges must have shape ({n}, {spec.n_beams}), "
                             f"got {readings.shape}")
        half = math.degrees(spec.beam_half_width) if spec.beam_half_width > 0 else \
            math.degrees(spec.beam_spacing) / 2.0
        for i in range(n):
            for k, reading in enumerate(readings[i]):
                if not math.isfinite(reading) or reading <= 0:
                    continue
                centre = math.degrees(headings[i] + k * spec.beam_spacing)
                ax.add_patch(Wedge(tuple(positions[i]), min(reading, spec.lidar_range),
                                   centre - half, centre + half, facecolor=robot_color(i),
                                   edgecolor="none", alpha=LIDAR_ALPHA, zorder=3))

    if plan is not None:
        line = np.asarray(plan, dtype=np.float64)
        if line.ndim != 2 or line.shape[1] != 2 or not np.isfinite(line).all():
            raise ValueError(f"plan must be a finite (K, 2) polyline, got shape {line.shape}")
        ax.plot(line[:, 0], line[:, 1], linestyle=":", linewidth=1.5, color="0.45", zorder=3)

    if traj.shape[0] > 1:
        for i in range(n):
            ax.plot(traj[:, i, 0], traj[:, i, 1], linestyle="--", linewidth=1.2,
                    color=robot_color(i), zorder=4)
            ax.add_patch(Circle(tuple(traj[0, i]), radius, fill=False, linestyle=":",
                                edgecolor=robot_color(i), linewidth=0.8, zorder=4))

    ax.add_patch(Circle(tuple(scenario.goal), spec.goal_eps, facecolor=GOAL_COLOR,
                        edgecolor=GOAL_COLOR, zorder=5))
    ax.add_patch(Circle(tuple(scenario.goal), max(2.0 * spec.goal_eps, 0.25), fill=False,
                        edgecolor=GOAL_COLOR, linewidth=1.0, zorder=5))

    for i in range(n):
        ax.add_patch(Circle(tuple(positions[i]), radius, facecolor=robot_color(i),
                            edgecolor="black", linewidth=0.6, zorder=6))
        tip = positions[i] + 0.8 * radius * np.array([math.cos(headings[i]),
                                                      math.sin(headings[i])])
        ax.plot([positions[i, 0], tip[0]], [positions[i, 1], tip[1]], color="white",
                linewidth=1.0, zorder=7)
    centroid = positions.mean(axis=0)
    ax.add_patch(Circle(tuple(centroid), 0.15, facecolor=CENTROID_COLOR, edgecolor="black",
                        linewidth=0.5, zorder=8))

    pad = 0.2
    ax.set_xlim(-pad, size + pad)
    ax.set_ylim(-pad, size + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title is not None:
        ax.set_title(title)
    return ax


def render_scene(path: str | Path, scenario: Scenario, spec: TeamSpec, trajectory: Any = None,
                 ranges: Any = None, title: str | None = None, show_lidar: bool = False,
                 dpi: int = 120, plan: Any = None) -> Path:
    """Render one scene to an image file (format from the suffix, e.g. ``.png``); return it.

    With ``show_lidar`` and no ``ranges``, the readings at the drawn positions are computed
    with ``core.lidar.lidar_scan``. ``plan``: as in :func:`draw_scene`.
    """
    from matplotlib.figure import Figure

    path = Path(path)
    if ranges is None and show_lidar:
        positions = None
        if trajectory is not None:
            positions = _check_positions(trajectory, scenario.n_robots, "trajectory")[-1]
        ranges = scene_ranges(scenario, spec, positions)
    fig = Figure(figsize=(5.0, 5.0), dpi=dpi)
    ax = fig.add_subplot(1, 1, 1)
    draw_scene(ax, scenario, spec, trajectory=trajectory, ranges=ranges, title=title, plan=plan)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
