"""ROS-free process handling for the in-the-loop evaluator: private domains and node groups.

- :func:`domain_lease` hands out a ``ROS_DOMAIN_ID`` that no other run on this machine holds:
  an exclusive ``flock`` on ``$TMPDIR/mrnav_ros_domains/<id>.lock``, the same lock files that
  ``scripts/sim_demo.sh`` and the test suite take, dropped when the block ends or the
  process dies.
- :class:`NodeGroup` starts each node in its own session (so a terminal's Ctrl-C reaches only
  the evaluator, which then stops the nodes in order) and stops them all: SIGTERM to every
  process group, then SIGKILL to whatever is left after ``grace`` seconds, then reaps them.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO

__all__ = ["NodeGroup", "domain_lease", "lock_folder", "ros_environment"]


def lock_folder() -> Path:
    """The folder of the domain lock files (shared with sim_demo.sh and the tests)."""
    folder = Path(os.environ.get("TMPDIR") or tempfile.gettempdir()) / "mrnav_ros_domains"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@contextmanager
def domain_lease(start: int | None = None, first: int = 1, last: int = 100) -> Iterator[int]:
    """A free ROS domain id in ``first..last`` (searched from ``start``), locked while in use.

    The caller's own ``ROS_DOMAIN_ID`` is skipped. Raises RuntimeError when all are taken.
    """
    own = os.environ.get("ROS_DOMAIN_ID", "")
    span = last - first + 1
    offset = (os.getpid() if start is None else start - first) % span
    folder = lock_folder()
    for k in range(span):
        domain = first + (offset + k) % span
        if str(domain) == own:
            continue
        fd = os.open(folder / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            yield domain
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        return
    raise RuntimeError(f"no free ROS domain id in {first}..{last} (lock files in {folder})")


def ros_environment(domain: int, log_dir: Path, base: Mapping[str, str] | None = None,
                    prefix: str | None = None) -> dict[str, str]:
    """The environment of a node on ``domain``: localhost discovery, a log dir, unbuffered.

    ``prefix`` (e.g. the venv's ``sys.prefix``) is put on ``AMENT_PREFIX_PATH`` when missing,
    so that the message packages' ament index is found.
    """
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(int(domain))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONUNBUFFERED"] = "1"
    if prefix:
        paths = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
        if prefix not in paths:
            env["AMENT_PREFIX_PATH"] = os.pathsep.join([prefix, *paths])
    return env


class NodeGroup:
    """Node processes, each in its own session and process group; stopped all together."""

    def __init__(self, env: Mapping[str, str], log_dir: Path, cwd: Path | None = None) -> None:
        """Nodes get ``env``; each writes stdout and stderr to ``log_dir/<name>.log``."""
        self.env = dict(env)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.cwd = cwd
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list[IO[bytes]] = []

    def start(self, name: str, argv: Sequence[str]) -> subprocess.Popen:
        """Start ``argv`` as node ``name`` (unique) in a new session."""
        if name in self.procs:
            raise ValueError(f"NodeGroup: {name} already started")
        log = (self.log_dir / f"{name}.log").open("wb")
        self._logs.append(log)
        proc = subprocess.Popen(list(argv), env=self.env, cwd=self.cwd, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        self.procs[name] = proc
        return proc

    def log(self, name: str, tail: int = 4000) -> str:
        """The end of node ``name``'s log."""
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace")[-tail:] if path.is_file() else ""

    def dead(self, exclude: Sequence[str] = ()) -> dict[str, int]:
        """Nodes (other than ``exclude``) that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items()
                if n not in exclude and p.poll() is not None}

    def stop(self, grace: float = 10.0) -> dict[str, int | None]:
        """SIGTERM every group, SIGKILL what is left after ``grace`` s, reap; the exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                _signal_group(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
            time.sleep(0.05)
        for proc in self.procs.values():
            if proc.poll() is None:  # a reaped leader's id may be reused: never signal it
                _signal_group(proc.pid, signal.SIGKILL)
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                codes[name] = None
        for log in self._logs:
            log.close()
        self._logs.clear()
        return codes


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass
