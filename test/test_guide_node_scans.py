"""The guide node mapping from the team's scans (map_source: scans), driven in-process."""

from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np
import pytest
from ros_testing import TEAM, private_context, scan_msg, spin_until
from test_guide_node import GuideRig

from mrnav_ros.core.collision import point_polygon_distance
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.mapping import OCCUPIED_PERCENT
from mrnav_ros.core.scan import emulate_rplidar_scan
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec.load()
WALL = np.array([[6.0, 1.5], [6.4, 1.5], [6.4, 8.5], [6.0, 8.5]])
TEAMMATES = np.array([[3.0, 5.0], [3.0, 3.6], [4.2, 6.0]])
GOAL = (8.5, 5.0)


@pytest.fixture
def ctx() -> Iterator[Any]:
    with private_context() as context:
        yield context


class ScanRig(GuideRig):
    """The guide node with map_source scans, the harness publishing every member's scan."""

    def __init__(self, ctx: Any, positions: np.ndarray, goal: tuple[float, float],
                 **extra: Any) -> None:
        from nav_msgs.msg import OccupancyGrid, Path
        from sensor_msgs.msg import LaserScan

        from mrnav_ros.nodes.qos import LATCHED_QOS, SCAN_PUBLISHER_QOS

        super().__init__(ctx, map_source="scans", map_period=0.2, **extra)
        self.harness.positions = dict(zip(TEAM, map(tuple, positions), strict=True))
        self.harness.goal = goal
        node = self.harness.node
        self.scan_pubs = {n: node.create_publisher(LaserScan, f"/{n}/scan", SCAN_PUBLISHER_QOS)
                          for n in TEAM}
        self.grids: list[Any] = []
        self.paths: list[Any] = []
        node.create_subscription(OccupancyGrid, "/team/sensed_map", self.grids.append,
                                 LATCHED_QOS)
        node.create_subscription(Path, "/team/guide_path", self.paths.append, LATCHED_QOS)
        assert spin_until(self.executor, lambda: all(
            p.get_subscription_count() >= 1 for p in self.scan_pubs.values())), "scans unmatched"
        self.obstacles = ObstacleSet.from_polygons((WALL,), SPEC)

    def scan_all(self, msgs: dict[str, Any] | None = None) -> None:
        """Publish each member's emulated scan (or ``msgs``) and wait until the node took it."""
        before = self.node.scans_integrated + self.node.scans_skipped + self.node.scans_refused
        sent = 0
        msgs = _scans(self) if msgs is None else msgs
        for name in TEAM:
            if name not in msgs:
                continue
            msg = msgs[name]
            from builtin_interfaces.msg import Time

            t = self.harness.t  # the time of the poses just published
            msg.header.stamp = Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
            self.scan_pubs[name].publish(msg)
            sent += 1
        assert spin_until(self.executor, lambda: self.node.scans_integrated
                          + self.node.scans_skipped + self.node.scans_refused
                          >= before + sent), "scans lost"


def _cell(grid: Any, x: float, y: float) -> int:
    res = grid.info.resolution
    return int(grid.data[int(y / res) * grid.info.width + int(x / res)])


