"""The ROS-free part of a policy-node tick: the command from the tick's inputs, and its report.

:func:`policy_command` is steps 1-3 of a driving tick (see :mod:`mrnav_ros.nodes.policy_node`):
resample the scan to the policy's beams, build the observation with
:func:`mrnav_ros.core.observation.observe_robot`, run the policy and clip its action.
:func:`status_values` is the key/value table of the node's ``status`` diagnostics.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from mrnav_ros.core.observation import body_to_world, clip_action, observe_robot
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.watchdog import Decision, InputProblem, LatencyWindow, beams_from_scan

__all__ = ["PolicyCommand", "policy_command", "status_values"]


class PolicyCommand(NamedTuple):
    """What :func:`policy_command` returns."""

    action: np.ndarray | None
    """(2,) body-frame command, norm <= v_max; None when ``problem`` says why not."""
    problem: InputProblem | None
    """The input that made the tick unusable, or None."""
    beams: np.ndarray | None
    """The resampled beams (None: the scan could not be used)."""
    inference: float | None
    """Seconds the policy took (None when it did not run)."""
    state: np.ndarray | None = None
    """The recurrent policy's next state (None: no command, so the state must not advance)."""


def policy_command(policy: Any, spec: TeamSpec, ranges: np.ndarray, angle_min: float,
                   angle_increment: float, range_min: float, range_max: float,
                   mount_yaw: float, min_coverage: float, pose: tuple[float, float, float],
                   mates: np.ndarray, velocity_body: np.ndarray, goal: np.ndarray,
                   v_max: float, state: np.ndarray | None = None, age: float = 0.0,
                   moving: np.ndarray | None = None) -> PolicyCommand:
    """Resample, observe, infer, clip.

    ``pose`` is the robot's ``(x, y, heading)``, ``mates`` the teammates' positions (M, 2) in
    team order, ``velocity_body`` the velocity for ``o_v`` in the body frame (odometry or the
    last command). ``state``: a recurrent policy's state ``(1, hidden)`` before the step; the
    next one comes back in ``PolicyCommand.state`` only with a command. ``age`` [s] and
    ``moving`` (body frame, m/s): how old the observation is and the velocity the robot holds
    meanwhile, for the safety filter (``OnnxPolicy.act``).
    """
    beams, why = beams_from_scan(np.asarray(ranges, dtype=np.float32), angle_min,
                                 angle_increment, range_min, range_max, spec, mount_yaw,
                                 min_coverage)
    if beams is None:
        return PolicyCommand(None, InputProblem("scan", "invalid", None, why), None, None)
    x, y, heading = pose
    vel_world = body_to_world(np.asarray(velocity_body), heading)
    mates = np.asarray(mates).reshape(-1, 2)
    try:
        obs = observe_robot(np.array([x, y]), heading, vel_world, mates, goal, beams,
                            spec=spec, require_finite=True)
    except ValueError as exc:
        return PolicyCommand(None, InputProblem("observation", "invalid", None, str(exc)),
                             beams, None)
    start = time.perf_counter()
    if state is None:
        action, next_state = policy.act(obs, age=age, moving=moving), None
    else:
        action, next_state = policy.step(obs[None], state, age=age, moving=moving)
    inference = time.perf_counter() - start
    if np.any(getattr(policy, "last_nonfinite", False)) or not np.isfinite(action).all():
        return PolicyCommand(None, InputProblem("policy", "invalid", None, "non-finite action"),
                             beams, inference)
    return PolicyCommand(clip_action(np.asarray(action, dtype=np.float64).reshape(2), v_max),
                         None, beams, inference, next_state)


def status_values(decision: Decision, last_command: tuple[float, float], ticks: int,
                  inference: LatencyWindow, processing: LatencyWindow,
                  observation_age: tuple[float, float], model: str,
                  safety: str) -> dict[str, str]:
    """The ``status`` diagnostics' key/value pairs (latencies and ages in milliseconds)."""
    ms = 1e3
    return {
        "state": decision.state.value,
        "problems": "; ".join(p.describe() for p in decision.problems),
        "command_x": f"{last_command[0]:.4f}",
        "command_y": f"{last_command[1]:.4f}",
        "ticks": str(ticks),
        "inference_ms_last": f"{inference.last * ms:.3f}",
        "inference_ms_median": f"{inference.median * ms:.3f}",
        "inference_ms_p99": f"{inference.p99 * ms:.3f}",
        "processing_ms_median": f"{processing.median * ms:.3f}",
        "processing_ms_p99": f"{processing.p99 * ms:.3f}",
        "scan_age_ms": f"{observation_age[0] * ms:.1f}",
        "pose_age_ms": f"{observation_age[1] * ms:.1f}",
        "model": model,
        "safety_filter": safety,
    }
