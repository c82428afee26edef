"""The guide-point node: a planner that knows the map turns the team goal into guide points.

The paper's policy cannot see a dead end coming; its authors rely on "guide points from higher
level path planning" (Sec. V). This node is that planner for a team whose map is known (the
obstacles of a scenario file). Run it beside the policy nodes and point those at its output::

    python -m mrnav_ros.nodes.guide_node --ros-args --params-file config/guide_node.yaml \
        -p map:=groove
    # every policy node: -p goal_topic:=/team/guide

It subscribes to the team goal (``goal_topic``, ``geometry_msgs/PointStamped``, latched QoS, as
the policy nodes do) and to every team member's mocap pose. Every ``1 / rate`` seconds, while
every pose and the goal are fresh, it publishes on ``guide_topic`` the point
:meth:`mrnav_ros.core.guide.GuideField.guide_point` gives for the team centroid: ``lookahead``
metres down the grid path to the goal, or the goal itself within that distance (the one
definition the evaluator's ``--guide-points`` uses too). When a pose or the goal goes stale
or is unusable it publishes nothing, so each policy node's goal watchdog stops its robot. The
field is rebuilt when the goal moves (about 50 ms). The map's own goal and starts are unused.

The map is a scenario file (``map``) or, with ``map_topic`` set (e.g. ``/map``), a
nav_msgs/OccupancyGrid from map_server or slam_toolbox (transient-local): cells at or above
``map_occupied_threshold`` (percent) are obstacles, unknown cells count as ``map_unknown``
(``occupied``, the default, or ``free``), and the map is inflated by R + ``margin``
(:mod:`mrnav_ros.core.occupancy`). It must be in ``world_frame``. Until a map arrives no guide
point is published. A goal in another frame than ``world_frame`` is refused.

With ``map_source: scans`` the node maps the site itself from the team's own scans: it
subscribes to every member's ``sensor_msgs/LaserScan`` (``scan_topic_format``) and folds each
scan, at the member's mocap pose and the lidar mount (``lidar_mount_yaw``), into a log-odds
grid (:class:`mrnav_ros.core.mapping.ScanMapper`; teammates are cleared, not mapped). It plans
on that grid inflated by R + ``sensed_margin`` (0.2 m, falling back to 0 through narrower
gaps; never-seen cells count as ``sensed_unknown``, free by default) and re-plans when the
map changes the route (:class:`core.mapping.MappedGuide`, the one rule ``mrnav-eval
--guide-points sensed`` uses). With ``map_topic`` set too, the map from
that topic is the prior that the scans update (scans wait for it). A scan from a robot with no
fresh pose, or none within ``scan_pose_tolerance`` of the scan's header stamp (each scan is
placed at the poses of its own time, from the members' recent mocap poses), is skipped; one
whose beam count disagrees with its header is refused
(:func:`mrnav_ros.nodes.watchdog.scan_problem`, the policy node's check).

Whatever the source, the node publishes its belief for RViz (``config/mrnav.rviz``): the route
as ``nav_msgs/Path`` on ``path_topic`` and, with scans, the map as ``nav_msgs/OccupancyGrid``
on ``sensed_map_topic`` (transient-local), both in ``world_frame`` every ``map_period``
seconds, with markers of the robots, their last scans' returns and the guide point on
``markers_topic`` (world frame: RViz needs no tf); and its state as
``diagnostic_msgs/DiagnosticArray`` on ``status_topic`` every tick: why no guide point is
published, a goal in an occupied cell or no route (the guide point is then the goal itself),
scans skipped or refused and why.
"""

from __future__ import annotations

import array
import bisect
import collections
import dataclasses
import math
import sys
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import Marker, MarkerArray

