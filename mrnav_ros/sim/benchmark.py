"""``mrnav-bench-sim``: team-steps per second of the batched world (a benchmark, not a test).

For every batch size B, obstacle load, lidar setting and backend it steps a
:class:`~mrnav_ros.sim.world.BatchedWorld` for a fixed wall time and prints
``team-steps/s = B * steps / seconds`` and the time of one world step. The obstacle loads are
the ``random100`` evaluation suite (every environment draws one of its 100 scenes at each reset)
and the densest named scene (most obstacle edges). Actions are uniform in the disc of radius
``--action-scale * v_max`` (precomputed, so the policy costs nothing); finished episodes reset
automatically as in training, and the table shows how many did per step.

``us/step`` is wall time; ``cpu-us/step`` is the CPU time of all this process's threads
per step, the cost that does not depend on what else runs on a shared machine (with numba's
threads it can exceed the wall time).

The numba compile time is printed separately: the first call of every kernel, which compiles
it or, with a warm cache (``cache=True``), loads it. ``--cold`` measures a real compile in a
fresh, empty numba cache directory (must be set before numba is imported, so it runs this
command again in a subprocess).

Targets (2-core machine): >= 100,000 team-steps/s at B = 512 (3 robots, 30 beams,
random scenes) and <= 50 us per step at B = 1.
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence

import numpy as np

from mrnav_ros.console import console_main

__all__ = ["main"]

DEFAULT_BATCHES = (1, 64, 512, 4096)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mrnav-bench-sim", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=list(DEFAULT_BATCHES),
                   help="batch sizes B (default: 1 64 512 4096)")
    p.add_argument("--backend", nargs="+", choices=("core", "fused"),
                   default=["core", "fused"], help="world backends to measure")
    p.add_argument("--scenes", nargs="+", choices=("random100", "densest"),
                   default=["random100", "densest"], help="obstacle loads")
    p.add_argument("--lidar", nargs="+", choices=("on", "off"), default=["on", "off"],
                   help="with and/or without the lidar")
    p.add_argument("--progress", nargs="+", choices=("euclidean", "geodesic"),
                   default=["euclidean"],
                   help="goal-term progress measures (geodesic: the training option of "
                        "sim.geodesic; default euclidean only)")
    p.add_argument("--seconds", type=float, default=1.0,
                   help="wall time per measurement [s] (default 1)")
    p.add_argument("--action-scale", type=float, default=0.5,
                   help="actions are uniform in the disc of radius scale * v_max")
    p.add_argument("--horizon", type=int, default=256, help="episode horizon [steps]")
    p.add_argument("--threads", type=int, default=0,
                   help="numba threads (default: numba's default, all cores)")
    p.add_argument("--teacher", action="store_true",
                   help="only time the distillation teachers on random100: the map-aware "
                   "one's fields per scene and labels per team-step (target: <= 100 us per "
                   "team-step), and the sensed one's labels per team-step over whole "
                   "episodes, every re-plan included (target: <= 1 ms)")
    p.add_argument("--cold", action="store_true",
                   help="measure the compile time with an empty numba cache (subprocess)")
    p.add_argument("--team", default=None, help="team spec YAML (default config/team.yaml)")
    return p


def _compile_time() -> tuple[float, float]:
    """Import the kernels and call every kernel once; return (import, first calls) seconds."""
    t0 = time.perf_counter()
    from mrnav_ros.core.scenarios import Scenario
    from mrnav_ros.core.spec import TeamSpec
    from mrnav_ros.sim.geometry_kernels import SERIAL_BELOW
    from mrnav_ros.sim.world import BatchedWorld

    t1 = time.perf_counter()
    spec = TeamSpec()
    box = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]])
    starts = np.array([[5.0, 5.0], [6.2, 5.0], [5.6, 6.0]])
    scene = Scenario(name="warmup", obstacles=(box,), starts=starts, goal=np.array([8.0, 8.0]))
    for b in (1, SERIAL_BELOW):  # the serial and the parallel flavours
        for backend in ("core", "fused"):
            w = BatchedWorld(spec, b, scenes=[scene], backend=backend)
            w.reset()
            w.step(np.zeros((b, spec.n_robots, 2), np.float32))
    return t1 - t0, time.perf_counter() - t1


def _cold() -> None:
    """Run the compile-time measurement in a subprocess with an empty numba cache."""
    with tempfile.TemporaryDirectory(prefix="mrnav-numba-cold-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = ("from mrnav_ros.sim.benchmark import _compile_time; "
                "i, c = _compile_time(); print(f'{i:.2f} {c:.2f}')")
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True).stdout.split()
    print(f"numba cold compile (empty cache): import {float(out[0]):.2f} s, "
          f"first calls of all kernels {float(out[1]):.2f} s")


def _actions(rng: np.random.Generator, steps: int, b: int, n: int, v: float) -> np.ndarray:
    """Uniform actions in the disc of radius v: ``(steps, B, N, 2)`` float32."""
    r = v * np.sqrt(rng.random((steps, b, n)))
    phi = rng.uniform(-np.pi, np.pi, (steps, b, n))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1).astype(np.float32)


def _teacher_bench(spec: object, batches: Sequence[int], seconds: float) -> None:
    """Print the teacher's field time per scene and label time per team-step."""
    from mrnav_ros.core.suites import evaluation_suite
    from mrnav_ros.sim.teacher_fields import TeacherFields

    suite = evaluation_suite("random100", spec)
    rng = np.random.default_rng(0)
    for b in batches:
        fields = TeacherFields(spec, b)
        t0 = time.perf_counter()
        for e in range(b):
            fields.assign(e, suite[e % len(suite)])
        per_scene = (time.perf_counter() - t0) / b
        starts = np.stack([np.asarray(suite[e % len(suite)].starts) for e in range(b)])
        pos = starts + rng.normal(0.0, 0.3, starts.shape)
        head = rng.uniform(-np.pi, np.pi, pos.shape[:2])
        fields.actions(pos, head)  # compile or load
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            fields.actions(pos, head)
            steps += 1
        per = (time.perf_counter() - t0) / steps
        print(f"teacher B={b:>5}: fields {1e3 * per_scene:7.1f} ms per scene (at reset, cached "
              f"per scene); labels {1e6 * per / b:7.2f} us per team-step "
              f"({1e3 * per:.3f} ms per batch)")
    for b in batches:
        _sensed_teacher_bench(spec, b, suite)


