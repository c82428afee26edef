"""Tests of the evaluation harness (mrnav_ros.evaluation): episodes, metrics, CLI outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mrnav_ros.core.collision import swept_circle_hits_obstacles
from mrnav_ros.core.geometry import ObstacleSet
from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import obs_slices, world_to_body
from mrnav_ros.core.scenarios import Scenario, load_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.episodes.run import prepare_scenes, run_episodes
from mrnav_ros.evaluation import plots
from mrnav_ros.evaluation.controllers import ApfController, TeamController, TeamState
from mrnav_ros.evaluation.evaluate import main
from mrnav_ros.evaluation.results import METRICS, aggregate

SPEC = TeamSpec()


class StraightController:
    """Test oracle: every robot drives at ``speed`` along the centroid-to-goal direction.

    It reads the world state, so the team translates rigidly towards the goal: the centroid
    moves ``speed * dt`` per step and the closed form of the episode is known.
    """

    name = "straight"
    deterministic = True

    def __init__(self, speed: float) -> None:
        """Drive at ``speed`` [m/s]."""
        self.speed = speed

    def reset(self, scenarios: object) -> None:
        """Nothing to reset."""

    def act(self, observations: np.ndarray, state: TeamState | None = None) -> np.ndarray:
        """Move along the mean goal vector of the team, expressed in each body frame."""
        assert state is not None
        to_goal = state.goal[:, None, :] - state.positions.mean(axis=1, keepdims=True)
        unit = to_goal / np.linalg.norm(to_goal, axis=-1, keepdims=True)
        world = np.broadcast_to(unit * self.speed, state.positions.shape)
        return world_to_body(world, state.headings)


def _open_scene(name: str, start_centroid: tuple[float, float], goal: tuple[float, float],
                heading: float = 0.3) -> tuple[str, Scenario]:
    """A triangle team (side 1.6 m) in an empty arena."""
    tri = np.array([[0.0, 0.0], [1.6, 0.0], [0.8, 1.6 * math.sqrt(3) / 2]])
    tri = tri - tri.mean(axis=0) + np.asarray(start_centroid)
    return ("test", Scenario(name, (), tri, np.asarray(goal, dtype=float),
                             headings=np.full(3, heading)))


def test_straight_team_matches_closed_form() -> None:
    """Rigid translation at v: success at the first k with |D - k v dt| <= eps_g; metrics."""
    scenes = [_open_scene("east", (2.0, 5.0), (8.0, 5.0)),
              _open_scene("diag", (2.5, 2.5), (7.0, 7.3), heading=-2.0)]
    eps = run_episodes(StraightController(SPEC.v_max), scenes, SPEC, horizon=100)
    step = SPEC.v_max * SPEC.dt
    for e, (_, sc) in zip(eps, scenes):
        dist = float(np.linalg.norm(sc.starts.mean(axis=0) - sc.goal))
        k = math.ceil((dist - SPEC.goal_eps) / step - 1e-9)
        assert e.record.status == EpisodeStatus.SUCCESS
        assert e.record.steps == k
        assert e.trajectory.shape == (k + 1, 3, 2)
        assert e.record.efficiency(SPEC) == pytest.approx(dist / SPEC.v_max / (k * SPEC.dt))
        assert e.record.connectivity == 0.0          # side 1.6 m < d
        np.testing.assert_allclose(e.trajectory[0], sc.starts, atol=1e-6)
        moved = np.linalg.norm(e.trajectory[-1] - sc.starts, axis=-1)
        np.testing.assert_allclose(moved, k * step, rtol=1e-5)


def test_slow_team_times_out_at_the_horizon() -> None:
    """At 0.1 m/s a 6 m trip does not end within 20 steps: TIMEOUT with T' = horizon."""
    eps = run_episodes(StraightController(0.1), [_open_scene("slow", (2.0, 5.0), (8.0, 5.0))],
                       SPEC, horizon=20)
    assert eps[0].record.status == EpisodeStatus.TIMEOUT
    assert eps[0].record.steps == 20


