"""The sweep grid of ``mrnav-sweep``: methods x seeds x budgets, each trial one ``mrnav-train``.

A grid file has one top-level key, ``sweep``; every mapping in it rejects unknown keys with an
error naming the file and the key::

    sweep:
      name: paper_comparison            # Ray Tune experiment name (folder under SWEEP_DIR/tune)
      methods: [joint, mappo, ippo]     # mrnav-train --mode
      seeds: [1, 2, 3]                  # mrnav-train --seed
      budgets:                          # one or more; each trial runs under one of them
        - {time_budget: 3600}           #   --time-budget [s] and/or --total-steps [team-steps]
      train:                            # further mrnav-train options for every trial
        sim_config: config/sim_train.yaml   # (the option name with '_', as in config/train.yaml)
        checkpoint_every: 25
      method_train:                     # options for one method only (override ``train``)
        ippo: {}
      eval:                             # how each trial's selected checkpoint is evaluated
        select: validation200           # the suite that ranks trials (progress, best so far)
        checkpoint: best                # best: best.pt if the trainer kept one, else
                                        #   checkpoint.pt; last: checkpoint.pt (the end of
                                        #   the budget)
        suites: [validation200, random100]  # suites of mrnav-sweep-report
        horizon: 256                    # mrnav-eval --horizon
        safety_filter: model            # mrnav-eval --safety-filter
        references: [apf, planner]      # mrnav-eval --apf / --planner in the report
      resources:
        cpus_per_trial: 1               # Ray CPUs per trial (one trial per core by default)
        torch_threads: 1                # mrnav-train --torch-threads (and numba/OpenMP threads)

The sweep sets ``mode``, ``seed``, ``run_dir``, ``resume``, ``time_budget``,
``total_steps``, ``torch_threads`` and ``progress_bar`` itself; naming them under ``train`` is
an error. Everything else is passed to ``mrnav-train`` as ``--name value`` (booleans as
``--name`` / ``--no-name``) and checked against ``mrnav-train --help`` before any trial starts.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from mrnav_ros.core.spec import ConfigError

__all__ = [
    "BUDGET_KEYS",
    "CHECKPOINT_CHOICES",
    "CHECKPOINT_FILES",
    "METHODS",
    "REFERENCES",
    "RESERVED_TRAIN_KEYS",
    "Budget",
    "EvalSpec",
    "Grid",
    "Resources",
    "Trial",
    "console_script",
    "known_suites",
    "option_argv",
    "train_option_flags",
]

METHODS: tuple[str, ...] = ("joint", "mappo", "ippo")
"""``mrnav-train --mode`` choices."""
BUDGET_KEYS: tuple[str, ...] = ("time_budget", "total_steps")
"""Keys of one budget (``mrnav-train --time-budget`` / ``--total-steps``)."""
RESERVED_TRAIN_KEYS: frozenset[str] = frozenset({
    "mode", "seed", "run_dir", "resume", "time_budget", "total_steps", "torch_threads",
    "progress_bar"})
"""``mrnav-train`` options that the sweep sets itself (not allowed under ``train``)."""
FILE_OPTIONS: frozenset[str] = frozenset({"config", "team"})
"""``mrnav-train`` options that a resumed run takes from its checkpoint instead."""
REFERENCES: tuple[str, ...] = ("apf", "planner")
"""Reference controllers of the report (``mrnav-eval --apf`` / ``--planner``)."""
CHECKPOINT_FILES: tuple[str, ...] = ("best.pt", "checkpoint.pt")
"""A run directory's selected checkpoint with ``eval.checkpoint: best``: the first of these that
exists (``best.pt`` is the trainer's best by validation200 when it validates during training,
``checkpoint.pt`` the last). With ``eval.checkpoint: last`` it is ``checkpoint.pt``."""
CHECKPOINT_CHOICES: tuple[str, ...] = ("best", "last")
"""Values of ``eval.checkpoint``."""


def _mapping(value: Any, where: str, keys: Iterable[str]) -> dict[str, Any]:
    """``value`` as a dict whose keys are all in ``keys``; else ConfigError naming ``where``."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
    allowed = list(keys)
    unknown = sorted(str(k) for k in value if k not in allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {allowed}")
    return dict(value)


def _list(value: Any, where: str) -> list[Any]:
    """``value`` as a non-empty list without repeats (a scalar becomes a one-item list)."""
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    if not items or any(v is None for v in items):
        raise ConfigError(f"{where}: needs at least one value")
    if len({repr(v) for v in items}) != len(items):
        raise ConfigError(f"{where}: repeated values in {items}")
    return items


def _scalar_options(value: Any, where: str) -> dict[str, Any]:
    """An options mapping ``name -> scalar`` (str, int, float or bool)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a mapping of mrnav-train options")
    out: dict[str, Any] = {}
    for key, val in value.items():
        if not isinstance(key, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", key):
            raise ConfigError(f"{where}: option names are mrnav-train's with '_' "
                              f"(e.g. sim_config), got {key!r}")
        if key in RESERVED_TRAIN_KEYS:
            raise ConfigError(f"{where}.{key}: set by the sweep (methods, seeds, budgets, "
                              f"resources.torch_threads); remove it here")
        if isinstance(val, (list, tuple, dict)) or val is None:
            raise ConfigError(f"{where}.{key}: expected one value, got {val!r}")
        out[key] = val
    return out


def option_argv(options: Mapping[str, Any]) -> list[str]:
    """Options as mrnav-train arguments.

    ``{"sim_config": "x", "tensorboard": False}`` -> ``["--sim-config", "x", "--no-tensorboard"]``.
    """
    argv: list[str] = []
    for key, val in options.items():
        flag = key.replace("_", "-")
        if isinstance(val, bool):
            argv.append(f"--{flag}" if val else f"--no-{flag}")
        else:
            argv += [f"--{flag}", str(val)]
    return argv


def console_script(name: str) -> list[str]:
    """The command that runs console script ``name`` of this installation.

    The script beside the running interpreter first (a Ray worker runs the venv's Python, not
    necessarily with the venv's ``bin`` on PATH), then PATH.
    """
    import shutil

    beside = Path(sys.executable).with_name(name)
    if beside.is_file():
        return [str(beside)]
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name}: not found beside {sys.executable} nor on PATH "
                                f"(install the package: pip install -e .)")
    return [found]


def train_option_flags(command: Sequence[str] | None = None) -> frozenset[str]:
    """The long options of ``mrnav-train --help`` (``--x/--no-x`` counts as ``x``), '-' as '_'."""
    cmd = list(command) if command is not None else console_script("mrnav-train")
    proc = subprocess.run([*cmd, "--help"], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} --help failed ({proc.returncode}):\n{proc.stderr}")
    flags = set(re.findall(r"(?<![\w-])--([a-z][a-z0-9-]*)", proc.stdout))
    return frozenset(f.replace("-", "_") for f in flags if f != "help")


def known_suites() -> tuple[str, ...] | None:
    """The scene suites ``mrnav-eval --suite`` knows (None if they cannot be found here)."""
    import importlib

    for module in ("mrnav_ros.core.suites", "mrnav_ros.core.scenarios"):
        try:
            return tuple(importlib.import_module(module).SUITES)
        except (ImportError, AttributeError):
            continue
    return None


@dataclasses.dataclass(frozen=True)
class Budget:
    """One training budget: wall-clock seconds and/or team-steps (whichever ends first)."""

    time_budget: float | None = None
    total_steps: int | None = None

    def __post_init__(self) -> None:
        if self.time_budget is None and self.total_steps is None:
            raise ConfigError("budget: give time_budget [s] and/or total_steps [team-steps]")
        if self.time_budget is not None and not (self.time_budget > 0
                                                 and math.isfinite(self.time_budget)):
            raise ConfigError(f"budget: time_budget must be > 0 s, got {self.time_budget}")
        if self.total_steps is not None and self.total_steps < 1:
            raise ConfigError(f"budget: total_steps must be >= 1, got {self.total_steps}")

    @property
    def label(self) -> str:
        """Short name: ``t600s``, ``n2000000`` or ``t600s_n2000000``."""
        parts = []
        if self.time_budget is not None:
            parts.append(f"t{self.time_budget:g}s")
        if self.total_steps is not None:
            parts.append(f"n{self.total_steps}")
        return "_".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """The budget as in the grid file (unset keys left out)."""
        return {k: v for k in BUDGET_KEYS if (v := getattr(self, k)) is not None}

    def argv(self) -> list[str]:
        """``mrnav-train`` budget options."""
        return option_argv(self.to_dict())


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """How a trial's selected checkpoint is evaluated (``mrnav-eval`` options)."""

    select: str = "validation200"
    suites: tuple[str, ...] = ("validation200", "random100")
    horizon: int = 256
    safety_filter: str = "model"
    references: tuple[str, ...] = REFERENCES
    checkpoint: str = "best"
    """Which checkpoint of a trial is evaluated (:data:`CHECKPOINT_CHOICES`)."""

    def __post_init__(self) -> None:
        if self.checkpoint not in CHECKPOINT_CHOICES:
            raise ConfigError(f"eval.checkpoint: {self.checkpoint!r}, expected one of "
                              f"{list(CHECKPOINT_CHOICES)}")
        suites = known_suites()
        for suite in self.suites:
            if suites is not None and suite not in suites:
                raise ConfigError(f"eval.suites: unknown suite {suite!r}; one of {list(suites)}")
        if self.select not in self.suites:
            raise ConfigError(f"eval.select: {self.select!r} must be one of eval.suites "
                              f"{list(self.suites)}")
        if self.horizon < 1:
            raise ConfigError(f"eval.horizon must be >= 1, got {self.horizon}")
        for ref in self.references:
            if ref not in REFERENCES:
                raise ConfigError(f"eval.references: unknown {ref!r}; one of {list(REFERENCES)}")
        from mrnav_ros.core.safety import parse_safety_choice

        try:
            parse_safety_choice(self.safety_filter)
        except ValueError as exc:
            raise ConfigError(f"eval.safety_filter: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The evaluation protocol as in the grid file."""
        return {"select": self.select, "suites": list(self.suites), "horizon": self.horizon,
                "safety_filter": self.safety_filter, "references": list(self.references),
                "checkpoint": self.checkpoint}


@dataclasses.dataclass(frozen=True)
class Resources:
    """What one trial takes: Ray CPUs and the trainer's threads."""

    cpus_per_trial: float = 1.0
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if not self.cpus_per_trial > 0:
            raise ConfigError(f"resources.cpus_per_trial must be > 0, got {self.cpus_per_trial}")
        if self.torch_threads < 1:
            raise ConfigError(f"resources.torch_threads must be >= 1, got {self.torch_threads}")

    def to_dict(self) -> dict[str, Any]:
        """The resources as in the grid file."""
        return {"cpus_per_trial": self.cpus_per_trial, "torch_threads": self.torch_threads}


@dataclasses.dataclass(frozen=True)
class Trial:
    """One point of the grid: one ``mrnav-train`` run in ``SWEEP_DIR/runs/<name>``."""

    name: str
    method: str
    seed: int
    budget: Budget
    options: dict[str, Any]
    """Further ``mrnav-train`` options (grid ``train`` then ``method_train``)."""
    torch_threads: int

    def group(self, several_budgets: bool) -> str:
        """The method label of figures and tables: ``joint`` or ``joint t600s``."""
        return f"{self.method} {self.budget.label}" if several_budgets else self.method

    def train_argv(self, run_dir: str | Path, resume: bool) -> list[str]:
        """``mrnav-train`` arguments: a fresh run in ``run_dir``, or ``--resume run_dir``.

        A resumed run is given the same options again (``mrnav-train --resume`` accepts
        unchanged values), except ``config`` and ``team``, which it takes from the checkpoint.
        """
        common = [*self.budget.argv(), "--torch-threads", str(self.torch_threads),
                  "--no-progress-bar"]
        if resume:
            rest = {k: v for k, v in self.options.items() if k not in FILE_OPTIONS}
            return ["--resume", str(run_dir), *common, *option_argv(rest)]
        return ["--mode", self.method, "--seed", str(self.seed), "--run-dir", str(run_dir),
                *common, *option_argv(self.options)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (for Ray's param space and status files)."""
        return {"name": self.name, "method": self.method, "seed": self.seed,
                "budget": self.budget.to_dict(), "options": dict(self.options),
                "torch_threads": self.torch_threads}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Trial":
        """Inverse of :meth:`to_dict`."""
        return cls(data["name"], data["method"], int(data["seed"]), Budget(**data["budget"]),
                   dict(data["options"]), int(data["torch_threads"]))


GRID_KEYS = ("name", "methods", "seeds", "budgets", "train", "method_train", "eval",
             "resources")


@dataclasses.dataclass(frozen=True)
class Grid:
    """A parsed, validated sweep grid (see the module docstring for the file format)."""

    name: str
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    budgets: tuple[Budget, ...]
    train: dict[str, Any] = dataclasses.field(default_factory=dict)
    method_train: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    eval: EvalSpec = EvalSpec()
    resources: Resources = Resources()

    @classmethod
    def load(cls, path: str | Path) -> "Grid":
        """Read and validate a grid file."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = "<grid>") -> "Grid":
        """Validate ``{"sweep": {...}}``; ConfigError names ``source`` and the bad key."""
        top = _mapping(data, source, ["sweep"])
        if "sweep" not in top:
            raise ConfigError(f"{source}: needs a top-level 'sweep' mapping")
        where = f"{source}: sweep"
        raw = _mapping(top["sweep"], where, GRID_KEYS)
        for key in ("methods", "seeds", "budgets"):
            if key not in raw:
                raise ConfigError(f"{where}: needs '{key}'")
        name = str(raw.get("name", "sweep"))
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
            raise ConfigError(f"{where}.name: letters, digits, '.', '_' and '-' only, "
                              f"got {name!r}")
        methods = tuple(str(m) for m in _list(raw["methods"], f"{where}.methods"))
        for m in methods:
            if m not in METHODS:
                raise ConfigError(f"{where}.methods: unknown method {m!r}; one of "
                                  f"{list(METHODS)}")
        seeds_raw = _list(raw["seeds"], f"{where}.seeds")
        if not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds_raw):
            raise ConfigError(f"{where}.seeds: integers only, got {seeds_raw}")
        budgets = []
        for k, b in enumerate(_list(raw["budgets"], f"{where}.budgets")):
            b = _mapping(b, f"{where}.budgets[{k}]", BUDGET_KEYS)
            try:
                budgets.append(Budget(
                    time_budget=None if b.get("time_budget") is None
                    else float(b["time_budget"]),
                    total_steps=None if b.get("total_steps") is None
                    else int(b["total_steps"])))
            except (ConfigError, TypeError, ValueError) as exc:
                raise ConfigError(f"{where}.budgets[{k}]: {exc}") from None
        if len({b.label for b in budgets}) != len(budgets):
            raise ConfigError(f"{where}.budgets: repeated budgets")
        train = _scalar_options(raw.get("train"), f"{where}.train")
        method_train = {}
        for m, opts in _mapping(raw.get("method_train"), f"{where}.method_train",
                                methods).items():
            method_train[m] = _scalar_options(opts, f"{where}.method_train.{m}")
        try:
            ev = _mapping(raw.get("eval"), f"{where}.eval",
                          [f.name for f in dataclasses.fields(EvalSpec)])
            if "suites" in ev:
                ev["suites"] = tuple(_list(ev["suites"], f"{where}.eval.suites"))
            if "references" in ev:
                ev["references"] = tuple(ev["references"] or ())
            if "safety_filter" in ev:
                ev["safety_filter"] = str(ev["safety_filter"])
            eval_spec = EvalSpec(**ev)
            res = _mapping(raw.get("resources"), f"{where}.resources",
                           [f.name for f in dataclasses.fields(Resources)])
            resources = Resources(**res)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: {exc}") from None
        return cls(name, methods, tuple(seeds_raw), tuple(budgets), train, method_train,
                   eval_spec, resources)

    def to_dict(self) -> dict[str, Any]:
        """The grid as a file would hold it (``Grid.from_dict(g.to_dict()) == g``)."""
        return {"sweep": {
            "name": self.name, "methods": list(self.methods), "seeds": list(self.seeds),
            "budgets": [b.to_dict() for b in self.budgets], "train": dict(self.train),
            "method_train": {m: dict(o) for m, o in self.method_train.items()},
            "eval": self.eval.to_dict(), "resources": self.resources.to_dict()}}

    def trials(self) -> list[Trial]:
        """Every trial, method-major then budget then seed: ``joint_s1``, ``joint_s2``, ..."""
        several = len(self.budgets) > 1
        out = []
        for method in self.methods:
            options = {**self.train, **self.method_train.get(method, {})}
            for budget in self.budgets:
                for seed in self.seeds:
                    name = f"{method}_s{seed}" + (f"_{budget.label}" if several else "")
                    out.append(Trial(name, method, seed, budget, options,
                                     self.resources.torch_threads))
        return out

    def check_train_options(self, flags: Iterable[str]) -> None:
        """ConfigError if an option under ``train``/``method_train`` is not an mrnav-train flag.

        ``flags``: :func:`train_option_flags` (option names with '_').
        """
        known = set(flags)
        sections = [("train", self.train)] + [(f"method_train.{m}", o)
                                              for m, o in self.method_train.items()]
        for section, options in sections:
            unknown = sorted(k for k in options if k not in known)
            if unknown:
                raise ConfigError(f"sweep.{section}: {unknown} are not mrnav-train options "
                                  f"(see mrnav-train --help; write them with '_')")
