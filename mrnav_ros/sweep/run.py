"""Console script ``mrnav-sweep``: a seed-by-method grid of ``mrnav-train`` runs on Ray Tune.

Usage::

    mrnav-sweep config/sweep.yaml --sweep-dir runs/sweep_paper        # local Ray, 1 trial/core
    mrnav-sweep config/sweep.yaml --sweep-dir runs/sweep_paper --max-concurrent 1
    mrnav-sweep --resume runs/sweep_paper                              # after a kill or Ctrl-C
    mrnav-sweep config/sweep.yaml --sweep-dir /shared/sweep --address HEAD_IP:6379  # cluster
    mrnav-sweep config/sweep.yaml --sweep-dir runs/x --dry-run         # print the trials only

A sweep directory holds ``sweep.yaml`` (the grid, validated), ``sweep.json`` (the working
directory and command), ``runs/<trial>/`` (each trial's ordinary ``mrnav-train`` run directory,
plus ``train.log`` and ``eval/<suite>/``), ``tune/<name>/`` (Ray Tune's experiment state) and
``status.json`` (progress: trials done, running, pending, errored; the best selection score).

Each trial is one ``mrnav-train`` subprocess (:mod:`mrnav_ros.sweep.trial`) taking
``resources.cpus_per_trial`` Ray CPUs, run with ``--torch-threads resources.torch_threads``
and numba/OpenMP threads to match. Without ``--address``, Ray starts locally with
``--num-cpus`` (default: all cores), i.e. one trial per core. With ``--address`` it joins a
running cluster (``ray start --head`` on one machine, ``ray start --address=HEAD:PORT`` on the
others); the sweep directory and the working directory must then be the same paths on every
node (a shared file system) and the package installed in the same environment everywhere.

Resume: ``--resume`` restores Ray Tune's experiment (finished trials are kept, unfinished and
errored ones run again), and a trial that runs again finds ``checkpoint.pt`` in its run
directory and continues with ``mrnav-train --resume``, so at most ``checkpoint_every``
iterations are lost. Budgets are the trainer's (``--time-budget`` counts training time summed
over resumes). When training ends, the trial evaluates its selected checkpoint (``best.pt`` if
the trainer kept one, else ``checkpoint.pt``) on ``eval.select`` with ``mrnav-eval``; that
score ranks trials in the progress lines. ``mrnav-sweep-report`` makes the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from mrnav_ros.console import console_main, one_line
from mrnav_ros.core.spec import ConfigError
from mrnav_ros.sweep.grid import Grid, console_script, train_option_flags

__all__ = ["GRID_NAME", "META_NAME", "build_parser", "load_sweep", "main", "run_sweep",
           "trial_configs"]

GRID_NAME = "sweep.yaml"
"""The validated grid in a sweep directory."""
META_NAME = "sweep.json"
"""Working directory, command and start time of a sweep."""


def trial_configs(grid: Grid, sweep_dir: Path, workdir: Path,
                  poll_s: float = 10.0) -> list[dict[str, Any]]:
    """One :func:`mrnav_ros.sweep.trial.run_trial` config per trial (Ray's grid values)."""
    return [{"trial": t.to_dict(), "run_dir": str(sweep_dir / "runs" / t.name),
             "workdir": str(workdir), "eval": grid.eval.to_dict(), "poll_s": poll_s}
            for t in grid.trials()]


def trial_name(trial: Any) -> str:
    """Ray Tune trial name and folder: the sweep's trial name (``joint_s1``)."""
    return str(trial.config["run"]["trial"]["name"])


def load_sweep(sweep_dir: str | Path) -> tuple[Grid, dict[str, Any]]:
    """The grid and metadata a sweep directory was started with."""
    sweep_dir = Path(sweep_dir)
    grid_path = sweep_dir / GRID_NAME
    if not grid_path.is_file():
        raise ConfigError(f"{sweep_dir}: no {GRID_NAME}; not a sweep directory")
    meta_path = sweep_dir / META_NAME
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    return Grid.load(grid_path), meta


def _init_ray(address: str | None, num_cpus: int | None, temp_dir: str | None) -> None:
    """Connect to the cluster at ``address`` or start a local Ray with ``num_cpus``."""
    import ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address:
        try:
            ray.init(address=address, log_to_driver=False)
        except ConnectionError as exc:
            raise ConnectionError(
                f"{exc}\nmrnav-sweep: a cluster with token authentication (Ray's default) "
                f"needs RAY_AUTH_MODE=token and its token (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH "
                f"or ~/.ray/auth_token) in this shell; see docs/sweeps.md") from None
    else:
        kwargs: dict[str, Any] = {"num_cpus": num_cpus or os.cpu_count() or 1,
                                  "include_dashboard": False, "log_to_driver": False}
        if temp_dir:
            kwargs["_temp_dir"] = str(temp_dir)
        ray.init(**kwargs)
    res = ray.cluster_resources()
    print(f"mrnav-sweep: Ray {'at ' + address if address else 'local'}: "
          f"{res.get('CPU', 0):g} CPUs on {len(ray.nodes())} node(s)", flush=True)


def run_sweep(sweep_dir: Path, grid: Grid, workdir: Path, *, resume: bool,
              address: str | None = None, num_cpus: int | None = None,
              max_concurrent: int = 0, max_failures: int = 0, poll_s: float = 10.0,
              progress_s: float = 30.0, ray_temp_dir: str | None = None) -> int:
    """Run (or restore) the sweep on Ray Tune; 0 if every trial finished, 1 otherwise."""
    import ray
    from ray import tune

    from mrnav_ros.sweep.progress import SweepProgress, summarize_trials
    from mrnav_ros.sweep.trial import run_trial

    sweep_dir = sweep_dir.resolve()
    storage = sweep_dir / "tune"
    experiment = storage / grid.name
    trainable = tune.with_resources(run_trial, {"cpu": grid.resources.cpus_per_trial})
    _init_ray(address, num_cpus, ray_temp_dir)
    try:
        if resume and tune.Tuner.can_restore(str(experiment)):
            print(f"mrnav-sweep: restoring {experiment} (finished trials are kept)", flush=True)
            tuner = tune.Tuner.restore(str(experiment), trainable=trainable,
                                       resume_unfinished=True, resume_errored=True)
        else:
            if resume:
                print(f"mrnav-sweep: {experiment} has no Tune state yet; starting the grid "
                      f"again (trials with a checkpoint.pt continue from it)", flush=True)
            configs = trial_configs(grid, sweep_dir, workdir, poll_s)
            tuner = tune.Tuner(
                trainable,
                param_space={"run": tune.grid_search(configs)},
                tune_config=tune.TuneConfig(
                    max_concurrent_trials=max_concurrent or None,
                    trial_name_creator=trial_name, trial_dirname_creator=trial_name),
                run_config=tune.RunConfig(
                    name=grid.name, storage_path=str(storage), verbose=0,
                    failure_config=tune.FailureConfig(max_failures=max_failures),
                    callbacks=[SweepProgress(str(sweep_dir), grid.eval.select, progress_s,
                                             total=len(configs))]),
            )
        results = tuner.fit()
    finally:
        ray.shutdown()
    rows = []
    for r in results:
        name = r.config["run"]["trial"]["name"] if r.config else "?"
        rows.append({"name": name, "status": "ERROR" if r.error else "TERMINATED",
                     "result": r.metrics or {}})
    summary = summarize_trials(rows, len(grid.trials()))
    print(f"mrnav-sweep: finished: {summary['done']}/{summary['total']} trials done, "
          f"{summary['errored']} errored" + (
              f"; best {grid.eval.select} success {summary['best']['success_rate']:.3f} "
              f"({summary['best']['trial']})" if summary["best"] else ""), flush=True)
    for r in results:
        if r.error:
            print(f"mrnav-sweep: trial {r.config['run']['trial']['name']} failed: "
                  f"{str(r.error).strip().splitlines()[-1]}", file=sys.stderr)
    if summary["errored"] or summary["done"] < summary["total"]:
        print(f"mrnav-sweep: run `mrnav-sweep --resume {sweep_dir}` to retry", file=sys.stderr)
        return 1
    print(f"mrnav-sweep: figures: mrnav-sweep-report {sweep_dir} --out FIG_DIR", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``mrnav-sweep`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="mrnav-sweep", description=__doc__.split("\n")[0],
        epilog=__doc__.split("\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("grid", nargs="?", type=Path, help="grid YAML (see mrnav_ros.sweep.grid)")
    parser.add_argument("--sweep-dir", type=Path, default=None,
                        help="output directory (default: runs/sweep_<name>)")
    parser.add_argument("--resume", type=Path, default=None, metavar="SWEEP_DIR",
                        help="continue the sweep in SWEEP_DIR (its grid is sweep.yaml there)")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address (HEAD_IP:PORT, as printed by `ray start "
                             "--head`); default: start Ray locally")
    parser.add_argument("--num-cpus", type=int, default=None,
                        help="CPUs of the local Ray (default: all cores); ignored with "
                             "--address")
    parser.add_argument("--max-concurrent", type=int, default=0,
                        help="at most this many trials at once (default 0: as many as the "
                             "CPUs allow)")
    parser.add_argument("--max-failures", type=int, default=0,
                        help="Tune retries per failed trial (each retry resumes its run)")
    parser.add_argument("--progress-interval", type=float, default=30.0, metavar="S",
                        help="seconds between progress lines while trials train")
    parser.add_argument("--poll", type=float, default=10.0, metavar="S",
                        help="seconds between a trial's reads of its progress.csv")
    parser.add_argument("--ray-temp-dir", default=None,
                        help="local Ray's temp/session directory (default Ray's)")
    parser.add_argument("--dry-run", action="store_true",
                        help="validate the grid and print each trial's mrnav-train command")
    return parser


@console_main("mrnav-sweep")
def main(argv: list[str] | None = None) -> int:
    """Run ``mrnav-sweep``; returns the exit status (2 on a configuration error)."""
    args = build_parser().parse_args(argv)
    try:
        if args.resume is not None:
            if args.grid is not None or args.sweep_dir is not None:
                raise ConfigError("--resume takes the grid and directory from SWEEP_DIR; drop "
                                  "GRID and --sweep-dir")
            sweep_dir = args.resume
            grid, meta = load_sweep(sweep_dir)
            workdir = Path(meta.get("workdir", os.getcwd()))
        else:
            if args.grid is None:
                raise ConfigError("give a grid YAML (or --resume SWEEP_DIR)")
            grid = Grid.load(args.grid)
            sweep_dir = args.sweep_dir or Path("runs") / f"sweep_{grid.name}"
            workdir = Path.cwd()
            if (sweep_dir / GRID_NAME).exists() and not args.dry_run:
                raise ConfigError(f"{sweep_dir} already holds a sweep; use --resume "
                                  f"{sweep_dir} or another --sweep-dir")
            grid.check_train_options(train_option_flags())
    except (ConfigError, FileNotFoundError, RuntimeError) as exc:
        print(f"mrnav-sweep: error: {one_line(exc)}", file=sys.stderr)
        return 2
    trials = grid.trials()
    if args.dry_run:
        train = " ".join(console_script("mrnav-train"))
        for t in trials:
            run_dir = sweep_dir / "runs" / t.name
            print(f"{t.name}: {train} {' '.join(t.train_argv(run_dir, resume=False))}")
        return 0
    if args.resume is None:
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / GRID_NAME).write_text(yaml.safe_dump(grid.to_dict(), sort_keys=False))
        (sweep_dir / META_NAME).write_text(json.dumps({
            "workdir": str(workdir.resolve()), "command": ["mrnav-sweep", *(argv or sys.argv[1:])],
            "started": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2) + "\n")
    print(f"mrnav-sweep: {len(trials)} trials ({', '.join(grid.methods)} x seeds "
          f"{list(grid.seeds)} x {len(grid.budgets)} budget(s)) in {sweep_dir}", flush=True)
    try:
        return run_sweep(Path(sweep_dir), grid, workdir, resume=args.resume is not None,
                         address=args.address, num_cpus=args.num_cpus,
                         max_concurrent=args.max_concurrent, max_failures=args.max_failures,
                         poll_s=args.poll, progress_s=args.progress_interval,
                         ray_temp_dir=args.ray_temp_dir)
    except ConnectionError as exc:
        print(f"mrnav-sweep: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
