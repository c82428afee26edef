"""The one resource lookup (mrnav_ros.resources) in every layout, and TeamSpec.load().

Layouts other than the source checkout are built in tmp_path: a copy of the package outside
any checkout (so the source-root rule cannot apply) plus a fake ament prefix, and each lookup
runs in a fresh interpreter with a controlled environment.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mrnav_ros import resources
from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.resources import ResourceNotFound, config_path, model_path, scenario_dir, share_dir

REPO = Path(__file__).resolve().parent.parent
MARKER = Path("share/ament_index/resource_index/packages/mrnav_ros")
# The modules the lookup and TeamSpec need, as installed (no package.xml next to them).
PACKAGE_FILES = ["__init__.py", "resources.py", "core/__init__.py", "core/spec.py"]

# Lin et al., Sec. IV-A "Training configurations".
PAPER = dict(n_robots=3, radius=0.5, v_max=0.7, n_beams=30, lidar_range=2.0, dt=0.5,
             arena_size=10.0, goal_eps=0.15, comm_range=3.5, r_e=-0.5, w_g=10.0, w_c=1.0,
             w_f=10.0, w_p=5.0, r_goal=10.0, r_collision=-100.0)

LOOKUP = """
import json, sys
if len(sys.argv) > 1:
    sys.prefix = sys.argv[1]
from mrnav_ros import resources
from mrnav_ros.core.spec import TeamSpec
out = {"module": resources.__file__}
try:
    out["share"] = str(resources.share_dir())
    out["team"] = str(resources.config_path("team.yaml"))
    out["n_robots"] = TeamSpec.load().n_robots
    try:
        out["model"] = str(resources.model_path("policy.onnx"))
    except resources.ResourceNotFound as exc:
        out["model_error"] = str(exc)
except resources.ResourceNotFound as exc:
    out["error"] = str(exc)
print(json.dumps(out))
"""


def installed_copy(root: Path, symlink: bool = False) -> Path:
    """The package's lookup modules under ``root/site`` (copied or symlinked, as colcon does)."""
    site = root / "site"
    for rel in PACKAGE_FILES:
        dest = site / "mrnav_ros" / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if symlink:
            dest.symlink_to(REPO / "mrnav_ros" / rel)
        else:
            shutil.copy(REPO / "mrnav_ros" / rel, dest)
    return site


def fake_prefix(root: Path, marker: bool = True, n_robots: int = 5, config: str = "copy",
                model: bool = False) -> Path:
    """An ament prefix holding share/mrnav_ros; ``config`` is copy | files | dir | none.

    ``copy`` writes a team.yaml with ``n_robots`` (so a test can tell which file was read),
    ``files`` symlinks each source config file (colcon --symlink-install), ``dir`` symlinks
    the whole config folder.
    """
    share = root / "share" / "mrnav_ros"
    share.mkdir(parents=True)
    if marker:
        (root / MARKER).parent.mkdir(parents=True, exist_ok=True)
        (root / MARKER).touch()
    if config == "copy":
        (share / "config").mkdir()
        (share / "config" / "team.yaml").write_text(f"team:\n  n_robots: {n_robots}\n")
    elif config == "files":
        (share / "config").mkdir()
        for src in (REPO / "config").glob("*.yaml"):
            (share / "config" / src.name).symlink_to(src)
        (share / "package.xml").symlink_to(REPO / "package.xml")
    elif config == "dir":
        (share / "config").symlink_to(REPO / "config")
    if model:
        (share / "models").mkdir()
        (share / "models" / "policy.onnx").write_bytes(b"not really onnx")
    return root


