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
    parse_escape_options,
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


def test_the_angle_turns_the_virtual_goal_and_growth_lengthens_later_escapes() -> None:
    c = (2.0, 5.0)  # goal straight ahead along +x, so left is +y
    a = math.radians(75.0)
    esc = StallEscape(EscapeConfig(stall_steps=1, duration_steps=1, distance=2.0, angle=75.0,
                                   growth=1.5))
    out = run(esc, [c] * 7)[1:]  # after the first step, an escape at every step, both sides
    reach = np.array([2.0, 2.0, 3.5, 3.5, 5.0, 5.0])  # + 1.5 m per earlier pair
    side = np.array([1.0, -1.0] * 3)
    want = np.array(c) + reach[:, None] * np.stack([np.full(6, math.cos(a)),
                                                    side * math.sin(a)], axis=1)
    np.testing.assert_allclose(out, want, rtol=0, atol=1e-12)
    # more than 90 deg points back, away from the goal
    back = run(StallEscape(EscapeConfig(stall_steps=1, duration_steps=1, angle=120.0)), [c] * 2)
    assert back[1, 0] < c[0] and back[1, 1] > c[1]
    # 90 deg and no growth is the plain perpendicular, to the last bit
    plain = run(StallEscape(EscapeConfig(stall_steps=1, duration_steps=1)), [c] * 4)[1:]
    assert plain.tolist() == [[2.0, 9.0], [2.0, 1.0], [2.0, 9.0]]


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
    with pytest.raises(EscapeConfigError, match=r"angle must be a finite number in \[0, 180\]"):
        EscapeConfig(angle=200.0)
    with pytest.raises(EscapeConfigError, match="growth"):
        EscapeConfig(growth=-1.0)
    # a sidecar written before angle and growth existed loads as the perpendicular escape
    old = {k: v for k, v in EscapeConfig().to_dict().items() if k not in ("angle", "growth")}
    assert EscapeConfig.from_dict(old) == EscapeConfig(angle=90.0, growth=0.0)
    with pytest.raises(EscapeConfigError, match=r"unknown settings key\(s\) \['stall'\]"):
        EscapeConfig.from_dict({"stall": 3})
    with pytest.raises(EscapeConfigError, match="'stall_steps' must be an integer"):
        EscapeConfig.from_dict({"stall_steps": "3"})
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


def test_settings_for_one_team_size_apply_to_that_size_only() -> None:
    cfg = EscapeConfig(angle=75.0, by_team_size={"2": {"progress": 0.8}, 5: {"stall_steps": 30}})
    assert cfg.by_team_size == {2: {"progress": 0.8}, 5: {"stall_steps": 30}}
    assert cfg.for_team(2) == EscapeConfig(angle=75.0, progress=0.8)
    assert cfg.for_team(5) == EscapeConfig(angle=75.0, stall_steps=30)
    assert cfg.for_team(3) == EscapeConfig(angle=75.0)
    # the record keys the table by strings (JSON) and leaves it out when empty, so a model
    # without one keeps the record that older readers load
    assert cfg.to_dict()["by_team_size"] == {"2": {"progress": 0.8}, "5": {"stall_steps": 30}}
    assert EscapeConfig.from_dict(cfg.to_dict()) == cfg
    assert set(EscapeConfig().to_dict()) == {"stall_steps", "duration_steps", "distance",
                                              "progress", "angle", "growth"}
    assert resolve_escape("model", cfg.to_dict(), 2) == EscapeConfig(angle=75.0, progress=0.8)
    assert resolve_escape(cfg, None, 4) == EscapeConfig(angle=75.0)
    assert resolve_escape("model", cfg.to_dict()) == cfg  # no team size: the table stays
    for table, match in (({0: {}}, "team sizes"), (({"two": {}}), "team sizes"),
                         ({True: {}}, "team sizes"), ({2: {"speed": 1.0}}, r"by_team_size\[2\]"),
                         ({2: {"progress": -1.0}}, r"progress.*\(by_team_size\[2\]\)"),
                         ({2: {"by_team_size": {}}}, r"by_team_size\[2\]"),
                         ([2], "mapping")):
        with pytest.raises(EscapeConfigError, match=match):
            EscapeConfig(by_team_size=table)


