"""PPO maths: GAE against hand numbers and an n-step oracle, the three modes' losses, config."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mrnav_ros.core.spec import ConfigError, TeamSpec
from mrnav_ros.resources import config_path
from mrnav_ros.train.config import MODES, PPOConfig, config_field_docs
from mrnav_ros.train.networks import RobotPolicy, TeamValue, gaussian_entropy, gaussian_log_prob
from mrnav_ros.train.objectives import compute_gae, explained_variance, ppo_loss
from mrnav_ros.train.ppo import PPOTrainer

# --- GAE --------------------------------------------------------------------------------------


def _gae_case():
    """T=3, W=3: env 0 TIMEOUT at t=1, env 1 SUCCESS at t=1, env 2 no end."""
    rewards = torch.tensor([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]])
    values = torch.tensor([[0.5, 0.5, 0.5], [1.0, 1.0, 1.0], [1.5, 1.5, 1.5]])
    dones = torch.tensor([[False] * 3, [True, True, False], [False] * 3])
    truncated = torch.tensor([[False] * 3, [True, False, False], [False] * 3])
    terminal = torch.zeros(3, 3)
    terminal[1] = 4.0  # V(terminal_obs); must be ignored for the SUCCESS env
    last_value = torch.tensor([2.0, 2.0, 2.0])
    return rewards, values, dones, truncated, terminal, last_value


def test_gae_hand_example():
    """gamma = lambda = 0.5, worked by hand (see comments)."""
    adv, ret = compute_gae(*_gae_case(), gamma=0.5, gae_lambda=0.5)
    # t=2 (all envs): delta = 3 + 0.5*2 - 1.5 = 2.5.
    # env 0, t=1 TIMEOUT: delta = 2 + 0.5*4 - 1 = 3; t=0: delta = 1 + 0.5*1 - 0.5 = 1,
    #   A0 = 1 + 0.25*3 = 1.75.
    # env 1, t=1 SUCCESS: delta = 2 - 1 = 1; A0 = 1 + 0.25*1 = 1.25.
    # env 2: A1 = (2 + 0.75 - 1) + 0.25*2.5 = 2.375; A0 = 1 + 0.25*2.375 = 1.59375.
    expected = torch.tensor([[1.75, 1.25, 1.59375], [3.0, 1.0, 2.375], [2.5, 2.5, 2.5]])
    assert torch.allclose(adv, expected)
    assert torch.allclose(ret, expected + _gae_case()[1])


def _gae_oracle(rewards, values, dones, truncated, terminal, last_value, gamma, lam):
    """Weighted n-step advantages, (1-lam) lam^(n-1) with the tail weight on the last one."""
    t_len, w_len = rewards.shape
    out = np.zeros((t_len, w_len))
    for w in range(w_len):
        for t in range(t_len):
            end = t  # last step of the segment starting at t
            while end < t_len - 1 and not dones[end, w]:
                end += 1
            m = end - t + 1
            if dones[end, w]:
                tail = terminal[end, w] if truncated[end, w] else 0.0
            else:
                tail = last_value[w]
            total = 0.0
            for n in range(1, m + 1):
                ret = sum(gamma**i * rewards[t + i, w] for i in range(n))
                boot = values[t + n, w] if n < m else tail
                a_n = ret + gamma**n * boot - values[t, w]
                weight = (1 - lam) * lam ** (n - 1) if n < m else lam ** (m - 1)
                total += weight * a_n
            out[t, w] = total
    return out


@pytest.mark.parametrize("seed", range(5))
def test_gae_matches_n_step_oracle(seed):
    rng = np.random.default_rng(seed)
    t_len, w_len = 9, 4
    rewards = rng.normal(size=(t_len, w_len))
    values = rng.normal(size=(t_len, w_len))
    dones = rng.random((t_len, w_len)) < 0.25
    truncated = dones & (rng.random((t_len, w_len)) < 0.5)
    terminal = rng.normal(size=(t_len, w_len))
    last = rng.normal(size=w_len)
    gamma, lam = 0.9, 0.8
    args = [torch.as_tensor(x) for x in (rewards, values, dones, truncated, terminal, last)]
    adv, ret = compute_gae(*args, gamma=gamma, gae_lambda=lam)
    ref = _gae_oracle(rewards, values, dones, truncated, terminal, last, gamma, lam)
    assert np.allclose(adv.numpy(), ref, atol=1e-10)
    assert np.allclose(ret.numpy(), ref + values, atol=1e-10)


def test_gae_per_robot_values_broadcast_team_reward():
    """IPPO shape (T, W, N): each robot's column equals the team GAE with its own values."""
    rng = np.random.default_rng(7)
    rewards, dones = torch.as_tensor(rng.normal(size=(6, 2))), torch.zeros(6, 2, dtype=bool)
    dones[2, 0] = True
    truncated = dones.clone()
    values = torch.as_tensor(rng.normal(size=(6, 2, 3)))
    terminal = torch.as_tensor(rng.normal(size=(6, 2, 3)))
    last = torch.as_tensor(rng.normal(size=(2, 3)))
    adv, _ = compute_gae(rewards, values, dones, truncated, terminal, last, 0.99, 0.95)
    for i in range(3):
        ref, _ = compute_gae(rewards, values[..., i], dones, truncated, terminal[..., i],
                             last[:, i], 0.99, 0.95)
        assert torch.allclose(adv[..., i], ref)


