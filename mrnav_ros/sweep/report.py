"""Console script ``mrnav-sweep-report``: the paper's comparison figures from a sweep directory.

Usage::

    mrnav-sweep-report runs/sweep_paper --out docs/figures/sweep_paper

For every trial with a checkpoint, ``mrnav-eval --checkpoint`` of its selected checkpoint
(``best.pt``, else ``checkpoint.pt``) on each of the grid's ``eval.suites``, and
``mrnav-eval --apf`` / ``--planner`` on the same suites as references; every evaluation is
cached (``runs/<trial>/eval/<suite>/`` and ``references/<kind>_<suite>/`` in the sweep
directory, keyed by the checkpoint's size and time and the options), so a rerun evaluates only
what changed. Then, in ``--out``:

- ``convergence.png``: episode return and success rate over team-steps from each trial's
  ``progress.csv``, one curve per method (mean over seeds, min-max band),
  ``evaluation.plots.training_curves``;
- ``metrics_<suite>.png``: success, connectivity, efficiency (and collision, timeout) per
  method, bar = mean over seeds, error bar = std, dots = min and max, with the references as
  bars of their own (``evaluation.plots.metric_bars``);
- ``report.md`` (tables: per method with seed spread, per trial, the references, and the
  commands) and ``report.json`` (the same numbers).

Trials still running or never started are reported as they are (their last checkpoint).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mrnav_ros.console import console_main
from mrnav_ros.core.spec import ConfigError
from mrnav_ros.sweep.grid import Budget, Grid
from mrnav_ros.sweep.trial import (
    evaluate_reference,
    evaluate_run,
    last_progress,
    selected_checkpoint,
)

__all__ = ["REFERENCE_DIR", "TABLE_METRICS", "build_parser", "fmt_stat", "main", "make_report"]

REFERENCE_DIR = "references"
"""Cached reference evaluations in a sweep directory."""
TABLE_METRICS: tuple[tuple[str, str], ...] = (
    ("success_rate", "success"), ("connectivity", "connectivity"),
    ("efficiency", "efficiency"), ("collision_rate", "collision"), ("timeout_rate", "timeout"))
"""(metric key, column title) of the tables."""


def fmt_stat(stat: Mapping[str, Any], digits: int = 3) -> str:
    """``mean ± std [min, max]`` (``mean`` alone for one value, ``n/a`` for none)."""
    n = int(stat.get("n") or 0)
    if n == 0:
        return "n/a"
    text = f"{stat['mean']:.{digits}f}"
    if n > 1:
        text += f" ± {stat['std']:.{digits}f} [{stat['min']:.{digits}f}, {stat['max']:.{digits}f}]"
    return text


def _value(metrics: Mapping[str, Any], key: str) -> float:
    """A metric as a float (NaN when missing)."""
    value = metrics.get(key)
    return math.nan if value is None else float(value)


def make_report(sweep_dir: str | Path, out: str | Path, suites: Sequence[str] | None = None,
                references: bool = True, log: Any = print) -> dict[str, Any]:
    """Evaluate (cached), draw the figures and write report.md/report.json; return the data."""
    from mrnav_ros.evaluation import plots
    from mrnav_ros.evaluation.results import aggregate
    from mrnav_ros.sweep.run import load_sweep

    sweep_dir, out = Path(sweep_dir).resolve(), Path(out)
    grid, meta = load_sweep(sweep_dir)
    workdir = Path(meta.get("workdir", Path.cwd()))
    suites = list(suites or grid.eval.suites)
    several = len(grid.budgets) > 1
    started = time.perf_counter()

    trials: list[dict[str, Any]] = []
    for t in grid.trials():
        run_dir = sweep_dir / "runs" / t.name
        row: dict[str, Any] = {"name": t.name, "method": t.method, "seed": t.seed,
                               "group": t.group(several), "budget": t.budget.to_dict(),
                               "run_dir": str(run_dir), "progress": last_progress(run_dir),
                               "checkpoint": None, "metrics": {}}
        ckpt = selected_checkpoint(run_dir, grid.eval.checkpoint)
        if ckpt is None:
            log(f"mrnav-sweep-report: {t.name}: no checkpoint yet, left out")
            trials.append(row)
            continue
        row["checkpoint"] = ckpt.name
        for suite in suites:
            metrics, _, cached = evaluate_run(run_dir, suite, grid.eval, workdir, t.name)
            row["metrics"][suite] = metrics
            log(f"mrnav-sweep-report: {t.name} ({ckpt.name}) {suite}: success "
                f"{_value(metrics, 'success_rate'):.3f}" + (" (cached)" if cached else ""))
        trials.append(row)

    refs: dict[str, dict[str, Any]] = {}
    if references:
        for kind in grid.eval.references:
            refs[kind] = {}
            for suite in suites:
                metrics, cached = evaluate_reference(kind, suite, grid.eval,
                                                     sweep_dir / REFERENCE_DIR, workdir)
                refs[kind][suite] = metrics
                log(f"mrnav-sweep-report: {kind} {suite}: success "
                    f"{_value(metrics, 'success_rate'):.3f}" + (" (cached)" if cached else ""))

    groups = list(dict.fromkeys(r["group"] for r in trials))
    methods: dict[str, dict[str, Any]] = {}
    for g in groups:
        rows = [r for r in trials if r["group"] == g and r["metrics"]]
        methods[g] = {"trials": [r["name"] for r in rows], "suites": {
            s: {k: aggregate([_value(r["metrics"][s], k) for r in rows])
                for k, _ in TABLE_METRICS} for s in suites}}

    figures: list[str] = []
    curves = {g: [Path(r["run_dir"]) / "progress.csv" for r in trials if r["group"] == g
                  and (Path(r["run_dir"]) / "progress.csv").is_file()] for g in groups}
    curves = {g: files for g, files in curves.items() if files}
    if curves:
        figures.append(str(plots.training_curves(out / "convergence.png", curves)))
    for s in suites:
        bars = [(g, methods[g]["suites"][s]) for g in groups if methods[g]["trials"]]
        bars += [(f"{kind} (ref)", {k: aggregate([_value(m[s], k)]) for k, _ in TABLE_METRICS})
                 for kind, m in refs.items()]
        if bars:
            figures.append(str(plots.metric_bars(
                out / f"metrics_{plots.safe_name(s)}.png", bars,
                title=f"{s}: mean over seeds, error bar std, dots min/max")))

    doc = {"sweep_dir": str(sweep_dir), "grid": grid.to_dict(), "suites": suites,
           "methods": methods, "trials": trials, "references": refs,
           "figures": [Path(f).name for f in figures],
           "command": "mrnav-sweep-report " + " ".join(sys.argv[1:])}
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(_json_safe(doc), indent=2) + "\n")
    (out / "report.md").write_text(report_markdown(doc, grid, meta))
    log(f"mrnav-sweep-report: wrote {out / 'report.md'} and {len(figures)} figures in "
        f"{time.perf_counter() - started:.1f} s")
    return doc


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _budget_text(b: Budget) -> str:
    """``3600 s`` / ``2000000 team-steps`` / both."""
    parts = ([f"{b.time_budget:g} s"] if b.time_budget is not None else []) + \
        ([f"{b.total_steps} team-steps"] if b.total_steps is not None else [])
    return " or ".join(parts)


def report_markdown(doc: Mapping[str, Any], grid: Grid, meta: Mapping[str, Any]) -> str:
    """The report's markdown: method tables with seed spread, trials, references, commands."""
    suites = doc["suites"]
    ev = grid.eval
    sweep_cmd = " ".join(meta.get("command", ["mrnav-sweep", "GRID"]))
    lines = [f"# Sweep `{grid.name}`", "",
             f"- sweep: `{sweep_cmd}` (in `{meta.get('workdir', '.')}`)",
             f"- report: `{doc['command']}`",
             f"- trials: {', '.join(grid.methods)} x seeds {list(grid.seeds)}; budget per trial: "
             + "; ".join(_budget_text(b) for b in grid.budgets),
             f"- mrnav-train options: `{json.dumps(grid.train, sort_keys=True)}`"
             + (f", per method `{json.dumps(grid.method_train, sort_keys=True)}`"
                if grid.method_train else ""),
             f"- evaluation: `mrnav-eval --checkpoint RUN/<best.pt|checkpoint.pt> --suite SUITE "
             f"--horizon {ev.horizon} --safety-filter {ev.safety_filter}` per trial; references "
             f"`mrnav-eval --apf|--planner --suite SUITE --horizon {ev.horizon}`",
             "- success over all episodes; connectivity and efficiency over successful episodes; "
             "per method: mean ± std [min, max] over seeds (population std)", ""]
    for s in suites:
        lines += [f"## {s}", "",
                  "| method | seeds | " + " | ".join(t for _, t in TABLE_METRICS) + " |",
                  "|---|---|" + "---|" * len(TABLE_METRICS)]
        for g, m in doc["methods"].items():
            if not m["trials"]:
                continue
            lines.append(f"| {g} | {len(m['trials'])} | " + " | ".join(
                fmt_stat(m["suites"][s][k]) for k, _ in TABLE_METRICS) + " |")
        for kind, ref in doc["references"].items():
            lines.append(f"| {kind} (reference) | - | " + " | ".join(
                "n/a" if ref[s].get(k) is None else f"{float(ref[s][k]):.3f}"
                for k, _ in TABLE_METRICS) + " |")
        lines.append("")
    lines += ["## Trials", "",
              "| trial | checkpoint | iterations | team-steps | training time [s] | "
              + " | ".join(f"{s} success" for s in suites) + " |",
              "|---|---|---|---|---|" + "---|" * len(suites)]
    for r in doc["trials"]:
        p = r["progress"]

        def num(key: str, fmt: str = ".0f") -> str:
            return "-" if key not in p else format(p[key], fmt)

        cells = ["-" if s not in r["metrics"] else f"{_value(r['metrics'][s], 'success_rate'):.3f}"
                 for s in suites]
        lines.append(f"| {r['name']} | {r['checkpoint'] or '-'} | {num('iteration')} | "
                     f"{num('global_step')} | {num('train_time_s')} | " + " | ".join(cells) + " |")
    if doc["figures"]:
        lines += ["", "## Figures", ""] + [f"- `{f}`" for f in doc["figures"]]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """The ``mrnav-sweep-report`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="mrnav-sweep-report", description=__doc__.split("\n")[0],
        epilog=__doc__.split("\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep_dir", type=Path, help="a directory written by mrnav-sweep")
    parser.add_argument("--out", type=Path, required=True, help="figures and tables folder")
    parser.add_argument("--suites", nargs="+", default=None,
                        help="suites to evaluate (default: the grid's eval.suites)")
    parser.add_argument("--no-references", action="store_true",
                        help="leave out the APF and planner references")
    return parser


@console_main("mrnav-sweep-report")
def main(argv: list[str] | None = None) -> int:
    """Run ``mrnav-sweep-report``; returns the exit status (2 on a bad sweep directory)."""
    args = build_parser().parse_args(argv)
    try:
        make_report(args.sweep_dir, args.out, args.suites, references=not args.no_references)
    except (ConfigError, FileNotFoundError, RuntimeError) as exc:
        print(f"mrnav-sweep-report: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