def test_the_grid_marks_the_wall_and_the_free_space_in_front_not_the_teammates(
        ctx: Any) -> None:
    rig = ScanRig(ctx, TEAMMATES, GOAL)
    try:
        for _ in range(3):
            rig.step()
            rig.scan_all()
            rig.node.tick()
        rig.grids.clear()
        rig.paths.clear()
        rig.node.publish_belief()
        assert spin_until(rig.executor, lambda: len(rig.grids) > 0 and len(rig.paths) > 0)
        grid = rig.grids[-1]
        assert grid.header.frame_id == "world" and grid.info.resolution == pytest.approx(0.05)
        assert (grid.info.width, grid.info.height) == (200, 200)
        for y in np.arange(2.0, 8.01, 0.25):
            # the wall's face (a return on x = 6.0 rounds into either cell beside it)
            assert max(_cell(grid, 5.98, y), _cell(grid, 6.02, y)) >= OCCUPIED_PERCENT, y
            for x in (3.8, 4.8, 5.85):                               # the space in front
                assert 0 <= _cell(grid, x, y) < OCCUPIED_PERCENT, (x, y)
            assert _cell(grid, 7.5, y) == -1                        # its shadow: unknown
        for p in TEAMMATES:  # each robot's disc, seen by the other two, is free
            for a in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
                for r in (0.0, 0.2, SPEC.radius - 0.05):
                    q = p + r * np.array([math.cos(a), math.sin(a)])
                    assert 0 <= _cell(grid, *q) < OCCUPIED_PERCENT, q
        # The route goes round the wall (its shadow counts as free), in the world frame.
        path = rig.paths[-1]
        assert path.header.frame_id == "world" and len(path.poses) > 10
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])
        assert (xy[:, 0] > 6.4).any()
        # It keeps R + margin (less a map cell) from the face the robots saw; beyond the wall's
        # ends it runs through space nobody has seen (optimistic: unknown counts as free).
        face = np.array([[6.0, 1.5], [6.0, 8.5], [5.99, 8.5], [5.99, 1.5]])
        assert point_polygon_distance(xy, face).min() >= SPEC.radius + 0.1 - 0.05 * math.sqrt(2)
        assert np.allclose(xy[-1], GOAL)
        assert rig.node.published >= 3 and rig.node.state == "guiding"
        assert rig.node.scans_integrated == 9 and rig.node.mapped.replans >= 1
        g = rig.node.last_guide
        assert g is not None and not np.allclose(g, GOAL)
    finally:
        rig.close()


def test_bad_scans_are_refused_or_skipped_and_the_node_keeps_guiding(ctx: Any) -> None:
    rig = ScanRig(ctx, TEAMMATES, GOAL)
    try:
        rig.step()
        short = scan_msg(np.full(700, 3.0), angle_min=-math.pi,
                         angle_increment=2 * math.pi / 719)
        short.angle_max = math.pi  # the header says 720 beams
        rig.scan_all({"robot1": short})
        assert rig.node.scans_refused == 1 and "700 ranges" in rig.node.scan_problem
        # robot2's pose goes stale: its scans are skipped, the others' still map.
        rig.harness.kill("pose robot2")
        for _ in range(8):
            rig.step()
        rig.scan_all()
        assert rig.node.scans_skipped == 1 and "pose robot2" in rig.node.scan_problem
        assert rig.node.scans_integrated == 2
        rig.node.tick()
        assert rig.node.state.startswith("no guide point: pose robot2")
        published = rig.node.published
        rig.harness.revive("pose robot2")
        rig.step()
        rig.node.tick()
        assert rig.node.state == "guiding" and rig.node.published > published
    finally:
        rig.close()


def test_a_scan_is_placed_at_the_poses_of_its_own_stamp(ctx: Any) -> None:
    rig = ScanRig(ctx, TEAMMATES, GOAL)
    try:
        for _ in range(3):
            rig.step()
        rig.scan_all()  # stamped now: poses of this time exist
        assert rig.node.scans_integrated == 3
        rig.harness.t += 0.3  # a scan stamped 0.3 s after the last poses (fresh as they are)
        rig.scan_all()
        assert rig.node.scans_skipped == 3 and "within 0.05 s" in rig.node.scan_problem
    finally:
        rig.close()


def test_tick_sync_publishes_once_per_instant_when_its_scans_are_mapped(ctx: Any) -> None:
    """tick_sync (the loop evaluator's lockstep runs): no timer; the guide point of an instant
    that is a multiple of 1 / rate comes once every member's pose and scan of that stamp are
    in, from the poses of that stamp, and carries the stamp (policy nodes wait for it)."""
    rig = ScanRig(ctx, TEAMMATES, GOAL, tick_sync=True, rate=2.0)
    try:
        for _ in range(3):
            rig.step()  # poses at 0.1 .. 0.3 s: no multiple of 0.5 s, and no scans
        assert rig.node.published == 0
        rig.step(0.2)  # poses at 0.5 s: an instant, but its scans are not here yet
        assert rig.node.published == 0
        rig.scan_all({n: m for n, m in _scans(rig).items() if n != TEAM[2]})
        assert rig.node.published == 0, "one member's scan of the instant is missing"
        rig.scan_all({TEAM[2]: _scans(rig)[TEAM[2]]})
        assert spin_until(rig.executor, lambda: len(rig.received) == 1)
        msg = rig.received[-1]
        assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 500_000_000
        centroid = np.mean([rig.harness.positions[n] for n in TEAM], axis=0)
        np.testing.assert_allclose(rig.node.last_guide,
                                   rig.node.mapped.guide_point(centroid), atol=1e-12)
        rig.scan_all()  # the same instant again: nothing more
        for _ in range(5):
            rig.step(0.1)  # 0.6 .. 1.0 s: poses, the 1.0 s instant waits for its scans
        assert rig.node.published == 1
        rig.scan_all()
        assert spin_until(rig.executor, lambda: rig.node.published == 2)
    finally:
        rig.close()