def lookup(tmp_path: Path, pythonpath: Path, ament: list[Path] | None = None,
           share_override: Path | None = None, sys_prefix: Path | None = None) -> dict:
    """Run the lookup in a fresh interpreter outside the checkout and return its findings."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("MRNAV_ROS_SHARE", "AMENT_PREFIX_PATH", "PYTHONPATH")}
    env["PYTHONPATH"] = str(pythonpath)
    if ament:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(str(p) for p in ament)
    if share_override is not None:
        env["MRNAV_ROS_SHARE"] = str(share_override)
    args = [sys.executable, "-c", LOOKUP]
    # Default: a prefix with no share/mrnav_ros, so a pip-installed copy cannot interfere.
    args.append(str(sys_prefix if sys_prefix is not None else tmp_path / "empty_sys_prefix"))
    proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert Path(out["module"]).is_relative_to(pythonpath), out["module"]
    return out


# ---------------------------------------------------------------------------------------------
# (a) source checkout


def test_source_checkout_in_process(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("MRNAV_ROS_SHARE", raising=False)
    monkeypatch.chdir(tmp_path)
    assert share_dir() == REPO
    assert config_path("team.yaml") == REPO / "config" / "team.yaml"
    assert scenario_dir() == REPO / "config" / "scenarios"


def test_source_checkout_wins_over_ament_prefix(tmp_path: Path) -> None:
    prefix = fake_prefix(tmp_path / "prefix", n_robots=5)
    out = lookup(tmp_path, REPO, ament=[prefix])
    assert Path(out["share"]) == REPO
    assert Path(out["team"]) == REPO / "config" / "team.yaml"
    assert out["n_robots"] == 3


# ---------------------------------------------------------------------------------------------
# (b) installed share dir found through AMENT_PREFIX_PATH


def test_installed_share_via_ament_prefix_path(tmp_path: Path) -> None:
    site = installed_copy(tmp_path)
    prefix = fake_prefix(tmp_path / "install", n_robots=5, model=True)
    out = lookup(tmp_path, site, ament=[tmp_path / "no_such_prefix", prefix])
    assert Path(out["share"]) == prefix / "share" / "mrnav_ros"
    assert Path(out["team"]) == prefix / "share" / "mrnav_ros" / "config" / "team.yaml"
    assert out["n_robots"] == 5  # TeamSpec.load() read the installed file
    assert Path(out["model"]) == prefix / "share" / "mrnav_ros" / "models" / "policy.onnx"


def test_prefix_without_ament_marker_is_skipped(tmp_path: Path) -> None:
    site = installed_copy(tmp_path)
    unmarked = fake_prefix(tmp_path / "unmarked", marker=False, n_robots=7)
    marked = fake_prefix(tmp_path / "marked", n_robots=4)
    out = lookup(tmp_path, site, ament=[unmarked, marked])
    assert Path(out["share"]) == marked / "share" / "mrnav_ros"
    assert out["n_robots"] == 4


def test_first_marked_prefix_wins_like_an_overlay(tmp_path: Path) -> None:
    site = installed_copy(tmp_path)
    overlay = fake_prefix(tmp_path / "overlay", n_robots=4)
    underlay = fake_prefix(tmp_path / "underlay", n_robots=6)
    out = lookup(tmp_path, site, ament=[overlay, underlay])
    assert out["n_robots"] == 4
    out = lookup(tmp_path, site, ament=[underlay, overlay])
    assert out["n_robots"] == 6


def test_pip_installed_share_under_sys_prefix(tmp_path: Path) -> None:
    # `pip install .` puts data_files under <sys.prefix>/share without an index marker.
    site = installed_copy(tmp_path)
    venv = fake_prefix(tmp_path / "venv", marker=False, n_robots=2)
    out = lookup(tmp_path, site, sys_prefix=venv)
    assert Path(out["share"]) == venv / "share" / "mrnav_ros"
    assert out["n_robots"] == 2


def test_nothing_found_lists_where_it_looked(tmp_path: Path) -> None:
    site = installed_copy(tmp_path)
    unmarked = fake_prefix(tmp_path / "unmarked", marker=False)
    out = lookup(tmp_path, site, ament=[unmarked])
    assert "share" not in out
    assert "MRNAV_ROS_SHARE" in out["error"]
    assert str(tmp_path / "empty_sys_prefix" / "share" / "mrnav_ros") in out["error"]


# ---------------------------------------------------------------------------------------------
# (c) symlinked installs (colcon build --symlink-install) and the MRNAV_ROS_SHARE override


@pytest.mark.parametrize("config", ["files", "dir"])
def test_symlinked_share_dir(tmp_path: Path, config: str) -> None:
    site = installed_copy(tmp_path)
    prefix = fake_prefix(tmp_path / "install", config=config)
    out = lookup(tmp_path, site, ament=[prefix])
    share = prefix / "share" / "mrnav_ros"
    assert Path(out["share"]) == share  # the install path, not the resolved source path
    assert Path(out["team"]) == share / "config" / "team.yaml"
    assert Path(out["team"]).resolve() == (REPO / "config" / "team.yaml").resolve()
    assert out["n_robots"] == TeamSpec.load().n_robots
    assert "models/policy.onnx" in out["model_error"]


def test_symlinked_module_resolves_to_its_source_checkout(tmp_path: Path) -> None:
    # colcon --symlink-install links the modules back into the source tree: the lookup
    # resolves the link and uses the checkout, whose config the install links to anyway.
    site = installed_copy(tmp_path, symlink=True)
    prefix = fake_prefix(tmp_path / "install", config="files")
    out = lookup(tmp_path, site, ament=[prefix])
    assert Path(out["share"]) == REPO
    assert Path(out["team"]).samefile(prefix / "share" / "mrnav_ros" / "config" / "team.yaml")


def test_share_override_beats_everything(tmp_path: Path) -> None:
    override = fake_prefix(tmp_path / "override", marker=False, n_robots=9)
    prefix = fake_prefix(tmp_path / "install", n_robots=5)
    share = override / "share" / "mrnav_ros"
    out = lookup(tmp_path, REPO, ament=[prefix], share_override=share)
    assert Path(out["share"]) == share
    assert out["n_robots"] == 9


def test_share_override_without_config_is_an_error(tmp_path: Path) -> None:
    out = lookup(tmp_path, REPO, share_override=tmp_path / "typo")
    assert "error" in out and "MRNAV_ROS_SHARE" in out["error"]


# ---------------------------------------------------------------------------------------------
# config_path / model_path


@pytest.fixture
def in_checkout(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """The source-checkout lookup, run from an unrelated working directory."""
    monkeypatch.delenv("MRNAV_ROS_SHARE", raising=False)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_missing_config_names_the_file_and_the_root(in_checkout: Path) -> None:
    with pytest.raises(ResourceNotFound, match=r"config/no_such\.yaml not found under") as err:
        config_path("no_such.yaml")
    assert str(REPO) in str(err.value)
    assert isinstance(err.value, FileNotFoundError)


def test_missing_model_names_the_file(in_checkout: Path) -> None:
    with pytest.raises(ResourceNotFound, match=r"models/no_such_policy\.onnx not found"):
        model_path("no_such_policy.onnx")


def test_existing_paths_are_returned_as_given(in_checkout: Path) -> None:
    team = REPO / "config" / "team.yaml"
    assert config_path(str(team)) == team
    local = in_checkout / "policy.onnx"
    local.write_bytes(b"x")
    assert model_path(str(local)) == local
    assert model_path("./policy.onnx") == Path("policy.onnx")  # explicit path, cwd-relative


def test_missing_absolute_path_is_an_error(in_checkout: Path) -> None:
    with pytest.raises(ResourceNotFound, match="no such file"):
        config_path(str(in_checkout / "gone.yaml"))
    with pytest.raises(ResourceNotFound, match="no such file"):
        model_path(str(in_checkout / "gone.onnx"))


def test_bare_config_name_ignores_the_working_directory(in_checkout: Path) -> None:
    (in_checkout / "team.yaml").write_text("team:\n  n_robots: 8\n")
    assert config_path("team.yaml") == REPO / "config" / "team.yaml"


def test_module_api() -> None:
    assert resources.PACKAGE == "mrnav_ros"
    assert issubclass(ResourceNotFound, FileNotFoundError)


# ---------------------------------------------------------------------------------------------
# TeamSpec.load()


def write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` and return it."""
    path.write_text(text)
    return path


