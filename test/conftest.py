"""Shared pytest setup: an isolated ROS environment, a headless matplotlib, hypothesis profiles.

The environment is set at import time, i.e. before any test module (and so before anything
that imports rclpy) is collected; subprocesses started by tests inherit it.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import pytest

REPO = Path(__file__).resolve().parent.parent


def _ros_environment() -> None:
    """Point ROS at a private log dir, keep DDS on localhost, pick a domain if none is set."""
    if not os.environ.get("ROS_LOG_DIR"):
        log_dir = tempfile.mkdtemp(prefix="mrnav-pytest-roslog-")
        atexit.register(shutil.rmtree, log_dir, ignore_errors=True)
        os.environ["ROS_LOG_DIR"] = log_dir
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    if not os.environ.get("ROS_DOMAIN_ID"):
        os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 100 + 1)
    # The ROS message packages' ament index lives in the interpreter's prefix (the venv).
    prefix = sys.prefix
    if (Path(prefix) / "share" / "ament_index").is_dir():
        paths = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
        if prefix not in paths:
            os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([*paths, prefix])


_ros_environment()
os.environ["MPLBACKEND"] = "Agg"

try:
    from hypothesis import HealthCheck, settings
except ImportError:  # a runtime-only venv: hypothesis tests are not collected there anyway
    pass
else:
    # No deadlines anywhere: the machines are small and shared, so timing is not a property.
    settings.register_profile(
        "ci",
        deadline=None,
        max_examples=50,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    settings.register_profile("dev", deadline=None, max_examples=100)
    _default = "ci" if os.environ.get("CI", "").lower() in ("1", "true", "yes") else "dev"
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", _default))


@pytest.fixture
def ros_context() -> Iterator[object]:
    """A fresh, initialised ``rclpy.context.Context`` for one test, shut down afterwards.

    Nodes take it as ``Node(name, context=ros_context)``, executors as
    ``SingleThreadedExecutor(context=ros_context)``.
    """
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
