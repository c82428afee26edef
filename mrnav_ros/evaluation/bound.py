"""How efficient could any team be? An upper bound on the paper's efficiency, scene by scene.

The paper's efficiency is ``t_lb / t_travel`` with ``t_lb = |c_0 - g| / v_max`` the straight
line (``core.metrics.episode_efficiency``). Where obstacles stand on that line, no team reaches
1. This module computes, for one scene, the fewest steps ``k_min`` in which *any* team could
bring its centroid within eps_g of the goal, and so the highest efficiency
``(|c_0 - g| / v_max) / (k_min dt)`` that any controller could score there.

The bound relaxes the task; everything it leaves out can only make a real team slower:
- each robot moves at most v_max dt per step along a collision-free path for its own disc
  (radius R, obstacles and the arena border), but robots may pass through each other, need
  not keep within d, and may turn and stop at once;
- only the end matters: the centroid of the robots' final positions must lie within eps_g of
  the goal; the team may split round an obstacle (the centroid may cross one).

The computation, on a grid of ``resolution`` (default 0.1 m):
1. free cells: centres at least ``R - resolution / sqrt(2)`` from every obstacle and the border
   (:class:`core.clearance.ClearanceGrid` with a negative margin), so every cell that holds a
   free point is free;
2. each robot's path length to every cell: :func:`core.guide.cost_to_go` from its start cell
   over the 16-neighbourhood, divided by that neighbourhood's worst stretch
   (:data:`core.guide.STRETCH`, 1.028) and less ``2 * resolution`` for the start's offset in
   its cell and the corners;
3. after k steps robot i can be in ``S_i(k)``, the free cells within ``k v_max dt`` of path;
   the centroids the team can reach are the Minkowski sum ``(S_1 + ... + S_N) / N`` (computed
   by FFT convolution of the masks), widened by the cells' own extent. ``k_min`` is the
   smallest k (binary search; reach only grows with k) whose sum meets the goal disc.

Each step of the computation is meant to err on the side of a higher bound. It is a grid
estimate, not a proof; the tests hold it against exact cases (an open arena, a wall's detour)
and against real episodes, which never beat it. ``mrnav-bound`` prints the bounds of a suite
and, given an ``mrnav-eval`` results file, sets each successful episode's efficiency beside its
scene's bound.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mrnav_ros.console import console_main
from mrnav_ros.core.clearance import ClearanceGrid
from mrnav_ros.core.guide import STRETCH, cost_to_go
from mrnav_ros.core.scenarios import Scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.core.suites import SUITES
from mrnav_ros.episodes.run import prepare_scenes
from mrnav_ros.evaluation.results import json_safe

__all__ = ["SceneBound", "efficiency_bound", "main", "reachable_centroids", "robot_path_lengths",
           "summarize_bounds"]

_NEIGHBOURS = 16


@dataclasses.dataclass(frozen=True)
class SceneBound:
    """The efficiency bound of one scene."""

    name: str
    start_dist: float
    """|c_0 - g| [m]."""
    min_steps: int | None
    """Fewest steps in which any team could succeed (None: not within ``horizon``)."""
    efficiency: float
    """``(|c_0 - g| / v_max) / (min_steps dt)``; NaN when ``min_steps`` is None."""

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (NaN as None) for JSON."""
        d = dataclasses.asdict(self)
        if not math.isfinite(self.efficiency):
            d["efficiency"] = None
        return d


def _check_resolution(resolution: float) -> float:
    if isinstance(resolution, bool) or not isinstance(resolution, (int, float)) \
            or not math.isfinite(resolution) or not 0.01 <= resolution <= 0.5:
        raise ValueError(f"efficiency bound: resolution must be in [0.01, 0.5] m, got "
                         f"{resolution!r}")
    return float(resolution)