def _scans(rig: ScanRig) -> dict[str, Any]:
    """Each member's emulated scan at the harness's positions (unstamped)."""
    pos = np.array([rig.harness.positions[n] for n in TEAM])
    out = {}
    for i, name in enumerate(TEAM):
        circles = np.column_stack([np.delete(pos, i, axis=0), np.full(2, SPEC.radius)])
        f = emulate_rplidar_scan(pos[i], 0.0, rig.obstacles, circles=circles, n=720)
        msg = scan_msg(f["ranges"], angle_min=f["angle_min"], angle_increment=f["angle_increment"])
        msg.angle_max, msg.range_min, msg.range_max = \
            f["angle_max"], f["range_min"], f["range_max"]
        out[name] = msg
    return out


def test_goal_in_an_occupied_cell_guides_straight_to_the_goal(ctx: Any) -> None:
    rig = ScanRig(ctx, TEAMMATES, (6.2, 5.0))  # inside the wall
    try:
        for _ in range(2):
            rig.step()
            rig.scan_all()
            rig.node.tick()
        assert rig.node.state.startswith("the goal lies in an occupied cell")
        assert np.allclose(rig.node.last_guide, (6.2, 5.0))
    finally:
        rig.close()


def test_a_prior_map_on_the_topic_is_updated_by_the_scans(ctx: Any) -> None:
    from nav_msgs.msg import OccupancyGrid
    from test_guide_node import _grid_msg

    from mrnav_ros.core.occupancy import map_from_scenario
    from mrnav_ros.core.scenarios import Scenario
    from mrnav_ros.nodes.qos import LATCHED_QOS

    rig = ScanRig(ctx, TEAMMATES, GOAL, map_topic="/map")
    try:
        rig.step()
        rig.scan_all()
        assert rig.node.scans_skipped == 3 and "no prior map" in rig.node.scan_problem
        empty = Scenario("empty", (), np.zeros((3, 2)), np.array(GOAL))
        pub = rig.harness.node.create_publisher(OccupancyGrid, "/map", LATCHED_QOS)
        pub.publish(_grid_msg(map_from_scenario(empty, SPEC, 0.1)))
        assert spin_until(rig.executor, lambda: rig.node.mapper is not None)
        assert rig.node.mapper.observed.all()  # the prior: everything known free
        for _ in range(4):  # from the prior's certain free, 4 scans' hits mark the wall
            rig.step()
            rig.scan_all()
        rig.node.tick()
        assert rig.node.mapper.occupied_cells()[int(5.0 / 0.05), 119:121].any()
        assert rig.node.field is not None and not rig.node.field.free[62, 50]
    finally:
        rig.close()


def test_the_rviz_layout_shows_what_the_guide_node_publishes() -> None:
    from pathlib import Path

    import yaml

    layout = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "mrnav.rviz")
                            .read_text())
    manager = layout["Visualization Manager"]
    assert manager["Global Options"]["Fixed Frame"] == "world"
    topics = {d["Topic"]["Value"]: d for d in manager["Displays"] if "Topic" in d}
    defaults = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" /
                               "guide_node.yaml").read_text())["mrnav_guide"]["ros__parameters"]
    for key in ("sensed_map_topic", "path_topic", "guide_topic", "markers_topic"):
        assert defaults[key] in topics, key
        # latched publishers: RViz must ask for transient-local to get the last message
        assert topics[defaults[key]]["Topic"]["Durability Policy"] == "Transient Local"
    for name in TEAM:
        assert f"/vrpn_mocap/{name}/pose" in topics and f"/{name}/scan" in topics
    assert topics["/team/sensed_map"]["Class"] == "rviz_default_plugins/Map"