def test_collision_ends_the_episode() -> None:
    """Driving into the block collides before the goal."""
    sc = load_scenario("block", SPEC)
    scene = ("named", Scenario("block", sc.obstacles, sc.starts, sc.goal,
                               headings=np.zeros(3)))
    eps = run_episodes(StraightController(SPEC.v_max), [scene], SPEC, horizon=100)
    assert eps[0].record.status == EpisodeStatus.COLLISION
    # The trajectory ends where the team collided (the world's terminal positions, not the
    # reset start): a rigid straight translation at v_max whose last step, and only that
    # one, hits the block (oracle: core.geometry's swept test).
    k = eps[0].record.steps
    traj = eps[0].trajectory
    assert traj.shape == (k + 1, 3, 2) and k >= 2
    to_goal = sc.goal - sc.starts.mean(axis=0)
    unit = to_goal / np.linalg.norm(to_goal)
    want = sc.starts + SPEC.v_max * SPEC.dt * np.arange(k + 1)[:, None, None] * unit
    np.testing.assert_allclose(traj, want, atol=1e-4)
    obstacles = ObstacleSet.from_polygons(sc.obstacles, SPEC)
    hits = [swept_circle_hits_obstacles(traj[j], traj[j + 1], SPEC.radius, obstacles).any()
            for j in range(k)]
    assert hits == [False] * (k - 1) + [True]


def test_run_episodes_needs_fixed_headings() -> None:
    """Scenes with random headings are refused (starts must not depend on the model)."""
    sc = load_scenario("block", SPEC)
    with pytest.raises(ValueError, match="headings"):
        run_episodes(StraightController(0.5), [("named", sc)], SPEC)


def test_prepare_scenes_fixes_headings_from_the_seed() -> None:
    """Same seed, same headings; another seed, other headings; scene order kept."""
    a = prepare_scenes(SPEC, [], ["block", "gear"], seed=3)
    b = prepare_scenes(SPEC, [], ["block", "gear"], seed=3)
    c = prepare_scenes(SPEC, [], ["block", "gear"], seed=4)
    assert [s.name for _, s in a] == ["block", "gear"]
    for (_, x), (_, y), (_, z) in zip(a, b, c):
        assert x.headings is not None
        np.testing.assert_array_equal(x.headings, y.headings)
        assert not np.array_equal(x.headings, z.headings)
    with pytest.raises(ValueError, match="no scenes"):
        prepare_scenes(SPEC, [], [], seed=0)


def test_aggregate_over_models() -> None:
    """Mean, population std, min, max; NaN (no success) is left out and counted in n."""
    got = aggregate([0.2, 0.4, 0.9, math.nan])
    assert got["n"] == 3
    assert got["mean"] == pytest.approx(0.5)
    assert got["std"] == pytest.approx(np.std([0.2, 0.4, 0.9]))
    assert (got["min"], got["max"]) == (0.2, 0.9)
    assert aggregate([math.nan])["n"] == 0


def test_apf_controller_validates_inputs() -> None:
    """act() before reset, without state, or with a mismatched batch raises."""
    ctrl = ApfController(SPEC)
    assert isinstance(ctrl, TeamController)
    obs = np.zeros((3, SPEC.obs_dim), np.float32)
    sc = load_scenario("block", SPEC)
    state = TeamState(sc.starts, np.zeros(3), sc.goal)
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.act(obs, state)
    ctrl.reset(sc)
    with pytest.raises(ValueError, match="world state"):
        ctrl.act(obs, None)
    with pytest.raises(ValueError, match="observations"):
        ctrl.act(np.zeros((3, 5), np.float32), state)
    with pytest.raises(ValueError, match="batch|single"):
        ctrl.act(obs[None], TeamState(sc.starts[None], np.zeros((1, 3)), sc.goal[None]))
    assert ctrl.act(obs, state).shape == (3, 2)


# --- the CLI ------------------------------------------------------------------------------

