"""Process lifecycle shared by the ROS 2 nodes: start-up errors, signal-aware spin, main().

Every node's console entry point is :func:`run_node`: initialise rclpy with rclpy's own signal
handlers off, build the node (a :class:`StartupError` ends the process with exit code 2 and a
message), spin it with :func:`spin_until_signal` until SIGINT/SIGTERM (or the node says it is
done), then destroy it and shut rclpy down. A node that a signal stopped exits 128 + the signal
number (130 after SIGINT, 143 after SIGTERM), the code a shell gives a process the signal
ended: a supervising script tells "stopped" from "ended by itself" by the code alone, also
where its own trap cannot run (a shell started with SIGINT ignored, as a background job is).
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ["StartupError", "run_node", "spin_until_signal"]

NodeT = TypeVar("NodeT", bound=Node)


class StartupError(RuntimeError):
    """The node cannot start (model missing/corrupt/mismatched, bad parameter)."""


class _StopRequest:
    """SIGINT/SIGTERM handler that asks the spin loop to end (so zero can still be sent)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum


def spin_until_signal(node: Node, on_stop: Any = None, until: Any = None) -> int | None:
    """Spin ``node`` until SIGINT/SIGTERM, ``until()`` or context shutdown; then ``on_stop()``.

    Returns the number of the (first) signal that ended the spin, or None.
    rclpy must have been initialised with ``SignalHandlerOptions.NO``: rclpy's own handlers
    shut the context down before any callback could publish a final zero command.
    """
    stop = _StopRequest()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not stop.requested and node.context.ok():
            executor.spin_once(timeout_sec=0.1)
            if until is not None and until():
                break
    except KeyboardInterrupt:
        stop(signal.SIGINT, None)
    except ExternalShutdownException:
        pass
    finally:
        if on_stop is not None and node.context.ok():
            on_stop()
        executor.shutdown(timeout_sec=0.5)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return stop.signum


def run_node(name: str, make_node: Callable[[], NodeT], args: list[str] | None = None, *,
             on_stop: Callable[[NodeT], None] | None = None,
             until: Callable[[NodeT], bool] | None = None,
             exit_code: Callable[[NodeT], int | None] = lambda node: None) -> int:
    """Run one node as a process: init, build, spin until a signal, destroy, shut down.

    Args:
        name: the node name used in the "cannot start" message on stderr.
        make_node: builds the node; a :class:`StartupError` from it makes the exit code 2.
        args: command-line arguments for ``rclpy.init``.
        on_stop: called with the node once the spin ends, while the context is still up.
        until: called with the node after every spin step; True ends the spin.
        exit_code: the process exit code from the node, asked after shutdown; None (the
            default) means 128 + the signal number when a signal ended the spin, else 0.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        try:
            node = make_node()
        except StartupError as exc:
            print(f"{name}: cannot start: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        try:
            signum = spin_until_signal(node, None if on_stop is None else lambda: on_stop(node),
                                       None if until is None else lambda: until(node))
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    code = exit_code(node)
    if code is not None:
        return code
    return 0 if signum is None else 128 + signum