def _sensed_teacher_bench(spec: object, b: int, suite: Sequence[object],
                          steps: int = 384) -> None:
    """Print the sensed teacher's label cost per team-step over whole episodes.

    B environments of ``random100`` (random order) step ``steps`` times under the teacher's
    own labels, with automatic resets; every call of the teacher is timed (sensing, every
    re-plan including each episode's first, and the labels), and the total is divided by the
    team-steps labelled.
    """
    from mrnav_ros.sim.sensed_teacher import SensedTeacherFields
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    world = BatchedWorld(spec, b, scenes=SceneSource.from_scenarios(list(suite), order="random"),
                         seed=0, backend="fused")
    world.reset(seed=0)
    teacher = SensedTeacherFields(spec, b)
    for e in range(b):
        teacher.assign(e, world.scenario(e), np.asarray(world.goal[e], np.float64))
    teacher.actions(world.positions, world.headings)  # compile or load
    for e in range(b):
        teacher.assign(e, world.scenario(e), np.asarray(world.goal[e], np.float64))
    spent, episodes, wins = 0.0, 0, 0
    for _ in range(steps):
        t0 = time.perf_counter()
        labels = teacher.actions(world.positions, world.headings)
        spent += time.perf_counter() - t0
        out = world.step(labels)
        done = np.flatnonzero(out.done)
        episodes += len(done)
        wins += int((out.status[done] == 1).sum())
        t0 = time.perf_counter()
        for e in done:
            teacher.assign(int(e), world.scenario(int(e)), np.asarray(world.goal[e], np.float64))
        spent += time.perf_counter() - t0
    per = spent / (b * steps)
    print(f"sensed teacher B={b:>5}: labels {1e3 * per:6.3f} ms per team-step over "
          f"{b * steps} team-steps, {episodes} episodes ({wins} reached the goal), "
          f"{teacher.computed / max(episodes, 1):.1f} plans per episode "
          f"(target: <= 1 ms per team-step)")