def test_defaults_are_the_papers_numbers() -> None:
    spec = TeamSpec()
    assert {k: getattr(spec, k) for k in PAPER} == PAPER
    assert spec.arena_walls is True
    assert spec.beam_half_width_deg == 6.0  # half the 12 deg spacing (see spec docstring)
    assert spec.obs_dim == 2 + 2 + 2 * 2 + 30


def test_shipped_team_yaml_equals_the_defaults(in_checkout: Path) -> None:
    assert TeamSpec.load() == TeamSpec()


def test_file_and_keyword_overrides(tmp_path: Path) -> None:
    path = write(tmp_path / "team.yaml", "team:\n  n_robots: 4\n  v_max: 1\n")
    spec = TeamSpec.load(path)
    assert (spec.n_robots, spec.v_max) == (4, 1.0)
    assert isinstance(spec.v_max, float)
    assert spec.obs_dim == 2 + 2 + 2 * 3 + 30
    assert {k: getattr(spec, k) for k in PAPER if k not in ("n_robots", "v_max")} == \
        {k: v for k, v in PAPER.items() if k not in ("n_robots", "v_max")}
    assert TeamSpec.load(path, n_robots=2).n_robots == 2  # keyword beats file
    flat = write(tmp_path / "flat.yaml", "dt: 0.25\n")  # a mapping without `team:`
    assert TeamSpec.load(flat).dt == 0.25
    assert TeamSpec.load(write(tmp_path / "empty.yaml", "")) == TeamSpec()


