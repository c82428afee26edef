"""The team monitor: the paper's metrics live from ground truth, the episode's result at the end.

Run next to the simulator node (it follows ``/clock`` with ``use_sim_time``)::

    python -m mrnav_ros.nodes.team_monitor --ros-args --params-file config/monitor.yaml \
        -p scenario:=narrow_passageway -p use_sim_time:=true

It subscribes to ``/sim/ground_truth`` (geometry_msgs/PoseArray, the robots in team order,
frame ``world``) and ``/sim/status`` (diagnostic_msgs/DiagnosticArray, collisions). Every
``spec.dt`` of simulated time it feeds the team's positions to
:class:`mrnav_ros.core.metrics.EpisodeAccumulator` (the one definition of the episode rules
and metrics), publishes the team centroid on ``/team/centroid`` and, every
``progress_period``, prints one progress line. When the episode ends (success, collision or
``time_limit``) it writes ``<result_dir>/<result_name>.json`` and a trajectory figure
``<result_dir>/<result_name>.png`` (:func:`mrnav_ros.core.figures.render_scene`;
``result_name`` defaults to the scenario's name), prints both paths and exits: 0 on success,
10 on a collision, 11 on timeout, 12 when no ground truth arrived within ``wall_timeout``
wall seconds (2: cannot start).

Team size: ``team`` lists the simulator's robots in ground-truth order and must hold the team
spec's ``n_robots`` names (``team_config`` sets N and the connectivity rule, by which the
violation and the connectivity metric are measured); the result JSON records both.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from mrnav_ros.console import console_main
from mrnav_ros.core.metrics import EpisodeAccumulator, EpisodeStatus, centroid
from mrnav_ros.core.scenarios import Scenario, ScenarioError, load_scenario
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.nodes.lifecycle import StartupError, run_node
from mrnav_ros.nodes.parameters import declare_parameters, team_names
from mrnav_ros.nodes.qos import COMMAND_QOS, LATCHED_QOS
from mrnav_ros.nodes.watchdog import stamp_seconds
from mrnav_ros.resources import ResourceNotFound

__all__ = ["EXIT_CODES", "EpisodeTracker", "TeamMonitor", "main"]

NODE_NAME = "mrnav_team_monitor"
EXIT_CODES = {EpisodeStatus.SUCCESS: 0, EpisodeStatus.COLLISION: 10, EpisodeStatus.TIMEOUT: 11}
"""Process exit code per episode outcome (also: 2 cannot start, 12 no ground truth, and
128 + the signal number when SIGINT or SIGTERM stopped it before a result)."""
EXIT_NO_GROUND_TRUTH = 12


class EpisodeTracker:
    """ROS-free: samples a ground-truth stream every ``spec.dt`` into the episode metrics.

    Feed every ground-truth sample with :meth:`observe` (time [s], positions ``(N, 2)``) and
    collisions with :meth:`collision`. The first sample starts the episode (``p_0``); then the
    positions at the first sample at or after each multiple of ``dt`` are one step.
    """

    def __init__(self, spec: TeamSpec, goal: np.ndarray, time_limit: float) -> None:
        """Track an episode towards ``goal`` that times out after ``time_limit`` s."""
        self.spec = spec
        self.goal = np.asarray(goal, dtype=np.float64)
        self.horizon = max(1, int(math.ceil(time_limit / spec.dt - 1e-9)))
        self.accumulator: EpisodeAccumulator | None = None
        self.t0 = math.nan
        self.t_last = math.nan
        self.next_sample = math.nan
        self.trajectory: list[np.ndarray] = []
        self.times: list[float] = []
        self.collision_info = ""

    @property
    def started(self) -> bool:
        """Whether a first sample arrived."""
        return self.accumulator is not None

    @property
    def done(self) -> bool:
        """Whether the episode ended."""
        return self.accumulator is not None and self.accumulator.done

    @property
    def status(self) -> EpisodeStatus:
        """Current status (RUNNING before the start)."""
        return EpisodeStatus.RUNNING if self.accumulator is None else self.accumulator.status

    def observe(self, t: float, positions: np.ndarray) -> bool:
        """Take one ground-truth sample; return True if it completed one or more steps."""
        positions = np.asarray(positions, dtype=np.float64).reshape(self.spec.n_robots, 2)
        if self.done or not np.isfinite(positions).all():
            return False
        if self.accumulator is None:
            self.accumulator = EpisodeAccumulator(self.spec, self.goal, positions, self.horizon)
            self.t0 = self.t_last = float(t)
            self.next_sample = self.t0 + self.spec.dt
            self._record(t, positions)
            return False
        self.t_last = float(t)
        stepped = False
        while not self.done and t >= self.next_sample - 1e-6:
            self.accumulator.update(positions)
            self.next_sample += self.spec.dt
            stepped = True
        if stepped:
            self._record(t, positions)
        return stepped

    def collision(self, t: float, positions: np.ndarray | None, info: str) -> None:
        """A collision reported at ``t``: ends the episode as COLLISION (one last step)."""
        if self.accumulator is None or self.done:
            return
        pos = self.trajectory[-1] if positions is None else np.asarray(positions, np.float64)
        self.collision_info = info
        self.accumulator.update(pos, collided=True)
        self._record(t, pos)

    def _record(self, t: float, positions: np.ndarray) -> None:
        self.trajectory.append(np.array(positions, dtype=np.float64))
        self.times.append(float(t) - self.t0)

    def metrics(self) -> dict[str, Any]:
        """The running metrics (see :meth:`EpisodeAccumulator.metrics`) plus the centroid."""
        if self.accumulator is None:
            return {"status": "WAITING"}
        out = self.accumulator.metrics()
        out["centroid"] = centroid(self.trajectory[-1]).tolist()
        return out

    def result(self, scenario: Scenario) -> dict[str, Any]:
        """The JSON-ready episode result."""
        acc = self.accumulator
        out: dict[str, Any] = {
            "scenario": scenario.name,
            "scenario_source": scenario.source,
            "status": self.status.name,
            "success": self.status == EpisodeStatus.SUCCESS,
            "goal": self.goal.tolist(),
            "goal_eps": self.spec.goal_eps,
            "dt": self.spec.dt,
            "horizon_steps": self.horizon,
        }
        if acc is not None:
            metrics = acc.metrics()
            out.update({
                "steps": acc.steps,
                "sim_time": acc.steps * self.spec.dt,
                "start_centroid_dist": acc.start_centroid_dist,
                "final_centroid_dist": acc.centroid_dist,
                "connectivity": metrics["connectivity"],
                "efficiency": metrics["efficiency"],
                "final_positions": self.trajectory[-1].tolist(),
                "violation_sum": acc.violation_sum,
                "trajectory": [p.tolist() for p in self.trajectory],
                "collision": self.collision_info,
            })
        return out


class TeamMonitor(Node):
    """The team monitor node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, load the scenario, subscribe to the simulator's ground truth."""
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        defaults = {
            "scenario": "narrow_passageway",
            "team_config": "",
            "team": ["robot1", "robot2", "robot3"],
            "result_dir": "out/sim_demo",
            "result_name": "",
            "time_limit": 128.0,
            "progress_period": 5.0,
            "wall_timeout": 120.0,
            "ground_truth_topic": "/sim/ground_truth",
            "sim_status_topic": "/sim/status",
            "centroid_topic": "/team/centroid",
            "exit_on_done": True,
        }
        try:
            p = declare_parameters(self, defaults)
            self.spec = TeamSpec.load(p["team_config"] or None)
            self.team = team_names(p["team"], self.spec)
            self.scenario = load_scenario(p["scenario"], self.spec)
        except (ConfigError, ResourceNotFound, ScenarioError, StartupError) as exc:
            self.destroy_node()
            raise StartupError(str(exc)) from None
        self.result_dir = Path(p["result_dir"])
        self.result_name = p["result_name"] or self.scenario.name
        self.tracker = EpisodeTracker(self.spec, self.scenario.goal, float(p["time_limit"]))
        self.progress_period = float(p["progress_period"])
        self.exit_on_done = bool(p["exit_on_done"])
        self.exit_code: int | None = None
        self.result_paths: tuple[Path, Path] | None = None
        self._next_progress = 0.0
        self._latest: np.ndarray | None = None
        self._wall_start = self._started_wall = time.monotonic()
        self._collided_seen = False
        self.centroid_pub = self.create_publisher(PointStamped, p["centroid_topic"], COMMAND_QOS)
        self.create_subscription(PoseArray, p["ground_truth_topic"], self._on_truth, COMMAND_QOS)
        self.create_subscription(DiagnosticArray, p["sim_status_topic"], self._on_status,
                                 LATCHED_QOS)
        self.wall_timeout = float(p["wall_timeout"])
        if self.wall_timeout > 0:
            self.create_timer(1.0, self._check_wall, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"monitoring scenario {self.scenario.name}: goal {self.scenario.goal.tolist()}, "
            f"eps_g {self.spec.goal_eps} m, time limit {self.tracker.horizon * self.spec.dt:g} s")

    def _on_truth(self, msg: PoseArray) -> None:
        t = stamp_seconds(msg)
        if len(msg.poses) != self.spec.n_robots:
            self.get_logger().error(f"ground truth has {len(msg.poses)} poses, the team "
                                    f"{self.team} has {self.spec.n_robots}",
                                    throttle_duration_sec=5.0)
            return
        positions = np.array([[q.position.x, q.position.y] for q in msg.poses])
        self._latest = positions
        self._wall_start = time.monotonic()  # ground truth arrives: not stalled
        if self.tracker.observe(t, positions):
            c = centroid(positions)
            out = PointStamped()
            out.header = msg.header
            out.point.x, out.point.y = float(c[0]), float(c[1])
            self.centroid_pub.publish(out)
            if self.tracker.times[-1] >= self._next_progress:
                self._next_progress += self.progress_period
                self._progress()
        if self.tracker.done:
            self._finish()

    def _on_status(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            collided = values.get("collided", "")
            if collided and not self._collided_seen:
                self._collided_seen = True
                t = float(values.get("collision_time", "nan"))
                self.tracker.collision(t, self._latest, f"{collided}: {status.message}")
                self.get_logger().error(f"collision at t={t:.2f} s: {status.message}")
                self._finish()

    def _progress(self) -> None:
        m = self.tracker.metrics()
        c = m["centroid"]
        print(f"[monitor] t={m['elapsed']:6.1f} s  centroid ({c[0]:5.2f}, {c[1]:5.2f})  "
              f"{m['centroid_dist']:5.2f} m to goal  connectivity violation "
              f"{m['violation']:.3f} m", flush=True)

    def _check_wall(self) -> None:
        if self.exit_code is None and time.monotonic() - self._wall_start > self.wall_timeout:
            self.get_logger().error(f"no ground truth for {self.wall_timeout:g} s of wall time "
                                    "(is the simulator running on this ROS domain?)")
            self.exit_code = EXIT_NO_GROUND_TRUTH

    def _finish(self) -> None:
        if self.result_paths is not None:
            return
        result = self.tracker.result(self.scenario)
        result["wall_time"] = time.monotonic() - self._started_wall
        result["team"] = list(self.team)
        result["connectivity_rule"] = self.spec.connectivity
        self.result_dir.mkdir(parents=True, exist_ok=True)
        json_path = self.result_dir / f"{self.result_name}.json"
        png_path = self.result_dir / f"{self.result_name}.png"
        json_path.write_text(json.dumps(result, indent=2) + "\n")
        from mrnav_ros.core.figures import render_scene

        trajectory = np.stack(self.tracker.trajectory)
        title = (f"{self.scenario.name}: {result['status'].lower()} after "
                 f"{result.get('sim_time', 0.0):.1f} s")
        render_scene(png_path, self.scenario, self.spec, trajectory=trajectory, title=title)
        self.result_paths = (json_path, png_path)
        self.exit_code = EXIT_CODES[self.tracker.status]
        if self.tracker.status == EpisodeStatus.SUCCESS:
            print(f"[monitor] SUCCESS after {result['sim_time']:.1f} s: connectivity "
                  f"{result['connectivity']:.4f}, efficiency {result['efficiency']:.3f}",
                  flush=True)
        else:
            print(f"[monitor] {result['status']} after {result.get('sim_time', 0.0):.1f} s "
                  f"{result.get('collision', '')}", flush=True)
        print(f"[monitor] result: {json_path}", flush=True)
        print(f"[monitor] figure: {png_path}", flush=True)


@console_main("mrnav-team-monitor")
def main(args: list[str] | None = None) -> int:
    """Console entry point; the exit code says how the episode ended (see EXIT_CODES)."""
    return run_node(
        NODE_NAME, TeamMonitor, args,
        until=lambda node: node.exit_code == EXIT_NO_GROUND_TRUTH or (
            node.exit_code is not None and node.exit_on_done),
        exit_code=lambda node: node.exit_code)  # None before a result: 128 + the signal


if __name__ == "__main__":
    sys.exit(main())
