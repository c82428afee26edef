"""The package as ROS tooling sees it: package.xml, setup.py/setup.cfg, and a real colcon install.

The manifest checks always run. The colcon builds (``--symlink-install`` and plain, each into
temporary build/install/log bases, nothing written into the checkout) run only with CI=true or
MRNAV_TEST_COLCON=1; each then sources ``install/setup.bash`` in a fresh bash, imports
mrnav_ros from the install space and checks that the resource lookup lands on the installed
share directory that ``ament_index_python`` reports.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import mrnav_ros

REPO = Path(__file__).resolve().parent.parent
RUN_COLCON = (os.environ.get("CI", "").lower() in ("1", "true", "yes")
              or os.environ.get("MRNAV_TEST_COLCON") == "1")
ROBOT_DEPS = {"rclpy", "sensor_msgs", "geometry_msgs", "nav_msgs", "std_msgs",
              "visualization_msgs", "diagnostic_msgs", "rosgraph_msgs", "python3-numpy",
              "python3-yaml"}


def setup_py_keywords() -> dict[str, ast.expr]:
    """The keyword arguments of the ``setup(...)`` call in setup.py, as AST nodes."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            return {kw.arg: kw.value for kw in node.keywords if kw.arg}
    raise AssertionError("setup.py has no setup(...) call")


def test_package_xml_is_an_ament_python_manifest() -> None:
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "mrnav_ros"
    assert root.findtext("export/build_type") == "ament_python"
    assert root.findtext("license") == "Apache-2.0"
    assert root.find("maintainer") is not None and root.find("maintainer").get("email")
    exec_deps = {e.text for e in root.findall("exec_depend")}
    assert ROBOT_DEPS <= exec_deps
    assert any("onnxruntime" in dep for dep in exec_deps)
    assert not any(word in dep for dep in exec_deps for word in ("torch", "numba"))
    assert {"ament_flake8", "ament_pep257", "python3-pytest"} <= \
        {e.text for e in root.findall("test_depend")}


def test_versions_agree() -> None:
    version = ET.parse(REPO / "package.xml").getroot().findtext("version")
    keywords = setup_py_keywords()
    assert version == "0.1.0"
    assert ast.literal_eval(keywords["version"]) == version
    assert mrnav_ros.__version__ == version


def test_setup_py_follows_the_ament_python_layout() -> None:
    keywords = setup_py_keywords()
    assert "tests_require" not in keywords
    names = console_scripts()
    assert names["mrnav-gallery"] == "mrnav_ros.core.gallery:main"
    assert names["mrnav-bench-sim"] == "mrnav_ros.sim.benchmark:main"
    assert all(name.startswith("mrnav-") for name in names)
    assert (REPO / "resource" / "mrnav_ros").is_file()
    cfg = (REPO / "setup.cfg").read_text()
    assert "script_dir=$base/lib/mrnav_ros" in cfg
    assert "install_scripts=$base/lib/mrnav_ros" in cfg


def console_scripts() -> dict[str, str]:
    """``name -> module:function`` of setup.py's console_scripts."""
    scripts = ast.literal_eval(setup_py_keywords()["entry_points"])["console_scripts"]
    return {line.split("=")[0].strip(): line.split("=")[1].strip() for line in scripts}


@pytest.mark.parametrize("name", sorted(console_scripts()))
def test_console_script_target_exists(name: str) -> None:
    module, function = console_scripts()[name].split(":")
    path = REPO / Path(*module.split(".")).with_suffix(".py")
    if not path.is_file():
        pytest.skip(f"{name}: {module} is not written yet")
    tree = ast.parse(path.read_text())
    defined = {node.name for node in tree.body
               if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}
    assert function in defined, f"{name}: {module} has no top-level function {function}()"


# ---------------------------------------------------------------------------------------------
# colcon

CHECK = """
import json
import mrnav_ros
from ament_index_python.packages import get_package_share_directory
from mrnav_ros import resources
from mrnav_ros.core.spec import TeamSpec
print(json.dumps({
    "module": mrnav_ros.__file__,
    "share": str(resources.share_dir()),
    "ament_share": get_package_share_directory("mrnav_ros"),
    "team": str(resources.config_path("team.yaml")),
    "spec_is_default": TeamSpec.load() == TeamSpec(),
    "sensor_msgs": get_package_share_directory("sensor_msgs"),
}))
"""


def colcon_build(tmp: Path, symlink: bool) -> Path:
    """Build the checkout with colcon into ``tmp``; return the install base."""
    colcon = shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon is not installed (requirements/dev.txt has colcon-common-extensions)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("COLCON_")}
    env["COLCON_HOME"] = str(tmp / "colcon_home")  # no user defaults.yaml or mixins
    cmd = [colcon, "--log-base", str(tmp / "log"), "build",
           "--base-paths", str(REPO), "--packages-select", "mrnav_ros",
           "--build-base", str(tmp / "build"), "--install-base", str(tmp / "install"),
           "--event-handlers", "console_cohesion+"]
    if symlink:
        cmd.append("--symlink-install")
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return tmp / "install"


def run_from_install(install: Path, cwd: Path) -> dict:
    """Source ``install/setup.bash`` in a fresh bash and run CHECK with this interpreter."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "MRNAV_ROS_SHARE")}
    env["VENV_PREFIX"] = sys.prefix  # the message packages' ament index is in the venv
    env["CHECK_PY"] = CHECK
    script = (f'source "{install}/setup.bash" && '
              'export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$VENV_PREFIX" && '
              f'"{sys.executable}" -c "$CHECK_PY"')
    proc = subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("symlink", [True, False], ids=["symlink-install", "plain"])
def test_colcon_install(tmp_path: Path, symlink: bool) -> None:
    if not RUN_COLCON:
        pytest.skip("colcon builds run with CI=true or MRNAV_TEST_COLCON=1")
    before = sorted(p.name for p in REPO.iterdir())
    install = colcon_build(tmp_path, symlink)
    assert sorted(p.name for p in REPO.iterdir()) == before, "colcon wrote into the checkout"

    pkg = install / "mrnav_ros"  # colcon's default isolated layout
    share = pkg / "share" / "mrnav_ros"
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" / "mrnav_ros").is_file()
    assert (share / "package.xml").is_file()
    assert (share / "config" / "team.yaml").is_file()
    for script in console_scripts():  # where `ros2 run` looks
        assert os.access(pkg / "lib" / "mrnav_ros" / script, os.X_OK), script

    out = run_from_install(install, tmp_path)
    assert Path(out["ament_share"]) == share
    assert Path(out["sensor_msgs"]).is_dir()
    assert out["spec_is_default"] is True
    team = Path(out["share"]) / "config" / "team.yaml"
    assert team.samefile(share / "config" / "team.yaml")
    if symlink:
        # Modules and data are links back into the checkout; the lookup resolves the module
        # link and so reads the checkout's config, the very files the install links to.
        assert (share / "config" / "team.yaml").is_symlink()
        assert Path(out["module"]).resolve() == REPO / "mrnav_ros" / "__init__.py"
    else:
        assert Path(out["module"]).is_relative_to(pkg), out["module"]
        assert Path(out["share"]) == share
        assert Path(out["team"]) == share / "config" / "team.yaml"
        assert not (share / "config" / "team.yaml").is_symlink()
