"""One lookup for the package's data: ``config/``, ``models/`` and ``config/scenarios/``.

It finds them in all three ways the package is used:

1. a plain source checkout (including ``pip install -e``, which installs no data_files):
   the directory that holds this package's ``package.xml`` next to the ``mrnav_ros/`` module;
2. a colcon workspace (``--symlink-install`` or not) or any ament prefix:
   ``<prefix>/share/mrnav_ros`` for each prefix on ``AMENT_PREFIX_PATH`` that has the
   ament index marker, exactly as ``ament_index_python`` resolves it;
3. a non-editable ``pip install .`` into a venv: ``<sys.prefix>/share/mrnav_ros``.

``MRNAV_ROS_SHARE`` overrides all of them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "mrnav_ros"


class ResourceNotFound(FileNotFoundError):
    """A config, model or scenario file could not be found; the message lists where it looked."""


def _candidates() -> list[Path]:
    roots: list[Path] = []
    source_root = Path(__file__).resolve().parent.parent
    if (source_root / "package.xml").is_file() and (source_root / PACKAGE).is_dir():
        roots.append(source_root)
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
        if marker.is_file():
            roots.append(Path(prefix) / "share" / PACKAGE)
    roots.append(Path(sys.prefix) / "share" / PACKAGE)
    return roots


def share_dir() -> Path:
    """The first directory that holds this package's ``config/`` folder."""
    override = os.environ.get("MRNAV_ROS_SHARE")
    if override:
        if not (Path(override) / "config").is_dir():
            raise ResourceNotFound(f"MRNAV_ROS_SHARE={override}: no config/ directory there")
        return Path(override)
    tried = _candidates()
    for root in tried:
        if (root / "config").is_dir():
            return root
    raise ResourceNotFound(
        f"{PACKAGE}: no share directory with config/ found; looked in "
        + ", ".join(str(p) for p in tried)
        + " (set MRNAV_ROS_SHARE to override)"
    )


def _find(sub: str, name: str | os.PathLike) -> Path:
    """Resolve ``name``: a path (absolute or with a directory part) as given, else a resource.

    A bare file name is never taken from the working directory, so a stray ``./team.yaml``
    cannot silently replace the package's configuration.
    """
    path = Path(name)
    if path.is_absolute() or os.sep in os.fspath(name):
        if path.exists():
            return path
        raise ResourceNotFound(f"{name}: no such file")
    root = share_dir()
    found = root / sub / name
    if not found.exists():
        raise ResourceNotFound(f"{PACKAGE}: {sub}/{name} not found under {root}")
    return found


def config_path(name: str) -> Path:
    """Path of ``config/<name>`` (or ``name`` itself if it is an existing path)."""
    return _find("config", name)


def model_path(name: str) -> Path:
    """Path of ``models/<name>`` (or ``name`` itself if it is an existing path)."""
    return _find("models", name)


def scenario_dir() -> Path:
    """The directory holding the named scenario YAML files."""
    return share_dir() / "config" / "scenarios"
