"""Style and dependency-direction checks.

- ruff (configured in pyproject.toml: flake8's E/W/F at 99 columns, pep257 docstrings, import
  order) over the package, the tests and setup.py;
- the layers import only what architecture.md allows (checked in a fresh interpreter);
- every requirements file pins exactly.
"""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
LINTED = ["mrnav_ros", "test", "setup.py"]


def ruff(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    """Run the venv's ruff from the repository root."""
    if importlib.util.find_spec("ruff") is None:
        pytest.fail("ruff is not installed: run the tests through scripts/test.sh")
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=REPO, input=stdin,
                          capture_output=True, text=True, timeout=120)


def test_ruff_clean() -> None:
    proc = ruff("check", "--no-cache", "--output-format", "concise", *LINTED)
    assert proc.returncode == 0, f"ruff found problems:\n{proc.stdout}{proc.stderr}"


@pytest.mark.parametrize(("filename", "source", "codes"), [
    ("mrnav_ros/core/x.py", '"""M."""\n\nX = "' + "a" * 94 + '"\n', ["E501"]),
    ("mrnav_ros/core/x.py", '"""M."""\n\nX = "' + "a" * 93 + '"\n', []),
    ("mrnav_ros/core/x.py", '"""M."""\n\n\ndef f() -> int:\n    return 1\n', ["D103"]),
    ("mrnav_ros/core/x.py", "X = 1\n", ["D100"]),
    ("mrnav_ros/core/x.py", '"""M."""\n\nimport os\n', ["F401"]),
    ("test/test_x.py", "def test_f() -> None:\n    assert True\n", []),
])
def test_ruff_config_is_the_project_style(filename: str, source: str, codes: list[str]) -> None:
    """The config really enforces 99 columns and docstrings (outside test/)."""
    proc = ruff("check", "--no-cache", "--output-format", "json", "--stdin-filename", filename,
                "-", stdin=source)
    found = sorted({item["code"] for item in json.loads(proc.stdout or "[]")})
    assert found == codes, proc.stdout + proc.stderr


IMPORT_PROBE = """
import importlib, json, pkgutil, sys
forbidden = tuple(sys.argv[1].split(","))
names, culprits = [], {}


def load(name):
    before = set(sys.modules)
    module = importlib.import_module(name)
    names.append(name)
    for new in set(sys.modules) - before:
        if new.split(".")[0] in forbidden:
            culprits.setdefault(new.split(".")[0], name)
    return module


for package in sys.argv[2:]:
    module = load(package)
    for info in pkgutil.walk_packages(getattr(module, "__path__", []), package + "."):
        load(info.name)
leaked = {top: culprits.get(top, "?") for top in forbidden if top in sys.modules}
print(json.dumps({"modules": names, "leaked": leaked}))
"""

# Layer -> what importing any of its modules must not pull in (docs/architecture.md).
LAYERS = {
    "mrnav_ros.resources": ("rclpy", "torch", "numba", "matplotlib", "onnxruntime"),
    "mrnav_ros.core": ("rclpy", "torch", "numba", "matplotlib", "onnxruntime"),
    "mrnav_ros.runtime": ("rclpy", "torch", "numba"),
    "mrnav_ros.sim": ("rclpy", "torch"),
    "mrnav_ros.episodes": ("rclpy", "torch", "matplotlib"),
    "mrnav_ros.train": ("rclpy",),
    "mrnav_ros.nodes": ("torch", "numba"),
    # The sweep runs mrnav-train and mrnav-eval as subprocesses; ray is its own dependency.
    "mrnav_ros.sweep": ("rclpy", "torch", "numba", "matplotlib"),
}


