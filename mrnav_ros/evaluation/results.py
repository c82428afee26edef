"""The evaluator's results: episodes, models and methods, and the files they are written to.

``mrnav-eval`` (:mod:`mrnav_ros.evaluation.evaluate`) and ``mrnav-eval-loop`` both fill these
types and write them with :func:`write_results`, so their ``results.json`` / ``results.md``
compare scene by scene: :class:`EpisodeResult` is one scene's episode under one model,
:class:`ModelResult` a model's episodes, :class:`MethodResult` a method's models (e.g. seeds),
aggregated per scene set and metric by :func:`aggregate`. :func:`render_figures` draws the
trajectories of the named scenes and the metric bars.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.core.guide import GuideConfig, GuideField
from mrnav_ros.core.metrics import (
    TRAP_DISTANCE,
    TRAP_MOTION,
    TRAP_WINDOW,
    EpisodeStatus,
    is_trapped,
    summarize,
)
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import NAMED_SET, EpisodeResult

__all__ = ["ACTION_NOTE", "METRICS", "NAMED_SET", "EpisodeResult", "MethodResult",
           "ModelResult", "aggregate", "filter_interventions", "json_safe", "render_figures",
           "results_markdown", "write_results"]

METRICS: tuple[str, ...] = ("success_rate", "collision_rate", "timeout_rate", "connectivity",
                            "efficiency", "filter_interventions")
"""Metrics reported per scene set: the keys of ``core.metrics.summarize``, and the share of the
robots' decisions whose command the safety filter changed by more than
``core.safety.INTERVENTION`` (:func:`filter_interventions`; NaN without a filter)."""
ACTION_NOTE = ("deterministic: learned policies act with the Gaussian mean (no sampling); the "
               "APF is a deterministic field (noise schema, if on, seeded by --seed); the "
               "planner tracks a fixed plan")
"""What the output says about how actions were chosen."""
@dataclasses.dataclass
class ModelResult:
    """All episodes of one model (one ONNX file, checkpoint, or the APF)."""

    name: str
    path: str | None
    episodes: list[EpisodeResult]

    def metrics(self, spec: TeamSpec) -> dict[str, dict[str, Any]]:
        """``summarize`` and :func:`filter_interventions` per scene set (and ``all``)."""
        sets = list(dict.fromkeys(e.scene_set for e in self.episodes))  # run order
        groups = {s: [e for e in self.episodes if e.scene_set == s] for s in sets}
        if len(sets) > 1:
            groups["all"] = list(self.episodes)
        return {s: {**summarize([e.record for e in eps], spec),
                    "filter_interventions": filter_interventions(eps)}
                for s, eps in groups.items()}


def filter_interventions(episodes: Sequence[EpisodeResult]) -> float:
    """The share of the robots' decisions in ``episodes`` that the safety filter changed.

    Over every decision of every episode that counted them (the learned controllers behind a
    filter report ``filter_decisions`` and ``filter_interventions``); NaN when none did.
    """
    decided = changed = 0
    for e in episodes:
        extra = e.extra or {}
        decided += int(extra.get("filter_decisions", 0))
        changed += int(extra.get("filter_interventions", 0))
    return changed / decided if decided else math.nan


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
             "episodes only; filter interventions: the share of robot decisions whose command "
             "the safety filter changed by more than 0.05 m/s; with several models: "
             "mean ± std [min, max] over models"]
    if header.get("sim_noise"):
        noisy = {k: v for k, v in header["sim_noise"].items() if v}
        lines.append("- sim noise (a robustness run, not the protocol): "
                     + json.dumps(noisy, sort_keys=True))
    for m in methods:
        if m.kind in ("onnx", "checkpoint"):
            sf = m.info.get("safety_filter")
            lines.append(f"- {m.name}: lidar safety filter (not in the paper) "
                         + ("off" if sf is None else json.dumps(sf, sort_keys=True)))
            gp = m.info.get("guide_points")
            lines.append(f"- {m.name}: guide points from a planner with the map or the "
                         "team's sensed map (not the learned method alone) "
                         + ("off" if gp is None else json.dumps(gp, sort_keys=True)))
            se = m.info.get("stall_escape")
            lines.append(f"- {m.name}: map-free stall escape (not in the paper) "
                         + ("off" if se is None else json.dumps(se, sort_keys=True)))
            cg = m.info.get("command_gain", 1.0)
            lines.append(f"- {m.name}: command gain for this team size (not in the paper) "
                         + json.dumps(cg))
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
                  "| connectivity | efficiency | filter interventions |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for m in methods:
            agg = m.aggregate(spec).get(s)
            if agg is None:
                continue
            several = len(m.models) > 1
            eps = n_eps[m.name] if s != "all" else len(m.models[0].episodes)
            cells = [_fmt(agg[k], several) for k in METRICS]
            lines.append(f"| {m.name} | {len(m.models)} | {eps} | " + " | ".join(cells) + " |")
        lines.append("")
        for m in methods:
            timeouts = [e for mod in m.models for e in mod.episodes
                        if (s == "all" or e.scene_set == s)
                        and e.record.status == EpisodeStatus.TIMEOUT]
            if timeouts:
                trapped = sum(is_trapped(e.trajectory, e.goal) for e in timeouts)
                lines.append(f"- {m.name}: {trapped} of {len(timeouts)} timeouts trapped "
                             f"(ended over {TRAP_DISTANCE:g} m from the goal with under "
                             f"{TRAP_MOTION:g} m of net centroid motion in the last "
                             f"{TRAP_WINDOW} steps)")
        if lines[-1] != "":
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
                    fields = {f.name for f in dataclasses.fields(GuideConfig)}
                    config = GuideConfig(**{k: v for k, v in guide.items() if k in fields})
                    plan = GuideField(sc, spec, config).path_from(sc.start_centroid,
                                                                  length=math.inf)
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
