"""The team spec: every constant of the paper's task in one typed, validated object.

Defaults are the paper's numbers (Lin et al., Sec. IV-A "Training configurations").
A YAML file (``config/team.yaml``) may override any field; unknown keys are rejected.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the file and the field."""


CONNECTIVITY_RULES = ("pairwise", "mst")
"""Values of :attr:`TeamSpec.connectivity`."""

TEAM_SIZES = range(2, 7)
"""The team sizes N the scenes, suites and simulator are built and tested for (2 to 6)."""


def default_connectivity(n_robots: int) -> str:
    """The connectivity rule a team of ``n_robots`` uses unless told otherwise.

    ``"pairwise"`` (the paper's: every pair within d) up to three robots, ``"mst"`` (a connected
    communication graph) beyond: every pair of six robots within 3.5 m forces a tight cluster.
    ``scripts/sim_demo.sh --robots N`` and mixed-size training (``PPOConfig.team_sizes``) use it.
    """
    return "pairwise" if int(n_robots) <= 3 else "mst"


def parse_team_sizes(text: str, field: str = "team_sizes") -> tuple[int, ...]:
    """Team sizes written ``"2-6"`` (a range), ``"2 3 5"`` or ``"2,3,5"`` -> sorted, unique sizes.

    ``""`` -> ``()``. Every size must lie in :data:`TEAM_SIZES`; ``ConfigError`` names
    ``field`` otherwise.
    """
    text = str(text).strip()
    if not text:
        return ()
    sizes: set[int] = set()
    try:
        for part in text.replace(",", " ").split():
            lo, dash, hi = part.partition("-")
            first, last = int(lo), int(hi if dash else lo)
            if first > last:
                raise ValueError(part)
            sizes.update(range(first, last + 1))
    except ValueError:
        raise ConfigError(f"{field}: {text!r} is not a list of team sizes (\"2-6\" or "
                          f"\"2 3 5\")") from None
    outside = sorted(n for n in sizes if n not in TEAM_SIZES)
    if outside:
        raise ConfigError(f"{field}: team sizes {outside} are outside "
                          f"{TEAM_SIZES.start}..{TEAM_SIZES.stop - 1}")
    return tuple(sorted(sizes))


