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
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.baselines.apf import ApfGains
from mrnav_ros.baselines.planner import PlannerConfig, PlannerController
from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.metrics import EpisodeRecord, efficiency_factors, summarize
from mrnav_ros.core.safety import parse_safety_choice
from mrnav_ros.core.scenarios import Scenario, load_scenario, named_scenarios
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.core.suites import SUITES, evaluation_suite
from mrnav_ros.evaluation.controllers import (
    ApfController,
    CheckpointController,
    GuidedController,
    OnnxController,
    TeacherController,
    TeamController,
    TeamState,
)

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
    "parse_overrides",
    "prepare_scenes",
    "run_episodes",
    "write_results",
]

METRICS: tuple[str, ...] = ("success_rate", "collision_rate", "timeout_rate", "connectivity",
                            "efficiency")
"""Metrics reported per scene set (keys of ``core.metrics.summarize``)."""
ACTION_NOTE = ("deterministic: learned policies act with the Gaussian mean (no sampling); the "
               "APF is a deterministic field (noise schema, if on, seeded by --seed); the "
               "planner tracks a fixed plan")
"""What the output says about how actions were chosen."""
NAMED_SET = "named"
"""Scene-set label of the named scenes."""


@dataclasses.dataclass(frozen=True)
class EpisodeResult:
    """One scene's episode under one model."""

    scene: str
    """Scenario name."""
    scene_set: str
    """``random100`` (or another suite name) or ``named``."""
    record: EpisodeRecord
    """What the metrics need (status, steps, start distance, violation sum)."""
    trajectory: np.ndarray
    """``(T'+1, N, 2)`` positions ``p_0 .. p_T'`` (float64 copy of the world's float32)."""
    episode_return: float
    """Undiscounted team return of the episode."""
    goal: np.ndarray
    """``(2,)`` the scene's goal."""
    seed: int | None = None
    """The ``--seed`` that drew the headings, where one run holds several (mrnav-eval-loop)."""

    def to_dict(self, spec: TeamSpec) -> dict[str, Any]:
        """JSON-ready summary of the episode (no trajectory)."""
        rec = self.record
        final = float(np.linalg.norm(self.trajectory[-1].mean(axis=0) - self.goal))
        speed, directness = efficiency_factors(self.trajectory, self.goal, spec)
        return {
            "scene": self.scene, "set": self.scene_set, "status": rec.status.name,
            "steps": rec.steps, "return": self.episode_return,
            "start_centroid_dist": rec.start_centroid_dist,
            "final_centroid_dist": final, "violation_sum": rec.violation_sum,
            "connectivity": rec.connectivity, "efficiency": rec.efficiency(spec),
            "centroid_speed": speed, "directness": directness,
            **({} if self.seed is None else {"seed": self.seed}),
        }


@dataclasses.dataclass
class ModelResult:
    """All episodes of one model (one ONNX file, checkpoint, or the APF)."""

    name: str
    path: str | None
    episodes: list[EpisodeResult]

    def metrics(self, spec: TeamSpec) -> dict[str, dict[str, Any]]:
        """``summarize`` per scene set (and ``all``)."""
        sets = list(dict.fromkeys(e.scene_set for e in self.episodes))  # run order
        out = {s: summarize([e.record for e in self.episodes if e.scene_set == s], spec)
               for s in sets}
        if len(sets) > 1:
            out["all"] = summarize([e.record for e in self.episodes], spec)
        return out


@dataclasses.dataclass
class MethodResult:
    """A method (one kind of controller) and its models (e.g. training seeds)."""

    name: str
    kind: str
    models: list[ModelResult]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def aggregate(self, spec: TeamSpec) -> dict[str, dict[str, dict[str, float]]]:
        """Per scene set and metric: mean/std/min/max/n over the models."""
        per_model = [m.metrics(spec) for m in self.models]
        sets = per_model[0].keys() if per_model else []
        return {s: {k: aggregate([pm[s][k] for pm in per_model]) for k in METRICS}
                for s in sets}


