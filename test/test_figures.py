"""Tests of mrnav_ros.core.figures and the gallery CLI: what is drawn (patches, colours, wedge
geometry against the lidar readings), files written, and headless-safe imports."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mrnav_ros.core import figures, gallery
from mrnav_ros.core.scenarios import load_scenario, named_scenarios
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return struct.unpack(">II", data[16:24])


def axes():
    """A fresh Axes on an object-API Figure (no pyplot)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(4, 4)).add_subplot(1, 1, 1)


def rgb(color: object) -> tuple[float, float, float]:
    """Colour as an RGB triple."""
    from matplotlib.colors import to_rgb

    return to_rgb(color)


def test_render_scene_writes_a_png(tmp_path: Path) -> None:
    s = load_scenario("block", SPEC)
    path = figures.render_scene(tmp_path / "deep" / "block.png", s, SPEC, title="Block",
                                dpi=50)
    assert path == tmp_path / "deep" / "block.png"
    assert path.stat().st_size > 2000
    assert png_size(path) == (250, 250)


def test_render_with_trajectory_and_lidar(tmp_path: Path) -> None:
    s = load_scenario("narrow_passageway", SPEC)
    t = np.linspace(0.0, 1.0, 20)[:, None, None]
    trajectory = s.starts[None] + t * np.array([2.0, 0.0])
    path = figures.render_scene(tmp_path / "t.png", s, SPEC, trajectory=trajectory,
                                show_lidar=True, dpi=40)
    assert png_size(path) == (200, 200)


def test_draw_scene_draws_the_papers_elements() -> None:
    from matplotlib.patches import Circle, Polygon, Wedge

    s = load_scenario("gear", SPEC)
    ranges = figures.scene_ranges(s, SPEC)
    ax = figures.draw_scene(axes(), s, SPEC, ranges=ranges, title="Gear")
    assert ax.get_title() == "Gear" and ax.get_aspect() == 1.0
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    assert len(polys) == len(s.obstacles)
    assert rgb(polys[0].get_facecolor()) == pytest.approx(rgb(figures.OBSTACLE_COLOR))
    np.testing.assert_allclose(polys[0].get_xy()[:-1], s.obstacles[0])
    circles = [p for p in ax.patches if type(p) is Circle]
    robots = [c for c in circles if c.radius == SPEC.radius]
    assert [rgb(c.get_facecolor()) for c in robots] == [rgb(c) for c in
                                                        ("#f06eaa", "#8b5a2b", "#3a6fd8")]
    np.testing.assert_allclose([c.center for c in robots], s.starts)
    goal = [c for c in circles if c.radius == SPEC.goal_eps
            and rgb(c.get_facecolor()) == rgb(figures.GOAL_COLOR)]
    assert len(goal) == 1 and goal[0].center == pytest.approx(tuple(s.goal))
    assert rgb(goal[0].get_facecolor()) == pytest.approx(rgb(figures.GOAL_COLOR))
    centroid = [c for c in circles if rgb(c.get_facecolor()) == rgb(figures.CENTROID_COLOR)]
    assert len(centroid) == 1 and centroid[0].center == pytest.approx(tuple(s.start_centroid))
    wedges = [p for p in ax.patches if isinstance(p, Wedge)]
    assert len(wedges) == s.n_robots * SPEC.n_beams


def test_lidar_wedges_are_the_beam_sectors_at_the_readings() -> None:
    from matplotlib.patches import Wedge

    s = load_scenario("block", SPEC)
    headings = np.array([0.3, -1.0, 2.0])
    ranges = np.linspace(0.6, 2.0, s.n_robots * SPEC.n_beams).reshape(s.n_robots, -1)
    ranges[1, 4] = np.inf  # not drawn
    ax = figures.draw_scene(axes(), s, SPEC, ranges=ranges, headings=headings)
    wedges = [p for p in ax.patches if isinstance(p, Wedge)]
    assert len(wedges) == ranges.size - 1
    half = SPEC.beam_half_width_deg
    expected = [(i, k) for i in range(3) for k in range(SPEC.n_beams) if (i, k) != (1, 4)]
    for w, (i, k) in zip(wedges, expected):
        assert w.r == pytest.approx(ranges[i, k])
        assert w.center == pytest.approx(tuple(s.starts[i]))
        centre = math.degrees(headings[i] + k * SPEC.beam_spacing)
        assert (w.theta1, w.theta2) == pytest.approx((centre - half, centre + half))
        assert rgb(w.get_facecolor()) == pytest.approx(rgb(figures.robot_color(i)))
        assert 0 < w.get_alpha() < 0.5


