#!/usr/bin/env bash
# One robot's policy node (no ros2 launch): scripts/robot.sh <id> [extra --ros-args ...]
#   bash scripts/robot.sh 1                      # /robot1/mrnav_policy, config/policy_node.yaml
#   bash scripts/robot.sh 2 -p model_path:=/opt/models/run7.onnx -p use_sim_time:=true
# <id> is a number (robot<id>) or a full name. The node runs in the namespace /<name>, reads
# /<name>/scan, /<name>/odom, /vrpn_mocap/<team>/pose and /team/goal, publishes /<name>/cmd_vel.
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
    sed -n '2,11p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
    exit 2
fi
id="$1"
shift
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
echo "[robot.sh] $name: ROS_DOMAIN_ID=$ROS_DOMAIN_ID discovery=$ROS_AUTOMATIC_DISCOVERY_RANGE" \
     "node=$node params=$params" >&2
cd /
exec "$node" --ros-args -r "__ns:=/$name" --params-file "$params" -p "robot_name:=$name" "$@"