CLI_SCENES = "block,narrow_passageway"


def _run_cli(out: Path, *extra: str) -> dict:
    """Run mrnav-eval with the APF on two named scenes and return results.json."""
    rc = main(["--apf", "--scenes", CLI_SCENES, "--out", str(out), "--horizon", "60",
               "--seed", "5", *extra])
    assert rc == 0
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """One CLI run shared by the output tests."""
    out = tmp_path_factory.mktemp("eval")
    return out, _run_cli(out)


def test_cli_writes_results_and_figures(cli_run: tuple[Path, dict]) -> None:
    """results.json/results.md and one trajectory PNG per named scene plus the bar chart."""
    out, doc = cli_run
    assert doc["deterministic"] is True and "Gaussian mean" in doc["actions"]
    assert doc["horizon"] == 60 and doc["seed"] == 5
    assert doc["scenes"] == {"named": CLI_SCENES.split(",")}
    (method,) = doc["methods"]
    assert method["name"] == "apf" and method["kind"] == "apf"
    assert set(method["apf_gains"]) >= {"goal_gain", "obstacle_gain", "spacing"}
    assert set(method["aggregate"]["named"]) == set(METRICS)
    for stat in method["aggregate"]["named"].values():
        assert set(stat) == {"mean", "std", "min", "max", "n"}
    (model,) = method["models"]
    assert [e["scene"] for e in model["episodes"]] == CLI_SCENES.split(",")
    for e in model["episodes"]:
        assert e["status"] in ("SUCCESS", "COLLISION", "TIMEOUT")
    md = (out / "results.md").read_text()
    assert "| apf | 1 | 2 |" in md and "narrow_passageway" in md
    for scene in CLI_SCENES.split(","):
        png = out / "figures" / f"traj_apf_apf_{scene}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "figures" / "metrics_named.png").stat().st_size > 1000


def test_cli_metrics_equal_hand_computation(cli_run: tuple[Path, dict]) -> None:
    """Recompute every episode's metrics by hand from a re-run's recorded trajectories."""
    _, doc = cli_run
    scenes = prepare_scenes(SPEC, [], CLI_SCENES.split(","), seed=5)
    eps = run_episodes(ApfController(SPEC, seed=5), scenes, SPEC, horizon=60, seed=5)
    rows = doc["methods"][0]["models"][0]["episodes"]
    wins = []
    for e, row, (_, sc) in zip(eps, rows, scenes):
        traj = e.trajectory
        steps = traj.shape[0] - 1
        start = math.dist(traj[0].mean(axis=0), sc.goal)
        viol = 0.0
        for t in range(1, steps + 1):
            pairs = [(i, j) for i in range(3) for j in range(3) if i != j]
            viol += sum(max(0.0, math.dist(traj[t, i], traj[t, j]) - SPEC.comm_range)
                        for i, j in pairs) / len(pairs)
        assert row["steps"] == steps
        assert row["start_centroid_dist"] == pytest.approx(start, abs=1e-5)
        assert row["violation_sum"] == pytest.approx(viol, abs=1e-4)
        assert row["connectivity"] == pytest.approx(-viol / steps, abs=1e-5)
        assert row["efficiency"] == pytest.approx(start / SPEC.v_max / (steps * SPEC.dt),
                                                  rel=1e-5)
        final = math.dist(traj[-1].mean(axis=0), sc.goal)
        assert row["final_centroid_dist"] == pytest.approx(final, abs=1e-5)
        cents = traj.mean(axis=1)
        length = sum(math.dist(cents[t], cents[t + 1]) for t in range(steps))
        assert row["centroid_speed"] == pytest.approx(
            length / (steps * SPEC.dt * SPEC.v_max), rel=1e-5)
        if length > 0:
            assert row["directness"] == pytest.approx(start / length, rel=1e-5)
            assert row["centroid_speed"] * row["directness"] == pytest.approx(
                row["efficiency"], rel=1e-5)
        if row["status"] == "SUCCESS":
            assert final <= SPEC.goal_eps + 1e-6
            wins.append(row)
        elif row["status"] == "TIMEOUT":
            assert steps == 60 and final > SPEC.goal_eps
    agg = doc["methods"][0]["aggregate"]["named"]
    assert agg["success_rate"]["mean"] == pytest.approx(len(wins) / len(rows))
    if wins:
        assert agg["efficiency"]["mean"] == pytest.approx(np.mean([w["efficiency"]
                                                                   for w in wins]))
    else:
        assert agg["efficiency"]["n"] == 0 and agg["efficiency"]["mean"] is None


