"""One sweep trial: ``mrnav-train`` in its own run directory, then ``mrnav-eval`` of its pick.

:func:`run_trial` is what Ray Tune runs per trial. It starts ``mrnav-train`` as a subprocess
(fresh, or ``--resume`` when the run directory already holds ``checkpoint.pt``), appends its
output to ``<run_dir>/train.log``, reports the last row of ``progress.csv`` to Tune while it
runs and, when training has ended, evaluates the selected checkpoint on the grid's selection
suite with ``mrnav-eval`` (:func:`evaluate_run`). Nothing here imports torch or the trainer.

Evaluations are cached: ``<run_dir>/eval/<suite>/`` holds ``mrnav-eval``'s ``results.json``
and ``key.json`` (the checkpoint's size and modification time and the evaluation options); a
second call with the same key reads the results instead of evaluating again.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mrnav_ros.sweep.grid import CHECKPOINT_FILES, EvalSpec, Trial, console_script

__all__ = [
    "EVAL_DIR",
    "LOG_NAME",
    "TRAINED_NAME",
    "eval_request",
    "evaluate_reference",
    "evaluate_run",
    "last_progress",
    "model_metrics",
    "reference_request",
    "run_cached_eval",
    "run_trial",
    "selected_checkpoint",
    "thread_env",
]

LOG_NAME = "train.log"
"""The trial's ``mrnav-train`` output (appended across resumes) in its run directory."""
TRAINED_NAME = "sweep_trained.json"
"""Written in the run directory when ``mrnav-train`` has finished the trial's budget; a trial
that Tune runs again after a restore then goes straight to its (cached) evaluation."""
EVAL_DIR = "eval"
"""Folder of the cached evaluations in a run directory."""
PROGRESS_KEYS = {"iteration": "iteration", "global_step": "global_step",
                 "time/elapsed": "train_time_s", "charts/success_rate": "train_success",
                 "charts/episode_return": "train_return", "val_success": "val_success"}
"""progress.csv columns reported to Tune while training (column -> metric name)."""


def selected_checkpoint(run_dir: str | Path, which: str = "best") -> Path | None:
    """The run's checkpoint that ``eval.checkpoint`` (``which``) selects, or None.

    ``best``: the first of :data:`~mrnav_ros.sweep.grid.CHECKPOINT_FILES` that exists;
    ``last``: ``checkpoint.pt``.
    """
    for name in CHECKPOINT_FILES if which == "best" else CHECKPOINT_FILES[-1:]:
        path = Path(run_dir) / name
        if path.is_file():
            return path
    return None


def last_progress(run_dir: str | Path) -> dict[str, float]:
    """The last row of ``progress.csv`` as Tune metrics (empty when there is none yet).

    ``val_success`` is the best in-training validation200 success so far, if the trainer
    validates (``--eval-every``); rows without it are skipped for that column.
    """
    path = Path(run_dir) / "progress.csv"
    if not path.is_file():
        return {}
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, csv.Error):
        return {}
    out: dict[str, float] = {}
    for row in reversed(rows):  # the last complete row (the trainer may be writing one)
        if row and all(row.get(k) not in (None, "") for k in ("iteration", "global_step")):
            for column, key in PROGRESS_KEYS.items():
                if column == "val_success":
                    continue
                try:
                    value = float(row.get(column) or "nan")
                except ValueError:
                    value = math.nan
                if math.isfinite(value):
                    out[key] = value
            break
    vals = []
    for row in rows:
        try:
            vals.append(float(row.get("val_success") or "nan"))
        except ValueError:
            pass
    vals = [v for v in vals if math.isfinite(v)]
    if vals:
        out["val_success"] = max(vals)
    return out


