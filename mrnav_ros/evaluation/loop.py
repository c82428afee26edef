r"""In-the-loop evaluation ``mrnav-eval-loop``: the real node processes, one episode at a time.

Usage (console script ``mrnav-eval-loop``, or ``python -m mrnav_ros.evaluation.loop``)::

    mrnav-eval-loop --policy models/mrnav_policy.onnx --scenes all --seed 0 --episodes 10 \\
        --out eval_loop/ [--rtf 10] [--free-running] [--sim-param scan_noise_std=0.02 ...]

Every episode runs the processes a robot team runs: the simulator node
(``nodes.sim_node``), one policy node per robot (``nodes.policy_node``, the ONNX model, its
safety filter) and the team monitor (``nodes.team_monitor``), on a ROS domain of its own
(``evaluation.processes.domain_lease``, localhost only), on simulated time. Nothing is shared
between episodes: each starts fresh processes and stops them all (process groups, SIGTERM
then SIGKILL) before the next.

Scenes and headings are the batched evaluator's (``mrnav-eval``): for every seed ``s`` in
``--seed .. --seed + --episodes - 1`` the scenes are
``episodes.run.prepare_scenes(spec, [], scenes, s)``, the one definition of the
heading draw, written to a scenario file with those headings that the simulator and the
monitor load. So episode ``(scene, s)`` of the loop starts exactly as the scene does in
``mrnav-eval --scenes <same list> --seed s``.

Timing: by default the simulator runs in **lockstep** (``sim.lockstep``: time stops at every
control tick until each policy node's command for it has arrived), with ``--rtf`` only as a
speed cap, so the results do not depend on the machine's load. ``--free-running`` runs at
``--rtf`` as a robot's world would, where a loaded machine delays commands.

Outputs in ``--out`` (the schema of ``mrnav-eval``, written by its writer):
``results.json`` / ``results.md`` with the method ``loop`` (one episode per scene and seed,
each with its ``seed``) and, unless ``--no-compare``, the method ``batched``: the same ONNX
model on the same scenes and headings in the batched world (``evaluation.evaluate.
run_episodes``). ``agreement.md`` compares the two scene by scene. The header's ``loop`` entry
holds the settings, the observation-to-command latency (the age of the scan and poses at each
tick from the policy nodes' status, and the delay of each command in physics steps from the
simulator's status) and per-episode wall times. ``episodes/<scene>_s<seed>/`` keeps each
episode's scenario file, node logs, the monitor's result JSON and trajectory PNG.
The ``return`` of a loop episode is null: the loop computes no reward.

Progress goes to stdout, one line per episode. Ctrl-C (or SIGTERM) stops the running
episode's nodes, writes the results of the finished episodes and exits 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.console import console_main, one_line
from mrnav_ros.core.metrics import EpisodeRecord, EpisodeStatus
from mrnav_ros.core.scenarios import Scenario, save_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import prepare_scenes, run_episodes
from mrnav_ros.evaluation.loop_report import agreement_markdown, format_number, latency_summary
from mrnav_ros.evaluation.processes import NodeGroup, domain_lease, ros_environment
from mrnav_ros.evaluation.results import (
    NAMED_SET,
    EpisodeResult,
    MethodResult,
    ModelResult,
    results_markdown,
    write_results,
)
from mrnav_ros.resources import config_path

__all__ = ["LOCKSTEP_POLICY_PARAMS", "LoopConfig", "LoopError", "await_end_status",
           "batched_guide", "build_parser", "guide_node_params", "loop_episode_result", "main",
           "parse_params", "policy_node_params",
           "run_loop_episode", "scene_plan"]

MONITOR_EXIT_CODES = {0: "SUCCESS", 10: "COLLISION", 11: "TIMEOUT"}
"""The team monitor's exit codes of a finished episode (``nodes.team_monitor``)."""


