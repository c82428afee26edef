r"""Evaluation harness ``mrnav-eval``: the paper's metrics for learned policies and the APF.

Usage (console script ``mrnav-eval``, or ``python -m mrnav_ros.evaluation.evaluate``)::

    mrnav-eval --policy models/a.onnx models/b.onnx --apf --suite random100 --scenes all \\
        --out eval/ [--horizon 256] [--seed 0] [--curves NAME=run/progress.csv ...]

Methods: ``--policy`` (ONNX models), ``--checkpoint`` (trainer checkpoints or run
directories; needs torch), ``--apf`` (the rule-based baseline) and ``--planner`` (a
centralized reference planner with the whole map, ``baselines.planner``: not a method the
robots can run, but what a team that plans jointly reaches on the same scenes). Each
``--policy`` or ``--checkpoint`` flag takes one or more files that form ONE method (e.g. the
same training configuration with different seeds); repeat the flag for further methods;
``--names`` names the methods in the order policy groups, checkpoint groups, APF, planner.
``--apf-gains KEY=VALUE ...`` overrides fields of ``baselines.apf.ApfGains`` (for
sensitivity runs; the defaults are the documented baseline).

Protocol (the same for every method and model, so their numbers compare):

- Scenes: ``--suite random100`` (``core.suites.evaluation_suite``, the paper's 100 random
  scenes with fixed seeds) and/or ``--scenes all|block,gear,...`` (named scenes or scenario
  files). Without either, both random100 and all named scenes run.
- Each scene is ONE episode. All scenes run at once in one ``sim.world.BatchedWorld`` (B =
  number of scenes, a fixed scenario list in order, noise off, horizon ``--horizon``); only the
  first episode of every environment is kept (the world's automatic resets are ignored).
- Headings: scenes that leave them random get headings drawn from
  ``numpy.random.default_rng(--seed)`` in scene order before the run, so every model sees
  identical starts.
- ``--guide-points``: the learned policies head for guide points from a grid planner with the
  map (``core.guide``, ``--guide-lookahead``, ``--guide-margin``,
  ``--guide-no-line-of-sight``) instead of the goal; the
  goal test and the metrics still use the goal. Off by default: the paper's method alone.
  ``--guide-points sensed``: the planner has no map but the one the team's own dense scans
  build (``core.mapping``; ``--guide-scan-noise``, ``--guide-scan-dropout``,
  ``--guide-unknown``); every episode records the ``sensed_fraction`` of the arena its map
  observed and its ``replans``.
- Actions are deterministic: the learned policy's Gaussian mean (no sampling), the APF's
  field (its optional noise schema is seeded with ``--seed``).
- Metrics: ``core.metrics.summarize`` per scene set (success rate over all episodes;
  connectivity and efficiency over successes only) plus collision and timeout rates. With
  several models of a method, each metric is reported as mean, std (population, ddof=0), min
  and max over the models; a model with no success has no connectivity/efficiency and is left
  out of those two (``n`` says how many models count).

Outputs in ``--out``: ``results.json`` (everything, including every episode's outcome),
``results.md`` (the tables printed to the console), ``figures/traj_<method>_<model>_<scene>.png``
(one per named scene and model, the paper's scene style via ``core.figures.render_scene``),
``figures/metrics_<set>.png`` (bar charts per method, ``evaluation.plots``) and, with
``--curves``, ``figures/training_curves.png`` from trainer ``progress.csv`` files.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mrnav_ros.baselines.apf import ApfGains
from mrnav_ros.baselines.planner import PlannerConfig, PlannerController
from mrnav_ros.console import console_main
from mrnav_ros.core.command_gain import CommandGainError, parse_gain_choice, parse_gain_options
from mrnav_ros.core.escape import (
    EscapeConfig,
    EscapeConfigError,
    parse_escape_choice,
    parse_escape_options,
)
from mrnav_ros.core.guide import GuideConfig
from mrnav_ros.core.mapping import SENSED_MARGIN, MapperConfig
from mrnav_ros.core.safety import parse_safety_choice
from mrnav_ros.core.spec import TeamSpec, parse_overrides
from mrnav_ros.core.suites import SUITES
from mrnav_ros.episodes.run import prepare_scenes, run_episodes
from mrnav_ros.evaluation.controllers import (
    ApfController,
    CheckpointController,
    GuidedController,
    OnnxController,
    SensedGuidedController,
    SensedScans,
    TeacherController,
    with_escape,
)
from mrnav_ros.evaluation.results import (
    ACTION_NOTE,
    METRICS,
    EpisodeResult,
    MethodResult,
    ModelResult,
    aggregate,
    json_safe,
    render_figures,
    results_markdown,
    write_results,
)
from mrnav_ros.sim.noise import SimNoise

__all__ = [
    "ACTION_NOTE",
    "METRICS",
    "EpisodeResult",
    "MethodResult",
    "ModelResult",
    "aggregate",
    "build_parser",
    "json_safe",
    "main",
    "parse_apf_gains",
    "write_results",
]

# --------------------------------------------------------------------------- running


# --------------------------------------------------------------------------- output


def build_parser() -> argparse.ArgumentParser:
    """The ``mrnav-eval`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="mrnav-eval", description="Evaluate learned policies and the APF baseline with "
        "the paper's metrics (success rate, connectivity, efficiency).")
    parser.add_argument("--policy", nargs="+", action="append", default=[], metavar="ONNX",
                        help="ONNX models forming one method (repeat the flag for more)")
    parser.add_argument("--checkpoint", nargs="+", action="append", default=[],
                        metavar="CKPT", help="trainer checkpoints or run directories forming "
                        "one method (repeat for more; needs torch)")
    parser.add_argument("--apf", action="store_true", help="evaluate the APF baseline")
    parser.add_argument("--apf-gains", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override ApfGains fields (e.g. noise_gain=1.5); the default "
                        "gain set is the documented baseline")
    parser.add_argument("--planner", action="store_true",
                        help="evaluate the centralized reference planner (the whole map, all "
                        "robots planned jointly; mrnav_ros.baselines.planner): a reference "
                        "for what a team can reach, not a method the robots run")
    parser.add_argument("--planner-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override PlannerConfig fields (e.g. candidates=36 "
                        "sides=1.05,1.2,1.4,1.6,1.8,2.2)")
    parser.add_argument("--sim-noise", nargs="+", default=[], metavar="KEY=VALUE",
                        help="sim-to-real knobs of the evaluation world (SimNoise fields, e.g. "
                        "command_delay=0.3 mocap_noise_std=0.02); off by default: robustness "
                        "runs only, the protocol's figures are noise-free")
    parser.add_argument("--teacher", action="store_true",
                        help="evaluate the map-aware distillation teacher "
                        "(mrnav_ros.sim.teacher): the expert the student learns from, not a "
                        "method the robots run")
    parser.add_argument("--teacher-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override TeacherConfig fields (e.g. gain=1.2)")
    parser.add_argument("--teacher-plan", action="store_true",
                        help="the teacher follows the reference planner's tracks and goal "
                        "places instead of placing and routing the team itself")
    parser.add_argument("--teacher-sensing", choices=("map", "seen", "visible", "own"),
                        default="map",
                        help="what the teacher plans on: the map (default); 'seen', the "
                        "surface the team's lidar rays have hit this episode; 'visible', "
                        "what they hit now; 'own', what each robot's own rays have hit "
                        "(map-free references, mrnav_ros.sim.sensed_teacher)")
    parser.add_argument("--names", nargs="+", default=None,
                        help="method names: policy groups, then checkpoint groups, then APF, "
                        "then the planner, then the teacher")
    parser.add_argument("--suite", action="append", default=[], choices=list(SUITES),
                        help="scene suite(s), e.g. random100")
    parser.add_argument("--scenes", default=None,
                        help="'all' or comma-separated named scenes / scenario files")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--horizon", type=int, default=256, help="episode limit [steps]")
    parser.add_argument("--seed", type=int, default=0, help="headings (and APF noise) seed")
    parser.add_argument("--team-config", type=Path, default=None,
                        help="team spec YAML (default config/team.yaml)")
    parser.add_argument("--curves", nargs="+", default=[], metavar="[NAME=]CSV",
                        help="trainer progress.csv files to plot (same NAME: one band)")
    parser.add_argument("--no-figures", action="store_true", help="skip all figures")
    parser.add_argument("--guide-points", nargs="?", const="map", default=None,
                        choices=("map", "sensed"),
                        help="learned policies head for guide points from a grid planner "
                        "(mrnav_ros.core.guide; the paper's remedy for dead ends, not its "
                        "learned method) instead of the goal: on the map ('map', the default "
                        "of the bare flag) or on the map the team's own 720-beam 12 m scans "
                        "build ('sensed', mrnav_ros.core.mapping, as the guide node's "
                        "map_source: scans)")
    parser.add_argument("--guide-scan-noise", type=float, default=0.0, metavar="M",
                        help="with --guide-points sensed: Gaussian noise on the scans' returns "
                        "[m] (the sim node's scan_noise_std; default 0)")
    parser.add_argument("--guide-scan-dropout", type=float, default=0.0, metavar="P",
                        help="with --guide-points sensed: fraction of returns dropped to +inf "
                        "(the sim node's scan_dropout; default 0)")
    parser.add_argument("--guide-unknown", choices=("free", "occupied"), default="free",
                        help="with --guide-points sensed: how never-seen cells count "
                        "(default free: optimistic planning)")
    parser.add_argument("--guide-lookahead", type=float, default=GuideConfig.lookahead,
                        metavar="M", help="path length to the guide point [m] "
                        "(default %(default)s)")
    parser.add_argument("--guide-margin", type=float, default=None, metavar="M",
                        help="clearance beyond R that the planned path keeps [m] (default "
                        f"{GuideConfig.margin} with the map, {SENSED_MARGIN} on the sensed "
                        "map, where the route falls back to 0 through gaps narrower)")
    parser.add_argument("--guide-no-line-of-sight", action="store_true",
                        help="take the guide point at the full lookahead even where it lies "
                        "behind a corner (GuideConfig.line_of_sight = False)")
    parser.add_argument("--safety-filter", default="model", metavar="MODE",
                        help="lidar safety filter behind the learned policies (not in the "
                        "paper; mrnav_ros.core.safety): 'model' = the one each model was "
                        "trained behind, if any (default); 'off'; or a margin in metres")
    parser.add_argument("--stall-escape", default="model", metavar="MODE",
                        help="map-free stall escape around the learned policies (not in the "
                        "paper; mrnav_ros.core.escape): 'model' = the one each model's "
                        "sidecar records (a checkpoint: the one it trained behind), if any "
                        "(default); 'on' (its default settings); "
                        "'off'. Not combined with --guide-points, which replace it")
    parser.add_argument("--stall-escape-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="with --stall-escape on: override EscapeConfig fields (e.g. "
                        "stall_steps=20 distance=3); KEY@N=VALUE for teams of N robots only "
                        "(e.g. progress@2=0.8)")
    parser.add_argument("--command-gain", nargs="+", default=["model"], metavar="GAIN",
                        help="gain on the learned policies' commands before the clip and the "
                        "filter (not in the paper; mrnav_ros.core.command_gain): 'model' = the "
                        "one each model's sidecar records for the team's size (default; a "
                        "checkpoint: 1); 'off' (1); or gains: K for every team size, N=K for "
                        "teams of N robots (e.g. 5=1.6)")
    return parser


def parse_apf_gains(items: Sequence[str]) -> ApfGains:
    """``KEY=VALUE`` overrides of :class:`ApfGains` (values typed by the field's default)."""
    return parse_overrides(ApfGains(), items, "--apf-gains")


def _build_methods(args: argparse.Namespace, spec: TeamSpec) -> list[tuple[str, str, list[Any],
                                                                           dict[str, Any]]]:
    """(name, kind, controllers, info) per method, in policy/checkpoint/APF order."""
    groups: list[tuple[str, str, list[Any], dict[str, Any]]] = []
    safety = parse_safety_choice(args.safety_filter)
    try:
        escape = parse_escape_choice(args.stall_escape)
        if args.stall_escape_options:
            if not isinstance(escape, EscapeConfig):
                raise EscapeConfigError("--stall-escape-options needs --stall-escape on")
            escape = parse_escape_options(escape, args.stall_escape_options)
    except (EscapeConfigError, ValueError) as exc:
        raise SystemExit(f"mrnav-eval: --stall-escape: {exc}") from None
    try:
        gain = (parse_gain_choice(args.command_gain[0]) if len(args.command_gain) == 1
                and args.command_gain[0].lower() in ("model", "off")
                else parse_gain_options(args.command_gain))
    except CommandGainError as exc:
        raise SystemExit(f"mrnav-eval: {exc}") from None

    sensed = args.guide_points == "sensed"
    margin = args.guide_margin if args.guide_margin is not None else \
        SENSED_MARGIN if sensed else GuideConfig.margin
    guide = (GuideConfig(lookahead=args.guide_lookahead, margin=margin,
                         line_of_sight=not args.guide_no_line_of_sight)
             if args.guide_points else None)
    if not sensed and (args.guide_scan_noise or args.guide_scan_dropout
                       or args.guide_unknown != "free"):
        raise ValueError("--guide-scan-noise, --guide-scan-dropout and --guide-unknown need "
                         "--guide-points sensed")
    if not (args.guide_scan_noise >= 0 and 0 <= args.guide_scan_dropout <= 1):
        raise ValueError(f"--guide-scan-noise must be >= 0 and --guide-scan-dropout in [0, 1], "
                         f"got {args.guide_scan_noise}, {args.guide_scan_dropout}")
    scans = SensedScans(noise_std=args.guide_scan_noise, dropout=args.guide_scan_dropout)
    mapper = MapperConfig(unknown=args.guide_unknown)
    guide_info = None if guide is None else {
        **guide.to_dict(), "source": args.guide_points,
        **({"scans": scans.to_dict(), "mapper": mapper.to_dict()} if sensed else {})}

    def info(ctrls: list[Any]) -> dict[str, Any]:
        filters = [None if c.safety is None else c.safety.to_dict() for c in ctrls]
        escapes = [None if c.escape is None else c.escape.to_dict() for c in ctrls]
        gains = [c.gain for c in ctrls]
        return {"safety_filter": filters[0] if all(f == filters[0] for f in filters)
                else filters, "guide_points": guide_info,
                "stall_escape": escapes[0] if all(e == escapes[0] for e in escapes)
                else escapes,
                "command_gain": gains[0] if all(g == gains[0] for g in gains) else gains}

    def guided(ctrl: Any) -> Any:
        if guide is None:
            return with_escape(ctrl, spec)
        ctrl.escape = None  # guide points replace the escape
        if sensed:
            return SensedGuidedController(ctrl, spec, guide, mapper, scans, seed=args.seed)
        return GuidedController(ctrl, spec, guide)

    for k, paths in enumerate(args.policy):
        ctrls = [guided(OnnxController(p, spec, safety=safety, escape=escape,
                                           gain=gain)) for p in paths]
        groups.append((f"policy{k + 1}" if len(args.policy) > 1 else "policy", "onnx", ctrls,
                       info(ctrls)))
    for k, paths in enumerate(args.checkpoint):
        ctrls = [guided(CheckpointController(p, spec, safety=safety, escape=escape,
                                                 gain=gain))
                 for p in paths]
        groups.append((f"checkpoint{k + 1}" if len(args.checkpoint) > 1 else "checkpoint",
                       "checkpoint", ctrls, info(ctrls)))
    if args.apf:
        ctrl = ApfController(spec, parse_apf_gains(args.apf_gains), seed=args.seed)
        groups.append(("apf", "apf", [ctrl], {"apf_gains": ctrl.gains.to_dict()}))
    if args.planner:
        planner = PlannerController(spec, parse_overrides(PlannerConfig(), args.planner_options,
                                                          "--planner-options"))
        groups.append(("planner", "planner", [planner],
                       {"planner": planner.config.to_dict()}))
    if args.teacher:
        from mrnav_ros.sim.teacher import TeacherConfig

        config = parse_overrides(TeacherConfig(), args.teacher_options, "--teacher-options")
        if args.teacher_sensing == "map":
            teacher = TeacherController(spec, config, use_plan=args.teacher_plan)
        elif args.teacher_plan:
            raise SystemExit("mrnav-eval: --teacher-plan needs the map (--teacher-sensing map)")
        else:
            from mrnav_ros.evaluation.seen_teacher import SensedTeacherController

            teacher = SensedTeacherController(spec, config, sensing=args.teacher_sensing)
        groups.append(("teacher", "teacher", [teacher],
                       {"teacher": teacher.config.to_dict(), "plan": teacher.use_plan,
                        "sensing": args.teacher_sensing}))
    if args.names is not None:
        if len(args.names) != len(groups):
            raise SystemExit(f"mrnav-eval: --names has {len(args.names)} names for "
                             f"{len(groups)} methods")
        groups = [(n, k, c, i) for n, (_, k, c, i) in zip(args.names, groups)]
    for ctrls in (g[2] for g in groups):
        # Unique model names within a method: seed runs often share the file name
        # (run_seed1/policy.onnx, run_seed2/policy.onnx), so use the folder names then.
        names = [c.name for c in ctrls]
        parents = [Path(str(getattr(c, "path", ""))).parent.name for c in ctrls]
        if len(set(names)) < len(names) and len(set(parents)) == len(parents) and all(parents):
            for c, parent in zip(ctrls, parents):
                c.name = parent
        seen: dict[str, int] = {}
        for c in ctrls:
            seen[c.name] = seen.get(c.name, 0) + 1
            if seen[c.name] > 1:
                c.name = f"{c.name}_{seen[c.name]}"
    return groups


@console_main("mrnav-eval")
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mrnav-eval``; returns the process exit status."""
    args = build_parser().parse_args(argv)
    if not (args.policy or args.checkpoint or args.apf or args.planner or args.teacher):
        print("mrnav-eval: give --policy, --checkpoint, --apf, --planner and/or --teacher",
              file=sys.stderr)
        return 2
    if args.horizon < 1:
        print("mrnav-eval: --horizon must be >= 1", file=sys.stderr)
        return 2
    spec = TeamSpec.load(args.team_config)
    suites = list(dict.fromkeys(args.suite))
    scene_items = [s.strip() for s in args.scenes.split(",") if s.strip()] \
        if args.scenes else []
    if not suites and not scene_items:
        suites, scene_items = ["random100"], ["all"]
    scenes = prepare_scenes(spec, suites, scene_items, args.seed)
    try:
        noise = parse_overrides(SimNoise(), args.sim_noise, "--sim-noise")
        noise.check(spec)
        groups = _build_methods(args, spec)
    except (ValueError, RuntimeError, OSError) as exc:  # bad gains, model or checkpoint
        print(f"mrnav-eval: {exc}", file=sys.stderr)
        return 2
    command = "mrnav-eval " + " ".join(sys.argv[1:] if argv is None else list(argv))
    header = {"command": command, "seed": args.seed, "horizon": args.horizon,
              **({"sim_noise": dataclasses.asdict(noise)} if noise.enabled else {}),
              "scenes": {s: [sc.name for t, sc in scenes if t == s]
                         for s in dict.fromkeys(t for t, _ in scenes)}}
    print(f"mrnav-eval: {len(scenes)} scenes, horizon {args.horizon}, seed {args.seed}; "
          f"actions {ACTION_NOTE}")
    methods = []
    for name, kind, ctrls, info in groups:
        models = []
        for c in ctrls:
            start = time.perf_counter()
            episodes = run_episodes(c, scenes, spec, args.horizon, args.seed,
                                    noise if noise.enabled else None)
            print(f"  {name}/{c.name}: {len(episodes)} episodes in "
                  f"{time.perf_counter() - start:.1f} s")
            models.append(ModelResult(c.name, str(getattr(c, "path", "")) or None, episodes))
        methods.append(MethodResult(name, kind, models, info))
    write_results(args.out, methods, spec, header)
    if not args.no_figures:
        render_figures(args.out, methods, scenes, spec, args.curves)
    print(results_markdown(methods, spec, header))
    print(f"mrnav-eval: wrote {args.out / 'results.json'} and {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