def thread_env(threads: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default os.environ) with torch/OpenMP/BLAS/numba limited to ``threads``."""
    env = dict(os.environ if base is None else base)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                "NUMBA_NUM_THREADS"):
        env[key] = str(threads)
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when the thread that started it dies (no orphans)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _run_logged(cmd: Sequence[str], log: Path, cwd: str | Path, env: Mapping[str, str],
                poll: Any = None, poll_s: float = 5.0) -> int:
    """Run ``cmd`` with output appended to ``log``; call ``poll()`` every ``poll_s`` s."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as out:
        out.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} $ {' '.join(cmd)}\n")
        out.flush()
        proc = subprocess.Popen(list(cmd), cwd=str(cwd), env=dict(env), stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                preexec_fn=_die_with_parent)
        try:
            while True:
                try:
                    rc = proc.wait(timeout=poll_s)
                    break
                except subprocess.TimeoutExpired:
                    if poll is not None:
                        poll()
        finally:
            if proc.poll() is None:  # the trial was stopped (Tune, Ctrl-C): stop the child
                proc.terminate()
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return rc


def _tail(path: Path, lines: int = 20) -> str:
    """The last ``lines`` lines of a text file."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def model_metrics(results: Mapping[str, Any], suite: str) -> dict[str, Any]:
    """The first model's metrics on ``suite`` from an ``mrnav-eval`` results.json document."""
    return dict(results["methods"][0]["models"][0]["metrics"][suite])


def run_cached_eval(out: Path, args: Sequence[str], key: Mapping[str, Any], cwd: str | Path,
                    env: Mapping[str, str] | None = None) -> tuple[dict[str, Any], bool]:
    """``mrnav-eval ARGS --out OUT`` unless ``OUT/key.json`` equals ``key``.

    Returns the results.json document and whether it came from the cache.
    """
    key_path, results_path = out / "key.json", out / "results.json"
    want = json.loads(json.dumps(dict(key)))
    if key_path.is_file() and results_path.is_file():
        try:
            if json.loads(key_path.read_text()) == want:
                return json.loads(results_path.read_text()), True
        except (OSError, ValueError):
            pass
    key_path.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    cmd = [*console_script("mrnav-eval"), *args, "--out", str(out), "--no-figures"]
    log = out / "eval.log"
    log.unlink(missing_ok=True)
    rc = _run_logged(cmd, log, cwd, env if env is not None else os.environ, poll_s=5.0)
    if rc != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {rc}:\n{_tail(log)}")
    doc = json.loads(results_path.read_text())
    key_path.write_text(json.dumps(want, indent=2) + "\n")
    return doc, False


def eval_request(run_dir: str | Path, suite: str, spec: EvalSpec,
                 name: str | None = None) -> tuple[list[str], dict[str, Any]]:
    """``mrnav-eval`` arguments and cache key for the run's selected checkpoint on ``suite``."""
    run_dir = Path(run_dir).resolve()
    ckpt = selected_checkpoint(run_dir, spec.checkpoint)
    if ckpt is None:
        raise FileNotFoundError(f"{run_dir}: no {' or '.join(CHECKPOINT_FILES)} to evaluate")
    stat = ckpt.stat()
    args = ["--checkpoint", str(ckpt), "--names", name or run_dir.name, "--suite", suite,
            "--horizon", str(spec.horizon), "--safety-filter", spec.safety_filter]
    key = {"checkpoint": ckpt.name, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns,
           "args": args[2:]}
    return args, key


def evaluate_run(run_dir: str | Path, suite: str, spec: EvalSpec, cwd: str | Path,
                 name: str | None = None,
                 env: Mapping[str, str] | None = None) -> tuple[dict[str, Any], Path, bool]:
    """``mrnav-eval --checkpoint`` of the run's selected checkpoint on ``suite`` (cached).

    Returns (metrics of ``suite``, the checkpoint evaluated, whether from the cache).
    """
    run_dir = Path(run_dir).resolve()
    args, key = eval_request(run_dir, suite, spec, name)
    doc, cached = run_cached_eval(run_dir / EVAL_DIR / suite, args, key, cwd, env)
    return model_metrics(doc, suite), Path(args[1]), cached


def reference_request(kind: str, suite: str, spec: EvalSpec) -> tuple[list[str], dict[str, Any]]:
    """``mrnav-eval`` arguments and cache key of reference ``kind`` (apf, planner)."""
    args = [f"--{kind}", "--suite", suite, "--horizon", str(spec.horizon)]
    return args, {"args": args}


