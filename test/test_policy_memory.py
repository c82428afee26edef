"""The policy node's memory rule (mrnav_ros.nodes.memory) and a recurrent model's tick."""

from __future__ import annotations

import numpy as np
import pytest

from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.nodes.memory import PolicyMemory
from mrnav_ros.nodes.policy_tick import policy_command

torch = pytest.importorskip("torch")

SPEC = TeamSpec()


class _Recurrent:
    """Stands in for an OnnxPolicy with a state of 2: the state counts the steps taken."""

    hidden_size = 2
    last_nonfinite = np.zeros(1, bool)

    def step(self, obs: np.ndarray, state: np.ndarray, age: float = 0.0,
             moving: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return np.full((len(obs), 2), 0.1, np.float32), state + 1.0


def test_goal_changes_and_jumps_reset_the_state_small_moves_do_not() -> None:
    memory = PolicyMemory(_Recurrent(), reset_distance=0.5, reset_jump=1.0)
    assert memory.resets == {"start": 1, "goal": 0, "jump": 0}
    memory.before_tick(np.array([8.0, 5.0]), np.array([2.0, 5.0]))
    memory.commit(np.array([[3.0, 3.0]]))
    memory.before_tick(np.array([8.3, 5.0]), np.array([2.3, 5.0]))  # goal nudged, a step on
    assert memory.state.tolist() == [[3.0, 3.0]] and memory.resets["goal"] == 0
    memory.before_tick(np.array([2.0, 2.0]), np.array([2.6, 5.0]))  # a new goal
    assert memory.state.tolist() == [[0.0, 0.0]] and memory.resets["goal"] == 1
    memory.commit(np.array([[1.0, 1.0]]))
    memory.before_tick(np.array([2.0, 2.0]), np.array([7.0, 7.0]))  # carried elsewhere
    assert memory.state.tolist() == [[0.0, 0.0]] and memory.resets["jump"] == 1
    assert memory.describe() == "start=1 goal=1 jump=1"
    assert PolicyMemory(object()).describe().startswith("off")
    with pytest.raises(ValueError, match="reset_distance"):
        PolicyMemory(_Recurrent(), reset_distance=0.0)


def test_only_a_commanded_tick_returns_a_next_state() -> None:
    policy = _Recurrent()
    ranges = np.full(360, 1.5, np.float32)
    args = dict(angle_min=-np.pi, angle_increment=2 * np.pi / 360, range_min=0.15,
                range_max=12.0, mount_yaw=0.0, min_coverage=1.0, pose=(2.0, 5.0, 0.0),
                mates=np.array([[1.0, 5.5], [1.0, 4.5]]), velocity_body=np.zeros(2),
                goal=np.array([8.0, 5.0]), v_max=SPEC.v_max)
    out = policy_command(policy, SPEC, ranges, state=np.zeros((1, 2), np.float32), **args)
    assert out.problem is None and out.state.tolist() == [[1.0, 1.0]]
    bad = policy_command(policy, SPEC, np.full(360, np.nan, np.float32),
                         state=np.zeros((1, 2), np.float32), **args)
    assert bad.action is None and bad.state is None  # no command: the state stays
