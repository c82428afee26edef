#!/usr/bin/env bash
# Container entry point: the ROS 2 Jazzy and workspace environments, then one robot's node.
#   robot-entrypoint.sh <id> [extra --ros-args ...]   (see scripts/robot.sh)
set -eo pipefail
# shellcheck disable=SC1091
source /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
source /ws/install/setup.bash
set -u
export MRNAV_NO_VENV=1
exec bash /ws/src/mrnav_ros/scripts/robot.sh "$@"
