"""Result plots of the evaluation harness: metric bar charts and training curves.

In the layout of the paper's quantitative comparison (Fig. "A quantitative comparison among
independent PPO, MAPPO and our method"): bars of success rate, connectivity and efficiency per
method, and the accumulated total reward over training. With several models (seeds) per
method the bar is the mean, the error bar the std, and dots mark every model's min and max;
training curves with several runs of one name show their mean and a min-max band.

matplotlib is imported inside the functions and only its object API (``Figure``) is used, so
plotting is headless (Agg) and leaves no global pyplot state.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CURVE_COLUMNS",
    "BAR_METRICS",
    "metric_bars",
    "parse_curve_args",
    "read_progress_csv",
    "safe_name",
    "training_curves",
]

BAR_METRICS: tuple[tuple[str, str], ...] = (
    ("success_rate", "Success rate"),
    ("connectivity", "Connectivity"),
    ("efficiency", "Efficiency"),
    ("collision_rate", "Collision rate"),
    ("timeout_rate", "Timeout rate"),
)
"""(metric key, panel title) of the bar charts, in panel order."""

CURVE_COLUMNS: dict[str, tuple[str, ...]] = {
    "global_step": ("global_step", "step", "team_steps"),
    "iteration": ("iteration",),
    "episode_return": ("episode_return", "charts/episode_return"),
    "success_rate": ("success_rate", "charts/success_rate"),
}
"""Accepted CSV column names for each plotted quantity (the trainer writes ``charts/...``)."""

_METHOD_COLORS = ("#3a6fd8", "#f28e2b", "#1fa12e", "#d62728", "#8e44ad", "#8c564b", "#17a2a2")


def safe_name(text: str) -> str:
    """``text`` with every character outside ``[A-Za-z0-9._-]`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", text)


def _color(i: int) -> str:
    """Colour of method ``i``."""
    return _METHOD_COLORS[i % len(_METHOD_COLORS)]


def metric_bars(path: str | Path, methods: Sequence[tuple[str, Mapping[str, Mapping[str, float]]]],
                title: str | None = None, dpi: int = 110) -> Path:
    """Bar charts of the metrics per method; return the written image path.

    ``methods``: ``(name, aggregate)`` pairs, where ``aggregate[metric]`` holds ``mean``,
    ``std``, ``min``, ``max`` and ``n`` (as ``evaluate.aggregate`` returns). A metric without
    value (``n == 0``, e.g. connectivity with no success) is drawn as "n/a".
    """
    from matplotlib.figure import Figure

    path = Path(path)
    fig = Figure(figsize=(3.0 * len(BAR_METRICS), 3.2), dpi=dpi)
    names = [name for name, _ in methods]
    x = np.arange(len(methods))
    for k, (key, label) in enumerate(BAR_METRICS):
        ax = fig.add_subplot(1, len(BAR_METRICS), k + 1)
        for i, (_, agg) in enumerate(methods):
            stat = agg.get(key, {"n": 0})
            if not stat.get("n"):
                ax.text(i, 0.0, "n/a", ha="center", va="bottom", fontsize=8)
                continue
            mean, std = float(stat["mean"]), float(stat.get("std", 0.0) or 0.0)
            ax.bar(i, mean, width=0.6, color=_color(i), alpha=0.85,
                   yerr=std if stat["n"] > 1 else None, capsize=4)
            if stat["n"] > 1:
                ax.plot([i, i], [stat["min"], stat["max"]], linestyle="none", marker="o",
                        markersize=3, color="black")
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.axhline(0.0, color="black", linewidth=0.6)
        if key.endswith("_rate"):
            ax.set_ylim(0.0, 1.05)
        ax.grid(axis="y", alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def read_progress_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trainer ``progress.csv`` into float arrays keyed by the names of CURVE_COLUMNS.

    Missing or empty cells read NaN; a column found under none of its accepted names is left
    out. Raises ``ValueError`` if the file has no step column (``global_step`` or
    ``iteration``) or no rows.
    """
    path = Path(path)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    out: dict[str, np.ndarray] = {}
    for key, aliases in CURVE_COLUMNS.items():
        col = next((a for a in aliases if a in rows[0]), None)
        if col is None:
            continue

        def number(text: Any) -> float:
            try:
                return float(text)
            except (TypeError, ValueError):
                return math.nan

        out[key] = np.array([number(r.get(col)) for r in rows], dtype=np.float64)
    if "global_step" not in out and "iteration" not in out:
        raise ValueError(f"{path}: needs a 'global_step' or 'iteration' column, has "
                         f"{sorted(rows[0])}")
    return out


def parse_curve_args(items: Sequence[str]) -> dict[str, list[Path]]:
    """``[NAME=]CSV`` arguments -> ``{name: [csv, ...]}`` (default name: the CSV's folder)."""
    runs: dict[str, list[Path]] = {}
    for item in items:
        name, sep, file = item.partition("=")
        if not sep:
            file = name
            name = Path(file).parent.name or Path(file).stem
        runs.setdefault(name, []).append(Path(file))
    return runs


def training_curves(path: str | Path, runs: Mapping[str, Sequence[str | Path]],
                    dpi: int = 110) -> Path:
    """Episode return and success rate over training, one curve (or band) per run name.

    Several CSVs under one name are interpolated onto a common step axis (the overlap of
    their ranges) and drawn as mean with a min-max band, as for the paper's three seeds.
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    path = Path(path)
    panels = (("episode_return", "Episode return"), ("success_rate", "Success rate"))
    fig = Figure(figsize=(9.0, 3.4), dpi=dpi)
    axes = [fig.add_subplot(1, len(panels), k + 1) for k in range(len(panels))]
    for i, (name, files) in enumerate(runs.items()):
        tables = [read_progress_csv(f) for f in files]
        xkey = "global_step" if all("global_step" in t for t in tables) else "iteration"
        for ax, (key, label) in zip(axes, panels):
            series = [(t[xkey], t[key]) for t in tables if key in t]
            series = [(x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in series]
            series = [(x, y) for x, y in series if x.size]
            if not series:
                continue
            if len(series) == 1:
                ax.plot(series[0][0], series[0][1], color=_color(i), label=name)
            else:
                lo = max(float(x.min()) for x, _ in series)
                hi = min(float(x.max()) for x, _ in series)
                grid = np.linspace(lo, hi, 200) if hi > lo else np.array([lo])
                ys = np.stack([np.interp(grid, x, y) for x, y in series])
                ax.plot(grid, ys.mean(axis=0), color=_color(i),
                        label=f"{name} (mean of {len(series)})")
                ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=_color(i),
                                alpha=0.2, linewidth=0)
            ax.set_title(label, fontsize=10)
            ax.set_xlabel("team steps" if xkey == "global_step" else "iteration")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 200k, 1.5M: no overlap
            ax.grid(alpha=0.3)
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
