"""Policy and value networks: shapes, order-insensitivity, circular lidar, scaling, Gaussian."""

import math

import numpy as np
import pytest
import torch

from mrnav_ros.core.observation import obs_slices
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.train.networks import (
    FEATURES,
    RobotEncoder,
    RobotPolicy,
    TeamValue,
    circular_conv1d,
    circular_windows,
    count_parameters,
    gaussian_entropy,
    gaussian_log_prob,
    obs_layout,
)

SPEC = TeamSpec()


def random_obs(shape, spec=SPEC, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(*shape, spec.obs_dim, generator=g) * 3.0
    lid = obs_slices(spec).lidar
    obs[..., lid] = torch.rand(*shape, spec.n_beams, generator=g) * spec.lidar_range
    return obs


def test_layout_matches_core_observation():
    for n, beams in [(1, 30), (3, 30), (5, 12)]:
        spec = TeamSpec(n_robots=n, n_beams=beams)
        layout, core = obs_layout(spec), obs_slices(spec)
        for name in ("vel", "goal", "mates", "lidar"):
            assert getattr(layout, name) == core[name]
        assert layout.obs_dim == spec.obs_dim == core.dim


def test_shapes_and_size():
    torch.manual_seed(0)
    policy, value, local = RobotPolicy(SPEC), TeamValue(SPEC), TeamValue(SPEC, centralized=False)
    assert policy(random_obs((7,))).shape == (7, 2)
    assert policy(random_obs((5, 3))).shape == (5, 3, 2)
    assert policy(random_obs((4, 5, 3))).shape == (4, 5, 3, 2)
    assert value(random_obs((5, 3))).shape == (5,)
    assert value(random_obs((2, 5, 3))).shape == (2, 5)
    assert local(random_obs((5, 3))).shape == (5, 3)
    # Same order of size as the platform note's paper-shaped policy (95k) -- not a toy.
    assert 80_000 < count_parameters(policy) < 150_000
    assert policy.log_std.shape == (2,)
    assert torch.allclose(torch.exp(policy.log_std), torch.full((2,), 0.2 * SPEC.v_max))


def test_policy_batch_matches_single():
    torch.manual_seed(1)
    policy = RobotPolicy(SPEC)
    obs = random_obs((6, 3))
    batched = policy(obs)
    for i in range(6):
        for j in range(3):
            assert torch.allclose(policy(obs[i, j][None])[0], batched[i, j], atol=1e-6)


def _permute_mates(obs, order, spec=SPEC):
    mates = obs_slices(spec).mates
    out = obs.clone()
    blocks = obs[..., mates].reshape(*obs.shape[:-1], spec.n_robots - 1, 2)
    out[..., mates] = blocks[..., list(order), :].reshape(*obs.shape[:-1], -1)
    return out


def test_policy_insensitive_to_teammate_order():
    spec = TeamSpec(n_robots=4)
    torch.manual_seed(2)
    policy = RobotPolicy(spec)
    with torch.no_grad():
        policy.mean_head.weight.mul_(100.0)  # make differences visible
    obs = random_obs((16,), spec)
    base = policy(obs)
    for order in [(1, 0, 2), (2, 1, 0), (1, 2, 0)]:
        assert torch.allclose(policy(_permute_mates(obs, order, spec)), base, atol=1e-5)
    # Not vacuous: moving one teammate changes the action.
    moved = obs.clone()
    moved[:, obs_slices(spec).mates.start] += 1.0
    assert (policy(moved) - base).abs().max() > 1e-3


def test_centralized_value_insensitive_to_robot_order_and_ippo_equivariant():
    torch.manual_seed(3)
    value, local = TeamValue(SPEC), TeamValue(SPEC, centralized=False)
    obs = random_obs((10, 3))
    base, base_local = value(obs), local(obs)
    for order in [(1, 0, 2), (2, 0, 1)]:
        assert torch.allclose(value(obs[:, list(order)]), base, atol=1e-5)
        assert torch.allclose(local(obs[:, list(order)]), base_local[:, list(order)], atol=1e-5)
    changed = obs.clone()
    changed[:, 1, obs_slices(SPEC).goal] += 2.0
    assert (value(changed) - base).abs().min() > 0
    # IPPO: robot 0's value depends on its own observation only.
    assert torch.allclose(local(changed)[:, 0], base_local[:, 0])
    assert (local(changed)[:, 1] - base_local[:, 1]).abs().min() > 0


def test_value_rejects_wrong_team_size():
    value = TeamValue(SPEC)
    with pytest.raises(ValueError, match="team_obs"):
        value(random_obs((5, 2)))
    with pytest.raises(ValueError, match="team_obs"):
        value(torch.zeros(SPEC.obs_dim))


@pytest.mark.parametrize("length,kernel,c_in", [(30, 5, 1), (15, 3, 32), (12, 5, 4)])
def test_circular_conv_matches_torch_conv1d(length, kernel, c_in):
    """Oracle: F.pad(mode="circular") + nn.Conv1d, on channels-first data."""
    torch.manual_seed(length)
    conv = torch.nn.Conv1d(c_in, 8, kernel, stride=2)
    x = torch.randn(6, c_in, length)
    ref = conv(torch.nn.functional.pad(x, (kernel // 2, kernel // 2), mode="circular"))
    got = circular_conv1d(x.transpose(1, 2), conv, circular_windows(length, kernel, 2))
    assert got.shape == (6, ref.shape[-1], 8)
    assert torch.allclose(got, ref.transpose(1, 2), atol=1e-5)


def test_lidar_convolution_is_circular():
    """Rotating the scan by 2 beams rotates conv1's output by 1 position (stride 2, wrap)."""
    torch.manual_seed(4)
    enc = RobotEncoder(SPEC)
    scan = torch.rand(3, SPEC.n_beams, 1)

    def conv1(x):
        return circular_conv1d(x, enc.conv1, enc.windows1)

    out = conv1(scan)
    assert out.shape == (3, 15, 32)
    assert torch.allclose(conv1(torch.roll(scan, 2, dims=1)), torch.roll(out, 1, dims=1),
                          atol=1e-6)
    assert circular_windows(5, 3, 1).tolist() == [[4, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4],
                                                  [3, 4, 0]]
    assert enc.windows2.shape == (8, 3)


def test_fixed_input_scaling_follows_spec():
    """Same weights, spec with doubled lidar_range: doubled readings give the same action."""
    torch.manual_seed(5)
    a = RobotPolicy(SPEC)
    spec_b = SPEC.replace(lidar_range=4.0)
    b = RobotPolicy(spec_b)
    b.load_state_dict({k: v for k, v in a.state_dict().items()
                       if "scale" not in k}, strict=False)
    obs = random_obs((8,))
    obs_b = obs.clone()
    lid = obs_slices(SPEC).lidar
    obs_b[:, lid] *= 2.0
    assert torch.allclose(a(obs), b(obs_b), atol=1e-6)
    assert not torch.allclose(a(obs), a(obs_b), atol=1e-6)
    assert float(a.encoder.lidar_scale) == pytest.approx(0.5)
    assert float(a.encoder.vel_scale) == pytest.approx(1 / 0.7)


def test_single_robot_team_has_zero_teammate_features():
    spec = TeamSpec(n_robots=1)
    torch.manual_seed(6)
    policy, value = RobotPolicy(spec), TeamValue(spec)
    obs = random_obs((4, 1), spec)
    assert torch.isfinite(policy(obs)).all()
    assert value(obs).shape == (4,)
    assert RobotEncoder(spec)(obs).shape == (4, 1, FEATURES)


def test_policy_mean_is_vmax_scaled():
    torch.manual_seed(7)
    fast = RobotPolicy(SPEC.replace(v_max=1.4))
    slow = RobotPolicy(SPEC)
    slow.load_state_dict({k: v for k, v in fast.state_dict().items()
                          if k not in ("v_max", "log_std") and "scale" not in k},
                         strict=False)
    obs = random_obs((5,))
    obs_slow = obs.clone()
    obs_slow[:, obs_slices(SPEC).vel] /= 2.0  # vel is scaled by v_max too
    assert torch.allclose(fast(obs), 2.0 * slow(obs_slow), atol=1e-6)


def test_gaussian_helpers_match_torch_distributions():
    g = torch.Generator().manual_seed(8)
    mean = torch.randn(6, 3, 2, generator=g)
    log_std = torch.tensor([-0.3, 0.4])
    action = torch.randn(6, 3, 2, generator=g)
    ref = torch.distributions.Normal(mean, torch.exp(log_std))
    assert torch.allclose(gaussian_log_prob(mean, log_std, action),
                          ref.log_prob(action).sum(-1), atol=1e-6)
    assert torch.allclose(gaussian_entropy(log_std), ref.entropy()[0, 0].sum(), atol=1e-6)
    # Hand value: standard normal at its mean, 2 axes -> -log(2 pi).
    lp = gaussian_log_prob(torch.zeros(2), torch.zeros(2), torch.zeros(2))
    assert float(lp) == pytest.approx(-math.log(2 * math.pi))


def test_policy_rejects_bad_init_std():
    with pytest.raises(ValueError, match="init_std"):
        RobotPolicy(SPEC, init_std=0.0)
    assert np.isfinite(count_parameters(TeamValue(SPEC)))


def turn_robot(obs, k, spec=SPEC):
    """The observation of the same robot turned by k beam spacings (counter-clockwise).

    Body-frame vectors turn by -k * spacing; the new beam j reads what old beam j + k read.
    """
    lay = obs_layout(spec)
    d = k * spec.beam_spacing
    c, s = math.cos(d), math.sin(d)
    out = obs.clone()
    vec = obs[..., :lay.lidar.start].reshape(*obs.shape[:-1], -1, 2)
    rot = torch.stack([c * vec[..., 0] + s * vec[..., 1], c * vec[..., 1] - s * vec[..., 0]],
                      dim=-1)
    out[..., :lay.lidar.start] = rot.reshape(*obs.shape[:-1], -1)
    out[..., lay.lidar] = torch.roll(obs[..., lay.lidar], -k, dims=-1)
    return out, c, s


def nontrivial_policy(frame, seed=9):
    torch.manual_seed(seed)
    policy = RobotPolicy(SPEC, frame=frame)
    with torch.no_grad():
        policy.mean_head.weight.normal_(0.0, 0.5)
    return policy


@pytest.mark.parametrize("k", [1, 7, 15, 29])
def test_goal_frame_policy_turns_with_the_robot(k):
    """frame=goal: a robot turned by k beams gets the same command, turned by -k beams."""
    policy = nontrivial_policy("goal")
    obs = random_obs((16,), seed=k)
    turned, c, s = turn_robot(obs, k)
    a, b = policy(obs), policy(turned)
    want = torch.stack([c * a[:, 0] + s * a[:, 1], c * a[:, 1] - s * a[:, 0]], dim=-1)
    assert a.abs().mean() > 0.05  # not a trivially zero command
    assert torch.allclose(b, want, atol=2e-5)


def test_body_frame_policy_is_not_turn_equivariant():
    """The paper's body frame does not have the property (the test above can fail)."""
    policy = nontrivial_policy("body")
    obs = random_obs((16,), seed=3)
    turned, c, s = turn_robot(obs, 7)
    a, b = policy(obs), policy(turned)
    want = torch.stack([c * a[:, 0] + s * a[:, 1], c * a[:, 1] - s * a[:, 0]], dim=-1)
    assert not torch.allclose(b, want, atol=1e-3)


def test_goal_frame_value_ignores_robot_headings():
    """The team value does not change when each robot is turned by its own multiple of 12 deg."""
    torch.manual_seed(10)
    value = TeamValue(SPEC, frame="goal")
    team = random_obs((6, 3), seed=11)
    turned = torch.stack([turn_robot(team[:, i], k)[0] for i, k in enumerate((3, 11, 26))],
                         dim=1)
    assert torch.allclose(value(team), value(turned), atol=2e-5)
    assert not torch.allclose(TeamValue(SPEC, frame="body")(team),
                              TeamValue(SPEC, frame="body")(turned), atol=1e-4)


def test_goal_frame_interpolates_the_scan_and_handles_degenerate_goals():
    """Half a beam of turn averages two neighbouring beams; a zero or behind goal is finite."""
    enc = RobotEncoder(SPEC, frame="goal")
    lay = enc.layout
    x = torch.zeros(4, SPEC.obs_dim)
    x[:, lay.lidar] = torch.arange(SPEC.n_beams, dtype=torch.float32)
    half = SPEC.beam_spacing / 2
    x[0, lay.goal] = torch.tensor([math.cos(half), math.sin(half)]) * 3.0  # teammates at 0
    x[1, lay.goal] = torch.tensor([-2.0, 0.0])  # straight behind: turn by pi = 15 beams
    # rows 2, 3: the team goal is the zero vector (goal at the centroid): no turn
    x[3, lay.mates] = torch.tensor([1.0, 0.0, -1.0, 0.0])
    cos, sin = enc.goal_frame(x)
    turned = enc.to_goal_frame(x, cos, sin)
    beams = torch.arange(SPEC.n_beams, dtype=torch.float32)
    assert torch.allclose(turned[0, lay.lidar][:-1], beams[:-1] + 0.5, atol=1e-4)
    assert turned[0, lay.lidar][-1] == pytest.approx(29 * 0.5 + 0 * 0.5, abs=1e-4)
    assert torch.allclose(turned[0, lay.goal], torch.tensor([3.0, 0.0]), atol=1e-5)
    assert torch.allclose(turned[1, lay.lidar], torch.roll(beams, -15), atol=1e-3)
    assert torch.allclose(turned[1, lay.goal], torch.tensor([2.0, 0.0]), atol=1e-5)
    assert torch.equal(turned[2:], x[2:])
    policy = RobotPolicy(SPEC)
    assert torch.isfinite(policy(x)).all()


def test_frame_is_validated():
    with pytest.raises(ValueError, match="frame"):
        RobotEncoder(SPEC, frame="world")