def test_unknown_key_names_the_key_and_the_file(tmp_path: Path) -> None:
    path = write(tmp_path / "typo.yaml", "team:\n  n_robot: 3\n")
    with pytest.raises(ConfigError) as err:
        TeamSpec.load(path)
    assert "n_robot" in str(err.value) and str(path) in str(err.value)
    with pytest.raises(ConfigError, match="lidar_rnage"):
        TeamSpec.load(tmp_path / "typo.yaml", lidar_rnage=3.0)


@pytest.mark.parametrize("line", ["n_robots: 3.5", "n_robots: true", "radius: '0.5'",
                                  "radius: false", "arena_walls: 1", "arena_walls: 'yes'",
                                  "dt: [0.5]"])
def test_wrong_type_is_rejected(tmp_path: Path, line: str) -> None:
    path = write(tmp_path / "team.yaml", f"team:\n  {line}\n")
    key = line.split(":")[0]
    with pytest.raises(ConfigError) as err:
        TeamSpec.load(path)
    assert key in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("line", ["radius: -0.5", "n_robots: 0", "dt: .nan", "v_max: .inf",
                                  "lidar_range: 0.4", "comm_range: 1.0"])
def test_meaningless_value_is_rejected(tmp_path: Path, line: str) -> None:
    path = write(tmp_path / "team.yaml", f"team:\n  {line}\n")
    with pytest.raises(ConfigError) as err:
        TeamSpec.load(path)
    assert line.split(":")[0] in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("text", ["team: [1, 2\n", "team:\n  n_robots: 3\n n_beams: 30\n",
                                  "team: {n_robots: 3\n"])
def test_invalid_yaml_names_the_file(tmp_path: Path, text: str) -> None:
    path = write(tmp_path / "broken.yaml", text)
    with pytest.raises(ConfigError, match="not valid YAML") as err:
        TeamSpec.load(path)
    assert str(path) in str(err.value)


def test_non_mapping_and_missing_file_name_the_file(tmp_path: Path) -> None:
    path = write(tmp_path / "list.yaml", "- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping") as err:
        TeamSpec.load(path)
    assert str(path) in str(err.value)
    with pytest.raises(ConfigError, match="cannot read") as err:
        TeamSpec.load(tmp_path / "absent.yaml")
    assert "absent.yaml" in str(err.value)


@pytest.mark.parametrize("text", ["team: [1, 2]\n", "team: {}\nextra: 1\n"])
def test_bad_team_section_is_a_config_error(tmp_path: Path, text: str) -> None:
    path = write(tmp_path / "team.yaml", text)
    with pytest.raises(ConfigError) as err:
        TeamSpec.load(path)
    assert str(path) in str(err.value)


def test_empty_team_section_means_defaults(tmp_path: Path) -> None:
    assert TeamSpec.load(write(tmp_path / "team.yaml", "team:\n")) == TeamSpec()