def robot_path_lengths(scenario: Scenario, spec: TeamSpec,
                       resolution: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """``(free (m, m) bool, lengths (N, m, m))``: cells and a lower bound of each robot's path.

    ``lengths[i, a, b]`` is meant to stay below the length of the shortest collision-free path
    of robot i's disc from its start to any point of cell ``(a, b)`` (inf: no path on the
    grid). The generous free cells, the stretch and the ``2 * resolution`` slack are chosen for
    that (the start and end offsets in their cells are at most ``resolution / sqrt(2)`` each);
    it is a grid estimate, not a proof.
    """
    res = _check_resolution(resolution)
    grid = ClearanceGrid(scenario.obstacles, spec, res, -res / math.sqrt(2.0))
    free = grid.free
    si, sj = grid.cells(np.asarray(scenario.starts, dtype=np.float64))
    lengths = np.empty((len(si),) + free.shape)
    for k, cell in enumerate(zip(si.tolist(), sj.tolist(), strict=True)):
        cost = cost_to_go(free, cell, res, neighbours=_NEIGHBOURS)  # the start cell counts
        lengths[k] = np.maximum(cost / STRETCH[_NEIGHBOURS] - 2.0 * res, 0.0)
    return free, lengths


def _sumset(masks: Sequence[np.ndarray]) -> np.ndarray:
    """Index sums ``a_1 + ... + a_N`` over ``a_i`` in ``masks[i]`` (bool, size N (m - 1) + 1)."""
    shape = tuple(len(masks) * (s - 1) + 1 for s in masks[0].shape)
    prod = None
    for mask in masks:
        f = np.fft.rfft2(mask.astype(np.float64), s=shape)
        prod = f if prod is None else prod * f
    return np.fft.irfft2(prod, s=shape) > 0.5


def reachable_centroids(lengths: np.ndarray, budget: float) -> np.ndarray:
    """Centroid cells (sum-grid, bool) of the team when each robot may go ``budget`` metres.

    Sum-grid index ``I`` stands for the centroid ``(I + N / 2) resolution / N`` on each axis
    (the mean of N cell centres ``(a + 1/2) resolution``).
    """
    masks = [np.isfinite(lengths[i]) & (lengths[i] <= budget) for i in range(lengths.shape[0])]
    if not all(m.any() for m in masks):
        return np.zeros(tuple(len(masks) * (s - 1) + 1 for s in masks[0].shape), dtype=bool)
    return _sumset(masks)


def efficiency_bound(scenario: Scenario, spec: TeamSpec, *, resolution: float = 0.1,
                     horizon: int = 256) -> SceneBound:
    """The highest efficiency any team could score on ``scenario`` (see the module text)."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"efficiency bound: horizon must be a positive integer, got "
                         f"{horizon!r}")
    res = _check_resolution(resolution)
    n = spec.n_robots
    goal = np.asarray(scenario.goal, dtype=np.float64)
    start_dist = float(np.linalg.norm(np.asarray(scenario.starts).mean(axis=0) - goal))
    _, lengths = robot_path_lengths(scenario, spec, res)
    m = lengths.shape[1]
    centres = (np.arange(n * (m - 1) + 1) + n / 2.0) * res / n
    dx = centres[:, None] - goal[0]
    dy = centres[None, :] - goal[1]
    # A robot stands anywhere in its cell: the centroid anywhere within res / sqrt(2) of the
    # cells' centroid (the mean of N offsets of at most that length each).
    near = np.hypot(dx, dy) <= spec.goal_eps + res / math.sqrt(2.0)
    step = spec.v_max * spec.dt

    def feasible(k: int) -> bool:
        return bool((reachable_centroids(lengths, k * step) & near).any())

    if not feasible(horizon):
        return SceneBound(scenario.name, start_dist, None, math.nan)
    lo, hi = 0, horizon  # feasible(hi); lo is infeasible or 0
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    eff = (start_dist / spec.v_max) / (hi * spec.dt)
    return SceneBound(scenario.name, start_dist, hi, eff)


def summarize_bounds(bounds: Sequence[SceneBound], keep: float = 0.9) -> dict[str, float]:
    """Mean, median and minimum of the bounds, and the mean of the best ``keep`` fraction.

    The paper averages efficiency over the successful episodes only, so a policy that
    succeeds on a fraction ``keep`` of the scenes can at best score the mean of the highest
    ``keep`` share of the bounds.
    """
    eff = np.array([b.efficiency for b in bounds], dtype=np.float64)
    eff = eff[np.isfinite(eff)]
    if eff.size == 0:
        return {"scenes": float(len(bounds)), "mean": math.nan, "median": math.nan,
                "min": math.nan, "best_share": keep, "best_share_mean": math.nan}
    top = np.sort(eff)[::-1][:max(1, int(math.ceil(keep * len(bounds))))]
    return {"scenes": float(len(bounds)), "mean": float(eff.mean()),
            "median": float(np.median(eff)), "min": float(eff.min()),
            "best_share": keep, "best_share_mean": float(top.mean())}


# --------------------------------------------------------------------------- command line


def _compare(results: dict[str, Any], bounds: dict[str, SceneBound]) -> list[dict[str, Any]]:
    """Per method in an ``mrnav-eval`` results document: its successes beside their bounds."""
    rows = []
    for method in results.get("methods", []):
        for model in method.get("models", []):
            got, cap = [], []
            for ep in model.get("episodes", []):
                b = bounds.get(ep.get("scene"))
                if b is None or ep.get("status") != "SUCCESS" or ep.get("efficiency") is None \
                        or not math.isfinite(b.efficiency):
                    continue
                got.append(float(ep["efficiency"]))
                cap.append(b.efficiency)
            if got:
                g, c = np.array(got), np.array(cap)
                rows.append({"method": method.get("name"), "model": model.get("name"),
                             "successes": len(got), "efficiency": float(g.mean()),
                             "bound": float(c.mean()), "share": float((g / c).mean()),
                             "above_bound": int((g > c + 1e-9).sum())})
    return rows


def build_parser() -> argparse.ArgumentParser:
    """The ``mrnav-bound`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="mrnav-bound", description="Upper bound of the paper's efficiency on each scene: "
        "the fewest steps in which any team could bring its centroid to the goal.")
    parser.add_argument("--suite", action="append", default=[], choices=list(SUITES),
                        help="evaluation suite (repeatable)")
    parser.add_argument("--scenes", nargs="+", default=[],
                        help="named scenes or scenario files ('all' = every named scene)")
    parser.add_argument("--results", type=Path, default=None,
                        help="an mrnav-eval results.json: compare its successes to the bounds")
    parser.add_argument("--resolution", type=float, default=0.1, help="grid cell [m]")
    parser.add_argument("--horizon", type=int, default=256, help="episode limit [steps]")
    parser.add_argument("--keep", type=float, default=0.9,
                        help="share of scenes for the best-share mean (the success bar)")
    parser.add_argument("--out", type=Path, default=None, help="write bound.json here")
    return parser


@console_main("mrnav-bound")
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mrnav-bound``; 0 on success, 2 on bad input (with a message on stderr)."""
    args = build_parser().parse_args(argv)
    spec = TeamSpec()
    try:
        scenes = [sc for _, sc in prepare_scenes(spec, args.suite, args.scenes, seed=0)]
        if not 0.0 < args.keep <= 1.0:
            raise ValueError(f"--keep must be in (0, 1], got {args.keep}")
        results = None
        if args.results is not None:
            results = json.loads(args.results.read_text())
            if not isinstance(results, dict) or not isinstance(results.get("methods"), list):
                raise ValueError(f"{args.results}: not an mrnav-eval results file (no "
                                 f"'methods' list)")
        bounds = [efficiency_bound(sc, spec, resolution=args.resolution,
                                   horizon=args.horizon) for sc in scenes]
    except (OSError, ValueError) as exc:  # ConfigError and ScenarioError are ValueErrors
        print(f"mrnav-bound: {exc}", file=sys.stderr)
        return 2
    summary = summarize_bounds(bounds, args.keep)
    print(f"efficiency bound over {len(bounds)} scenes (grid {args.resolution:g} m): "
          f"mean {summary['mean']:.3f}, median {summary['median']:.3f}, "
          f"min {summary['min']:.3f}; mean of the best {args.keep:.0%}: "
          f"{summary['best_share_mean']:.3f}")
    for b in bounds:
        if len(bounds) <= 10:
            print(f"  {b.name}: {b.start_dist:.2f} m, at least {b.min_steps} steps, "
                  f"efficiency <= {b.efficiency:.3f}")
    doc: dict[str, Any] = {"tool": "mrnav-bound", "resolution": args.resolution,
                           "horizon": args.horizon, "summary": summary,
                           "scenes": [b.to_dict() for b in bounds]}
    if results is not None:
        try:
            doc["comparison"] = _compare(results, {b.name: b for b in bounds})
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            print(f"mrnav-bound: {args.results}: not an mrnav-eval results file ({exc!r})",
                  file=sys.stderr)
            return 2
        for row in doc["comparison"]:
            print(f"  {row['method']} ({row['model']}): {row['successes']} successes, "
                  f"efficiency {row['efficiency']:.3f} against a bound of {row['bound']:.3f} "
                  f"on the same scenes ({row['share']:.0%} of it; {row['above_bound']} above)")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "bound.json").write_text(json.dumps(json_safe(doc), indent=2,
                                                        allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