def evaluate_reference(kind: str, suite: str, spec: EvalSpec, cache_dir: str | Path,
                       cwd: str | Path,
                       env: Mapping[str, str] | None = None) -> tuple[dict[str, Any], bool]:
    """``mrnav-eval --apf`` or ``--planner`` on ``suite`` (cached under ``cache_dir``)."""
    args, key = reference_request(kind, suite, spec)
    doc, cached = run_cached_eval(Path(cache_dir) / f"{kind}_{suite}", args, key, cwd, env)
    return model_metrics(doc, suite), cached


def run_trial(config: dict[str, Any]) -> None:
    """Ray Tune function trainable: one trial of the sweep.

    A run directory without ``checkpoint.pt`` starts afresh (a ``progress.csv`` or ``tb/`` left
    by a run killed before its first checkpoint is removed); one with it is resumed; one whose
    :data:`TRAINED_NAME` names the trial's budget is not trained again.

    ``config["run"]`` (or ``config`` itself) holds ``trial`` (:meth:`Trial.to_dict`),
    ``run_dir``, ``workdir`` (the directory mrnav-train runs in, so relative paths in the grid
    mean what they meant where ``mrnav-sweep`` started), ``eval`` (:meth:`EvalSpec.to_dict`)
    and ``poll_s``. Raises if ``mrnav-train`` fails, which marks the trial errored.
    """
    from ray import tune

    config = config.get("run", config)
    trial = Trial.from_dict(config["trial"])
    spec = EvalSpec(**{k: tuple(v) if isinstance(v, list) else v
                       for k, v in config["eval"].items()})
    run_dir = Path(config["run_dir"])
    workdir = config["workdir"]
    run_dir.mkdir(parents=True, exist_ok=True)
    env = thread_env(trial.torch_threads)
    trained = run_dir / TRAINED_NAME
    done = trained.is_file() and json.loads(trained.read_text()).get("budget") \
        == trial.budget.to_dict() and (run_dir / "checkpoint.pt").is_file()
    resume = (run_dir / "checkpoint.pt").is_file()
    if not done:
        if not resume:  # killed before its first checkpoint: nothing to resume, start clean
            (run_dir / "progress.csv").unlink(missing_ok=True)
            shutil.rmtree(run_dir / "tb", ignore_errors=True)
        _train(trial, run_dir, workdir, env, resume, float(config.get("poll_s", 10.0)))
        trained.write_text(json.dumps({"budget": trial.budget.to_dict(),
                                       "time": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n")
    metrics, ckpt, cached = evaluate_run(run_dir, spec.select, spec, workdir, trial.name, env)
    final = {**last_progress(run_dir), "phase": "done", "resumed": int(resume),
             "checkpoint": ckpt.name, "eval_cached": int(cached)}
    for key in ("success_rate", "collision_rate", "timeout_rate", "connectivity", "efficiency"):
        value = metrics.get(key)
        final[f"select_{key}"] = math.nan if value is None else float(value)
    tune.report(final)


def _train(trial: Trial, run_dir: Path, workdir: str | Path, env: Mapping[str, str],
           resume: bool, poll_s: float) -> None:
    """``mrnav-train`` (fresh or ``--resume``), its progress reported to Tune; raise on failure."""
    from ray import tune

    cmd = [*console_script("mrnav-train"), *trial.train_argv(run_dir, resume=resume)]
    last: dict[str, float] = {}

    def report_progress() -> None:
        row = last_progress(run_dir)
        if row and row != last:
            last.clear()
            last.update(row)
            tune.report({**row, "phase": "train", "resumed": int(resume)})

    log = run_dir / LOG_NAME
    rc = _run_logged(cmd, log, workdir, env, poll=report_progress, poll_s=poll_s)
    if rc != 0:
        raise RuntimeError(f"mrnav-train exited {rc} (trial {trial.name}, log {log}):\n"
                           f"{_tail(log)}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit("mrnav_ros.sweep.trial is run by mrnav-sweep (Ray Tune), not directly")
