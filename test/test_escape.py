"""The map-free stall escape: its state machine, its settings, and the evaluator around it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrnav_ros.core.escape import (
    EscapeConfig,
    EscapeConfigError,
    StallEscape,
    parse_escape_choice,
    resolve_escape,
)
from mrnav_ros.core.observation import obs_slices
from mrnav_ros.core.spec import TeamSpec

SPEC = TeamSpec.load()
GOAL = np.array([8.0, 5.0])


def run(escape: StallEscape, centroids: list, goal=GOAL) -> np.ndarray:
    return np.array([escape.target(np.asarray(c, float), goal) for c in centroids])


def test_a_team_that_progresses_never_escapes() -> None:
    esc = StallEscape(EscapeConfig(stall_steps=5, duration_steps=3))
    path = [(2.0 + 0.2 * k, 5.0) for k in range(30)]  # 0.2 m per step towards the goal
    np.testing.assert_array_equal(run(esc, path), np.tile(GOAL, (30, 1)))
    assert esc.escapes[0] == 0


def test_a_stalled_team_heads_left_then_right_of_the_goal_direction() -> None:
    cfg = EscapeConfig(stall_steps=4, duration_steps=3, distance=2.0)
    esc = StallEscape(cfg)
    c = (2.0, 5.0)  # goal straight ahead along +x, so left is +y
    out = run(esc, [c] * 4)
    # step 1 sets the best distance, steps 2-4 stall: 3 < 4, still the goal
    np.testing.assert_array_equal(out, np.tile(GOAL, (4, 1)))
    out = run(esc, [c] * 3)  # the 4th stalled step starts the escape, which lasts 3 steps
    np.testing.assert_allclose(out, np.tile([2.0, 7.0], (3, 1)))
    assert esc.escapes[0] == 1 and not esc.escaping[0]
    # back to the goal with a fresh count: 4 more stalled steps, then the other side
    out = run(esc, [c] * 4)
    np.testing.assert_array_equal(out[:3], np.tile(GOAL, (3, 1)))
    np.testing.assert_allclose(out[3], [2.0, 3.0])
    assert esc.escaping[0]


def test_progress_must_beat_the_best_distance_by_the_threshold() -> None:
    esc = StallEscape(EscapeConfig(stall_steps=3, duration_steps=2, progress=0.5))
    # creeping 0.1 m per step is no progress; the 3rd stalled step starts the escape
    out = run(esc, [(2.0 + 0.1 * k, 5.0) for k in range(4)])
    assert not np.allclose(out[3], GOAL)
    esc = StallEscape(EscapeConfig(stall_steps=3, duration_steps=2, progress=0.5))
    out = run(esc, [(2.0, 5.0), (2.2, 5.0), (2.4, 5.0), (2.6, 5.0), (2.8, 5.0), (3.0, 5.0)])
    # 0.6 m below the best at step 4 resets the count; steps 5-6 stall only twice
    np.testing.assert_array_equal(out, np.tile(GOAL, (6, 1)))


def test_a_new_goal_starts_over_and_teams_are_independent() -> None:
    esc = StallEscape(EscapeConfig(stall_steps=2, duration_steps=5, distance=1.0), batch=2)
    goals = np.array([GOAL, GOAL])
    for k in range(3):  # team 0 stalls, team 1 progresses
        out = esc.target(np.array([[2.0, 5.0], [2.0 + k, 5.0]]), goals)
    assert esc.escaping.tolist() == [True, False]
    np.testing.assert_allclose(out[0], [2.0, 6.0])
    np.testing.assert_array_equal(out[1], GOAL)
    moved = np.array([[1.0, 1.0], GOAL])
    out = esc.target(np.array([[2.0, 5.0], [6.0, 5.0]]), moved)
    assert esc.escaping.tolist() == [False, False] and esc.escapes[0] == 0
    np.testing.assert_array_equal(out, moved)


def test_bad_inputs_and_settings_are_refused_by_name() -> None:
    with pytest.raises(EscapeConfigError, match="stall_steps"):
        EscapeConfig(stall_steps=0)
    with pytest.raises(EscapeConfigError, match="distance"):
        EscapeConfig(distance=math.nan)
    with pytest.raises(EscapeConfigError, match="unknown keys"):
        EscapeConfig.from_dict({"stall": 3})
    assert EscapeConfig.from_dict(EscapeConfig().to_dict()) == EscapeConfig()
    assert parse_escape_choice("model") == "model" and parse_escape_choice("OFF") is None
    assert parse_escape_choice("on") == EscapeConfig()
    with pytest.raises(EscapeConfigError, match="'model', 'on' or 'off'"):
        parse_escape_choice("sometimes")
    recorded = EscapeConfig(stall_steps=7).to_dict()
    assert resolve_escape("model", recorded) == EscapeConfig(stall_steps=7)
    assert resolve_escape("model", None) is None and resolve_escape(None, recorded) is None
    esc = StallEscape(EscapeConfig())
    with pytest.raises(ValueError, match="finite"):
        esc.target(np.array([math.nan, 0.0]), GOAL)
    with pytest.raises(ValueError, match=r"\(1, 2\)"):
        esc.target(np.zeros((2, 2)), np.zeros((2, 2)))


class _Recorder:
    """A learned-controller stand-in that records the goal part of what it sees."""

    name = "recorder"
    deterministic = True
    safety = None
    escape = EscapeConfig(stall_steps=2, duration_steps=2, distance=3.0)

    def __init__(self) -> None:
        self.goals: list[np.ndarray] = []

    def reset(self, scenarios) -> None:
        self.goals.clear()

    def act(self, observations, state=None):
        self.goals.append(np.array(observations[..., obs_slices(SPEC).goal]))
        return np.zeros(observations.shape[:-1] + (2,))


def test_escaping_controller_aims_the_goal_observation_at_the_virtual_goal() -> None:
    from mrnav_ros.core.scenarios import load_scenario
    from mrnav_ros.evaluation.controllers import EscapingController, TeamState, with_escape

    scene = load_scenario("block", SPEC)
    inner = _Recorder()
    ctrl = with_escape(inner, SPEC)
    assert isinstance(ctrl, EscapingController) and ctrl.escape == inner.escape
    ctrl.reset(scene)
    pos = np.array([[2.0, 4.0], [2.0, 5.0], [2.0, 6.0]])
    head = np.zeros(3)
    state = TeamState(pos, head, GOAL.copy())
    obs = np.zeros((3, SPEC.obs_dim), np.float32)
    for _ in range(3):  # the team never moves: two stalled steps start the escape
        ctrl.act(obs, state)
    # heading 0 = world frame: o_g = target - p_i; the virtual goal is 3 m left of +x
    np.testing.assert_allclose(inner.goals[0][0], GOAL - pos)
    np.testing.assert_allclose(inner.goals[2][0], np.array([2.0, 8.0]) - pos, atol=1e-6)
    inner.escape = None
    assert with_escape(inner, SPEC) is inner


def test_mrnav_eval_records_the_escape_and_runs_it(tmp_path) -> None:
    import json

    from ros_testing import goal_seeking_weight, write_linear_policy

    from mrnav_ros.evaluation.evaluate import main

    model = write_linear_policy(tmp_path, SPEC, goal_seeking_weight(SPEC, 0.3), name="goal")
    for choice in ("off", "on"):
        out = tmp_path / choice
        assert main(["--policy", str(model), "--scenes", "block", "--stall-escape", choice,
                     "--no-figures", "--horizon", "60", "--out", str(out)]) == 0
        info = json.loads((out / "results.json").read_text())["methods"][0]
        assert info["stall_escape"] == (None if choice == "off" else EscapeConfig().to_dict())
        assert "map-free stall escape" in (out / "results.md").read_text()
    out = tmp_path / "options"
    assert main(["--policy", str(model), "--scenes", "block", "--stall-escape", "on",
                 "--stall-escape-options", "stall_steps=7", "distance=2.5", "--no-figures",
                 "--horizon", "60", "--out", str(out)]) == 0
    info = json.loads((out / "results.json").read_text())["methods"][0]
    assert info["stall_escape"] == EscapeConfig(stall_steps=7, distance=2.5).to_dict()
    for bad in (["--stall-escape", "maybe"],
                ["--stall-escape-options", "stall_steps=7"],  # the model's: none to change
                ["--stall-escape", "on", "--stall-escape-options", "stall_steps=0"],
                ["--stall-escape", "on", "--stall-escape-options", "steps=3"]):
        with pytest.raises(SystemExit, match="stall-escape"):
            main(["--policy", str(model), "--scenes", "block", *bad,
                  "--out", str(tmp_path / "bad")])