class LoopError(RuntimeError):
    """An episode could not be run (a node died, no result within the wall time)."""


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """How the loop episodes run."""

    model: Path
    """The ONNX policy (its .json sidecar next to it)."""
    rtf: float = 10.0
    """Real-time factor: the cap in lockstep, the target when free running."""
    lockstep: bool = True
    """Time stops at every control tick until every robot's command has arrived."""
    horizon: int = 256
    """Episode limit [steps] (the monitor's ``time_limit`` = horizon * dt)."""
    sim_params: tuple[tuple[str, str], ...] = ()
    """Extra ``-p key:=value`` for the simulator node (sensor faults, rates, ...)."""
    policy_params: tuple[tuple[str, str], ...] = ()
    """Extra ``-p key:=value`` for every policy node."""
    safety_filter: str = "model"
    """The policy nodes' ``safety_filter`` (and the batched comparison's)."""
    stall_escape: str = "model"
    """The policy nodes' ``stall_escape`` (and the batched comparison's)."""
    episode_timeout: float = 300.0
    """Wall seconds one episode may take before it is abandoned."""
    team_config: str = ""
    """Team spec YAML ("" = config/team.yaml)."""
    guide: str = ""
    """Run the guide node too and point the policy nodes at its guide points: ``map`` (the
    scenario as its map) or ``scans`` (``map_source: scans``, mapping from the simulated
    scans); "" = no guide node."""
    guide_params: tuple[tuple[str, str], ...] = ()
    """Extra ``-p key:=value`` for the guide node."""


LOCKSTEP_POLICY_PARAMS = (("goal_timeout", 0.0),)
"""Policy-node parameters of a lockstep run. Between ticks the clock races (up to ``--rtf``
times wall time), so a node that lags behind it by a few hundredths of a wall second finds the
simulator's goal, republished at 5 Hz of simulated time, older than the 0.5 s
``goal_timeout`` at a tick and commands zero for it: on a loaded machine one episode in 25
changed so. The simulator's goal is latched and never changes, so a lockstep run lets it never
expire (``--policy-param goal_timeout=...`` still overrides this)."""


def policy_node_params(cfg: LoopConfig, name: str) -> list[tuple[str, Any]]:
    """The ``-p`` parameters of robot ``name``'s policy node (later ones win)."""
    return [("robot_name", name), ("model_path", cfg.model.resolve()), ("use_sim_time", True),
            ("safety_filter", cfg.safety_filter), ("stall_escape", cfg.stall_escape),
            ("tick_sync", cfg.lockstep), *(LOCKSTEP_POLICY_PARAMS if cfg.lockstep else ()),
            ("team_config", cfg.team_config),
            *((("goal_topic", "/team/guide"),) if cfg.guide else ()), *cfg.policy_params]


def guide_node_params(cfg: LoopConfig, scenario_file: Path) -> list[tuple[str, Any]]:
    """The ``-p`` parameters of the guide node of a ``--guide`` run (later ones win).

    In lockstep the node ticks with the policy nodes (``tick_sync`` at the control rate):
    one guide point per control tick, from that tick's poses and scans, which the policy
    nodes wait for; so a run's guide points do not depend on how the topics interleave.
    """
    sync: list[tuple[str, Any]] = []
    if cfg.lockstep:
        dt = TeamSpec.load(cfg.team_config or None).dt
        sync = [("tick_sync", True), ("rate", 1.0 / dt)]
    return [("use_sim_time", True), ("team_config", cfg.team_config),
            ("map_source", "scans" if cfg.guide == "scans" else "map"),
            ("map", scenario_file), *sync, *cfg.guide_params]


def parse_params(items: Sequence[str], flag: str) -> tuple[tuple[str, str], ...]:
    """``KEY=VALUE`` items as pairs (``ValueError`` naming ``flag`` for anything else)."""
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key or not key.replace("_", "").isalnum():
            raise ValueError(f"{flag}: expected KEY=VALUE, got {item!r}")
        out.append((key, value))
    return tuple(out)


def scene_plan(spec: TeamSpec, scenes: Sequence[str], seeds: Sequence[int]
               ) -> list[tuple[int, list[tuple[str, Scenario]]]]:
    """Per seed, the scenes with the batched evaluator's headings for that seed."""
    return [(s, prepare_scenes(spec, [], scenes, s)) for s in seeds]


# --------------------------------------------------------------------------- one episode


