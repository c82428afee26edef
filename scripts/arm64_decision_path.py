#!/usr/bin/env python3
"""Record / check the robot's ROS-free decision path: dense scan -> observation -> action.

The path checked is the one the policy node runs on the robot, without ROS:

    resample_scan(dense LaserScan)                      (mrnav_ros.core.scan)
    -> observe_robot(..., spec=spec, require_finite=True) (mrnav_ros.core.observation)
    -> OnnxPolicy.load(models/mrnav_policy.onnx, spec).act(obs)
                                                        (mrnav_ros.runtime.policy; the default
                                                         applies the model's lidar safety filter)

Modes:

    record OUT.npz   (x86, project venv) render dense RPLIDAR-like scans with
                     emulate_rplidar_scan in the named scenes near the robot starts (fixed seed),
                     run the path above and store inputs + actions.
    check IN.npz     recompute the actions from the stored inputs with the same path and compare
                     with the stored ones; prints the max absolute difference, the Python
                     version and platform.machine(); exits 1 if the difference exceeds 1e-5.

``check`` needs only Python 3.11 + numpy + PyYAML + onnxruntime (no torch, numba or rclpy), so it
runs on the robot's CPU architecture (scripts/check_arm64.sh runs it on arm64 under qemu).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
# A copy of the sources without package.xml (e.g. the arm64 root) still finds config/ and models/.
if (ROOT / "config").is_dir() and not (ROOT / "package.xml").is_file():
    os.environ.setdefault("MRNAV_ROS_SHARE", str(ROOT))

TOLERANCE = 1e-5
MODEL = "mrnav_policy.onnx"
SEED = 20240611
PER_ROBOT = 20  # samples per (scene, robot): 5 scenes x 3 robots x 20 = 300
N_DENSE = 720  # dense beams per scan
POS_STD = 0.35  # [m] spread of sampled positions around each start
FORMAT = "mrnav_ros.arm64_decision_path/1"


def _spec():
    from mrnav_ros.core.spec import TeamSpec

    return TeamSpec.load()


def decide(data: dict, spec, safety: str | None = "model") -> tuple[np.ndarray, np.ndarray]:
    """(obs (B, obs_dim), actions (B, 2)) from the stored inputs, one sample at a time."""
    from mrnav_ros.core.observation import observe_robot
    from mrnav_ros.core.scan import resample_scan
    from mrnav_ros.resources import model_path
    from mrnav_ros.runtime.policy import OnnxPolicy

    policy = OnnxPolicy.load(model_path(MODEL), spec, safety=safety)
    obs_rows, actions = [], []
    for i in range(data["ranges"].shape[0]):
        beams = resample_scan(data["ranges"][i], float(data["angle_min"]),
                              float(data["angle_increment"]), float(data["range_min"]),
                              float(data["range_max"]), spec)
        obs = observe_robot(data["positions"][i], data["headings"][i], data["velocities"][i],
                            data["teammates"][i], data["goals"][i], beams.ranges,
                            spec=spec, require_finite=True)
        obs_rows.append(obs)
        actions.append(policy.act(obs))
    return np.stack(obs_rows).astype(np.float32), np.stack(actions).astype(np.float32)


def record(out: Path) -> int:
    """Sample the inputs, compute the x86 observations and actions, save them to ``out``."""
    from mrnav_ros.core.geometry import ObstacleSet
    from mrnav_ros.core.scan import emulate_rplidar_scan
    from mrnav_ros.core.scenarios import load_scenario, named_scenarios

    spec = _spec()
    rng = np.random.default_rng(SEED)
    rows: dict[str, list] = {k: [] for k in ("ranges", "positions", "headings", "teammates",
                                             "goals", "velocities", "scene")}
    header = None
    names = list(named_scenarios())
    for s_idx, name in enumerate(names):
        sc = load_scenario(name, spec)
        obstacles = ObstacleSet.from_polygons(list(sc.obstacles), spec)
        n = sc.n_robots
        for r in range(n):
            others = [j for j in range(n) if j != r]
            for _ in range(PER_ROBOT):
                pos = sc.starts[r] + rng.normal(0.0, POS_STD, 2)
                heading = float(rng.uniform(-np.pi, np.pi))
                mates = sc.starts[others] + rng.normal(0.0, POS_STD, (len(others), 2))
                speed = rng.uniform(0.0, spec.v_max)
                ang = rng.uniform(-np.pi, np.pi)
                vel = speed * np.array([np.cos(ang), np.sin(ang)])
                circles = np.column_stack([mates, np.full(len(mates), spec.radius)])
                scan = emulate_rplidar_scan(pos, heading, obstacles, circles, n=N_DENSE)
                h = (scan["angle_min"], scan["angle_increment"], scan["range_min"],
                     scan["range_max"])
                if header is None:
                    header = h
                elif h != header:
                    raise RuntimeError(f"scan header changed: {h} != {header}")
                rows["ranges"].append(np.asarray(scan["ranges"], dtype=np.float32))
                rows["positions"].append(pos)
                rows["headings"].append(heading)
                rows["teammates"].append(mates)
                rows["goals"].append(np.asarray(sc.goal, dtype=np.float64))
                rows["velocities"].append(vel)
                rows["scene"].append(s_idx)
    data = {
        "ranges": np.stack(rows["ranges"]).astype(np.float32),
        "positions": np.stack(rows["positions"]).astype(np.float64),
        "headings": np.asarray(rows["headings"], dtype=np.float64),
        "teammates": np.stack(rows["teammates"]).astype(np.float64),
        "goals": np.stack(rows["goals"]).astype(np.float64),
        "velocities": np.stack(rows["velocities"]).astype(np.float64),
        "scene": np.asarray(rows["scene"], dtype=np.int16),
        "angle_min": np.float64(header[0]),
        "angle_increment": np.float64(header[1]),
        "range_min": np.float64(header[2]),
        "range_max": np.float64(header[3]),
    }
    obs, actions = decide(data, spec)
    _, actions_raw = decide(data, spec, safety=None)
    data.update(
        obs=obs, actions=actions, actions_no_filter=actions_raw,
        scene_names=np.asarray(names), format=np.asarray(FORMAT),
        recorded_on=np.asarray(f"{platform.machine()} Python {platform.python_version()}"),
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **data)
    filtered = int(np.any(actions != actions_raw, axis=1).sum())
    print(f"recorded {len(actions)} samples ({len(names)} scenes, {N_DENSE} dense beams) to "
          f"{out} ({out.stat().st_size} bytes); safety filter changed {filtered} actions; "
          f"machine {platform.machine()}, Python {platform.python_version()}")
    return 0


def check(path: Path) -> int:
    """Recompute the stored decisions here; 1 if an action differs by more than the limit."""
    with np.load(path, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    if str(data.get("format")) != FORMAT:
        print(f"{path}: not a {FORMAT} file", file=sys.stderr)
        return 2
    spec = _spec()
    obs, actions = decide(data, spec)
    _, actions_raw = decide(data, spec, safety=None)
    d_act = float(np.max(np.abs(actions.astype(np.float64) - data["actions"])))
    d_raw = float(np.max(np.abs(actions_raw.astype(np.float64) - data["actions_no_filter"])))
    d_obs = float(np.max(np.abs(obs.astype(np.float64) - data["obs"])))
    import onnxruntime

    print(f"python {platform.python_version()} machine {platform.machine()} "
          f"numpy {np.__version__} onnxruntime {onnxruntime.__version__}")
    print(f"inputs recorded on {data['recorded_on']}: {len(actions)} samples")
    print(f"max |obs diff|               {d_obs:.3g}")
    print(f"max |action diff| (filtered) {d_act:.3g}")
    print(f"max |action diff| (raw net)  {d_raw:.3g}")
    worst = max(d_act, d_raw)
    ok = worst <= TOLERANCE
    print(f"{'OK' if ok else 'FAIL'}: max action difference {worst:.3g} "
          f"{'<=' if ok else '>'} {TOLERANCE:g}")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    """``record OUT.npz`` or ``check IN.npz``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=("record", "check"))
    parser.add_argument("npz", type=Path)
    args = parser.parse_args(argv)
    return record(args.npz) if args.mode == "record" else check(args.npz)


if __name__ == "__main__":
    sys.exit(main())
