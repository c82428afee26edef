#!/usr/bin/env bash
# The main job: the sim-in-the-loop demo. Sets up .venv from requirements/sim.txt (skipped when
# up to date), then runs scripts/sim_demo.sh: the simulator node, three policy nodes with the
# shipped model (models/mrnav_policy.onnx) and the team monitor, on a private ROS domain, on
# the narrow-passageway scene. It prints progress, exits 0 when the team's centroid reaches the
# goal (printing the result JSON and trajectory PNG paths) and non-zero otherwise.
# Extra arguments go to scripts/sim_demo.sh, e.g.
#   bash scripts/demo.sh --scenario gear --rtf 5 --out /tmp/demo
# The scenario gallery (the former demo) is `mrnav-gallery --out out/gallery`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# shellcheck source=scripts/_venv.sh
source scripts/_venv.sh requirements/sim.txt

echo "[mrnav demo] bash scripts/sim_demo.sh $*" >&2
exec bash scripts/sim_demo.sh "$@"
