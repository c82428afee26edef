"""What a ``mrnav-eval-loop`` run measured, summarised: the latency and the agreement table.

``latency_summary`` turns the policy nodes' tick statuses and the simulator's command-delay
histogram (collected per episode by ``evaluation.loop.run_loop_episode``) into percentiles and
histograms in simulated seconds; ``agreement_markdown`` puts the loop's episodes beside the
batched evaluator's on the same scenes and headings.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.evaluation.results import EpisodeResult

__all__ = ["agreement_markdown", "format_number", "latency_summary"]


def _percentiles(values: Sequence[float]) -> dict[str, Any]:
    arr = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"n": 0}
    q = np.percentile(arr, [0, 50, 90, 99, 100])
    return {"n": int(arr.size), "min": float(q[0]), "median": float(q[1]), "p90": float(q[2]),
            "p99": float(q[3]), "max": float(q[4]), "mean": float(arr.mean())}


def latency_summary(runs: Sequence[dict[str, Any]], dt_physics: float) -> dict[str, Any]:
    """Observation-to-command latency over episodes, in simulated seconds.

    ``scan_age`` / ``pose_age``: at each driving tick, tick time minus the stamp of the scan
    and of the oldest pose used. ``command_delay``: per command, physics steps from the last
    tick to its arrival at the simulator (times ``dt_physics``). ``total``: per driving tick,
    the scan's age plus the median command delay of that episode's robots.
    """
    scan, pose, total = [], [], []
    delays: Counter[int] = Counter()
    for run in runs:
        hist = _parse_hist(run["sim_status"].get("command_delay_steps", ""))
        delays.update(hist)
        median_delay = _hist_median(hist) * dt_physics
        for ticks in run["ticks"].values():
            for _, state, s_age, p_age in ticks:
                if state != "driving":
                    continue
                scan.append(s_age / 1e3)
                pose.append(p_age / 1e3)
                total.append(s_age / 1e3 + median_delay)
    return {"scan_age_s": _percentiles(scan), "pose_age_s": _percentiles(pose),
            "command_delay_steps": {str(k): v for k, v in sorted(delays.items())},
            "command_delay_s": _percentiles(
                [k * dt_physics for k, v in delays.items() for _ in range(v)]),
            "total_s": _percentiles(total),
            "scan_age_histogram_s": _histogram(scan), "total_histogram_s": _histogram(total)}


def _parse_hist(text: str) -> Counter[int]:
    from mrnav_ros.sim.lockstep import CommandDelays

    return Counter(CommandDelays.parse(text)) if text else Counter()


def _hist_median(hist: Counter[int]) -> float:
    if not hist:
        return 0.0
    values = sorted(hist.elements())
    return float(values[len(values) // 2])


def _histogram(values: Sequence[float]) -> dict[str, int]:
    """Counts per 0.05 s bin (``"0.10"`` = [0.075, 0.125))."""
    out: Counter[str] = Counter(f"{round(v / 0.05) * 0.05:.2f}" for v in values
                                if math.isfinite(v))
    return dict(sorted(out.items(), key=lambda kv: float(kv[0])))


def agreement_markdown(loop: Sequence[EpisodeResult], batched: Sequence[EpisodeResult],
                       spec: TeamSpec) -> tuple[str, list[dict[str, Any]]]:
    """Per scene: loop against batched success, collisions, efficiency and steps."""
    key = {(e.scene, e.seed): e for e in batched}
    rows = []
    for scene in dict.fromkeys(e.scene for e in loop):
        pairs = [(e, key.get((e.scene, e.seed))) for e in loop if e.scene == scene]
        pairs = [(a, b) for a, b in pairs if b is not None]
        if not pairs:
            continue

        def rate(eps: list[EpisodeResult], status: str) -> float:
            return sum(e.record.status.name == status for e in eps) / len(eps)

        def eff(eps: list[EpisodeResult]) -> float:
            vals = [e.record.efficiency(spec) for e in eps if e.record.status.name == "SUCCESS"]
            return float(np.mean(vals)) if vals else math.nan

        a = [p[0] for p in pairs]
        b = [p[1] for p in pairs]
        both = [(x, y) for x, y in pairs
                if x.record.status.name == y.record.status.name == "SUCCESS"]
        rows.append({
            "scene": scene, "episodes": len(pairs),
            "loop_success": rate(a, "SUCCESS"), "batched_success": rate(b, "SUCCESS"),
            "loop_collision": rate(a, "COLLISION"), "batched_collision": rate(b, "COLLISION"),
            "loop_efficiency": eff(a), "batched_efficiency": eff(b),
            "same_status": sum(x.record.status == y.record.status for x, y in pairs),
            "steps_diff_mean": (float(np.mean([x.record.steps - y.record.steps
                                               for x, y in both])) if both else math.nan),
            "steps_diff_max": (int(max(abs(x.record.steps - y.record.steps)
                                       for x, y in both)) if both else None),
        })
    lines = ["| scene | episodes | success loop / batched | collisions loop / batched | "
             "efficiency loop / batched | same outcome | steps loop - batched (both "
             "succeed: mean, max abs) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['episodes']} | {r['loop_success']:.2f} / "
            f"{r['batched_success']:.2f} | {r['loop_collision']:.2f} / "
            f"{r['batched_collision']:.2f} | {format_number(r['loop_efficiency'])} / "
            f"{format_number(r['batched_efficiency'])} | {r['same_status']}/{r['episodes']} | "
            f"{format_number(r['steps_diff_mean'], 2)}, {r['steps_diff_max']} |")
    if rows:
        n = sum(r["episodes"] for r in rows)
        ls = sum(r["loop_success"] * r["episodes"] for r in rows) / n
        bs = sum(r["batched_success"] * r["episodes"] for r in rows) / n
        same = sum(r["same_status"] for r in rows)
        lines.append(f"| all | {n} | {ls:.2f} / {bs:.2f} | | {format_number(eff(list(loop)))} / "
                     f"{format_number(eff(list(batched)))} | {same}/{n} | |")
    return "\n".join(lines) + "\n", rows


def format_number(value: float | None, digits: int = 3) -> str:
    """``value`` to ``digits`` decimals; "n/a" for None or a non-finite value."""
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"
