r"""The demo's two helpers (``scripts/sim_demo.sh``): its scenario file and its last line.

    python -m mrnav_ros.evaluation.demo_summary scenario --scenario NAME|PATH --seed S --out F
    python -m mrnav_ros.evaluation.demo_summary summary --scenario NAME|PATH --result R.json \\
        --model M [--seed S] [--draws 20]

``scenario`` writes the scene with the batched evaluator's headings for ``--seed``
(``episodes.run.prepare_scenes``, as ``mrnav-eval --scenes NAME --seed S`` and
``mrnav-eval-loop`` draw them). ``summary`` prints one line: the demo episode's outcome,
efficiency and connectivity beside the batched evaluator's on the same scene and headings,
and its success rate and mean efficiency over ``--draws`` heading seeds from 0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main"]


def _fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run a subcommand; 2 on bad input (with a message)."""
    parser = argparse.ArgumentParser(prog="demo_summary", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sc = sub.add_parser("scenario", help="write the scene with the evaluator's headings")
    sc.add_argument("--scenario", required=True)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--out", required=True, type=Path)
    sm = sub.add_parser("summary", help="print the demo's result beside the evaluator's")
    sm.add_argument("--scenario", required=True, help="the demo's --scenario (name or file)")
    sm.add_argument("--result", required=True, type=Path, help="the monitor's result JSON")
    sm.add_argument("--model", required=True, type=Path)
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--draws", type=int, default=20)
    for p in (sc, sm):
        p.add_argument("--team-config", type=Path, default=None,
                       help="team spec YAML (default config/team.yaml): N, connectivity rule")
    args = parser.parse_args(argv)

    from mrnav_ros.core.spec import TeamSpec
    from mrnav_ros.episodes.run import prepare_scenes

    try:
        spec = TeamSpec.load(args.team_config)
        if args.command == "scenario":
            from mrnav_ros.core.scenarios import save_scenario

            (_, scene), = prepare_scenes(spec, [], [args.scenario], args.seed)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            save_scenario(scene, args.out)
            return 0
        result = json.loads(args.result.read_text())
    except (ValueError, OSError) as exc:
        print(f"demo_summary: {exc}", file=sys.stderr)
        return 2

    from mrnav_ros.core.safety import parse_safety_choice
    from mrnav_ros.episodes.run import run_episodes
    from mrnav_ros.evaluation.controllers import OnnxController, with_escape

    # The demo's own draw first, then seeds 0 .. draws-1: the evaluator's one heading draw.
    draws = [prepare_scenes(spec, [], [args.scenario], s)[0]
             for s in [args.seed, *range(args.draws)]]
    scene = draws[0][1]
    # as the demo's nodes run the model: its recorded safety filter and stall escape
    ctrl = with_escape(OnnxController(args.model, spec, safety=parse_safety_choice("model")),
                       spec)
    episodes = run_episodes(ctrl, draws, spec)
    same, rest = episodes[0], episodes[1:]
    won = [e for e in rest if e.record.status.name == "SUCCESS"]
    eff = (sum(e.record.efficiency(spec) for e in won) / len(won)) if won else math.nan
    print(f"[demo] {scene.name}, headings of seed {args.seed}: {result['status']}, "
          f"efficiency {_fmt(result.get('efficiency'))}, connectivity "
          f"{_fmt(result.get('connectivity'))} | mrnav-eval, same scene and headings: "
          f"{same.record.status.name}, efficiency {_fmt(same.record.efficiency(spec))}, "
          f"connectivity {_fmt(same.record.connectivity)}; seeds 0-{args.draws - 1}: "
          f"{len(won)}/{len(rest)} success, efficiency {_fmt(eff)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
