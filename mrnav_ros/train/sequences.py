"""DAgger's aggregated data: labelled robot steps, as rows or as whole sequences.

A reactive student learns from independent rows ``(observation, label)``. A recurrent one
(:class:`~mrnav_ros.train.networks.RecurrentRobotPolicy`) learns from sequences: truncated
back-propagation through time needs each step's predecessors and the state the student held
before the first of them. So a rollout of ``T`` steps of ``E`` environments of ``N`` robots is
cut, per robot, into ``T / L`` sequences of ``L`` steps, each stored with

- ``obs (L, obs_dim)`` and ``labels (L, 2)``: the robot's observations and the teacher's labels;
- ``starts (L,)``: the steps that begin an episode (the state is zeroed there, as in the
  rollout);
- ``h0 (hidden,)``: the student's state before the sequence's first step, as the rollout
  computed it (CleanRL's recurrent PPO stores the same). Later iterations' students would have
  computed another state; the stored one is the usual approximation, and a sequence that
  begins at an episode start does not depend on it.

Every labelled step is kept (``test/test_distill.py`` checks it), up to ``max_rows`` steps; then
the oldest go first. Both data sets save to and load from one ``.npz`` file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["RowData", "SequenceData"]


class RowData:
    """Independent labelled rows (the reactive student's data)."""

    def __init__(self, obs_dim: int, max_rows: int) -> None:
        self.max_rows = int(max_rows)
        self.obs = np.zeros((0, obs_dim), np.float32)
        self.labels = np.zeros((0, 2), np.float32)

    def __len__(self) -> int:
        """Rows held."""
        return len(self.obs)

    @property
    def steps(self) -> int:
        """Labelled robot steps held."""
        return len(self.obs)

    def add(self, obs: np.ndarray, labels: np.ndarray, starts: np.ndarray | None = None,
            h0: np.ndarray | None = None) -> None:
        """Append a rollout's ``obs (T, E, N, D)`` and ``labels (T, E, N, 2)`` as rows."""
        d = obs.shape[-1]
        self.obs = np.concatenate([self.obs, obs.reshape(-1, d)])[-self.max_rows:]
        self.labels = np.concatenate([self.labels, labels.reshape(-1, 2)])[-self.max_rows:]

    def sample(self, rng: np.random.Generator, rows: int) -> dict[str, np.ndarray]:
        """``rows`` rows drawn uniformly: ``obs (rows, D)``, ``labels (rows, 2)``."""
        idx = rng.integers(0, len(self.obs), min(rows, len(self.obs)))
        return {"obs": self.obs[idx], "labels": self.labels[idx]}

    def save(self, path: str | Path) -> None:
        """Write the rows to ``path`` (.npz)."""
        np.savez(path, obs=self.obs, labels=self.labels)

    def load(self, path: str | Path) -> None:
        """Read rows written by :meth:`save`."""
        with np.load(path) as d:
            self.obs, self.labels = d["obs"], d["labels"]


class SequenceData:
    """Labelled sequences of ``length`` steps per robot (the recurrent student's data)."""

    def __init__(self, obs_dim: int, hidden: int, length: int, max_rows: int) -> None:
        if length < 1:
            raise ValueError(f"SequenceData: length must be >= 1, got {length!r}")
        self.length = int(length)
        self.max_sequences = max(1, int(max_rows) // self.length)
        self.obs = np.zeros((0, length, obs_dim), np.float32)
        self.labels = np.zeros((0, length, 2), np.float32)
        self.starts = np.zeros((0, length), np.bool_)
        self.h0 = np.zeros((0, hidden), np.float32)

    def __len__(self) -> int:
        """Sequences held."""
        return len(self.obs)

    @property
    def steps(self) -> int:
        """Labelled robot steps held."""
        return len(self.obs) * self.length

    def add(self, obs: np.ndarray, labels: np.ndarray, starts: np.ndarray,
            h0: np.ndarray) -> None:
        """Append a rollout, cut into sequences.

        ``obs (T, E, N, D)``, ``labels (T, E, N, 2)``, ``starts (T, E)`` (episode starts),
        ``h0 (T // length, E, N, hidden)``: the state before each sequence's first step.
        ``T`` must be a multiple of ``length``.
        """
        t, e, n, d = obs.shape
        el = self.length
        if t % el or h0.shape[:3] != (t // el, e, n):
            raise ValueError(f"SequenceData.add: {t} steps do not cut into sequences of {el} "
                             f"with states {h0.shape}")
        c = t // el

        def cut(x: np.ndarray) -> np.ndarray:  # (T, E, N, ...) -> (C * E * N, L, ...)
            x = x.reshape(c, el, e, n, *x.shape[3:])
            return np.moveaxis(x, 1, 3).reshape(c * e * n, el, *x.shape[4:])

        self.obs = np.concatenate([self.obs, cut(obs)])[-self.max_sequences:]
        self.labels = np.concatenate([self.labels, cut(labels)])[-self.max_sequences:]
        flags = np.broadcast_to(starts[:, :, None], (t, e, n))
        self.starts = np.concatenate([self.starts, cut(flags)])[-self.max_sequences:]
        self.h0 = np.concatenate([self.h0, h0.reshape(c * e * n, -1)])[-self.max_sequences:]

    def sample(self, rng: np.random.Generator, rows: int) -> dict[str, np.ndarray]:
        """About ``rows`` steps as whole sequences, time first: ``obs (L, S, D)``, ..."""
        count = max(1, min(len(self.obs), rows // self.length))
        idx = rng.integers(0, len(self.obs), count)
        return {"obs": np.swapaxes(self.obs[idx], 0, 1),
                "labels": np.swapaxes(self.labels[idx], 0, 1),
                "starts": np.swapaxes(self.starts[idx], 0, 1),
                "h0": self.h0[idx]}

    def save(self, path: str | Path) -> None:
        """Write the sequences to ``path`` (.npz)."""
        np.savez(path, obs=self.obs, labels=self.labels, starts=self.starts, h0=self.h0)

    def load(self, path: str | Path) -> None:
        """Read sequences written by :meth:`save`."""
        with np.load(path) as d:
            self.obs, self.labels = d["obs"], d["labels"]
            self.starts, self.h0 = d["starts"], d["h0"]