def test_cli_is_deterministic(cli_run: tuple[Path, dict], tmp_path: Path) -> None:
    """A second run gives identical methods, metrics and episodes."""
    _, first = cli_run
    second = _run_cli(tmp_path, "--no-figures")
    assert second["methods"] == first["methods"]
    assert not (tmp_path / "figures").exists()


def test_cli_rejects_missing_method(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """No --policy/--checkpoint/--apf: exit status 2 and a message."""
    assert main(["--scenes", "block", "--out", str(tmp_path)]) == 2
    assert "--apf" in capsys.readouterr().err


# --- plots --------------------------------------------------------------------------------

def test_training_curves_from_trainer_csv(tmp_path: Path) -> None:
    """progress.csv with the trainer's charts/ columns: read, banded over two seeds, drawn."""
    for seed in (1, 2):
        run = tmp_path / f"seed{seed}"
        run.mkdir()
        lines = ["iteration,global_step,charts/episode_return,charts/success_rate"]
        lines += [f"{i},{i * 100},{-50 + i * seed},{''if i == 2 else i / 10}" for i in range(6)]
        (run / "progress.csv").write_text("\n".join(lines) + "\n")
    table = plots.read_progress_csv(tmp_path / "seed2" / "progress.csv")
    np.testing.assert_array_equal(table["global_step"], np.arange(6) * 100.0)
    np.testing.assert_array_equal(table["episode_return"], -50 + 2 * np.arange(6.0))
    assert math.isnan(table["success_rate"][2])
    runs = plots.parse_curve_args([f"joint={tmp_path}/seed1/progress.csv",
                                   f"joint={tmp_path}/seed2/progress.csv"])
    assert list(runs) == ["joint"] and len(runs["joint"]) == 2
    assert plots.parse_curve_args([f"{tmp_path}/seed1/progress.csv"]).keys() == {"seed1"}
    png = plots.training_curves(tmp_path / "curves.png", runs)
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_read_progress_csv_rejects_files_without_steps(tmp_path: Path) -> None:
    """A CSV without a step column or without rows raises ValueError."""
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="global_step"):
        plots.read_progress_csv(bad)
    bad.write_text("iteration\n")
    with pytest.raises(ValueError, match="no rows"):
        plots.read_progress_csv(bad)


def test_metric_bars_handles_missing_values(tmp_path: Path) -> None:
    """A method without successes (connectivity n/a) still renders."""
    ok = {k: aggregate([0.5, 0.7]) for k in METRICS}
    none = {k: aggregate([math.nan]) for k in METRICS}
    png = plots.metric_bars(tmp_path / "bars.png", [("a", ok), ("b", none)], title="t")
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert plots.safe_name("a b/c:d") == "a_b_c_d"


# --- learned-policy controllers (need torch + onnx to build a model) -------------------------

def _random_policy(spec: TeamSpec):  # noqa: ANN202 - torch type only when installed
    """A randomly initialised RobotPolicy with a non-trivial mean head."""
    torch = pytest.importorskip("torch")
    from mrnav_ros.train.networks import RobotPolicy

    torch.manual_seed(0)
    policy = RobotPolicy(spec)
    with torch.no_grad():
        policy.mean_head.weight.normal_(0.0, 0.5)
    return policy.eval()