from mrnav_ros.console import console_main
from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.mapping import (
    SENSED_MARGIN,
    MappedGuide,
    MapperConfig,
    ScanMapper,
    beam_directions,
)
from mrnav_ros.core.occupancy import UNKNOWN_CHOICES, OccupancyMap, free_from_map
from mrnav_ros.core.scenarios import Scenario, ScenarioError, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.parameters import (
    TEAM_PARAMETERS,
    declare_parameters,
    member_topics,
    pose_topics,
    team_names,
)
from mrnav_ros.nodes.qos import (
    GOAL_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    STATUS_QOS,
    subscribe_goal,
)
from mrnav_ros.nodes.watchdog import (
    InputWatchdog,
    Throttle,
    goal_point,
    planar_pose,
    scan_problem,
    stamp_seconds,
)
from mrnav_ros.resources import ResourceNotFound
from mrnav_ros.sim.lockstep import is_tick

__all__ = ["GuideNode", "main"]

NODE_NAME = "mrnav_guide"
MAP_SOURCES = ("map", "scans")
"""Where the map comes from: ``map`` (the scenario file ``map``, or ``map_topic``) or
``scans`` (the team's own scans, on ``map_topic``'s map when that is set)."""


class GuideNode(Node):
    """The guide-point node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, load the map, subscribe to goal and poses, start the timer."""
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        defaults: dict[str, Any] = {
            "map": "narrow_passageway",
            "map_topic": "",
            "map_unknown": "occupied",
            "map_occupied_threshold": 65,
            **TEAM_PARAMETERS,
            "guide_topic": "/team/guide",
            "world_frame": "world",
            "rate": 5.0,
            "input_timeout": 0.5,
            "goal_timeout": 0.0,
            "lookahead": GuideConfig.lookahead,
            "margin": GuideConfig.margin,
            "sensed_margin": SENSED_MARGIN,
            "resolution": GuideConfig.resolution,
            "line_of_sight": GuideConfig.line_of_sight,
            "warn_period": 2.0,
            "map_source": "map",
            "scan_topic_format": "/{name}/scan",
            "lidar_mount_yaw": 0.0,
            "sensed_unknown": MapperConfig.unknown,
            "map_resolution": MapperConfig.resolution,
            "no_return_range": MapperConfig.no_return_range,
            "mate_tolerance": MapperConfig.mate_tolerance,
            "replan_period": 2.0,
            "sensed_map_topic": "/team/sensed_map",
            "path_topic": "/team/guide_path",
            "map_period": 1.0,
            "status_topic": "/team/guide_status",
            "markers_topic": "/team/guide_markers",
            "scan_pose_tolerance": 0.05,
            "tick_sync": False,
        }
        try:
            p = declare_parameters(self, defaults)
            self.spec = TeamSpec.load(p["team_config"] or None)
            self.map_topic = str(p["map_topic"])
            self.map = None if self.map_topic else load_scenario(p["map"], self.spec)
            if p["map_unknown"] not in UNKNOWN_CHOICES:
                raise StartupError(f"map_unknown must be one of {UNKNOWN_CHOICES}, got "
                                   f"{p['map_unknown']!r}")
            self.map_unknown = p["map_unknown"]
            self.map_threshold = int(p["map_occupied_threshold"])
            if not 0 < self.map_threshold <= 100:
                raise StartupError(f"map_occupied_threshold must be in 1..100, got "
                                   f"{self.map_threshold!r}")
            margin = p["sensed_margin"] if p["map_source"] == "scans" else p["margin"]
            self.config = GuideConfig(lookahead=p["lookahead"], margin=margin,
                                      resolution=p["resolution"],
                                      line_of_sight=p["line_of_sight"])
            rate, timeout = float(p["rate"]), float(p["input_timeout"])
            if not (math.isfinite(rate) and rate > 0 and math.isfinite(timeout)
                    and timeout > 0 and math.isfinite(p["goal_timeout"])):
                raise StartupError(f"rate and input_timeout must be positive and goal_timeout "
                                   f"finite, got {rate!r}, {timeout!r}, {p['goal_timeout']!r}")
            self.team = team_names(p["team"], self.spec)
            topics = pose_topics(p["pose_topic_format"], self.team)
            if p["map_source"] not in MAP_SOURCES:
                raise StartupError(f"map_source must be one of {MAP_SOURCES}, got "
                                   f"{p['map_source']!r}")
            self.sensing = p["map_source"] == "scans"
            scan_topics = member_topics(p["scan_topic_format"], self.team, "scan_topic_format",
                                        "/{name}/scan") if self.sensing else {}
            self.mapper_config = MapperConfig(
                resolution=p["map_resolution"], no_return_range=p["no_return_range"],
                mate_tolerance=p["mate_tolerance"], unknown=p["sensed_unknown"])
            self.mount_yaw = float(p["lidar_mount_yaw"])
            self.pose_tolerance = float(p["scan_pose_tolerance"])
            if not (math.isfinite(self.pose_tolerance) and self.pose_tolerance > 0):
                raise StartupError(f"scan_pose_tolerance must be positive, got "
                                   f"{p['scan_pose_tolerance']!r}")
            self.map_period = float(p["map_period"])
            if not (math.isfinite(self.mount_yaw) and math.isfinite(self.map_period)
                    and self.map_period > 0):
                raise StartupError(f"lidar_mount_yaw must be finite and map_period positive, "
                                   f"got {self.mount_yaw!r}, {self.map_period!r}")
            if self.sensing and not self.map_topic:
                self.map = None  # no scenario file: the scans are the map
            self.mapper = ScanMapper(self.spec, self.mapper_config) \
                if self.sensing and not self.map_topic else None
            """The scan mapper (None: not mapping, or waiting for the prior on map_topic)."""
            self.mapped = MappedGuide(self.mapper, self.config, float(p["replan_period"])) \
                if self.mapper is not None else None
        except (ConfigError, ResourceNotFound, ScenarioError, StartupError) as exc:
            self.destroy_node()
            raise StartupError(str(exc)) from None
        self.frame = p["world_frame"]
        self.tick_sync = bool(p["tick_sync"])
        """Tick on the inputs of each instant that is a multiple of ``1 / rate`` instead of on a
        timer (a lockstep simulator's control ticks; see :meth:`_sync`)."""
        self.sync_period = 1.0 / rate
        self._scan_seen = dict.fromkeys(self.team, -math.inf)
        """Each member's newest scan stamp handled (mapped, skipped or refused)."""
        self._synced = -math.inf
        """The last instant a ``tick_sync`` tick ran for."""
        timeouts = {"pose " + name: timeout for name in self.team}
        timeouts["goal"] = float(p["goal_timeout"])
        self.watchdog = InputWatchdog(timeouts)
        self._timeout = timeout
        self._positions: dict[str, np.ndarray] = {}
        self._yaws: dict[str, float] = {}
        self._history: dict[str, collections.deque] = {
            name: collections.deque(maxlen=256) for name in self.team}
        """Each member's recent poses ``(stamp, x, y, yaw)`` by header stamp, to place a scan
        at the pose of its own time."""
        self.scans_integrated = 0
        self.scans_skipped = 0
        """Scans from a member whose pose was missing, stale or invalid at the scan."""
        self.scans_refused = 0
        """Scans refused by the policy node's check (beam count against the header, ...)."""
        self.scan_problem = ""
        """Why the last skipped or refused scan was not used."""
        self.state = "starting"
        """What the last tick did (the status message)."""
        self._goal: np.ndarray | None = None
        self.field: GuideField | None = None
        self.map_free: np.ndarray | None = None
        """Free cells from the map topic (None: none received yet, or a scenario map)."""
        self.last_guide: np.ndarray | None = None
        self.published = 0
        self._warn = Throttle(float(p["warn_period"]))
        self.guide_pub = self.create_publisher(PointStamped, p["guide_topic"], GOAL_QOS)
        self.path_pub = self.create_publisher(Path, p["path_topic"], LATCHED_QOS)
        self.status_pub = self.create_publisher(DiagnosticArray, p["status_topic"], STATUS_QOS)
        self.map_pub = self.create_publisher(OccupancyGrid, p["sensed_map_topic"], LATCHED_QOS) \
            if self.sensing else None
        self.markers_pub = self.create_publisher(MarkerArray, p["markers_topic"], LATCHED_QOS)
        self._returns: dict[str, np.ndarray] = {}
        """Each member's last mapped scan's returns in the world frame (for RViz)."""
        for name, topic in scan_topics.items():
            self.create_subscription(LaserScan, topic,
                                     lambda msg, name=name: self._on_scan(name, msg), SENSOR_QOS)
        subscribe_goal(self, PointStamped, p["goal_topic"], self._on_goal)
        for name, topic in topics.items():
            self.create_subscription(PoseStamped, topic,
                                     lambda msg, name=name: self._on_pose(name, msg), SENSOR_QOS)
        if self.map_topic:
            self.create_subscription(OccupancyGrid, self.map_topic, self._on_map, LATCHED_QOS)
        if not self.tick_sync:
            self.create_timer(1.0 / rate, self.tick)
        self.create_timer(self.map_period, self.publish_belief)
        source = (f"occupancy map on {self.map_topic} (unknown cells {self.map_unknown})"
                  if self.map_topic else
                  "" if self.map is None else
                  f"map {self.map.name} ({len(self.map.obstacles)} obstacles)")
        if self.sensing:
            source = (f"the team's scans on {', '.join(scan_topics.values())}, mapped "
                      f"{'on the ' + source if source else 'from nothing'} (unknown cells "
                      f"{self.mapper_config.unknown})")
        self.get_logger().info(
            f"guide points on {p['guide_topic']} from {p['goal_topic']}: {source}, lookahead "
            f"{self.config.lookahead:g} m, margin {self.config.margin:g} m, {rate:g} Hz")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, name: str, msg: PoseStamped) -> None:
        pos, q = msg.pose.position, msg.pose.orientation
        pose = planar_pose(pos.x, pos.y, q.x, q.y, q.z, q.w)
        if isinstance(pose, str):
            self.watchdog.mark("pose " + name, self._now(), False, pose)
            return
        self.watchdog.mark("pose " + name, self._now())
        self._positions[name] = np.array(pose[:2])
        self._yaws[name] = float(pose[2])
        history = self._history[name]
        stamp = stamp_seconds(msg)
        if history and stamp < history[-1][0]:
            history.clear()  # the clock went back (a restarted simulation)
        history.append((stamp, float(pose[0]), float(pose[1]), float(pose[2])))
        self._sync(stamp)

    def _pose_at(self, name: str, stamp: float) -> tuple[float, float, float] | None:
        """Member ``name``'s pose nearest to ``stamp`` within ``scan_pose_tolerance``."""
        history = self._history[name]
        if not history:
            return None
        k = bisect.bisect_left([h[0] for h in history], stamp)
        best = min((history[j] for j in (k - 1, k) if 0 <= j < len(history)),
                   key=lambda h: abs(h[0] - stamp))
        return best[1:] if abs(best[0] - stamp) <= self.pose_tolerance else None

    def _fresh_pose(self, name: str, now: float) -> str:
        """Why member ``name``'s pose cannot place a scan now ("" if it can)."""
        for problem in self.watchdog.problems(now):
            if problem.name == "pose " + name:
                return problem.describe()
        return ""

    def _on_scan(self, name: str, msg: LaserScan) -> None:
        """Fold member ``name``'s scan into the map at its pose of the scan's stamp."""
        self._map_scan(name, msg)
        stamp = stamp_seconds(msg)
        self._scan_seen[name] = max(self._scan_seen[name], stamp)
        self._sync(stamp)

    def _sync(self, stamp: float) -> None:
        """``tick_sync``: tick for instant ``stamp`` once every input of that instant is here.

        An instant is a multiple of ``1 / rate`` (the lockstep simulator's control ticks when
        ``rate`` is the control rate). Its inputs are every member's pose of that stamp and,
        mapping from scans, every member's scan of that stamp, mapped: so the guide point of
        each tick rests on the same data however DDS orders the topics, and it is stamped with
        the instant, which a policy node with ``tick_sync`` waits for.
        """
        if not self.tick_sync or stamp <= self._synced or \
                not is_tick(stamp, self.sync_period):
            return
        for name in self.team:
            history = self._history[name]
            if not history or history[-1][0] < stamp - 1e-6:
                return
            if self.sensing and self._scan_seen[name] < stamp - 1e-6:
                return
        self._synced = stamp
        self.tick(at=stamp)

    def _map_scan(self, name: str, msg: LaserScan) -> None:
        """Fold member ``name``'s scan into the map (or count why it was skipped or refused)."""
        now = self._now()
        ranges = np.asarray(msg.ranges, dtype=np.float64)
        problem = scan_problem(ranges, msg.angle_min, msg.angle_increment, True,
                               msg.angle_max, msg.range_min, msg.range_max)
        if problem:
            self.scans_refused += 1
            self.scan_problem = f"scan of {name} refused: {problem}"
            if self._warn.ready(now):
                self.get_logger().warning(self.scan_problem)
            return
        why = self._fresh_pose(name, now)
        stamp = stamp_seconds(msg)
        own = self._pose_at(name, stamp) if not why else None
        if not why and own is None:
            why = (f"no pose of {name} within {self.pose_tolerance:g} s of the scan's stamp "
                   f"{stamp:.3f}")
        if why or self.mapper is None:
            self.scans_skipped += 1
            self.scan_problem = (f"scan of {name} skipped: {why}" if why else
                                 f"scan of {name} skipped: no prior map on {self.map_topic} "
                                 f"yet")
            return
        mates = [self._pose_at(n, stamp) for n in self.team if not self._fresh_pose(n, now)]
        mates = np.array([m[:2] for m in mates if m is not None])
        origin = np.array(own[:2])
        dirs = beam_directions(own[2], ranges.size, msg.angle_min, msg.angle_increment,
                               self.mount_yaw)
        self.mapper.integrate(origin, dirs, ranges, float(msg.range_min),
                              float(msg.range_max), mates)
        self.scans_integrated += 1
        hit = (ranges >= msg.range_min) & (ranges <= msg.range_max)
        self._returns[name] = origin + ranges[hit, None] * dirs[hit]

    def _on_map(self, msg: OccupancyGrid) -> None:
        """Take a map_server / slam_toolbox map (inflated by R + margin) as the free cells."""
        info = msg.info
        frame = str(msg.header.frame_id)
        if self.frame and frame.lstrip("/") != self.frame.lstrip("/"):
            self.get_logger().error(f"map on {self.map_topic} is in frame {frame!r}, the poses "
                                    f"in {self.frame!r}: map ignored (no frame transforms)")
            return
        q = info.origin.orientation
        yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        try:
            occ = OccupancyMap.from_message_fields(
                int(info.width), int(info.height), float(info.resolution),
                float(info.origin.position.x), float(info.origin.position.y), yaw,
                np.asarray(msg.data, dtype=np.int16), frame)
            self.map_free = free_from_map(occ, self.spec, self.config.resolution,
                                          self.config.margin, self.map_threshold,
                                          self.map_unknown)
        except ConfigError as exc:
            self.get_logger().error(f"map on {self.map_topic} refused: {exc}")
            return
        if self.sensing:  # the prior the scans update; mapping starts (again) on it
            self.mapper = ScanMapper(self.spec, self.mapper_config, prior=occ)
            self.mapped = MappedGuide(self.mapper, self.config,
                                      self.mapped.replan_period if self.mapped else 2.0)
            if self._goal is not None:
                self.mapped.set_goal(self._goal)
        self.get_logger().info(f"map {info.width} x {info.height} at {info.resolution:g} m: "
                               f"{int(self.map_free.sum())} free guide cells")
        if self._goal is not None:
            self._build(self._goal)

    def _build(self, goal: np.ndarray) -> None:
        """(Re)build the guide field towards ``goal`` on the current map."""
        if self.sensing:
            if self.mapped is not None:
                self.mapped.set_goal(goal)  # planned at the next tick, from the centroid
            return
        if self.map is not None:
            self.field = GuideField(dataclasses.replace(self.map, goal=goal), self.spec,
                                    self.config)
        elif self.map_free is not None:
            here = Scenario("map", (), np.repeat(goal[None], self.spec.n_robots, axis=0), goal)
            self.field = GuideField(here, self.spec, self.config, free=self.map_free)
        else:
            return
        self.get_logger().info(f"goal ({goal[0]:.2f}, {goal[1]:.2f}): guide field built")

    def _on_goal(self, msg: PointStamped) -> None:
        goal = goal_point(msg, self.frame)
        if isinstance(goal, str):
            self.watchdog.mark("goal", self._now(), False, goal)
            return
        if self._goal is None or not np.allclose(goal, self._goal, atol=1e-9):
            self._goal = goal
            self._build(goal)
        self.watchdog.mark("goal", self._now())

    def tick(self, at: float | None = None) -> None:
        """Publish the guide point for the current centroid, if every input is usable.

        ``at``: the instant of a ``tick_sync`` tick: the centroid of the poses stamped then,
        and the guide point stamped with it (None: the newest poses, stamped now).
        """
        now = self._now()
        problems = self.watchdog.problems(now)
        if self.sensing and self.mapped is not None and not problems:
            centroid = self._team_positions(at).mean(axis=0)
            if self.mapped.refresh(centroid, now if at is None else at):
                self.publish_path()
                route = self.mapped.route
                length = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum()) \
                    if len(route) > 1 else math.nan
                self.get_logger().info(
                    f"re-planned ({self.mapped.reason}; {self.mapped.replans} so far): route "
                    f"{length:.1f} m from ({centroid[0]:.2f}, {centroid[1]:.2f}), margin "
                    f"{self.mapped.margin:g} m, {100 * self.mapper.sensed_fraction():.0f} % "
                    f"sensed; guide point {np.round(self.mapped.guide_point(centroid), 2)}")
            self.field = self.mapped.field
        if problems or self.field is None:
            why = "; ".join(pr.describe() for pr in problems) if problems \
                else f"no map received on {self.map_topic}"
            self.state = "no guide point: " + why
            if self._warn.ready(now) and (problems or self.map_topic):
                self.get_logger().warning(self.state)
            self.publish_status()
            return
        centroid = self._team_positions(at).mean(axis=0)
        if not self.field.reaches(centroid):
            blocked = not self.field.goal_clear
            self.state = ("the goal lies in an occupied cell" if blocked else
                          "no route from the team's cell to the goal on the map") + \
                ": guiding straight to the goal"
            if self._warn.ready(now):
                self.get_logger().warning(self.state)
        else:
            self.state = "guiding"
        guide = self.field.guide_point(centroid)
        msg = PointStamped()
        msg.header.stamp = self.get_clock().now().to_msg() if at is None else \
            Time(seconds=at).to_msg()
        msg.header.frame_id = self.frame
        msg.point.x, msg.point.y = float(guide[0]), float(guide[1])
        self.guide_pub.publish(msg)
        self.last_guide = guide
        self.published += 1
        self.publish_status()

    def _team_positions(self, at: float | None = None) -> np.ndarray:
        """The members' positions ``(N, 2)``: stamped ``at`` where all are known, else newest."""
        if at is not None:
            placed = [self._pose_at(name, at) for name in self.team]
            if all(pose is not None for pose in placed):
                return np.array([pose[:2] for pose in placed])
        return np.stack([self._positions[name] for name in self.team])

    def route(self) -> np.ndarray:
        """The current route ``(K, 2)`` from the team's centroid to the goal (empty: none)."""
        if self.field is None or any(n not in self._positions for n in self.team):
            return np.zeros((0, 2))
        centroid = np.stack([self._positions[n] for n in self.team]).mean(axis=0)
        if not self.field.reaches(centroid):
            return np.zeros((0, 2))
        return self.field.path_from(centroid, length=math.inf)

    def publish_path(self) -> None:
        """Publish the route as a nav_msgs/Path in ``world_frame``."""
        msg = Path()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame
        for x, y in self.route():
            pose = PoseStamped()
            pose.header = msg.header
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.path_pub.publish(msg)

    def occupancy_grid(self) -> OccupancyGrid | None:
        """The sensed map as a nav_msgs/OccupancyGrid in ``world_frame`` (None: no map)."""
        if self.mapper is None:
            return None
        occ = self.mapper.occupancy_map(self.frame)
        msg = OccupancyGrid()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame
        msg.info.map_load_time = msg.header.stamp
        msg.info.resolution = float(occ.resolution)
        msg.info.height, msg.info.width = (int(v) for v in occ.data.shape)
        msg.info.origin.position.x, msg.info.origin.position.y = occ.origin[:2]
        msg.info.origin.orientation.w = 1.0
        msg.data = array.array("b", occ.data.astype(np.int8).tobytes())
        return msg

    def publish_belief(self) -> None:
        """Every ``map_period``: the sensed map (with scans) and the route, for RViz."""
        grid = self.occupancy_grid()
        if grid is not None and self.map_pub is not None:
            self.map_pub.publish(grid)
        self.publish_path()
        self.markers_pub.publish(self.markers())

    def markers(self) -> MarkerArray:
        """What the node believes of the team, in ``world_frame`` (RViz needs no tf for it).

        The robots as discs of radius R at their mocap poses, the returns of each one's last
        mapped scan, and the guide point.
        """
        out = MarkerArray()
        stamp = self.get_clock().now().to_msg()

        def marker(ns: str, k: int, kind: int, rgba: tuple[float, ...]) -> Marker:
            m = Marker()
            m.header.stamp, m.header.frame_id = stamp, self.frame
            m.ns, m.id, m.type, m.action = ns, k, kind, Marker.ADD
            m.pose.orientation.w = 1.0
            m.color.r, m.color.g, m.color.b, m.color.a = rgba
            return m

        for k, name in enumerate(self.team):
            if name in self._positions:
                m = marker("robots", k, Marker.CYLINDER, (0.2, 0.4, 0.9, 0.6))
                m.pose.position.x, m.pose.position.y = (float(v) for v in self._positions[name])
                m.scale.x = m.scale.y = 2.0 * self.spec.radius
                m.scale.z = 0.1
                out.markers.append(m)
            if name in self._returns:
                m = marker("scans", k, Marker.POINTS, (0.9, 0.2, 0.2, 1.0))
                m.scale.x = m.scale.y = 0.04
                for x, y in self._returns[name]:
                    p = type(m.pose.position)()
                    p.x, p.y = float(x), float(y)
                    m.points.append(p)
                out.markers.append(m)
        if self.last_guide is not None:
            m = marker("guide", 0, Marker.SPHERE, (0.1, 0.8, 0.2, 1.0))
            m.pose.position.x, m.pose.position.y = (float(v) for v in self.last_guide)
            m.scale.x = m.scale.y = m.scale.z = 0.25
            out.markers.append(m)
        return out

    def publish_status(self) -> None:
        """Publish the node's state and its mapping counters as a DiagnosticArray."""
        status = DiagnosticStatus()
        status.level = DiagnosticStatus.OK if self.state == "guiding" else DiagnosticStatus.WARN
        status.name = f"{self.get_fully_qualified_name()}: guide"
        status.message = self.state
        values = {"published": str(self.published)}
        if self.sensing:
            values.update({
                "scans_integrated": str(self.scans_integrated),
                "scans_skipped": str(self.scans_skipped),
                "scans_refused": str(self.scans_refused),
                "last_scan_problem": self.scan_problem or "none",
                "replans": str(0 if self.mapped is None else self.mapped.replans),
                "sensed_fraction": "0" if self.mapper is None
                else f"{self.mapper.sensed_fraction():.3f}",
            })
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self.status_pub.publish(msg)

@console_main("mrnav-guide-node")
def main(args: list[str] | None = None) -> int:
    """Console entry point (``mrnav-guide-node``)."""
    return run_node(NODE_NAME, GuideNode, args)


if __name__ == "__main__":
    sys.exit(main())
