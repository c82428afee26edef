"""Build script for the ``mrnav_ros`` ament_python package (colcon, pip and rosdep all use it)."""

from glob import glob
from os.path import isfile

from setuptools import find_packages, setup

PACKAGE = "mrnav_ros"


def _files(*patterns: str) -> list[str]:
    """Sorted regular files matching the glob ``patterns`` (relative to the package folder).

    A missing or empty folder gives an empty list, so a checkout without models still builds.
    """
    return sorted({path for pattern in patterns for path in glob(pattern) if isfile(path)})


_DATA = [
    ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
    (f"share/{PACKAGE}", ["package.xml"]),
    (f"share/{PACKAGE}/config", _files("config/*.yaml", "config/*.rviz")),
    (f"share/{PACKAGE}/config/scenarios", _files("config/scenarios/*.yaml")),
    (f"share/{PACKAGE}/models", _files("models/*.onnx", "models/*.json", "models/*.md")),
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    # Empty folders are left out: an entry with no files would only make an empty directory.
    data_files=[(dest, files) for dest, files in _DATA if files],
    # Runtime dependencies are declared in package.xml (rosdep) and pinned in requirements/;
    # the ROS wheels cannot be expressed here, so pip installs use --no-deps.
    install_requires=["numpy", "PyYAML"],
    zip_safe=True,
    maintainer="mrnav_ros maintainers",
    maintainer_email="mrnav-maintainers@example.com",
    description="Learned decentralized multi-robot navigation (Lin et al.) for ROS 2 Jazzy.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            # Offline tools (numpy / matplotlib / numba; no ROS graph):
            "mrnav-gallery = mrnav_ros.core.gallery:main",
            "mrnav-bench-sim = mrnav_ros.sim.benchmark:main",
            # Training and ONNX export (torch; requirements/train.txt):
            "mrnav-train = mrnav_ros.train.cli:main",
            "mrnav-export = mrnav_ros.train.export:main",
            "mrnav-distill = mrnav_ros.train.distill:main",
            "mrnav-bench-learn = mrnav_ros.train.benchmark:main",
            # Seed-by-method sweeps on Ray Tune and their figures (ray; requirements/train.txt):
            "mrnav-sweep = mrnav_ros.sweep.run:main",
            "mrnav-sweep-report = mrnav_ros.sweep.report:main",
            # Evaluation (APF baseline, ONNX models or checkpoints):
            "mrnav-eval = mrnav_ros.evaluation.evaluate:main",
            "mrnav-eval-loop = mrnav_ros.evaluation.loop:main",
            "mrnav-bound = mrnav_ros.evaluation.bound:main",
            # ROS 2 nodes, started as `<name> --ros-args --params-file ...`
            # (no `ros2 run` with the PyPI wheels):
            "mrnav-policy-node = mrnav_ros.nodes.policy_node:main",
            "mrnav-sim-node = mrnav_ros.nodes.sim_node:main",
            "mrnav-team-monitor = mrnav_ros.nodes.team_monitor:main",
            "mrnav-guide-node = mrnav_ros.nodes.guide_node:main",
            "mrnav-bench-node = mrnav_ros.nodes.benchmark:main",
            "mrnav-bench-soak = mrnav_ros.nodes.soak:main",
        ],
    },
)
