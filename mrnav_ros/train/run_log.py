"""A training run's record: ``progress.csv``, TensorBoard scalars and the source revision.

One row per iteration, appended across resumes; on resume the rows logged after the last
checkpoint are dropped (those iterations run again), and so are a stale run's rows when a new
run starts in the same directory. The CSV columns are the TensorBoard tags (:data:`LOG_KEYS`,
x-axis ``global_step``).
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
from collections.abc import Mapping
from pathlib import Path

from mrnav_ros.core.spec import TEAM_SIZES

__all__ = ["LOG_KEYS", "REWARD_TERMS", "RunLogger", "git_revision"]

REWARD_TERMS = ("total", "efficiency", "goal", "collision", "connectivity", "smoothness")
"""Fields of ``core.reward.RewardTerms`` that the world reports per step in ``terms``."""


def git_revision() -> str:
    """``git rev-parse HEAD`` of this source tree, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"



LOG_KEYS = (
    "iteration", "global_step", "time/elapsed", "charts/learning_rate",
    "charts/smoothness_factor", "charts/goal_fraction",
    "charts/episodes", "charts/episode_return", "charts/episode_length",
    "charts/success_rate", "charts/collision_rate", "charts/timeout_rate",
    "charts/connectivity", "charts/efficiency",
    *(f"reward/{k}" for k in REWARD_TERMS),
    "losses/pg_loss", "losses/v_loss", "losses/entropy", "losses/approx_kl",
    "losses/clipfrac", "losses/explained_variance", "charts/action_std",
    "time/sps", "time/env_sps", "time/env_s", "time/learn_s",
    "charts/safety_filtered", "charts/filter_correction", "charts/escaping",
    "charts/teacher_weight", "losses/teacher_mse", "losses/filter_mse",
    *(f"{p}_{k}" for p in ("val", "val_nofilter")
      for k in ("success", "collision", "efficiency", "connectivity")),
    *(f"charts/success_rate_n{n}" for n in TEAM_SIZES),
    *(f"val_n{n}_{k}" for n in TEAM_SIZES
      for k in ("success", "collision", "efficiency", "connectivity")),
)
"""Columns of progress.csv, which are also the TensorBoard tags (x-axis: global_step).

A run on mixed team sizes (``PPOConfig.team_sizes``) also fills the per-size columns
(``_n{N}``); the others leave them empty."""


class RunLogger:
    """progress.csv (appended across resumes) and TensorBoard scalars for one run directory."""

    def __init__(self, run_dir: Path, tensorboard: bool, iteration: int) -> None:
        """Open the logs at ``iteration``, dropping rows and TB events logged after it.

        On resume those are the iterations run after the last checkpoint (they are run again);
        for a new run (iteration 0) they are a stale run's logs in the same directory.
        """
        self.csv_path = run_dir / "progress.csv"
        self._purge_step: int | None = None
        if self.csv_path.exists():
            self._truncate_csv(iteration)
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._file = self.csv_path.open("a", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=LOG_KEYS)
        if new:
            self._csv.writeheader()
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"), purge_step=self._purge_step)

    def _truncate_csv(self, iteration: int) -> None:
        """Keep the header and the rows up to ``iteration`` (rows logged after the checkpoint)."""
        with self.csv_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if int(r["iteration"]) <= iteration]
        self._purge_step = int(kept[-1]["global_step"]) + 1 if kept else 0
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=LOG_KEYS)
            writer.writeheader()
            writer.writerows(kept)
        os.replace(tmp, self.csv_path)

    def write(self, row: Mapping[str, float]) -> None:
        """Append one iteration's row and its scalars."""
        self._csv.writerow({k: row.get(k, float("nan")) for k in LOG_KEYS})
        self._file.flush()
        if self._tb is not None:
            step = int(row["global_step"])
            for key in LOG_KEYS[2:]:
                value = row.get(key, float("nan"))
                if math.isfinite(value):
                    self._tb.add_scalar(key, value, step)

    def close(self) -> None:
        """Flush and close both logs."""
        self._file.close()
        if self._tb is not None:
            self._tb.close()