def test_scene_ranges_see_the_block_ahead_of_the_lead_robot() -> None:
    s = load_scenario("block", SPEC)
    ranges = figures.scene_ranges(s, SPEC, positions=np.array([[3.3, 5.0], [2.0, 6.0],
                                                               [2.0, 4.0]]))
    assert ranges.shape == (3, SPEC.n_beams)
    assert ranges[0, 0] == pytest.approx(0.9)  # the block's face at x = 4.2
    assert ranges[1, 0] == pytest.approx(SPEC.lidar_range)  # y = 6 passes above the block
    assert ranges.max() <= SPEC.lidar_range


def test_trajectory_is_dashed_per_robot_and_robots_drawn_at_its_end() -> None:
    from matplotlib.patches import Circle

    s = load_scenario("block", SPEC)
    steps = np.linspace(0.0, 1.0, 5)[:, None, None]
    trajectory = s.starts[None] + steps * np.array([0.0, 2.0])
    ax = figures.draw_scene(axes(), s, SPEC, trajectory=trajectory)
    dashed = [line for line in ax.lines if line.get_linestyle() == "--"]
    assert len(dashed) == s.n_robots
    for i, line in enumerate(dashed):
        np.testing.assert_allclose(line.get_xydata(), trajectory[:, i])
        assert rgb(line.get_color()) == rgb(figures.robot_color(i))
    robots = [c for c in ax.patches if type(c) is Circle and c.radius == SPEC.radius
              and c.fill]
    np.testing.assert_allclose([c.center for c in robots], trajectory[-1])


@pytest.mark.parametrize("bad", [np.zeros((4, 3, 2, 1)), np.zeros((5, 2, 2)), np.zeros((0, 3, 2)),
                                 np.full((2, 3, 2), np.nan)])
def test_bad_trajectory_is_rejected(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="trajectory"):
        figures.draw_scene(axes(), load_scenario("block", SPEC), SPEC, trajectory=bad)


def test_bad_ranges_are_rejected() -> None:
    with pytest.raises(ValueError, match="ranges must have shape"):
        figures.draw_scene(axes(), load_scenario("block", SPEC), SPEC, ranges=np.ones((3, 29)))


def test_more_robots_than_paper_colours() -> None:
    assert figures.robot_color(0) != figures.robot_color(3)
    assert figures.robot_color(len(figures.ROBOT_COLORS)) == figures.robot_color(0)


def test_gallery_renders_every_scenario_kind(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert gallery.main(["--out", str(tmp_path), "--seeds", "10000", "10001", "10002"]) == 0
    printed = capsys.readouterr().out.split()
    expected = [f"{n}.png" for n in named_scenarios()] + [f"random_{s}.png"
                                                          for s in (10000, 10001, 10002)]
    assert [Path(p).name for p in printed] == expected
    for name in expected:
        assert png_size(tmp_path / name)[0] > 100


def test_gallery_errors_are_one_line_and_nonzero(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert gallery.main(["--out", str(tmp_path), "--team", str(tmp_path / "absent.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mrnav-gallery: error: ") and "absent.yaml" in err
    assert not list(tmp_path.glob("*.png"))


def test_figures_import_and_render_without_pyplot(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from mrnav_ros.core import figures\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported at module import'\n"
        "from mrnav_ros.core.scenarios import load_scenario\n"
        "from mrnav_ros.core.spec import TeamSpec\n"
        "spec = TeamSpec()\n"
        f"figures.render_scene({str(tmp_path / 'x.png')!r}, load_scenario('block', spec), spec,"
        " dpi=30)\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot was imported'\n"
    )
    env = {"PATH": "/usr/bin:/bin", "MPLBACKEND": "", "HOME": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent.parent,
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "x.png").stat().st_size > 0