def test_gae_rejects_bad_input():
    r, v, d, tr, term, last = _gae_case()
    with pytest.raises(ValueError, match="truncated must imply done"):
        compute_gae(r, v, d, ~d, term, last, 0.9, 0.9)
    with pytest.raises(ValueError, match="values"):
        compute_gae(r, v[:2], d, tr, term, last, 0.9, 0.9)


# --- losses -----------------------------------------------------------------------------------


def _loss(mode, new, old, adv, value=None, ret=None, norm_adv=False, ent=0.0, ent_coef=0.0):
    shape = adv.shape
    value = torch.zeros(shape) if value is None else value
    ret = torch.zeros(shape) if ret is None else ret
    return ppo_loss(mode, new, old, adv, value, ret, torch.tensor(ent), clip_coef=0.2,
                    vf_coef=0.5, ent_coef=ent_coef, norm_adv=norm_adv)


def test_ratio_one_gives_minus_mean_advantage():
    old = torch.tensor([[-1.0, -2.0], [0.5, -0.3], [0.0, 0.1]])
    adv = torch.tensor([1.0, -2.0, 3.0])
    value, ret = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 2.0, 5.0])
    for mode in ("joint", "mappo"):
        out = _loss(mode, old.clone(), old, adv, value, ret)
        assert float(out.pg_loss) == pytest.approx(-2.0 / 3.0)
        assert float(out.v_loss) == pytest.approx(0.5 * (1 + 0 + 4) / 3)
        assert float(out.loss) == pytest.approx(-2.0 / 3.0 + 0.5 * 0.5 * 5 / 3)
        assert float(out.approx_kl) == 0.0 and float(out.clipfrac) == 0.0
    adv2 = torch.tensor([[1.0, 2.0], [-2.0, 0.0], [3.0, 5.0]])
    out = _loss("ippo", old.clone(), old, adv2, torch.zeros(3, 2), torch.ones(3, 2))
    assert float(out.pg_loss) == pytest.approx(-9.0 / 6.0)
    assert float(out.v_loss) == pytest.approx(0.5)


def test_joint_clips_the_team_ratio_mappo_the_robot_ratios():
    """Two robots, each log-ratio 0.1: team ratio e^0.2 = 1.221 > 1.2, robot ratio 1.105."""
    old = torch.zeros(1, 2)
    new = torch.full((1, 2), 0.1)
    pos, neg = torch.tensor([1.0]), torch.tensor([-1.0])
    joint = _loss("joint", new, old, pos)
    assert float(joint.pg_loss) == pytest.approx(-1.2)
    assert float(joint.clipfrac) == 1.0
    assert float(joint.approx_kl) == pytest.approx(math.exp(0.2) - 1 - 0.2, rel=1e-4)
    mappo = _loss("mappo", new, old, pos)
    assert float(mappo.pg_loss) == pytest.approx(-math.exp(0.1))
    assert float(mappo.clipfrac) == 0.0
    assert float(mappo.approx_kl) == pytest.approx(math.exp(0.1) - 1 - 0.1, rel=1e-4)
    # Negative advantage: the pessimistic (unclipped) ratio is kept.
    assert float(_loss("joint", new, old, neg).pg_loss) == pytest.approx(math.exp(0.2))
    ippo = _loss("ippo", new, old, torch.tensor([[1.0, -1.0]]))
    assert float(ippo.pg_loss) == pytest.approx(0.5 * (-math.exp(0.1) + math.exp(0.1)))