@console_main("mrnav-bench-sim")
def main(argv: Sequence[str] | None = None) -> int:
    """Print the benchmark table; returns 0."""
    args = _parser().parse_args(argv)
    if args.threads:
        os.environ["NUMBA_NUM_THREADS"] = str(args.threads)
    if args.cold:
        _cold()
    imp, first = _compile_time()
    import numba

    from mrnav_ros.core.scenarios import load_scenario, named_scenarios
    from mrnav_ros.core.spec import TeamSpec
    from mrnav_ros.core.suites import evaluation_suite
    from mrnav_ros.sim.world import BatchedWorld, SceneSource

    spec = TeamSpec.load(args.team)
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, python "
          f"{platform.python_version()}, numpy {np.__version__}, numba {numba.__version__} "
          f"({numba.get_num_threads()} threads, layer {numba.threading_layer()})")
    print(f"team: N={spec.n_robots}, {spec.n_beams} beams, dt={spec.dt} s; "
          f"actions |a| <= {args.action_scale:g} v_max; horizon {args.horizon}")
    print(f"numba compile/load (cache=True; first call of every kernel): import {imp:.2f} s, "
          f"first calls {first:.2f} s")
    sources = {}
    if "random100" in args.scenes:
        suite = evaluation_suite("random100", spec)
        edges = np.mean([sum(len(p) for p in s.obstacles) for s in suite])
        sources["random100"] = (SceneSource.from_scenarios(suite, order="random"),
                                f"random100 ({edges:.0f} edges avg)")
    if "densest" in args.scenes:
        named = [load_scenario(n, spec) for n in named_scenarios()]
        dense = max(named, key=lambda s: sum(len(p) for p in s.obstacles))
        sources["densest"] = (SceneSource.from_scenarios([dense]),
                              f"{dense.name} ({sum(len(p) for p in dense.obstacles)} edges)")
    print()
    if args.teacher:
        _teacher_bench(spec, args.batch, args.seconds)
        return 0
    if "geodesic" in args.progress:
        from mrnav_ros.sim.geodesic import goal_field

        scenes = evaluation_suite("random100", spec)[:20]
        goal_field(scenes[0], spec)  # compile or load the kernels
        t0 = time.perf_counter()
        for scene in scenes:
            goal_field(scene, spec)
        per = (time.perf_counter() - t0) / len(scenes)
        print(f"geodesic field: {1e3 * per:.1f} ms per scene and goal (random100, computed "
              f"at reset, cached per scene)")
    header = (f"{'scenes':<26} {'lidar':<5} {'backend':<7} {'progress':<9} {'B':>5} "
              f"{'team-steps/s':>13} "
              f"{'us/step':>10} {'cpu-us/step':>11} {'done/step':>9}")
    print(header)
    print("-" * len(header))
    rng = np.random.default_rng(0)
    for key, (source, label) in sources.items():
        for lidar in args.lidar:
            for backend, progress, b in itertools.product(args.backend, args.progress,
                                                          args.batch):
                world = BatchedWorld(spec, b, scenes=source, horizon=args.horizon,
                                     lidar=lidar == "on", backend=backend, seed=1,
                                     progress=progress)
                world.reset()
                pool = _actions(rng, 64, b, spec.n_robots,
                                args.action_scale * spec.v_max)
                for k in range(3):
                    world.step(pool[k])
                steps = 0
                done = 0
                t0 = time.perf_counter()
                c0 = time.process_time()
                elapsed = 0.0
                while elapsed < args.seconds or steps < 5:
                    out = world.step(pool[steps % len(pool)])
                    done += int(out.done.sum())
                    steps += 1
                    elapsed = time.perf_counter() - t0
                cpu = time.process_time() - c0
                rate = b * steps / elapsed
                print(f"{label:<26} {lidar:<5} {backend:<7} {progress:<9} {b:>5} "
                      f"{rate:>13,.0f} "
                      f"{1e6 * elapsed / steps:>10.1f} {1e6 * cpu / steps:>11.1f} "
                      f"{done / steps:>9.2f}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