def _observations(seed: int) -> np.ndarray:
    """A plausible batch of team observations (B=4, N=3)."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-3.0, 3.0, size=(4, 3, SPEC.obs_dim)).astype(np.float32)
    obs[..., obs_slices(SPEC).lidar] = rng.uniform(0.3, 2.0, size=(4, 3, SPEC.n_beams))
    return obs


def test_onnx_controller_is_decentralized_mean_policy(tmp_path: Path) -> None:
    """OnnxController = clipped network mean per robot row; permuting robots permutes actions."""
    pytest.importorskip("onnx")
    torch = pytest.importorskip("torch")
    from mrnav_ros.core.observation import clip_action
    from mrnav_ros.evaluation.controllers import OnnxController
    from mrnav_ros.train.export import export_policy

    policy = _random_policy(SPEC)
    path = export_policy(policy, SPEC, tmp_path / "m.onnx", {"note": "test"})
    ctrl = OnnxController(path, SPEC)
    assert ctrl.name == "m" and ctrl.deterministic
    obs = _observations(1)
    act = ctrl.act(obs)
    with torch.no_grad():
        want = clip_action(policy(torch.as_tensor(obs)).numpy(), SPEC.v_max)
    np.testing.assert_allclose(act, want, atol=1e-5)
    perm = [2, 0, 1]
    np.testing.assert_allclose(ctrl.act(obs[:, perm]), act[:, perm], atol=1e-6)
    np.testing.assert_allclose(ctrl.act(obs[0]), act[0], atol=1e-6)  # unbatched (N, obs_dim)
    assert (np.linalg.norm(act, axis=-1) <= SPEC.v_max + 1e-6).all()
    with pytest.raises(ValueError, match="observations"):
        ctrl.act(obs[..., :-1])


def test_checkpoint_controller_loads_policy_and_checks_spec(tmp_path: Path) -> None:
    """A trainer-format checkpoint gives the same actions; another team's is refused."""
    torch = pytest.importorskip("torch")
    from mrnav_ros.core.observation import clip_action
    from mrnav_ros.core.spec import ConfigError
    from mrnav_ros.evaluation.controllers import CheckpointController
    from mrnav_ros.train.config import PPOConfig

    policy = _random_policy(SPEC)
    run = tmp_path / "run1"
    run.mkdir()
    state = {"format": "mrnav_ros.train.checkpoint", "team_spec": SPEC.to_dict(),
             "config": PPOConfig().to_dict(), "policy": policy.state_dict()}
    torch.save(state, run / "checkpoint.pt")
    ctrl = CheckpointController(run, SPEC)
    assert ctrl.name == "run1"
    obs = _observations(2)
    with torch.no_grad():
        want = clip_action(policy(torch.as_tensor(obs)).numpy(), SPEC.v_max)
    np.testing.assert_allclose(ctrl.act(obs), want, atol=1e-6)
    torch.save({**state, "team_spec": SPEC.replace(n_beams=24).to_dict()}, run / "other.pt")
    with pytest.raises(ConfigError, match="n_beams"):
        CheckpointController(run / "other.pt", SPEC)


def test_checkpoint_from_before_policy_frame_loads_as_body_frame(tmp_path: Path) -> None:
    """A checkpoint whose config has no policy_frame (older runs) rebuilds its body-frame net."""
    torch = pytest.importorskip("torch")
    from mrnav_ros.core.observation import clip_action
    from mrnav_ros.evaluation.controllers import CheckpointController
    from mrnav_ros.train.checkpoints import checkpoint_config
    from mrnav_ros.train.config import PPOConfig
    from mrnav_ros.train.networks import RobotPolicy

    torch.manual_seed(0)
    body = RobotPolicy(SPEC, frame="body")
    with torch.no_grad():
        body.mean_head.weight.normal_(0.0, 0.5)
    old = {k: v for k, v in PPOConfig().to_dict().items() if k != "policy_frame"}
    # The state dict as the networks wrote it before the goal frame existed.
    weights = {k: v for k, v in body.state_dict().items() if not k.endswith("beams_per_rad")}
    state = {"format": "mrnav_ros.train.checkpoint", "team_spec": SPEC.to_dict(),
             "config": old, "policy": weights}
    assert checkpoint_config(state)["policy_frame"] == "body"
    assert checkpoint_config({"config": PPOConfig().to_dict()})["policy_frame"] == "goal"
    torch.save(state, tmp_path / "old.pt")
    obs = _observations(2)
    with torch.no_grad():
        want = clip_action(body(torch.as_tensor(obs)).numpy(), SPEC.v_max)
    np.testing.assert_allclose(CheckpointController(tmp_path / "old.pt", SPEC).act(obs), want,
                               atol=1e-6)


