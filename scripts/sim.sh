#!/usr/bin/env bash
# The sim-in-the-loop robots (no ros2 launch): scripts/sim.sh [scenario] [extra --ros-args ...]
#   bash scripts/sim.sh                               # narrow_passageway, real time
#   bash scripts/sim.sh gear -p real_time_factor:=4.0 -p scan_count:=1080
# <scenario> is a name in config/scenarios/ or a path to a scenario YAML. The simulator
# publishes /clock: start the other nodes with -p use_sim_time:=true. With MRNAV_NO_VENV=1 the
# current Python environment is used; otherwise .venv is set up from requirements/sim.txt.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

scenario="narrow_passageway"
if [[ $# -ge 1 && "$1" != -* ]]; then
    scenario="$1"
    shift
fi
if [[ "${MRNAV_NO_VENV:-0}" != "1" ]]; then
    # shellcheck source=scripts/_venv.sh
    source scripts/_venv.sh requirements/sim.txt
fi
PY="${MRNAV_PY:-python}"
exec "$PY" -m mrnav_ros.nodes.sim_node --ros-args --params-file config/sim_node.yaml \
    -p "scenario:=$scenario" "$@"