def test_escape_options_set_fields_for_all_teams_or_one_size() -> None:
    cfg = parse_escape_options(EscapeConfig(), ["angle=75", "growth=2", "progress@2=0.8",
                                                "duration_steps@5=35"])
    assert cfg == EscapeConfig(angle=75.0, growth=2.0,
                               by_team_size={2: {"progress": 0.8}, 5: {"duration_steps": 35}})
    assert isinstance(cfg.by_team_size[5]["duration_steps"], int)
    assert parse_escape_options(cfg, ["progress@2=0.9"]).by_team_size[2] == {"progress": 0.9}
    for item, match in (("progress@x=1", "KEY@N=VALUE"), ("speed=1", "KEY@N=VALUE"),
                        ("by_team_size=1", "KEY@N=VALUE"), ("angle", "KEY@N=VALUE"),
                        ("progress@2=abc", r"progress needs a float.*for teams of 2"),
                        ("progress@2=-1", r"progress must be.*for teams of 2"),
                        ("angle=300", "angle"), ("progress@0=1", "team sizes")):
        with pytest.raises(EscapeConfigError, match=match):
            parse_escape_options(EscapeConfig(), [item])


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


# --- training behind the escape (PPOConfig.stall_escape) -------------------------------------


class _RecordingWorld:
    """A small BatchedWorld that records, after reset and every step, what the trainer reads."""

    def __new__(cls, spec, n_envs, seed):
        from mrnav_ros.sim.world import BatchedWorld, SceneSource

        class Recording(BatchedWorld):
            def _record(self, obs, done):
                self.log.append((np.array(obs), self.positions.astype(np.float64),
                                 self.headings.astype(np.float64),
                                 self.goal.astype(np.float64), np.array(done)))

            def reset(self, seed=None):
                obs = super().reset(seed=seed)
                self.log = []
                self._record(obs, np.zeros(self.n_envs, bool))
                return obs

            def step(self, actions):
                out = super().step(actions)
                self._record(out.obs, out.done)
                return out

        return Recording(spec, n_envs, scenes=SceneSource.pool(size=4, cache=False,
                                                               symmetries=False),
                         horizon=45, seed=seed)


def _escape_trainer(tmp_path, **changes):
    torch = pytest.importorskip("torch")
    from mrnav_ros.train.config import PPOConfig
    from mrnav_ros.train.ppo import PPOTrainer

    base = dict(num_envs=2, num_steps=60, num_minibatches=2, update_epochs=1, total_steps=120,
                progress_bar=False, tensorboard=False, export_at_end=False, torch_threads=1,
                stall_escape=True)
    trainer = PPOTrainer(PPOConfig(**{**base, **changes}), SPEC, tmp_path / "run",
                         make_world=_RecordingWorld)
    with torch.no_grad():  # a team that stands still: every episode stalls
        trainer.policy.mean_head.weight.zero_()
        trainer.policy.mean_head.bias.zero_()
        trainer.policy.log_std.fill_(math.log(1e-3))
    return trainer


def test_training_behind_the_escape_reaims_what_the_policy_sees(tmp_path) -> None:
    from mrnav_ros.core.guide import with_goal

    trainer = _escape_trainer(tmp_path)
    stats = trainer.collect_rollout()
    log = trainer.world.log  # reset, then one entry per step
    # An independent escape fed the recorded world: the buffer holds its re-aimed rows.
    esc = StallEscape(EscapeConfig(), 2)
    escaping = 0
    for t in range(trainer.cfg.num_steps):
        obs, pos, head, goal, done_before = log[t]
        if done_before.any():
            esc.reset(np.flatnonzero(done_before))
        target = esc.target(pos.mean(axis=1), goal)
        np.testing.assert_allclose(trainer.buffer.obs[t].numpy(),
                                   with_goal(obs, pos, head, target, SPEC), atol=1e-5)
        escaping += int(np.count_nonzero(esc.escaping))
    assert escaping > 0  # the standing team did stall and escape
    assert stats["charts/escaping"] == pytest.approx(
        escaping / trainer.cfg.batch_size, abs=2 / trainer.cfg.batch_size)
    goal_part = obs_slices(SPEC).goal
    raw = np.stack([entry[0] for entry in log[:trainer.cfg.num_steps]])
    assert not np.allclose(trainer.buffer.obs.numpy()[..., goal_part], raw[..., goal_part])


