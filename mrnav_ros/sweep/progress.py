"""Sweep progress: trials done, running and pending, and the best selection score so far.

:class:`SweepProgress` is a Ray Tune callback of ``mrnav-sweep``. On every trial start, end or
error (and at most every ``interval_s`` seconds on results) it prints one line such as::

    mrnav-sweep: 3/9 done, 2 running, 4 pending, 0 errored; best validation200 success 0.735
    (joint_s2, evaluated); best in training 0.740 (mappo_s1)

and rewrites ``SWEEP_DIR/status.json`` with every trial's state and last reported metrics.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from ray.tune import Callback

__all__ = ["STATUS_NAME", "SweepProgress", "summarize_trials"]

STATUS_NAME = "status.json"
"""The sweep's progress file in SWEEP_DIR."""


def _finite(value: Any) -> float | None:
    """``value`` as a finite float, else None."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def summarize_trials(rows: list[dict[str, Any]], total: int | None = None) -> dict[str, Any]:
    """Counts by state and the best trials, from ``{"name", "status", "result"}`` rows.

    ``total``: the grid's trial count; trials that Tune has not created yet (it creates them
    as slots free up) count as pending.

    The best evaluated trial has the highest ``select_success_rate`` (then
    ``select_efficiency``) among trials that finished; the best in training has the highest
    in-training validation success (``val_success``, when the trainer validates).
    """
    counts = {"done": 0, "running": 0, "pending": 0, "errored": 0}
    state = {"TERMINATED": "done", "RUNNING": "running", "ERROR": "errored"}
    best: tuple[float, float, str] | None = None
    best_train: tuple[float, str] | None = None
    for row in rows:
        counts[state.get(row["status"], "pending")] += 1
        result = row.get("result") or {}
        success = _finite(result.get("select_success_rate"))
        if result.get("phase") == "done" and success is not None:
            key = (success, _finite(result.get("select_efficiency")) or -math.inf, row["name"])
            if best is None or key[:2] > best[:2]:
                best = key
        val = _finite(result.get("val_success"))
        if val is not None and (best_train is None or val > best_train[0]):
            best_train = (val, row["name"])
    total = max(len(rows), total or 0)
    counts["pending"] += total - len(rows)
    return {**counts, "total": total,
            "best": None if best is None else {"trial": best[2], "success_rate": best[0],
                                               "efficiency": _finite(best[1])},
            "best_in_training": None if best_train is None
            else {"trial": best_train[1], "val_success": best_train[0]}}


class SweepProgress(Callback):
    """Prints progress lines and writes ``status.json`` (see the module docstring)."""

    def __init__(self, sweep_dir: str, select: str, interval_s: float = 30.0,
                 total: int | None = None) -> None:
        self.sweep_dir = str(sweep_dir)
        self.total = total
        self.select = select
        self.interval_s = float(interval_s)
        self._last_print = 0.0

    def _rows(self, trials: list[Any], changed: Any = None,
              status: str | None = None) -> list[dict[str, Any]]:
        rows = []
        for t in trials:
            run = t.config.get("run", {})
            name = run.get("trial", {}).get("name", t.trial_id)
            result = {k: v for k, v in (t.last_result or {}).items()
                      if k in ("phase", "iteration", "global_step", "train_time_s",
                               "train_success", "val_success", "resumed", "checkpoint",
                               "eval_cached")
                      or k.startswith("select_")}
            rows.append({"name": name, "status": status if t is changed and status else t.status,
                         "run_dir": run.get("run_dir"),
                         "result": result})
        return rows

    def line(self, summary: dict[str, Any]) -> str:
        """The progress line for ``summary`` (:func:`summarize_trials`)."""
        text = (f"mrnav-sweep: {summary['done']}/{summary['total']} done, "
                f"{summary['running']} running, {summary['pending']} pending, "
                f"{summary['errored']} errored")
        best = summary["best"]
        text += (f"; best {self.select} success {best['success_rate']:.3f} "
                 f"({best['trial']}, evaluated)" if best else f"; no {self.select} result yet")
        if summary["best_in_training"]:
            b = summary["best_in_training"]
            text += f"; best in training {b['val_success']:.3f} ({b['trial']})"
        return text

    def _update(self, trials: list[Any], force: bool, changed: Any = None,
                status: str | None = None) -> None:
        now = time.monotonic()
        rows = self._rows(trials, changed, status)
        summary = summarize_trials(rows, getattr(self, "total", None))
        doc = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "select": self.select,
               **summary, "trials": rows}
        path = Path(self.sweep_dir) / STATUS_NAME
        tmp = path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
            os.replace(tmp, path)
        except OSError as exc:  # progress must never stop the sweep
            print(f"mrnav-sweep: cannot write {path}: {exc}", file=sys.stderr)
        if force or now - self._last_print >= self.interval_s:
            self._last_print = now
            print(self.line(summary), flush=True)

    def on_trial_start(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
        """A trial started (or restarted after a restore)."""
        self._update(trials, force=True)

    def on_trial_result(self, iteration: int, trials: list[Any], trial: Any,
                        result: dict[str, Any], **info: Any) -> None:
        """A trial reported progress (or its final evaluation)."""
        self._update(trials, force=result.get("phase") == "done")

    def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any,
                          **info: Any) -> None:
        """A trial finished (Tune may not have marked it TERMINATED yet)."""
        self._update(trials, force=True, changed=trial, status="TERMINATED")

    def on_trial_error(self, iteration: int, trials: list[Any], trial: Any,
                       **info: Any) -> None:
        """A trial failed (mrnav-train or mrnav-eval exited non-zero)."""
        self._update(trials, force=True, changed=trial, status="ERROR")

    def on_experiment_end(self, trials: list[Any], **info: Any) -> None:
        """The sweep ended (all trials done or errored)."""
        self._update(trials, force=True)
