#!/usr/bin/env bash
# One robot's policy node (no ros2 launch): scripts/robot.sh <id> [--robots N] [--ros-args ...]
#   bash scripts/robot.sh 1                      # /robot1/mrnav_policy, config/policy_node.yaml
#   bash scripts/robot.sh 2 -p model_path:=/opt/models/run7.onnx -p use_sim_time:=true
#   bash scripts/robot.sh 4 --robots 5           # robot4 of the team robot1..robot5
# <id> is a number (robot<id>) or a full name. The node runs in the namespace /<name>, reads
# /<name>/scan, /<name>/odom, /vrpn_mocap/<team>/pose and /team/goal, publishes /<name>/cmd_vel.
# --robots N (2-6): the team is robot1..robotN and the team spec the installed team.yaml with
# n_robots N (written to $TMPDIR); other names: -p "team:=[a,b,...]" -p team_config:=FILE.
#
# On a real robot the nodes of the team and the mocap run on several machines: the ROS
# defaults apply unless you set them (ROS_DOMAIN_ID 0, discovery on the SUBNET).
# Python environment: an active virtualenv (VIRTUAL_ENV, e.g. the robot install of the README)
# or MRNAV_NO_VENV=1 (e.g. a sourced colcon install) is used as it is; otherwise .venv is
# created/refreshed from requirements/robot.txt. The node runs as the installed console
# script mrnav-policy-node with the installed config/policy_node.yaml, so a pip or colcon
# install runs the installed package, not this checkout's source.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [[ $# -lt 1 || "$1" == "-h" || "$1" == "--help" ]]; then
    sed -n '2,14p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
    exit 2
fi
id="$1"
shift
robots=""
if [[ "${1:-}" == "--robots" ]]; then
    robots="${2:-}"
    shift 2 || shift $#
    if [[ ! "$robots" =~ ^[2-6]$ ]]; then
        echo "robot.sh: --robots must be a team size from 2 to 6, got '$robots'" >&2
        exit 2
    fi
fi
if [[ "$id" =~ ^[0-9]+$ ]]; then name="robot$id"; else name="$id"; fi
if [[ ! "$name" =~ ^[A-Za-z][A-Za-z0-9_]*$ ]]; then
    echo "robot.sh: invalid robot name '$name'" >&2
    exit 2
fi

export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-0}"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-SUBNET}"
if [[ "${MRNAV_NO_VENV:-0}" != "1" && -z "${VIRTUAL_ENV:-}" ]]; then
    # shellcheck source=scripts/_venv.sh
    source scripts/_venv.sh requirements/robot.txt
fi
if [[ -n "${VIRTUAL_ENV:-}" ]]; then
    export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
export ROS_LOG_DIR="${ROS_LOG_DIR:-${HOME:-/tmp}/.ros/log}"
node="$(command -v mrnav-policy-node || true)"
if [[ -z "$node" ]]; then
    # A colcon install puts the console scripts in <prefix>/lib/mrnav_ros (for ros2 run).
    IFS=: read -ra prefixes <<< "${AMENT_PREFIX_PATH:-}"
    for prefix in "${prefixes[@]}"; do
        if [[ -x "$prefix/lib/mrnav_ros/mrnav-policy-node" ]]; then
            node="$prefix/lib/mrnav_ros/mrnav-policy-node"
            break
        fi
    done
fi
if [[ -z "$node" ]]; then
    echo "robot.sh: mrnav-policy-node is not installed in this environment" \
         "(pip install --no-deps . or a colcon build)" >&2
    exit 2
fi
# From outside the checkout, so that Python imports the installed package.
params="$(cd / && "${MRNAV_PY:-python}" -c 'from mrnav_ros.resources import config_path
print(config_path("policy_node.yaml"))')"
team_params=()
if [[ -n "$robots" ]]; then
    team_config="${TMPDIR:-/tmp}/mrnav_ros_team_$robots.yaml"
    (cd / && "${MRNAV_PY:-python}" -c 'import sys, yaml
from mrnav_ros.core.spec import TeamSpec
print(yaml.safe_dump({"team": TeamSpec.load(n_robots=int(sys.argv[1])).to_dict()},
                     sort_keys=False), end="")' "$robots") >"$team_config"
    team="[$(seq -s, -f 'robot%g' 1 "$robots")]"
    team_params=(-p "team_config:=$team_config" -p "team:=$team")
fi
echo "[robot.sh] $name: ROS_DOMAIN_ID=$ROS_DOMAIN_ID discovery=$ROS_AUTOMATIC_DISCOVERY_RANGE" \
     "node=$node params=$params${robots:+ team=$team}" >&2
cd /
exec "$node" --ros-args -r "__ns:=/$name" --params-file "$params" -p "robot_name:=$name" \
    "${team_params[@]}" "$@"
