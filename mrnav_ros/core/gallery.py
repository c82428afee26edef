"""``mrnav-gallery``: render every scenario kind to PNG files for a visual check.

Renders the five named scenes (block, gear, groove, narrow passageway, corridor with corners)
and a few random scenes (default: the first two of the ``random100`` suite) with the initial
lidar readings, one PNG each, and prints each file's path::

    mrnav-gallery --out out/gallery --seeds 10000 10001 10002

Exits 0 on success, 2 with a one-line ``mrnav-gallery: error: ...`` message otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from mrnav_ros.console import console_main
from mrnav_ros.core.random_scenes import RandomSceneParams, random_scenario
from mrnav_ros.core.scenarios import load_scenario, named_scenarios
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.core.suites import RANDOM100_SEEDS

PROG = "mrnav-gallery"
TITLES = {
    "block": "Block",
    "gear": "Gear",
    "groove": "Groove",
    "narrow_passageway": "Narrow passageway",
    "corridor_with_corners": "Corridor with corners",
}


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``mrnav-gallery``."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/gallery"),
                        help="output directory (default: out/gallery)")
    parser.add_argument("--seeds", type=int, nargs="*", default=list(RANDOM100_SEEDS[:2]),
                        help="seeds of the random scenes (default: the first two random100 "
                             "seeds, %(default)s)")
    parser.add_argument("--team", type=Path, default=None,
                        help="team spec YAML (default: config/team.yaml)")
    parser.add_argument("--random-config", type=Path, default=None,
                        help="random scene YAML (default: the random100 suite's code defaults)")
    parser.add_argument("--no-lidar", action="store_true", help="do not draw lidar readings")
    return parser


@console_main("mrnav-gallery")
def main(argv: Sequence[str] | None = None) -> int:
    """Render the gallery; return the exit status."""
    from mrnav_ros.core.figures import render_scene

    args = build_parser().parse_args(argv)
    try:
        spec = TeamSpec.load(args.team)
        params = (RandomSceneParams.load(args.random_config) if args.random_config
                  else RandomSceneParams())
        scenes = [(name, TITLES.get(name, name), load_scenario(name, spec))
                  for name in named_scenarios()]
        for k, seed in enumerate(args.seeds, start=1):
            scenes.append((f"random_{seed}", f"Random scenario {k} (seed {seed})",
                           random_scenario(seed, spec, params)))
        for name, title, scenario in scenes:
            path = render_scene(args.out / f"{name}.png", scenario, spec, title=title,
                                show_lidar=not args.no_lidar)
            print(path)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