def test_training_without_the_escape_keeps_the_world_observations(tmp_path) -> None:
    trainer = _escape_trainer(tmp_path, stall_escape=False)
    stats = trainer.collect_rollout()
    raw = np.stack([entry[0] for entry in trainer.world.log[:trainer.cfg.num_steps]])
    np.testing.assert_array_equal(trainer.buffer.obs.numpy(), raw)
    assert math.isnan(stats["charts/escaping"])


def test_a_run_trained_behind_the_escape_exports_and_evaluates_with_it(tmp_path) -> None:
    from mrnav_ros.evaluation.controllers import CheckpointController
    from mrnav_ros.runtime.policy import OnnxPolicy
    from mrnav_ros.train.export import export_checkpoint

    trainer = _escape_trainer(tmp_path)
    trainer.save_checkpoint()
    run = tmp_path / "run"
    assert OnnxPolicy.load(export_checkpoint(run, tmp_path / "a.onnx"), SPEC).escape \
        == EscapeConfig()
    assert OnnxPolicy.load(export_checkpoint(run, tmp_path / "b.onnx", None), SPEC).escape \
        is None
    assert CheckpointController(run, SPEC).escape == EscapeConfig()
    assert CheckpointController(run, SPEC, escape=None).escape is None
    turned = export_checkpoint(run, tmp_path / "t.onnx", escape_options=["angle=75", "growth=2"])
    assert OnnxPolicy.load(turned, SPEC).escape == EscapeConfig(angle=75.0, growth=2.0)
    sized = export_checkpoint(run, tmp_path / "s.onnx", team_sizes=(2, 3),
                              escape_options=["angle=75", "progress@2=0.8"])
    assert OnnxPolicy.load(sized, SPEC).escape == EscapeConfig(angle=75.0)
    assert OnnxPolicy.load(sized, SPEC.replace(n_robots=2)).escape \
        == EscapeConfig(angle=75.0, progress=0.8)
    assert OnnxPolicy.load(sized, SPEC.replace(n_robots=2), escape=EscapeConfig()).escape \
        == EscapeConfig()
    with pytest.raises(EscapeConfigError, match="no stall escape"):
        export_checkpoint(run, tmp_path / "n.onnx", None, escape_options=["angle=75"])
    with pytest.raises(EscapeConfigError, match="angle"):
        export_checkpoint(run, tmp_path / "n.onnx", escape_options=["angle=300"])
    plain = _escape_trainer(tmp_path / "plain", stall_escape=False)
    plain.save_checkpoint()
    assert OnnxPolicy.load(export_checkpoint(tmp_path / "plain" / "run", tmp_path / "c.onnx"),
                           SPEC).escape is None
    assert CheckpointController(tmp_path / "plain" / "run", SPEC).escape is None


def test_the_escape_needs_a_world_with_poses(tmp_path) -> None:
    pytest.importorskip("torch")
    import types

    from mrnav_ros.core.spec import ConfigError
    from mrnav_ros.train.config import PPOConfig
    from mrnav_ros.train.ppo import PPOTrainer

    with pytest.raises(ConfigError, match="stall_escape needs a world"):
        PPOTrainer(PPOConfig(num_envs=2, num_steps=8, num_minibatches=2, total_steps=16,
                             progress_bar=False, tensorboard=False, export_at_end=False,
                             stall_escape=True), SPEC, tmp_path / "run",
                   make_world=lambda spec, n, seed: types.SimpleNamespace())