def test_cli_reports_spread_over_several_models(tmp_path: Path) -> None:
    """Two ONNX models of one method + the APF: per-model metrics and their mean/std/min/max."""
    pytest.importorskip("onnx")
    torch = pytest.importorskip("torch")
    from mrnav_ros.train.export import export_policy
    from mrnav_ros.train.networks import RobotPolicy

    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        policy = RobotPolicy(SPEC).eval()
        with torch.no_grad():        # a mean that drives forward in the body frame
            policy.mean_head.weight.zero_()
            policy.mean_head.bias.copy_(torch.tensor([0.5 + 0.4 * seed, 0.1]))
        paths.append(str(export_policy(policy, SPEC, tmp_path / f"seed{seed}" / "policy.onnx",
                                       {"seed": seed})))
    csv = tmp_path / "seed0" / "progress.csv"
    csv.write_text("iteration,global_step,charts/episode_return,charts/success_rate\n"
                   "1,100,-5,0.0\n2,200,-3,0.5\n")
    out = tmp_path / "out"
    rc = main(["--policy", *paths, "--apf", "--names", "learned", "apf", "--scenes",
               "block,gear", "--out", str(out), "--horizon", "30", "--curves", str(csv)])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    learned, apf = doc["methods"]
    assert (learned["name"], learned["kind"], apf["name"]) == ("learned", "onnx", "apf")
    assert [m["name"] for m in learned["models"]] == ["seed0", "seed1"]
    for key in ("success_rate", "collision_rate", "timeout_rate"):
        values = [m["metrics"]["named"][key] for m in learned["models"]]
        stat = learned["aggregate"]["named"][key]
        assert stat["n"] == 2
        assert stat["mean"] == pytest.approx(np.mean(values))
        assert stat["std"] == pytest.approx(np.std(values))
        assert (stat["min"], stat["max"]) == (min(values), max(values))
    md = (out / "results.md").read_text()
    assert "| learned | 2 | 2 |" in md and " ± " in md
    assert (out / "figures" / "training_curves.png").is_file()
    assert (out / "figures" / "traj_learned_seed1_gear.png").is_file()