@dataclasses.dataclass(frozen=True)
class TeamSpec:
    """Constants of the multi-robot navigation task (paper Sec. IV-A)."""

    n_robots: int = 3
    """N, robots in the team."""
    radius: float = 0.5
    """R, robot radius [m]."""
    v_max: float = 0.7
    """Maximum robot speed [m/s]; actions are clipped to this norm."""
    n_beams: int = 30
    """Laser beams per robot (one every 360/n_beams deg, beam 0 points along body +x)."""
    lidar_range: float = 2.0
    """Sensing range of each beam [m]; no return reads as this value."""
    beam_half_width_deg: float = 6.0
    """Each beam reads the nearest return within +-this angle of its direction [deg].

    The paper says only "a laser ejector every 12 deg". Half the beam spacing makes the 30
    sectors tile the full circle, so the simulated lidar and the resampled RPLIDAR scan are the
    same conservative measurement and nothing thin hides between beams.
    """
    dt: float = 0.5
    """Control interval Delta t [s]."""
    arena_size: float = 10.0
    """Side of the square arena [m]; the arena is [0, arena_size]^2."""
    arena_walls: bool = True
    """Whether the arena boundary is a wall: visible to the lidar and a collision on contact."""
    goal_eps: float = 0.15
    """epsilon_g, radius of the goal zone for the team centroid [m]."""
    comm_range: float = 3.5
    """d, communication range threshold between any two robots [m]."""
    connectivity: str = "pairwise"
    """Which pairs must stay within d: ``"pairwise"`` (the paper's rule: every pair) or ``"mst"``
    (the communication graph stays connected: every edge of the team's minimum spanning tree is
    within d). The connectivity metric, the reward's R_f and the start check follow it
    (:func:`mrnav_ros.core.metrics.connection_lengths`); for two robots the rules agree."""
    r_e: float = -0.5
    """Per-step efficiency penalty."""
    w_g: float = 10.0
    """Weight of the goal term R_g."""
    w_c: float = 1.0
    """Weight of the collision term R_c."""
    w_f: float = 10.0
    """Weight of the connectivity (formation) term R_f."""
    w_p: float = 5.0
    """Weight of the smoothness term R_p."""
    r_goal: float = 10.0
    """R_g when the centroid reaches the goal zone."""
    r_collision: float = -100.0
    """R_c on any collision."""

    def __post_init__(self) -> None:
        """Reject physically meaningless values with a message naming the field."""
        checks = {
            "n_robots": self.n_robots >= 1,
            "radius": self.radius > 0,
            "v_max": self.v_max > 0,
            "n_beams": self.n_beams >= 1,
            "lidar_range": self.lidar_range > self.radius,
            "beam_half_width_deg": 0 <= self.beam_half_width_deg < 90,
            "dt": self.dt > 0,
            "arena_size": self.arena_size > 4 * self.radius,
            "goal_eps": self.goal_eps > 0,
            "comm_range": self.comm_range > 2 * self.radius,
            "connectivity": self.connectivity in CONNECTIVITY_RULES,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                ok = False
            if not ok:
                raise ConfigError(f"team spec: invalid value {name}={value!r}")

    @property
    def obs_dim(self) -> int:
        """Length of one robot's observation [o_v, o_g, o_m, o_e]."""
        return 2 + 2 + 2 * (self.n_robots - 1) + self.n_beams

    @property
    def beam_spacing(self) -> float:
        """Angle between neighbouring beams [rad]."""
        return 2.0 * math.pi / self.n_beams

    @property
    def beam_half_width(self) -> float:
        """Half-width of each beam's sector [rad]."""
        return math.radians(self.beam_half_width_deg)

    def beam_angles(self) -> np.ndarray:
        """Body-frame beam directions [rad], beam 0 along +x, counter-clockwise."""
        return np.arange(self.n_beams, dtype=np.float64) * self.beam_spacing

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (for YAML/JSON sidecars)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> "TeamSpec":
        """Build a spec from a mapping, rejecting unknown keys and wrong types."""
        return dataclass_from_mapping(cls, data, source, "team spec")

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> "TeamSpec":
        """Load ``config/team.yaml`` (or ``path``), then apply keyword overrides."""
        if path is None:
            from mrnav_ros.resources import config_path

            path = config_path("team.yaml")
        path = Path(path)
        data = load_yaml_mapping(path)
        if "team" in data:
            extra = sorted(set(data) - {"team"})
            if extra:
                raise ConfigError(f"{path}: unknown top-level key(s) {extra} beside 'team'")
            data = data["team"]
            if data is None:
                data = {}
            if not isinstance(data, Mapping):
                raise ConfigError(
                    f"{path}: field 'team' must be a mapping, got {type(data).__name__}"
                )
        data = dict(data)
        data.update(overrides)
        return cls.from_dict(data, source=str(path))

    def replace(self, **changes: Any) -> "TeamSpec":
        """Return a copy with some fields changed (validated)."""
        return self.from_dict({**self.to_dict(), **changes}, source="<override>")


SPEC_FIELDS_CHECKED = ("n_robots", "n_beams", "lidar_range", "beam_half_width_deg", "v_max",
                       "radius")
"""Team-spec fields that change what the observation means or what the action does.

n_robots sets the teammate part of the vector; n_beams, lidar_range and beam_half_width_deg
set the lidar part; v_max scales the network's output and the clip; radius is the size of the
teammates in the lidar and the clearance the policy learned. Other fields (rewards, arena,
dt, comm_range) only shaped training: the runtime loader lists differences in them
(:attr:`mrnav_ros.runtime.policy.OnnxPolicy.spec_differences_ignored`), and a fine-tune
(``init_from``) may change them.
"""


FIELDS_ADDED_LATER = ("connectivity",)
"""Team-spec fields that older sidecars and checkpoints lack; a missing one means its default."""


def _same(a: Any, b: Any) -> bool:
    """Field equality; floats within 1e-9 relative (JSON round trip is exact anyway)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def spec_differences(trained: Mapping[str, Any], current: TeamSpec,
                     fields: tuple[str, ...] | None = None,
                     labels: tuple[str, str] = ("model", "robot")) -> list[str]:
    """``"field: model=X, robot=Y"`` for each of ``fields`` (default: all) whose values differ.

    ``trained`` is a team-spec dict (a sidecar's or a checkpoint's), ``current`` the spec it is
    compared with; ``labels`` name the two sides in the messages.
    """
    now = current.to_dict()
    theirs, ours = labels
    out = []
    defaults = TeamSpec().to_dict()
    for name in (tuple(now) if fields is None else fields):
        if name not in trained and _same(now[name], defaults[name]) \
                and name in FIELDS_ADDED_LATER:
            continue  # a file from before the field existed used its default
        if name not in trained:
            out.append(f"{name}: missing in the {theirs}'s team spec, {ours}={now[name]!r}")
        elif not _same(trained[name], now[name]):
            out.append(f"{name}: {theirs}={trained[name]!r}, {ours}={now[name]!r}")
    return out


def dataclass_from_mapping(cls: type, data: Any, source: str, label: str) -> Any:
    """Build the config dataclass ``cls`` from a mapping of its scalar fields.

    The one loader behind every typed config (team spec, train config): unknown keys, wrong
    types and invalid values raise :class:`ConfigError` naming ``source`` and the field.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: {label} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown {label} key(s) {unknown}; known keys: {sorted(fields)}"
        )
    kwargs = {key: _coerce(value, type(fields[key].default), f"{source}: field {key!r}")
              for key, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def parse_overrides(defaults: Any, items: Sequence[str], flag: str) -> Any:
    """``KEY=VALUE`` overrides of a frozen dataclass (values typed by the field's default).

    A tuple field takes comma-separated numbers (``sides=1.1,1.4``), a bool field true/false
    or 1/0. Unknown keys and values of the wrong type raise ``ValueError`` naming ``flag``;
    the dataclass checks the rest.
    """
    fields = {f.name: getattr(defaults, f.name) for f in dataclasses.fields(defaults)}
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"{flag}: expected KEY=VALUE with KEY one of "
                             f"{sorted(fields)}, got {item!r}")
        kind = type(fields[key])
        try:
            if kind is tuple:
                changes[key] = tuple(float(x) for x in text.split(","))
            elif kind is bool:  # bool("false") would be True
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                changes[key] = text.lower() in ("true", "1")
            else:
                changes[key] = kind(text) if kind is not str else text
        except ValueError:
            raise ValueError(f"{flag}: {key} needs a {kind.__name__}, "
                             f"got {text!r}") from None
    return dataclasses.replace(defaults, **changes)