class _Probe:
    """An rclpy node in this process that records the policy nodes' and simulator's status."""

    def __init__(self, domain: int, team: Sequence[str]) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        from mrnav_ros.nodes import qos

        self.context = rclpy.Context()
        # rclpy's own SIGINT handler would shut the context down instead of letting Ctrl-C
        # reach this process as KeyboardInterrupt, and the episode would run on
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("mrnav_eval_loop_probe", context=self.context)
        self.ticks: dict[str, list[tuple[float, str, float, float]]] = {n: [] for n in team}
        self.sim: dict[str, str] = {}
        self.released: dict[str, str] = {}
        for name in team:
            self.node.create_subscription(
                DiagnosticArray, f"/{name}/status",
                lambda msg, name=name: self._on_policy(name, msg), qos.STATUS_QOS)
        self.node.create_subscription(DiagnosticArray, "/sim/status", self._on_sim,
                                      qos.LATCHED_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_policy(self, name: str, msg: Any) -> None:
        for st in msg.status:
            v = {kv.key: kv.value for kv in st.values}
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self.ticks[name].append((t, v.get("state", ""), _float(v.get("scan_age_ms")),
                                     _float(v.get("pose_age_ms"))))
            self.released[name] = v.get("tick_sync_released", "")

    def _on_sim(self, msg: Any) -> None:
        for st in msg.status:
            self.sim = {kv.key: kv.value for kv in st.values}
            self.sim["message"] = st.message

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def await_end_status(probe: Any, ended_by_sim: bool, bound_s: float = 10.0) -> bool:
    """Spin ``probe`` until it holds the simulator's status of the episode's end; True if so.

    The status is latched, so it arrives once the probe has discovered the simulator, which
    on a loaded machine can be after a short episode is over. A goal or a collision froze the
    simulator, which published its status then (``frozen`` true): that is the one to wait
    for. After a timeout any status will do. The wait is bounded: without the status the
    episode's simulator counts (gate timeouts) stay unknown, and the episode stands.
    """
    deadline = time.monotonic() + bound_s
    while True:
        probe.spin(0.05)
        sim = probe.sim
        if sim and (not ended_by_sim or sim.get("frozen") == "true"):
            return True
        if time.monotonic() >= deadline:
            return False


def _float(text: str | None) -> float:
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def _ros_args(params: Sequence[tuple[str, Any]]) -> list[str]:
    args: list[str] = []
    for key, value in params:
        text = str(value).lower() if isinstance(value, bool) else str(value)
        text = text or "''"  # YAML for the empty string ("key:=" does not parse)
        args += ["-p", f"{key}:={text}"]
    return args


def run_loop_episode(scenario_file: Path, cfg: LoopConfig, spec: TeamSpec, seed: int,
                     workdir: Path, team: Sequence[str] = ("robot1", "robot2", "robot3"),
                     domain_start: int | None = None) -> dict[str, Any]:
    """Run one episode through the node processes; return the monitor's result and timing.

    Raises :class:`LoopError` when a node dies or no result comes within
    ``cfg.episode_timeout`` wall seconds; every node is stopped in any case (also on
    KeyboardInterrupt).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    with domain_lease(start=domain_start) as domain:
        env = ros_environment(domain, workdir / "ros_log", prefix=sys.prefix)
        (workdir / "ros_log").mkdir(exist_ok=True)
        nodes = NodeGroup(env, workdir / "logs")
        probe = None
        t0 = time.monotonic()
        try:
            sim = [("scenario", scenario_file), ("seed", seed), ("real_time_factor", cfg.rtf),
                   ("lockstep", cfg.lockstep), ("start_on_tick", True),
                   ("wait_for_monitor", True), ("start_delay", 0.5),
                   ("team_config", cfg.team_config), *cfg.sim_params]
            nodes.start("sim", [py, "-m", "mrnav_ros.nodes.sim_node", "--ros-args",
                                "--params-file", str(config_path("sim_node.yaml")),
                                *_ros_args(sim)])
            if cfg.guide:
                nodes.start("guide", [py, "-m", "mrnav_ros.nodes.guide_node", "--ros-args",
                                      "--params-file", str(config_path("guide_node.yaml")),
                                      *_ros_args(guide_node_params(cfg, scenario_file))])
            for name in team:
                nodes.start(name, [py, "-m", "mrnav_ros.nodes.policy_node", "--ros-args",
                                   "-r", f"__ns:=/{name}", "--params-file",
                                   str(config_path("policy_node.yaml")),
                                   *_ros_args(policy_node_params(cfg, name))])
            monitor = [("scenario", scenario_file), ("result_dir", workdir),
                       ("result_name", "result"), ("use_sim_time", True),
                       ("time_limit", cfg.horizon * spec.dt), ("progress_period", 1e6),
                       ("wall_timeout", cfg.episode_timeout),
                       ("team_config", cfg.team_config)]
            mon = nodes.start("monitor", [py, "-m", "mrnav_ros.nodes.team_monitor",
                                          "--ros-args", "--params-file",
                                          str(config_path("monitor.yaml")),
                                          *_ros_args(monitor)])
            probe = _Probe(domain, team)
            while mon.poll() is None:
                probe.spin(0.05)
                dead = nodes.dead(exclude=("monitor",))
                if dead:
                    name, code = next(iter(dead.items()))
                    raise LoopError(f"{name} exited early (code {code}):\n{nodes.log(name)}")
                if time.monotonic() - t0 > cfg.episode_timeout:
                    raise LoopError(f"no result after {cfg.episode_timeout:g} s of wall time")
            code = mon.returncode
            result_file = workdir / "result.json"
            if code not in MONITOR_EXIT_CODES or not result_file.is_file():
                raise LoopError(f"the monitor exited with code {code}:\n{nodes.log('monitor')}")
            result = json.loads(result_file.read_text())
            await_end_status(probe, ended_by_sim=result.get("status") != "TIMEOUT")
            wall = time.monotonic() - t0
        finally:
            if probe is not None:
                ticks, sim_status, released = probe.ticks, probe.sim, probe.released
                probe.close()
            nodes.stop()
    return {"result": result, "wall_time": wall, "domain": domain, "ticks": ticks,
            "sim_status": sim_status, "tick_sync_released": released}


def loop_episode_result(run: dict[str, Any], scenario: Scenario, seed: int,
                        scene_set: str = NAMED_SET) -> EpisodeResult:
    """The loop episode in the batched evaluator's terms (record from the monitor's result)."""
    r = run["result"]
    status = EpisodeStatus[r["status"]]
    record = EpisodeRecord(status, int(r["steps"]), float(r["start_centroid_dist"]),
                           float(r["violation_sum"]))
    traj = np.asarray(r["trajectory"], dtype=np.float64)
    return EpisodeResult(scenario.name, scene_set, record, traj, math.nan,
                         np.asarray(scenario.goal, dtype=np.float64).copy(), seed=seed)


# --------------------------------------------------------------------------- CLI


def batched_guide(ctrl: Any, cfg: LoopConfig, spec: TeamSpec, seed: int) -> Any:
    """The batched evaluator's twin of a ``--guide`` run's guide node, around ``ctrl``."""
    from mrnav_ros.evaluation.controllers import (
        GuidedController,
        SensedGuidedController,
        SensedScans,
    )

    ctrl.escape = None  # guide points replace the escape, as in mrnav-eval
    if cfg.guide != "scans":
        return GuidedController(ctrl, spec)
    sim = dict(cfg.sim_params)
    scans = SensedScans(noise_std=float(sim.get("scan_noise_std", 0.0)),
                        dropout=float(sim.get("scan_dropout", 0.0)))
    return SensedGuidedController(ctrl, spec, scans=scans, seed=seed)


def build_parser() -> argparse.ArgumentParser:
    """The ``mrnav-eval-loop`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="mrnav-eval-loop", description="Evaluate an ONNX policy through the real node "
        "processes (simulator node, one policy node per robot, team monitor) on a private ROS "
        "domain, with the batched evaluator's scenes, headings and results schema.")
    parser.add_argument("--policy", required=True, type=Path, metavar="ONNX",
                        help="the exported policy (its .json sidecar next to it)")
    parser.add_argument("--scenes", default="all",
                        help="'all' or comma-separated named scenes / scenario files "
                        "(default all)")
    parser.add_argument("--seed", type=int, default=0, help="first heading seed (default 0)")
    parser.add_argument("--episodes", type=int, default=1, metavar="K",
                        help="seeds per scene: --seed .. --seed + K - 1 (default 1)")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--rtf", type=float, default=10.0,
                        help="real-time factor: a cap in lockstep, the target when free "
                        "running (default 10)")
    parser.add_argument("--free-running", action="store_true",
                        help="no lockstep: simulated time runs at --rtf whether or not the "
                        "nodes keep up (as a robot's world does)")
    parser.add_argument("--horizon", type=int, default=256, help="episode limit [steps]")
    parser.add_argument("--sim-param", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="simulator node parameters, e.g. "
                        "scan_noise_std=0.02 sensor_latency=0.2 scan_dropout=0.1")
    parser.add_argument("--policy-param", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="policy node parameters")
    parser.add_argument("--safety-filter", default="model", metavar="MODE",
                        help="the policy nodes' safety_filter: model (default), off or a "
                        "margin in metres")
    parser.add_argument("--stall-escape", default="model", metavar="MODE",
                        help="the policy nodes' stall_escape: model (default), on or off")
    parser.add_argument("--episode-timeout", type=float, default=300.0, metavar="S",
                        help="wall seconds per episode before it is abandoned (default 300)")
    parser.add_argument("--team-config", default="", help="team spec YAML "
                        "(default config/team.yaml)")
    parser.add_argument("--guide", choices=("map", "scans"), default=None,
                        help="also run the guide-point node and point the policy nodes at its "
                        "guide points: 'map' (the scenario is its map) or 'scans' (map_source: "
                        "scans, mapping from the simulated scans); the batched comparison "
                        "then uses --guide-points map or sensed (with the --sim-param "
                        "scan_noise_std and scan_dropout)")
    parser.add_argument("--guide-param", nargs="+", action="extend", default=[],
                        metavar="KEY=VALUE", help="guide node parameters")
    parser.add_argument("--no-compare", action="store_true",
                        help="skip the batched evaluator on the same scenes and headings")
    return parser


@console_main("mrnav-eval-loop")
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mrnav-eval-loop``; returns the process exit status (130 when interrupted)."""
    args = build_parser().parse_args(argv)
    try:
        if args.episodes < 1 or args.horizon < 1:
            raise ValueError("--episodes and --horizon must be >= 1")
        if not (math.isfinite(args.rtf) and args.rtf > 0):
            raise ValueError("--rtf must be positive")
        if not args.policy.is_file():
            raise ValueError(f"no policy at {args.policy}")
        spec = TeamSpec.load(args.team_config or None)
        items = [s.strip() for s in args.scenes.split(",") if s.strip()]
        seeds = list(range(args.seed, args.seed + args.episodes))
        plan = scene_plan(spec, items, seeds)
        cfg = LoopConfig(model=args.policy, rtf=args.rtf, lockstep=not args.free_running,
                         horizon=args.horizon,
                         sim_params=parse_params(args.sim_param, "--sim-param"),
                         policy_params=parse_params(args.policy_param, "--policy-param"),
                         safety_filter=args.safety_filter, stall_escape=args.stall_escape,
                         episode_timeout=args.episode_timeout, team_config=args.team_config,
                         guide=args.guide or "",
                         guide_params=parse_params(args.guide_param, "--guide-param"))
    except (ValueError, OSError) as exc:  # ConfigError and ScenarioError are ValueErrors
        print(f"mrnav-eval-loop: {one_line(exc)}", file=sys.stderr)
        return 2
    command = "mrnav-eval-loop " + " ".join(sys.argv[1:] if argv is None else list(argv))
    # SIGTERM ends the run as Ctrl-C does: the running episode's nodes are stopped. SIGINT
    # gets a handler of its own too, since a process that a script started in the background
    # inherits SIGINT ignored.
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT,
                                                                      signal.SIGTERM)}
    episodes: list[EpisodeResult] = []
    runs: list[dict[str, Any]] = []
    interrupted = failed = False
    total = sum(len(scenes) for _, scenes in plan)
    start = time.monotonic()
    print(f"mrnav-eval-loop: {total} episodes ({len(plan[0][1])} scenes x {len(seeds)} seeds), "
          f"{'lockstep' if cfg.lockstep else 'free running'}, real-time factor {cfg.rtf:g}, "
          f"model {cfg.model}", flush=True)
    k = 0
    domain = None
    try:
        for seed, scenes in plan:
            for scene_set, sc in scenes:
                k += 1
                work = args.out / "episodes" / f"{sc.name}_s{seed}"
                work.mkdir(parents=True, exist_ok=True)
                scenario_file = save_scenario(sc, work / "scenario.yaml")
                run = run_loop_episode(scenario_file, cfg, spec, seed, work,
                                       domain_start=None if domain is None else domain + 1)
                domain = run["domain"]
                ep = loop_episode_result(run, sc, seed, scene_set)
                episodes.append(ep)
                runs.append({**run, "scene": sc.name, "seed": seed})
                print(f"[loop] {k}/{total} {sc.name} seed {seed}: {ep.record.status.name} "
                      f"after {ep.record.steps} steps, efficiency "
                      f"{format_number(ep.record.efficiency(spec))}, connectivity "
                      f"{format_number(ep.record.connectivity)} ({run['wall_time']:.1f} s wall)",
                      flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print(f"mrnav-eval-loop: interrupted; every node of the running episode was stopped; "
              f"writing the {len(episodes)} finished episodes", flush=True)
    except LoopError as exc:
        print(f"mrnav-eval-loop: episode {k} failed: {exc}", file=sys.stderr, flush=True)
        failed = True
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    code = 130 if interrupted else 1 if failed else 0
    if not episodes:
        return code
    done_keys = {(e.scene, e.seed) for e in episodes}
    options = {"safety_filter": cfg.safety_filter, "stall_escape": cfg.stall_escape,
               **({"guide": cfg.guide} if cfg.guide else {})}
    methods = [MethodResult("loop", "onnx-loop", [ModelResult(cfg.model.stem, str(cfg.model),
                                                              episodes)], dict(options))]
    agreement = None
    if not args.no_compare:
        from mrnav_ros.core.escape import parse_escape_choice
        from mrnav_ros.core.safety import parse_safety_choice
        from mrnav_ros.evaluation.controllers import OnnxController, with_escape

        ctrl = OnnxController(cfg.model, spec, safety=parse_safety_choice(cfg.safety_filter),
                              escape=parse_escape_choice(cfg.stall_escape))
        if cfg.guide:
            ctrl = batched_guide(ctrl, cfg, spec, args.seed)
        else:
            ctrl = with_escape(ctrl, spec)
        batched: list[EpisodeResult] = []
        for seed, scenes in plan:
            for e in run_episodes(ctrl, scenes, spec, cfg.horizon, seed):
                if (e.scene, seed) in done_keys:
                    batched.append(dataclasses.replace(e, seed=seed))
        guide_points = None if not cfg.guide else {
            "source": "sensed" if cfg.guide == "scans" else "map", **ctrl.config.to_dict()}
        methods.append(MethodResult("batched", "onnx", [ModelResult(cfg.model.stem,
                                                                    str(cfg.model), batched)],
                                    {**options, "guide_points": guide_points}))
        agreement, rows = agreement_markdown(episodes, batched, spec)
    dt_physics = float(dict(cfg.sim_params).get("physics_dt", 0.05))
    header = {
        "command": command, "seed": args.seed, "horizon": cfg.horizon,
        "scenes": {NAMED_SET: list(dict.fromkeys(e.scene for e in episodes))},
        "loop": {
            "seeds": sorted({e.seed for e in episodes}), "mode": "lockstep" if cfg.lockstep
            else "free running", "real_time_factor": cfg.rtf,
            "sim_params": dict(cfg.sim_params), "policy_params": dict(cfg.policy_params),
            "complete": not (interrupted or failed), "wall_time": time.monotonic() - start,
            "latency": latency_summary(runs, dt_physics),
            "episodes": [{"scene": r["scene"], "seed": r["seed"],
                          "wall_time": r["wall_time"],
                          "sim_real_time_factor": r["sim_status"].get("real_time_factor"),
                          "gate_timeouts": r["sim_status"].get("gate_timeouts"),
                          "tick_sync_released": r.get("tick_sync_released", {}),
                          "commands_between_ticks": r["sim_status"].get(
                              "commands_between_ticks"),
                          "command_delay_steps": r["sim_status"].get("command_delay_steps")}
                         for r in runs],
        },
    }
    if agreement is not None:
        header["agreement"] = rows
    write_results(args.out, methods, spec, header)
    text = results_markdown(methods, spec, header)
    if agreement is not None:
        (args.out / "agreement.md").write_text(
            f"# loop against batched\n\n- command: `{command}`\n\n{agreement}")
        text += "\n## loop against batched (same scenes and headings)\n\n" + agreement
    print(text)
    lat = header["loop"]["latency"]["total_s"]
    if lat.get("n"):
        print(f"observation-to-command latency (simulated s): median {lat['median']:.3f}, "
              f"p90 {lat['p90']:.3f}, max {lat['max']:.3f} over {lat['n']} ticks")
    print(f"mrnav-eval-loop: wrote {args.out / 'results.json'} and {args.out / 'results.md'}")
    return code


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