def test_gradients_at_ratio_one():
    """d pg / d logpi_i = -A/M (joint: the team ratio) and -A/(M N) (mappo)."""
    old = torch.randn(4, 3)
    adv = torch.tensor([1.0, -2.0, 0.5, 3.0])
    for mode, scale in (("joint", 1 / 4), ("mappo", 1 / 12)):
        new = old.clone().requires_grad_(True)
        _loss(mode, new, old, adv).pg_loss.backward()
        assert torch.allclose(new.grad, -adv[:, None].expand(4, 3) * scale)


def test_advantage_normalisation_and_entropy():
    old = torch.zeros(4, 1)
    adv = torch.tensor([1.0, 2.0, 3.0, 4.0])
    out = _loss("mappo", old.clone(), old, adv, norm_adv=True, ent=1.5, ent_coef=0.1)
    assert float(out.pg_loss) == pytest.approx(0.0, abs=1e-6)  # mean of normalized adv is 0
    assert float(out.loss) == pytest.approx(-0.15, abs=1e-6)


def test_loss_rejects_wrong_shapes_and_mode():
    old = torch.zeros(3, 2)
    with pytest.raises(ValueError, match="advantages"):
        _loss("ippo", old, old, torch.zeros(3))
    with pytest.raises(ValueError, match="advantages"):
        _loss("joint", old, old, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="mode"):
        _loss("vdn", old, old, torch.zeros(3))


def test_three_modes_coincide_for_one_robot():
    """N = 1: same networks (value weights shared), same batch -> the same loss in every mode."""
    spec = TeamSpec(n_robots=1)
    torch.manual_seed(0)
    policy = RobotPolicy(spec)
    central, local = TeamValue(spec, centralized=True), TeamValue(spec, centralized=False)
    local.load_state_dict(central.state_dict())
    g = torch.Generator().manual_seed(1)
    t_len, w_len = 5, 4
    obs = torch.rand(t_len, w_len, 1, spec.obs_dim, generator=g) * 2
    actions = torch.randn(t_len, w_len, 1, 2, generator=g) * 0.3
    with torch.no_grad():
        old = gaussian_log_prob(policy(obs), policy.log_std, actions)
        old = old + 0.3 * torch.randn(old.shape, generator=g)
    rewards = torch.randn(t_len, w_len, generator=g)
    dones = torch.rand(t_len, w_len, generator=g) < 0.3
    truncated = dones & (torch.rand(t_len, w_len, generator=g) < 0.5)
    last_obs = torch.rand(w_len, 1, spec.obs_dim, generator=g)
    losses = {}
    for mode in MODES:
        value = local if mode == "ippo" else central
        with torch.no_grad():
            values, last = value(obs), value(last_obs)
        adv, ret = compute_gae(rewards, values, dones, truncated, values, last, 0.99, 0.95)
        shape = (-1, 1) if mode == "ippo" else (-1,)
        new = gaussian_log_prob(policy(obs), policy.log_std, actions).reshape(-1, 1)
        out = ppo_loss(mode, new, old.reshape(-1, 1), adv.reshape(shape),
                       value(obs).reshape(shape), ret.reshape(shape),
                       gaussian_entropy(policy.log_std), 0.2, 0.5, 0.01, True)
        losses[mode] = out
    for mode in ("mappo", "ippo"):
        for field in ("loss", "pg_loss", "v_loss", "approx_kl", "clipfrac"):
            assert float(getattr(losses[mode], field).detach()) == pytest.approx(
                float(getattr(losses["joint"], field).detach()), rel=1e-5, abs=1e-7)
    assert float(losses["joint"].clipfrac) > 0  # the batch exercises clipping