def team_size_key(key: Any, label: str, error: type[Exception]) -> int:
    """A per-team-size table's key as a team size, or ``error`` naming ``label``.

    An integer >= 1 or its digits, as JSON writes them (the stall escape, the command gain).
    """
    if isinstance(key, str) and key.isdigit():
        key = int(key)
    if isinstance(key, bool) or not isinstance(key, (int, np.integer)) or key < 1:
        raise error(f"{label}: by_team_size keys must be team sizes (integers >= 1), "
                    f"got {key!r}")
    return int(key)


def optional_dataclass(cls: type, data: Any, label: str, error: type[Exception]) -> Any:
    """``None`` (the setting is off) stays None; else :func:`dataclass_from_mapping`.

    For the settings a sidecar or checkpoint stores or omits (safety filter, stall escape);
    their loader's :class:`ConfigError` is raised as ``error``, the module's own error type.
    """
    if data is None:
        return None
    try:
        return dataclass_from_mapping(cls, data, label, "settings")
    except ConfigError as exc:
        raise error(str(exc)) from None


def _coerce(value: Any, kind: type, where: str) -> Any:
    """Convert a YAML scalar to the field's type, or raise ConfigError."""
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} must be true/false, got {value!r}")
    if kind is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if kind is str and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, got {value!r}")
    return value


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Read a YAML file that must hold a mapping; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data
