#!/usr/bin/env bash
# The robot's ROS-free decision path on Python 3.12 (the system Python of ROS 2 Jazzy on
# Ubuntu 24.04; the project's venv and CI use 3.11 because the PyPI ROS wheels are cp311).
#
#   bash scripts/check_python312.sh            # MRNAV_PYTHON312 picks the interpreter
#
# Builds .venv-py312 (once) with requirements/robot.txt's non-ROS pins (numpy, PyYAML,
# onnxruntime) plus pytest and hypothesis, then runs
#   1. the robot-side core tests that need neither torch, numba nor ROS: scan resampling,
#      observation, reward and metrics;
#   2. the decision path on the shipped model: OnnxPolicy.load (sidecar and stamp checks),
#      resample_scan of an emulated RPLIDAR scan, observe_robot, OnnxPolicy.act with the
#      safety filter, for every robot of every named scene.
# rclpy itself is not covered: its PyPI wheels exist for cp311 only.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

python="${MRNAV_PYTHON312:-}"
if [[ -z "$python" ]]; then
    if command -v python3.12 >/dev/null 2>&1 && python3.12 --version >/dev/null 2>&1; then
        python=python3.12
    elif command -v pyenv >/dev/null 2>&1 && pyenv prefix 3.12 >/dev/null 2>&1; then
        python="$(pyenv prefix 3.12)/bin/python3.12"
    else
        echo "[py312] no Python 3.12 found (set MRNAV_PYTHON312)" >&2
        exit 2
    fi
fi
venv=.venv-py312
if [[ ! -x "$venv/bin/python" ]]; then
    "$python" -m venv "$venv"
fi
pins=$(grep -E '^(numpy|PyYAML|onnxruntime)==' requirements/robot.txt)
dev=$(grep -E '^(pytest|hypothesis)==' requirements/dev.txt)
# shellcheck disable=SC2086
"$venv/bin/pip" install -q $pins $dev 2>&1 | grep -v '^WARNING: Location' || true
"$venv/bin/python" --version
PYTHONPATH="$PWD" "$venv/bin/python" -m pytest -q -p no:cacheprovider \
    test/test_scan.py test/test_observation.py test/test_reward.py test/test_metrics.py
PYTHONPATH="$PWD" "$venv/bin/python" - <<'PY'
import math
import sys

import numpy as np

from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.observation import observe_robot, teammate_indices
from mrnav_ros.core.scan import emulate_rplidar_scan, resample_scan
from mrnav_ros.core.scenarios import load_scenario, named_scenarios
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.resources import model_path
from mrnav_ros.runtime.policy import OnnxPolicy

spec = TeamSpec.load()
policy = OnnxPolicy.load(model_path("mrnav_policy.onnx"), spec)
count = 0
for name in named_scenarios():
    sc = load_scenario(name, spec)
    obstacles = ObstacleSet.from_polygons(list(sc.obstacles), spec)
    heads = np.zeros(spec.n_robots)
    for i in range(spec.n_robots):
        mates = sc.starts[teammate_indices(spec.n_robots)[i]]
        circles = np.column_stack([mates, np.full(len(mates), spec.radius)])
        scan = emulate_rplidar_scan(sc.starts[i], heads[i], obstacles, circles)
        beams = resample_scan(scan["ranges"], scan["angle_min"], scan["angle_increment"],
                              scan["range_min"], scan["range_max"], spec).ranges
        obs = observe_robot(sc.starts[i], heads[i], np.zeros(2), mates, sc.goal, beams,
                            spec=spec, require_finite=True)
        action = policy.act(obs)
        assert action.shape == (2,) and np.isfinite(action).all()
        assert math.hypot(*action) <= spec.v_max + 1e-6
        count += 1
print(f"decision path on Python {sys.version.split()[0]}: {count} robots of "
      f"{len(named_scenarios())} named scenes, every action finite and within v_max")
PY