def test_cli_safety_filter_option(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--safety-filter: 'model' follows the sidecar, a margin overrides it, and it is recorded.

    A policy that drives straight forward at full speed hits the block scene's obstacle or a
    wall; behind the filter it cannot collide (it may time out instead)."""
    pytest.importorskip("onnx")
    torch = pytest.importorskip("torch")
    from mrnav_ros.core.safety import SafetyFilter
    from mrnav_ros.train.export import export_policy
    from mrnav_ros.train.networks import RobotPolicy

    policy = RobotPolicy(SPEC, frame="body").eval()
    with torch.no_grad():
        policy.mean_head.weight.zero_()
        policy.mean_head.bias.copy_(torch.tensor([1.0, 0.0]))
    path = str(export_policy(policy, SPEC, tmp_path / "fwd.onnx", {"note": "test"},
                             safety=SafetyFilter(margin=0.05, teammates=True)))
    results = {}
    for choice in ("model", "off", "0.1"):
        out = tmp_path / choice
        assert main(["--policy", path, "--suite", "random100", "--out", str(out),
                     "--horizon", "40", "--no-figures", "--safety-filter", choice]) == 0
        doc = json.loads((out / "results.json").read_text())
        results[choice] = doc["methods"][0]
        assert "lidar safety filter" in (out / "results.md").read_text()
    assert results["model"]["safety_filter"] == SafetyFilter(0.05, 4, True).to_dict()
    assert results["off"]["safety_filter"] is None
    assert results["0.1"]["safety_filter"]["margin"] == 0.1
    rate = {k: v["aggregate"]["random100"]["collision_rate"]["mean"] for k, v in results.items()}
    assert rate["off"] > 0.5 and rate["model"] == 0.0 and rate["0.1"] == 0.0
    # The filter's interventions: every robot decision of an episode is counted, the share
    # over them is reported per scene set, and without a filter there is none to report.
    share = {k: v["aggregate"]["random100"]["filter_interventions"]["mean"]
             for k, v in results.items()}
    assert share["off"] is None and 0.0 < share["model"] < 1.0 and 0.0 < share["0.1"] < 1.0
    decided = changed = 0
    for e in results["model"]["models"][0]["episodes"]:
        assert e["filter_decisions"] == e["steps"] * SPEC.n_robots
        assert 0 <= e["filter_interventions"] <= e["filter_decisions"]
        decided, changed = decided + e["filter_decisions"], changed + e["filter_interventions"]
    assert share["model"] == pytest.approx(changed / decided)
    assert all("filter_decisions" not in e for e in results["off"]["models"][0]["episodes"])
    assert main(["--policy", path, "--scenes", "block", "--out", str(tmp_path / "x"),
                 "--safety-filter", "sometimes"]) == 2
    assert "safety filter" in capsys.readouterr().err


def test_cli_rejects_bad_apf_gains(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--apf-gains with an unknown key or a bad value: exit status 2 naming the problem."""
    assert main(["--apf", "--apf-gains", "speed=2", "--scenes", "block", "--out",
                 str(tmp_path)]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["--apf", "--apf-gains", "noise_gain=loud", "--scenes", "block", "--out",
                 str(tmp_path)]) == 2
    assert "noise_gain" in capsys.readouterr().err


def test_importing_the_harness_pulls_no_heavy_dependencies() -> None:
    """torch (checkpoints), matplotlib (figures), numba (world) load only when used."""
    import subprocess
    import sys

    code = ("import sys, mrnav_ros.evaluation.evaluate, mrnav_ros.evaluation.plots, "
            "mrnav_ros.baselines.apf; "
            "print(sorted(m for m in ('torch', 'matplotlib', 'numba', 'rclpy') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parent.parent)
    assert out.stdout.strip() == "[]"


def test_sim_noise_option_runs_a_robustness_evaluation(tmp_path, capsys) -> None:
    # The command delay changes the episodes and is recorded; a bad knob is refused.
    base, noisy = tmp_path / "base", tmp_path / "noisy"
    common = ["--apf", "--scenes", "block", "--horizon", "30", "--no-figures"]
    assert main([*common, "--out", str(base)]) == 0
    assert main([*common, "--sim-noise", "command_delay=0.3", "mocap_noise_std=0.02",
                 "--out", str(noisy)]) == 0
    a = json.loads((base / "results.json").read_text())
    b = json.loads((noisy / "results.json").read_text())
    assert "sim_noise" not in a
    assert b["sim_noise"]["command_delay"] == 0.3
    assert "sim noise (a robustness run" in (noisy / "results.md").read_text()
    ep_a = a["methods"][0]["models"][0]["episodes"][0]
    ep_b = b["methods"][0]["models"][0]["episodes"][0]
    assert ep_a["final_centroid_dist"] != ep_b["final_centroid_dist"]
    capsys.readouterr()
    assert main([*common, "--sim-noise", "command_delay=0.5", "--out", str(noisy)]) == 2
    assert "command_delay must be < dt" in capsys.readouterr().err
    assert main([*common, "--sim-noise", "delay=0.1", "--out", str(noisy)]) == 2
