"""Console script ``mrnav-bench-learn``: where the PPO update's time goes.

One real rollout of ``W x T`` team-steps (a small pool of random scenes), then the trainer's own
:meth:`~mrnav_ros.train.ppo.PPOTrainer.update` (E epochs x minibatches) timed ``--repeat``
times, and once under ``torch.profiler``. It prints the update's wall time per iteration, the
matrix products' floating-point work and rate, and the share of the update's CPU time spent
in each group of operators, among them the lidar convolutions' window gather (``aten::index``)
and its backward scatter (``index_put``), which
:func:`mrnav_ros.train.networks.circular_conv1d` costs. A benchmark, not a test: the figures
depend on the machine and its load, so compare them side by side on one machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Sequence

from mrnav_ros.console import console_main

GROUPS: dict[str, tuple[str, ...]] = {
    "matrix products": ("aten::mm", "aten::addmm", "aten::bmm", "aten::matmul", "aten::linear"),
    "window gather (forward)": ("aten::index",),
    "window scatter (backward)": ("aten::index_put_", "aten::_index_put_impl_",
                                  "aten::index_add_", "aten::index_put"),
    "elementwise and reductions": ("aten::mul", "aten::add", "aten::sub", "aten::div",
                                   "aten::exp", "aten::relu", "aten::threshold_backward",
                                   "aten::sum", "aten::mean", "aten::clamp", "aten::pow",
                                   "aten::add_", "aten::mul_", "aten::copy_", "aten::where",
                                   "aten::maximum", "aten::minimum", "aten::sqrt"),
    "optimizer (Adam)": ("aten::_foreach_add_", "aten::_foreach_mul_", "aten::_foreach_div_",
                         "aten::_foreach_addcmul_", "aten::_foreach_addcdiv_",
                         "aten::_foreach_sqrt", "aten::_foreach_lerp_", "aten::_fused_adam_"),
}
"""Operator groups of the breakdown (by exact ATen name; everything else is 'other')."""


def build_parser() -> argparse.ArgumentParser:
    """The options (the trainer's sizes by default: W = 16, T = 128, E = 4, 4 minibatches)."""
    parser = argparse.ArgumentParser(prog="mrnav-bench-learn", description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, default=16, help="W (default 16)")
    parser.add_argument("--num-steps", type=int, default=128, help="T (default 128)")
    parser.add_argument("--update-epochs", type=int, default=4, help="E (default 4)")
    parser.add_argument("--num-minibatches", type=int, default=4, help="default 4")
    parser.add_argument("--mode", default="joint", choices=("joint", "mappo", "ippo"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--repeat", type=int, default=3, help="timed updates (default 3)")
    return parser


@console_main("mrnav-bench-learn")
def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print its figures."""
    args = build_parser().parse_args(argv)
    if min(args.num_envs, args.num_steps, args.update_epochs, args.num_minibatches,
           args.threads, args.repeat) < 1:
        print("mrnav-bench-learn: error: every size must be >= 1", file=sys.stderr)
        return 2
    import tempfile

    import torch
    from torch.profiler import ProfilerActivity, profile

    from mrnav_ros.core.spec import TeamSpec
    from mrnav_ros.sim.world import BatchedWorld, SceneSource
    from mrnav_ros.train.config import PPOConfig
    from mrnav_ros.train.ppo import PPOTrainer

    spec = TeamSpec()
    cfg = PPOConfig(mode=args.mode, num_envs=args.num_envs, num_steps=args.num_steps,
                    update_epochs=args.update_epochs, num_minibatches=args.num_minibatches,
                    torch_threads=args.threads, progress_bar=False, tensorboard=False,
                    export_at_end=False)

    def world(spec: TeamSpec, n_envs: int, seed: int) -> BatchedWorld:
        return BatchedWorld(spec, n_envs, scenes=SceneSource.pool(size=8, cache=False),
                            seed=seed, backend="fused")

    with tempfile.TemporaryDirectory() as tmp:
        trainer = PPOTrainer(cfg, spec, tmp, make_world=world)
        t0 = time.perf_counter()
        trainer.collect_rollout()
        rollout_s = time.perf_counter() - t0
        values, advantages, returns = trainer.compute_advantages()

        def update() -> None:
            trainer.update(values, advantages, returns, cfg.learning_rate)

        update()  # warm-up (allocations, first-call dispatch)
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            update()
            times.append(time.perf_counter() - t0)
        with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
            update()
    by_group: dict[str, float] = defaultdict(float)
    others: dict[str, float] = defaultdict(float)
    total_us = 0.0
    flops = 0.0
    for event in prof.key_averages():
        self_us = float(event.self_cpu_time_total)
        total_us += self_us
        flops += float(getattr(event, "flops", 0) or 0)
        group = next((g for g, names in GROUPS.items() if event.key in names), "other")
        by_group[group] += self_us
        if group == "other":
            others[event.key] += self_us
    median = statistics.median(times)
    team_steps = cfg.batch_size
    minibatches = cfg.update_epochs * cfg.num_minibatches
    print(f"mrnav-bench-learn: mode={cfg.mode} W={cfg.num_envs} T={cfg.num_steps} "
          f"E={cfg.update_epochs} minibatches={cfg.num_minibatches} threads={args.threads} "
          f"(torch {torch.__version__})")
    print(f"rollout: {rollout_s:.2f} s for {team_steps} team-steps (includes first-call "
          f"compilation)")
    print(f"update: median {median:.3f} s per iteration over {args.repeat} "
          f"(min {min(times):.3f}, max {max(times):.3f}); {minibatches} minibatch steps")
    if flops > 0:
        print(f"matrix products: {flops / 1e9:.1f} GFLOP per iteration, "
              f"{flops / 1e9 / median:.1f} GFLOP/s at the median")
    print("share of the update's CPU time (torch.profiler, self time):")
    for group in (*GROUPS, "other"):
        share = by_group.get(group, 0.0) / max(total_us, 1e-9)
        print(f"  {group:<28} {100 * share:5.1f} %")
    top = sorted(others.items(), key=lambda kv: -kv[1])[:8]
    print("largest in 'other': " + ", ".join(
        f"{name} {100 * us / max(total_us, 1e-9):.1f} %" for name, us in top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