@pytest.mark.parametrize("layer", list(LAYERS))
def test_layer_imports_only_what_it_may(layer: str) -> None:
    path = REPO / Path(*layer.split("."))
    if not (path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()):
        pytest.skip(f"{layer} does not exist yet")
    forbidden = LAYERS[layer]
    proc = subprocess.run([sys.executable, "-c", IMPORT_PROBE, ",".join(forbidden), layer],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"importing {layer} failed:\n{proc.stderr}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["leaked"] == {}, (
        f"{layer} must not import {sorted(result['leaked'])} at import time; first imported "
        f"by: {result['leaked']} (modules checked: {result['modules']})")
    if layer == "mrnav_ros.core":
        assert "mrnav_ros.core.spec" in result["modules"]


@pytest.mark.parametrize(("package", "leaks"), [("http.client", True), ("colorsys", False)])
def test_import_probe_can_fail(package: str, leaks: bool) -> None:
    # A control for the probe itself: http.client imports the email package, colorsys does not.
    proc = subprocess.run([sys.executable, "-c", IMPORT_PROBE, "email", package],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    leaked = json.loads(proc.stdout.strip().splitlines()[-1])["leaked"]
    assert leaked == ({"email": "http.client"} if leaks else {})


PIN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(\[[A-Za-z0-9,._-]+\])?==[0-9][A-Za-z0-9.+!-]*$")


@pytest.mark.parametrize("name", ["robot", "sim", "train", "dev"])
def test_requirements_pin_exactly(name: str) -> None:
    lines = (REPO / "requirements" / f"{name}.txt").read_text().splitlines()
    pins: dict[str, str] = {}
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("-r "):
            assert (REPO / "requirements" / line[3:].strip()).is_file(), line
            continue
        assert PIN.match(line), f"requirements/{name}.txt: not an exact pin: {line!r}"
        pkg, version = line.split("==")
        pkg = pkg.split("[", 1)[0]  # ray[tune] pins ray
        assert pins.setdefault(pkg.lower(), version) == version, f"conflicting pins for {pkg}"
    if name in ("train", "dev"):
        assert pins.get("torch", "2.13.0") == "2.13.0"
    setuptools = pins.get("setuptools")
    if setuptools is not None:
        assert int(setuptools.split(".")[0]) < 80, "colcon-core needs setuptools<80"


def test_robot_requirements_are_robot_side_only() -> None:
    text = (REPO / "requirements" / "robot.txt").read_text().lower()
    for heavy in ("torch", "numba", "matplotlib", "tensorboard"):
        assert not re.search(rf"^{heavy}\b", text, re.M), heavy
    for needed in ("ros-jazzy-rclpy", "ros-jazzy-rmw-fastrtps-cpp", "numpy", "onnxruntime"):
        assert re.search(rf"^{needed}==", text, re.M), needed


# Package -> the project's packages none of its modules may import, even lazily inside a
# function (docs/architecture.md, "Layers"): dependencies point down only.
INTERNAL_LAYERS = {
    "core": ("sim", "runtime", "episodes", "train", "evaluation", "nodes", "sweep"),
    "sim": ("episodes", "train", "evaluation", "nodes", "sweep"),
    "episodes": ("train", "evaluation", "nodes", "sweep"),
    "train": ("evaluation", "nodes", "sweep"),
}


def _project_imports(path: Path) -> set[str]:
    """The ``mrnav_ros.<package>`` names that ``path`` imports anywhere in its code."""
    import ast

    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        for name in names:
            parts = name.split(".")
            if parts[0] == "mrnav_ros" and len(parts) > 1:
                found.add(parts[1])
    return found


@pytest.mark.parametrize("package", list(INTERNAL_LAYERS))
def test_project_layers_point_down(package: str) -> None:
    forbidden = set(INTERNAL_LAYERS[package])
    bad = {str(p.relative_to(REPO)): sorted(_project_imports(p) & forbidden)
           for p in sorted((REPO / "mrnav_ros" / package).rglob("*.py"))}
    assert {k: v for k, v in bad.items() if v} == {}


def test_project_layer_check_can_fail(tmp_path: Path) -> None:
    probe = tmp_path / "m.py"
    probe.write_text("def f():\n    from mrnav_ros.evaluation.evaluate import main\n")
    assert _project_imports(probe) == {"evaluation"}
