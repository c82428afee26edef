"""The PettingZoo and gymnasium adapters: official API tests, spaces, equality with the world."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.random_scenes import random_scenario
from mrnav_ros.core.scenarios import Scenario, validate_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.gym_vector import MultiRobotNavVectorEnv
from mrnav_ros.sim.pettingzoo_env import MultiRobotNavParallelEnv
from mrnav_ros.sim.world import BatchedWorld, SceneSource

SPEC = TeamSpec()


@pytest.fixture(scope="module")
def source():
    return SceneSource.from_scenarios([random_scenario(s, SPEC) for s in (200, 201, 202)],
                                      order="random")


def wall_scene():
    """Robot 0 starts 0.8 m from the left wall, headings fixed to 0 (body = world)."""
    return validate_scenario(Scenario(
        name="wall", obstacles=(), starts=np.array([[0.8, 5.0], [2.0, 5.0], [1.4, 6.0]]),
        goal=np.array([8.0, 5.0]), headings=np.zeros(3)), SPEC)


# ------------------------------------------------------------------------------ PettingZoo


def test_pettingzoo_parallel_api_test_passes_without_warnings(source):
    env = MultiRobotNavParallelEnv(SPEC, scenes=source, horizon=40)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=200)
        parallel_seed_test(lambda: MultiRobotNavParallelEnv(SPEC, scenes=source, horizon=40),
                           num_cycles=100)


def test_pettingzoo_agents_spaces_and_team_reward(source):
    env = MultiRobotNavParallelEnv(SPEC, scenes=source)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    obs, infos = env.reset(seed=1)
    assert env.agents == env.possible_agents
    for agent in env.agents:
        assert obs[agent].shape == (SPEC.obs_dim,) and obs[agent].dtype == np.float32
        assert env.observation_space(agent).contains(obs[agent])
        assert env.action_space(agent).shape == (2,)
        assert env.action_space(agent).high.tolist() == pytest.approx([SPEC.v_max] * 2)
        assert "scenario" in infos[agent]
    obs, rewards, terms, truncs, infos = env.step({"robot_0": [0.1, 0.0], "robot_1": [0, 0.1]})
    assert len(set(rewards.values())) == 1  # one team reward for every agent
    assert set(infos["robot_2"]["terms"]) == {"total", "efficiency", "goal", "collision",
                                              "connectivity", "smoothness"}
    assert env.state().shape == (SPEC.n_robots * SPEC.obs_dim,)
    with pytest.raises(KeyError):
        env.observation_space("robot_9")
    with pytest.raises(ValueError, match="render_mode"):
        MultiRobotNavParallelEnv(SPEC, scenes=source, render_mode="human")


def test_pettingzoo_collision_terminates_every_agent_with_final_observation():
    env = MultiRobotNavParallelEnv(SPEC, scenes=[wall_scene()])
    env.reset(seed=0)
    obs, rewards, terms, truncs, infos = env.step({"robot_0": [-0.7, 0.0]})
    assert all(terms.values()) and not any(truncs.values())
    assert infos["robot_0"]["status"] == EpisodeStatus.COLLISION.name
    assert infos["robot_1"]["episode"]["length"] == 1
    assert obs["robot_0"][0] == pytest.approx(-0.7)  # the final observation, not the reset one
    assert rewards["robot_2"] <= SPEC.w_c * SPEC.r_collision
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    obs, _ = env.reset()  # the episode the world already prepared
    np.testing.assert_allclose(obs["robot_0"][:2], 0.0)


def test_pettingzoo_timeout_truncates():
    env = MultiRobotNavParallelEnv(SPEC, scenes=[wall_scene()], horizon=2)
    env.reset(seed=0)
    env.step({})
    _, _, terms, truncs, infos = env.step({})
    assert all(truncs.values()) and not any(terms.values())
    assert infos["robot_0"]["status"] == "TIMEOUT"


@pytest.mark.parametrize("progress", ["euclidean", "geodesic"])
def test_pettingzoo_matches_the_world(source, progress):
    """The adapter is a thin layer: same seed and actions give the world's numbers."""
    env = MultiRobotNavParallelEnv(SPEC, scenes=source, seed=3, backend="core",
                                   progress=progress)
    world = BatchedWorld(SPEC, 1, scenes=source, seed=3, progress=progress)
    assert env.world.progress == progress
    obs, _ = env.reset()
    wobs = world.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        np.testing.assert_array_equal(np.stack([obs[a] for a in env.possible_agents]), wobs[0])
        a = rng.uniform(-0.2, 0.2, (1, 3, 2)).astype(np.float32)
        obs, rewards, terms, truncs, _ = env.step(
            {ag: a[0, i] for i, ag in enumerate(env.possible_agents)})
        out = world.step(a)
        assert rewards["robot_0"] == pytest.approx(float(out.reward[0]))
        wobs = out.terminal_obs
        if out.done[0]:
            break


# ------------------------------------------------------------------------------- gymnasium


def test_vector_env_shapes_spaces_and_autoreset(source):
    env = MultiRobotNavVectorEnv(5, SPEC, scenes=source, horizon=6, seed=2)
    assert env.metadata["autoreset_mode"].name == "SAME_STEP"
    assert env.single_observation_space.shape == (3, SPEC.obs_dim)
    assert env.observation_space.shape == (5, 3, SPEC.obs_dim)
    assert env.action_space.shape == (5, 3, 2)
    obs, info = env.reset(seed=4)
    assert env.observation_space.contains(obs) and info["scenario"].shape == (5,)
    env.action_space.seed(0)
    finished = 0
    for _ in range(8):
        obs, rewards, terminated, truncated, infos = env.step(env.action_space.sample() * 0.1)
        assert env.observation_space.contains(obs)
        assert rewards.shape == (5,) and rewards.dtype == np.float64
        assert terminated.dtype == bool and truncated.dtype == bool
        assert not (terminated & truncated).any()
        assert set(infos["reward_terms"]) >= {"total", "smoothness"}
        done = terminated | truncated
        if done.any():
            np.testing.assert_array_equal(infos["_final_obs"], done)
            assert infos["final_obs"].shape == obs.shape
            final = infos["final_info"]
            assert (final["episode_length"][done] >= 1).all()
            assert np.isfinite(final["episode_return"][done]).all()
            finished += int(done.sum())
        else:
            assert "final_obs" not in infos
    assert finished >= 5  # at least the timeouts at step 6


@pytest.mark.parametrize("progress", ["euclidean", "geodesic"])
def test_vector_env_partial_reset_and_world_equality(source, progress):
    env = MultiRobotNavVectorEnv(3, SPEC, scenes=source, seed=5, progress=progress)
    world = BatchedWorld(SPEC, 3, scenes=source, seed=5, progress=progress)
    assert env.world.progress == progress
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, world.reset())
    a = np.full((3, 3, 2), 0.05, np.float32)
    obs, rewards, *_ = env.step(a)
    out = world.step(a)
    np.testing.assert_array_equal(obs, out.obs)
    np.testing.assert_array_equal(rewards, out.reward.astype(np.float64))
    before = obs.copy()
    obs, _ = env.reset(options={"mask": np.array([False, True, False])})
    np.testing.assert_array_equal(obs[[0, 2]], before[[0, 2]])
    assert env.world.t.tolist() == [1, 0, 1]
    with pytest.raises(ValueError, match="not both"):
        env.reset(seed=1, options={"mask": np.ones(3, bool)})
    env.close()