def aggregate(values: Sequence[float]) -> dict[str, float]:
    """Mean, population std, min and max over the finite values; ``n`` counts them."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(arr.mean()), "std": float(arr.std()), "min": float(arr.min()),
            "max": float(arr.max()), "n": int(arr.size)}


# --------------------------------------------------------------------------- running


def prepare_scenes(spec: TeamSpec, suites: Sequence[str], scenes: Sequence[str],
                   seed: int) -> list[tuple[str, Scenario]]:
    """The evaluation scenes ``(set, scenario)`` in run order, headings fixed from ``seed``.

    ``scenes`` holds named scene names or scenario file paths (``"all"`` = every named scene).
    A scenario that leaves its headings random gets ``default_rng(seed).uniform(-pi, pi, N)``
    draws, one scene after the other, so the starts do not depend on the model evaluated.
    """
    chosen: list[tuple[str, Scenario]] = []
    for suite in suites:
        chosen += [(suite, s) for s in evaluation_suite(suite, spec)]
    names: list[str] = []
    for item in scenes:
        names += list(named_scenarios()) if item == "all" else [item]
    chosen += [(NAMED_SET, load_scenario(n, spec)) for n in names]
    if not chosen:
        raise ValueError("no scenes to evaluate: give --suite and/or --scenes")
    rng = np.random.default_rng(seed)
    out = []
    for scene_set, sc in chosen:
        if sc.headings is None:
            sc = dataclasses.replace(sc, headings=rng.uniform(-math.pi, math.pi, sc.n_robots))
        out.append((scene_set, sc))
    return out


def run_episodes(controller: TeamController, scenes: Sequence[tuple[str, Scenario]],
                 spec: TeamSpec, horizon: int = 256, seed: int = 0) -> list[EpisodeResult]:
    """Run every scene once under ``controller`` in one batched world; return the episodes.

    The scenes must carry fixed headings (see :func:`prepare_scenes`). Each trajectory is the
    start followed by the world's positions after every step: ``StepOut.terminal_positions``
    (before the automatic reset, so an episode's last entry is where it ended).
    """
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    scenarios = [sc for _, sc in scenes]
    if any(sc.headings is None for sc in scenarios):
        raise ValueError("run_episodes: scenes need fixed headings (use prepare_scenes)")
    b = len(scenarios)
    world = BatchedWorld(spec, b, scenes=SceneSource.from_scenarios(scenarios, order="cycle"),
                         horizon=horizon, seed=seed)
    obs = world.reset(seed=seed)
    for i, sc in enumerate(scenarios):
        if not np.array_equal(world.positions[i], sc.starts.astype(np.float32)):
            raise RuntimeError(f"run_episodes: environment {i} did not start in scene "
                               f"{sc.name}")
    controller.reset(scenarios)
    paths: list[list[np.ndarray]] = [[world.positions[i].copy()] for i in range(b)]
    results: list[EpisodeResult | None] = [None] * b
    while any(r is None for r in results):
        actions = np.asarray(controller.act(obs, TeamState.from_world(world)))
        out = world.step(actions)
        records = dict(out.records())
        for i in range(b):
            if results[i] is not None:
                continue
            paths[i].append(out.terminal_positions[i])
            if out.done[i]:
                traj = np.asarray(paths[i], dtype=np.float64)
                results[i] = EpisodeResult(scenarios[i].name, scenes[i][0], records[i], traj,
                                           float(out.episode_return[i]),
                                           scenarios[i].goal.copy())
        obs = out.obs
    return [r for r in results if r is not None]


# --------------------------------------------------------------------------- output


def json_safe(value: Any) -> Any:
    """JSON-safe copy: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _fmt(stat: dict[str, float], several: bool, digits: int = 3) -> str:
    """``mean`` or ``mean +- std [min, max]`` for a table cell."""
    if stat["n"] == 0:
        return "n/a"
    text = f"{stat['mean']:.{digits}f}"
    if several:
        text += (f" ± {stat['std']:.{digits}f} "
                 f"[{stat['min']:.{digits}f}, {stat['max']:.{digits}f}]")
    return text


def results_markdown(methods: Sequence[MethodResult], spec: TeamSpec,
                     header: dict[str, Any]) -> str:
    """The result tables as Markdown (also printed to the console)."""
    lines = ["# mrnav-eval results", "",
             f"- command: `{header['command']}`",
             f"- actions: {ACTION_NOTE}",
             f"- horizon: {header['horizon']} steps ({header['horizon'] * spec.dt:g} s), "
             f"seed: {header['seed']} (headings of random-heading scenes)",
             "- success rate over all episodes; connectivity and efficiency over successful "
             "episodes only; with several models: mean ± std [min, max] over models"]
    for m in methods:
        if m.kind in ("onnx", "checkpoint"):
            sf = m.info.get("safety_filter")
            lines.append(f"- {m.name}: lidar safety filter (not in the paper) "
                         + ("off" if sf is None else json.dumps(sf, sort_keys=True)))
            gp = m.info.get("guide_points")
            lines.append(f"- {m.name}: guide points from a planner with the map (not the "
                         "learned method alone) "
                         + ("off" if gp is None else json.dumps(gp, sort_keys=True)))
        elif m.kind == "planner":
            lines.append(f"- {m.name}: centralized reference planner with the whole map, all "
                         "robots planned jointly before the first step (not a decentralized "
                         "method) " + json.dumps(m.info.get("planner"), sort_keys=True))
        elif m.kind == "teacher":
            lines.append(f"- {m.name}: map-aware distillation teacher, feedback on the whole "
                         "map" + (" along the reference planner's tracks" if m.info.get("plan")
                                  else "") + " (not a decentralized method) "
                         + json.dumps(m.info.get("teacher"), sort_keys=True))
    lines.append("")
    sets: list[str] = []
    for m in methods:
        for s in m.aggregate(spec):
            if s not in sets:
                sets.append(s)
    for s in sets:
        n_eps = {m.name: sum(e.scene_set == s for e in m.models[0].episodes) for m in methods}
        lines += [f"## {s}", "",
                  "| method | models | episodes | success rate | collision rate | timeout rate "
                  "| connectivity | efficiency |",
                  "|---|---|---|---|---|---|---|---|"]
        for m in methods:
            agg = m.aggregate(spec).get(s)
            if agg is None:
                continue
            several = len(m.models) > 1
            eps = n_eps[m.name] if s != "all" else len(m.models[0].episodes)
            cells = [_fmt(agg[k], several) for k in METRICS]
            lines.append(f"| {m.name} | {len(m.models)} | {eps} | " + " | ".join(cells) + " |")
        lines.append("")
    named = [(m, mod) for m in methods for mod in m.models
             if any(e.scene_set == NAMED_SET for e in mod.episodes)]
    if named:
        scenes = list(dict.fromkeys(e.scene for e in named[0][1].episodes
                                    if e.scene_set == NAMED_SET))
        lines += ["## named scenes (status, steps; with several heading draws: successes / "
                  "episodes, mean steps of the successes)", "",
                  "| method | model | " + " | ".join(scenes) + " |",
                  "|---|---|" + "---|" * len(scenes)]
        for m, mod in named:
            by_scene: dict[str, list[EpisodeResult]] = {}
            for e in mod.episodes:
                if e.scene_set == NAMED_SET:
                    by_scene.setdefault(e.scene, []).append(e)
            cells = [_scene_cell(by_scene.get(n, [])) for n in scenes]
            lines.append(f"| {m.name} | {mod.name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _scene_cell(episodes: Sequence[EpisodeResult]) -> str:
    """``STATUS (steps)`` of one episode; ``k/n SUCCESS (mean steps)`` of several."""
    if not episodes:
        return "-"
    if len(episodes) == 1:
        return f"{episodes[0].record.status.name} ({episodes[0].record.steps})"
    won = [e.record.steps for e in episodes if e.record.status.name == "SUCCESS"]
    return f"{len(won)}/{len(episodes)} SUCCESS" + (f" ({np.mean(won):.1f})" if won else "")


def write_results(out: Path, methods: Sequence[MethodResult], spec: TeamSpec,
                  header: dict[str, Any]) -> dict[str, Any]:
    """Write ``results.json`` and ``results.md`` into ``out``; return the JSON document."""
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {
        "tool": "mrnav-eval", **header, "deterministic": True, "actions": ACTION_NOTE,
        "metrics": list(METRICS), "team_spec": spec.to_dict(), "methods": [],
    }
    for m in methods:
        doc["methods"].append({
            "name": m.name, "kind": m.kind, **m.info,
            "aggregate": m.aggregate(spec),
            "models": [{"name": mod.name, "path": mod.path, "metrics": mod.metrics(spec),
                        "episodes": [e.to_dict(spec) for e in mod.episodes]}
                       for mod in m.models],
        })
    doc = json_safe(doc)
    (out / "results.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    (out / "results.md").write_text(results_markdown(methods, spec, header))
    return doc


def render_figures(out: Path, methods: Sequence[MethodResult],
                   scenes: Sequence[tuple[str, Scenario]], spec: TeamSpec,
                   curves: Sequence[str] = ()) -> list[Path]:
    """Trajectory figures of the named scenes, metric bar charts, training curves."""
    from mrnav_ros.core.figures import render_scene
    from mrnav_ros.evaluation import plots

    fig_dir = out / "figures"
    written: list[Path] = []
    by_name = {sc.name: sc for s, sc in scenes if s == NAMED_SET}
    for m in methods:
        guide = m.info.get("guide_points")
        for mod in m.models:
            for e in mod.episodes:
                if e.scene_set != NAMED_SET:
                    continue
                title = f"{m.name}: {e.scene} ({e.record.status.name}, {e.record.steps} steps)"
                stem = plots.safe_name(f"traj_{m.name}_{mod.name}_{e.scene}")
                plan = None
                if guide is not None:  # the guide points' path from the start, for reference
                    sc = by_name[e.scene]
                    plan = GuideField(sc, spec, GuideConfig(**guide)).path_from(
                        sc.start_centroid, length=math.inf)
                written.append(render_scene(fig_dir / f"{stem}.png", by_name[e.scene], spec,
                                            trajectory=e.trajectory, title=title, plan=plan))
    sets = list(dict.fromkeys(s for m in methods for s in m.aggregate(spec)))
    for s in sets:
        rows = [(m.name, m.aggregate(spec)[s]) for m in methods if s in m.aggregate(spec)]
        written.append(plots.metric_bars(fig_dir / f"metrics_{plots.safe_name(s)}.png", rows,
                                         title=f"{s}"))
    if curves:
        runs = plots.parse_curve_args(curves)
        written.append(plots.training_curves(fig_dir / "training_curves.png", runs))
    return written


# --------------------------------------------------------------------------- CLI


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
    parser.add_argument("--teacher", action="store_true",
                        help="evaluate the map-aware distillation teacher "
                        "(mrnav_ros.sim.teacher): the expert the student learns from, not a "
                        "method the robots run")
    parser.add_argument("--teacher-options", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override TeacherConfig fields (e.g. gain=1.2)")
    parser.add_argument("--teacher-plan", action="store_true",
                        help="the teacher follows the reference planner's tracks and goal "
                        "places instead of placing and routing the team itself")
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
    parser.add_argument("--guide-points", action="store_true",
                        help="learned policies head for guide points from a grid planner that "
                        "knows the map (mrnav_ros.core.guide; the paper's remedy for dead "
                        "ends, not its learned method) instead of the goal")
    parser.add_argument("--guide-lookahead", type=float, default=GuideConfig.lookahead,
                        metavar="M", help="path length to the guide point [m] "
                        "(default %(default)s)")
    parser.add_argument("--guide-margin", type=float, default=GuideConfig.margin, metavar="M",
                        help="clearance beyond R that the planned path keeps [m] "
                        "(default %(default)s)")
    parser.add_argument("--guide-no-line-of-sight", action="store_true",
                        help="take the guide point at the full lookahead even where it lies "
                        "behind a corner (GuideConfig.line_of_sight = False)")
    parser.add_argument("--safety-filter", default="model", metavar="MODE",
                        help="lidar safety filter behind the learned policies (not in the "
                        "paper; mrnav_ros.core.safety): 'model' = the one each model was "
                        "trained behind, if any (default); 'off'; or a margin in metres")
    return parser


def parse_overrides(defaults: Any, items: Sequence[str], flag: str) -> Any:
    """``KEY=VALUE`` overrides of a frozen dataclass (values typed by the field's default).

    A tuple field takes comma-separated numbers (``sides=1.1,1.4``), a bool field true/false
    or 1/0. Unknown keys and values of the wrong type raise ``ValueError`` naming ``flag``;
    the dataclass checks the rest.
    """
    fields = {f.name: getattr(defaults, f.name) for f in dataclasses.fields(defaults)}
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"{flag}: expected KEY=VALUE with KEY one of "
                             f"{sorted(fields)}, got {item!r}")
        kind = type(fields[key])
        try:
            if kind is tuple:
                changes[key] = tuple(float(x) for x in text.split(","))
            elif kind is bool:  # bool("false") would be True
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                changes[key] = text.lower() in ("true", "1")
            else:
                changes[key] = kind(text) if kind is not str else text
        except ValueError:
            raise ValueError(f"{flag}: {key} needs a {kind.__name__}, "
                             f"got {text!r}") from None
    return dataclasses.replace(defaults, **changes)


def parse_apf_gains(items: Sequence[str]) -> ApfGains:
    """``KEY=VALUE`` overrides of :class:`ApfGains` (values typed by the field's default)."""
    return parse_overrides(ApfGains(), items, "--apf-gains")


def _build_methods(args: argparse.Namespace, spec: TeamSpec) -> list[tuple[str, str, list[Any],
                                                                           dict[str, Any]]]:
    """(name, kind, controllers, info) per method, in policy/checkpoint/APF order."""
    groups: list[tuple[str, str, list[Any], dict[str, Any]]] = []
    safety = parse_safety_choice(args.safety_filter)

    guide = (GuideConfig(lookahead=args.guide_lookahead, margin=args.guide_margin,
                         line_of_sight=not args.guide_no_line_of_sight)
             if args.guide_points else None)

    def info(ctrls: list[Any]) -> dict[str, Any]:
        filters = [None if c.safety is None else c.safety.to_dict() for c in ctrls]
        return {"safety_filter": filters[0] if all(f == filters[0] for f in filters)
                else filters, "guide_points": None if guide is None else guide.to_dict()}

    def guided(ctrl: Any) -> Any:
        return ctrl if guide is None else GuidedController(ctrl, spec, guide)

    for k, paths in enumerate(args.policy):
        ctrls = [guided(OnnxController(p, spec, safety=safety)) for p in paths]
        groups.append((f"policy{k + 1}" if len(args.policy) > 1 else "policy", "onnx", ctrls,
                       info(ctrls)))
    for k, paths in enumerate(args.checkpoint):
        ctrls = [guided(CheckpointController(p, spec, safety=safety)) for p in paths]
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

        teacher = TeacherController(spec, parse_overrides(TeacherConfig(), args.teacher_options,
                                                          "--teacher-options"),
                                    use_plan=args.teacher_plan)
        groups.append(("teacher", "teacher", [teacher],
                       {"teacher": teacher.config.to_dict(), "plan": teacher.use_plan}))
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
        groups = _build_methods(args, spec)
    except (ValueError, RuntimeError, OSError) as exc:  # bad gains, model or checkpoint
        print(f"mrnav-eval: {exc}", file=sys.stderr)
        return 2
    command = "mrnav-eval " + " ".join(sys.argv[1:] if argv is None else list(argv))
    header = {"command": command, "seed": args.seed, "horizon": args.horizon,
              "scenes": {s: [sc.name for t, sc in scenes if t == s]
                         for s in dict.fromkeys(t for t, _ in scenes)}}
    print(f"mrnav-eval: {len(scenes)} scenes, horizon {args.horizon}, seed {args.seed}; "
          f"actions {ACTION_NOTE}")
    methods = []
    for name, kind, ctrls, info in groups:
        models = []
        for c in ctrls:
            start = time.perf_counter()
            episodes = run_episodes(c, scenes, spec, args.horizon, args.seed)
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