def test_explained_variance():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == 1.0
    assert explained_variance(np.full(4, 2.5), y) == pytest.approx(0.0)
    assert math.isnan(explained_variance(y, np.ones(4)))


# --- config -----------------------------------------------------------------------------------


def test_config_defaults_are_the_paper_and_yaml_agrees():
    cfg = PPOConfig()
    assert (cfg.update_epochs, cfg.num_envs, cfg.num_steps) == (4, 16, 128)
    assert (cfg.learning_rate, cfg.learning_rate_late, cfg.lr_switch) == (2.5e-4, 5e-5, 0.5)
    assert cfg.total_steps == 24000 * 16 * 128 and cfg.num_iterations == 24000
    assert (cfg.clip_coef, cfg.gamma, cfg.gae_lambda, cfg.ent_coef) == (0.2, 0.99, 0.95, 0.0)
    assert cfg.batch_size == 2048 and cfg.minibatch_size == 512
    assert PPOConfig.load(config_path("train.yaml")) == cfg


def test_every_config_field_has_a_docstring():
    helps = config_field_docs()
    missing = [f.name for f in dataclasses.fields(PPOConfig) if not helps.get(f.name)]
    assert missing == []


def test_config_rejects_unknown_keys_and_bad_values(tmp_path):
    with pytest.raises(ConfigError, match="unknown train config key.*'lr'"):
        PPOConfig.from_dict({"lr": 1e-3})
    with pytest.raises(ConfigError, match="num_envs.*integer"):
        PPOConfig.from_dict({"num_envs": "16"})
    with pytest.raises(ConfigError, match="norm_adv.*true/false"):
        PPOConfig.from_dict({"norm_adv": 1})
    with pytest.raises(ConfigError, match="mode"):
        PPOConfig(mode="qmix")
    with pytest.raises(ConfigError, match="gamma"):
        PPOConfig(gamma=1.5)
    bad = tmp_path / "train.yaml"
    bad.write_text("train:\n  seed: 3\n  clip: 0.1\n")
    with pytest.raises(ConfigError, match=f"{bad}.*unknown.*'clip'"):
        PPOConfig.load(bad)
    bad.write_text("seed: 3\n")
    with pytest.raises(ConfigError, match="top-level key 'train'"):
        PPOConfig.load(bad)
    bad.write_text("train:\n  seed: 3\n")
    assert PPOConfig.load(bad, mode="ippo") == PPOConfig(seed=3, mode="ippo")


def test_learning_rate_schedule_halves():
    cfg = PPOConfig(total_steps=2048 * 10)
    fake = SimpleNamespace(cfg=cfg, iteration=0, elapsed=0.0)
    rates = []
    for it in range(10):
        fake.iteration = it
        rates.append(PPOTrainer.learning_rate(fake))
    assert rates == [2.5e-4] * 5 + [5e-5] * 5
    timed = SimpleNamespace(cfg=PPOConfig(time_budget=100.0), iteration=1, elapsed=49.0)
    assert PPOTrainer.learning_rate(timed) == 2.5e-4
    timed.elapsed = 50.0
    assert PPOTrainer.learning_rate(timed) == 5e-5


def test_smoothness_warmup_ramps_to_the_paper_weight():
    cfg = PPOConfig(total_steps=2048 * 10, smoothness_warmup=0.5)
    fake = SimpleNamespace(cfg=cfg, iteration=0, elapsed=0.0)
    factors = []
    for it in (0, 1, 4, 5, 9):
        fake.iteration = it
        factors.append(PPOTrainer.smoothness_factor(fake))
    assert factors == pytest.approx([0.0, 0.2, 0.8, 1.0, 1.0])
    off = SimpleNamespace(cfg=PPOConfig(smoothness_warmup=0.0), iteration=0, elapsed=0.0)
    assert PPOTrainer.smoothness_factor(off) == 1.0
