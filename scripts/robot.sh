#!/usr/bin/env bash
# One robot's policy node (no ros2 launch): scripts/robot.sh <id> [extra --ros-args ...]
#   bash scripts/robot.sh 1                      # /robot1/mrnav_policy, config/policy_node.yaml
#   bash scripts/robot.sh 2 -p model_path:=/opt/models/run7.onnx -p use_sim_time:=true
# <id> is a number (robot<id>) or a full name. The node runs in the namespace /<name>, reads
# /<name>/scan, /<name>/odom, /vrpn_mocap/<team>/pose and /team/goal, publishes /<name>/cmd_vel.
#
# On a real robot the nodes of the team and the mocap run on several machines: the ROS
# defaults apply unless you set them (ROS_DOMAIN_ID 0, discovery on the SUBNET). With
# MRNAV_NO_VENV=1 the current Python environment is used as is (e.g. a colcon install);
# otherwise .venv is created/refreshed from requirements/robot.txt.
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
if [[ "${MRNAV_NO_VENV:-0}" != "1" ]]; then
    # shellcheck source=scripts/_venv.sh
    source scripts/_venv.sh requirements/robot.txt
fi
PY="${MRNAV_PY:-python}"
echo "[robot.sh] $name: ROS_DOMAIN_ID=$ROS_DOMAIN_ID discovery=$ROS_AUTOMATIC_DISCOVERY_RANGE" >&2
exec "$PY" -m mrnav_ros.nodes.policy_node --ros-args -r "__ns:=/$name" \
    --params-file config/policy_node.yaml -p "robot_name:=$name" "$@"
