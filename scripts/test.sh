#!/usr/bin/env bash
# The test suite: sets up .venv from requirements/dev.txt (skipped when up to date), then runs
#   python -m pytest test -q [extra pytest args]
# e.g. `bash scripts/test.sh test/test_resources.py -k share`.
# Each run gets its own ROS_DOMAIN_ID (1..100, from this shell's pid) and a private
# ROS_LOG_DIR, so two runs on one machine do not see each other's nodes.
# With CI=true (or MRNAV_TEST_COLCON=1) test/test_colcon.py also builds the package with
# colcon (symlinked and plain) and imports it from the install space.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

export ROS_DOMAIN_ID="$(($$ % 100 + 1))"
ROS_LOG_DIR="$(mktemp -d "${TMPDIR:-/tmp}/mrnav-test-roslog.XXXXXX")"
export ROS_LOG_DIR
trap 'rm -rf "$ROS_LOG_DIR"' EXIT

# shellcheck source=scripts/_venv.sh
source scripts/_venv.sh requirements/dev.txt

echo "[mrnav test] ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_LOG_DIR=$ROS_LOG_DIR CI=${CI:-}" >&2
if [[ $# -eq 0 ]]; then
    set -- test
fi
python -m pytest -q "$@"
