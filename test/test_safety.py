"""The lidar safety filter (core.safety): hand-worked caps, the constraint guarantee, refusals,
and closed-loop runs in the simulator where the unfiltered commands collide."""

import numpy as np
import pytest

from mrnav_ros.core.metrics import EpisodeStatus
from mrnav_ros.core.observation import obs_slices
from mrnav_ros.core.safety import (
    SafetyFilter,
    SafetyFilterError,
    parse_safety_choice,
    resolve_safety,
)
from mrnav_ros.core.scenarios import Scenario, validate_scenario
from mrnav_ros.core.spec import TeamSpec
from mrnav_ros.sim.world import BatchedWorld

SPEC = TeamSpec()
LAY = obs_slices(SPEC)


def obs_with(ranges=None, mates=((3.0, 0.0), (0.0, 3.0))):
    """One robot's observation: open lidar unless ``ranges`` maps beam -> reading."""
    o = np.zeros(SPEC.obs_dim, np.float32)
    lidar = np.full(SPEC.n_beams, SPEC.lidar_range, np.float32)
    for j, r in (ranges or {}).items():
        lidar[j] = r
    o[LAY.lidar] = lidar
    o[LAY.mates] = np.asarray(mates, np.float32).ravel()
    return o


def beam_dirs():
    ang = SPEC.beam_angles()
    return np.stack([np.cos(ang), np.sin(ang)], axis=-1)


def test_open_space_leaves_the_clipped_command_unchanged():
    f = SafetyFilter(margin=0.05, teammates=True)
    np.testing.assert_allclose(f.apply(np.float32([0.3, -0.4]), obs_with(), SPEC),
                               [0.3, -0.4], atol=1e-7)
    np.testing.assert_allclose(f.apply(np.float32([7.0, 0.0]), obs_with(), SPEC),
                               [SPEC.v_max, 0.0], atol=1e-6)  # clip to v_max first


def test_wall_ahead_caps_the_approach_and_keeps_the_sliding_part():
    # Beam 0 (+x) reads 0.6 m: at most (0.6 - 0.5 - 0.05) / 0.5 = 0.1 m/s towards +x.
    f = SafetyFilter(margin=0.05)
    out = f.apply(np.float32([0.4, 0.4]), obs_with({0: 0.6}), SPEC)
    np.testing.assert_allclose(out, [0.1, 0.4], atol=1e-6)
    # Moving away from the wall is not limited.
    np.testing.assert_allclose(f.apply(np.float32([-0.5, 0.2]), obs_with({0: 0.6}), SPEC),
                               [-0.5, 0.2], atol=1e-6)


def test_touching_obstacle_allows_no_approach():
    f = SafetyFilter(margin=0.05)
    out = f.apply(np.float32([0.7, 0.0]), obs_with({0: 0.52, 1: 0.54, 29: 0.54}), SPEC)
    u = beam_dirs()
    for j in (0, 1, 29):
        assert out @ u[j] <= 1e-6


def test_every_constraint_holds_on_random_scans():
    rng = np.random.default_rng(0)
    n = 2000
    obs = np.stack([obs_with() for _ in range(n)])
    obs[:, LAY.lidar] = rng.uniform(0.45, SPEC.lidar_range + 0.5, (n, SPEC.n_beams))
    obs[:, LAY.mates] = rng.uniform(-3, 3, (n, 2 * (SPEC.n_robots - 1)))
    a = rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32)
    for f in (SafetyFilter(margin=0.05, teammates=True), SafetyFilter(margin=0.1, n_project=0),
              SafetyFilter(margin=0.0, n_project=30)):
        out = f.apply(a, obs, SPEC)
        assert out.dtype == np.float32 and out.shape == a.shape
        u, allow = f.limits(obs, SPEC)
        comp = np.einsum("nci,ni->nc", u, out.astype(np.float64))
        assert (comp <= allow + 1e-5).all()
        assert (np.linalg.norm(out, axis=-1) <= np.minimum(np.linalg.norm(a, axis=-1),
                                                           SPEC.v_max) + 1e-5).all()


def test_teammate_gap_is_shared_between_the_two_robots():
    # Teammate 1.15 m ahead: (1.15 - 1.0 - 0.05) / (2 * 0.5) = 0.1 m/s towards it.
    obs = obs_with(mates=((1.15, 0.0), (0.0, 3.0)))
    out = SafetyFilter(margin=0.05, teammates=True).apply(np.float32([0.6, 0.0]), obs, SPEC)
    np.testing.assert_allclose(out, [0.1, 0.0], atol=1e-6)
    off = SafetyFilter(margin=0.05, teammates=False).apply(np.float32([0.6, 0.0]), obs, SPEC)
    np.testing.assert_allclose(off, [0.6, 0.0], atol=1e-6)


def test_an_old_observation_leaves_room_for_the_way_covered_since():
    # Wall 1.0 m ahead on beam 0; the robot has held 0.4 m/s towards it for 0.2 s since the
    # scan: (1.0 - 0.5 - 0.05 - 0.4 * 0.2) / 0.5 = 0.74 m/s is left of the 0.9 m/s allowed fresh.
    f = SafetyFilter(margin=0.05, teammates=True)
    obs = obs_with({0: 1.0}, mates=((1.35, 0.0), (0.0, 3.0)))
    _, fresh = f.limits(obs, SPEC)
    _, old = f.limits(obs, SPEC, age=0.2, moving=[0.4, 0.0])
    assert fresh[0] == pytest.approx(0.9) and old[0] == pytest.approx(0.74)
    # Towards the teammate 1.35 m ahead it has used 0.08 m of its half of the 0.3 m gap.
    assert fresh[SPEC.n_beams] == pytest.approx(0.3) and old[SPEC.n_beams] == pytest.approx(0.14)
    # Moving away, sideways or standing still changes nothing; neither does age 0.
    for moving, age in (([-0.4, 0.0], 0.2), ([0.0, 0.0], 0.2), ([0.4, 0.0], 0.0)):
        np.testing.assert_array_equal(f.limits(obs, SPEC, age=age, moving=moving)[1][:1],
                                      fresh[:1])
    # The default velocity is the observation's own o_v; a batch takes one age per row.
    obs[LAY.vel] = [0.4, 0.0]
    np.testing.assert_allclose(f.limits(obs, SPEC, age=0.2)[1], old, rtol=0, atol=1e-7)
    batch = np.stack([obs, obs])
    out = f.limits(batch, SPEC, age=np.array([0.0, 0.2]))[1]
    np.testing.assert_allclose(out[1], old, rtol=0, atol=1e-7)
    assert out[0][0] == pytest.approx(0.9)
    cmd = f.apply(np.float32([0.7, 0.0]), obs, SPEC, age=0.2)
    assert cmd[0] == pytest.approx(0.14, abs=1e-6)  # the teammate's allowance binds
    with pytest.raises(SafetyFilterError, match="age"):
        f.limits(obs, SPEC, age=-0.1)
    with pytest.raises(SafetyFilterError, match="age"):
        f.limits(obs, SPEC, age=np.nan)


def test_nonfinite_inputs_give_a_safe_command():
    f = SafetyFilter(margin=0.05, teammates=True)
    np.testing.assert_array_equal(f.apply(np.float32([np.nan, 0.2]), obs_with(), SPEC), [0, 0])
    obs = obs_with({0: np.nan})  # an unreadable beam counts as touching
    assert f.apply(np.float32([0.5, 0.0]), obs, SPEC)[0] <= 1e-7
    obs = obs_with(mates=((np.nan, np.nan), (0.0, 3.0)))
    assert np.isfinite(f.apply(np.float32([0.5, 0.1]), obs, SPEC)).all()


def test_batched_shapes_and_refusals():
    f = SafetyFilter()
    obs = np.stack([obs_with({0: 0.6})] * 6).reshape(2, 3, SPEC.obs_dim)
    out = f.apply(np.full((2, 3, 2), 0.4, np.float32), obs, SPEC)
    assert out.shape == (2, 3, 2)
    np.testing.assert_allclose(out[..., 0], 0.1, atol=1e-6)
    with pytest.raises(SafetyFilterError, match="do not match"):
        f.apply(np.zeros((4, 2)), obs, SPEC)
    with pytest.raises(SafetyFilterError, match="obs_dim"):
        f.apply(np.zeros((2,)), np.zeros(5), SPEC)
    with pytest.raises(SafetyFilterError, match="end in 2"):
        f.apply(np.zeros((3,)), obs_with(), SPEC)
    for bad in (dict(margin=-0.1), dict(margin=float("nan")), dict(margin=True),
                dict(n_project=-1), dict(n_project=1.5), dict(teammates="yes")):
        with pytest.raises(SafetyFilterError):
            SafetyFilter(**bad)


def test_choices_and_records():
    assert parse_safety_choice("model") == "model"
    assert parse_safety_choice("off") is None
    assert parse_safety_choice(" 0.1 ") == SafetyFilter(margin=0.1, teammates=True)
    with pytest.raises(SafetyFilterError, match="model"):
        parse_safety_choice("sometimes")
    f = SafetyFilter(margin=0.07, n_project=2, teammates=True)
    assert SafetyFilter.from_dict(f.to_dict()) == f
    assert resolve_safety("model", f.to_dict()) == f
    assert resolve_safety("model", f) is f
    assert resolve_safety("model", None) is None
    assert resolve_safety(None, f.to_dict()) is None
    other = SafetyFilter(margin=0.2)
    assert resolve_safety(other, f.to_dict()) is other
    # One vocabulary for API callers, command lines and node parameters.
    assert resolve_safety("off", f.to_dict()) is None
    assert resolve_safety("OFF", f) is None
    assert resolve_safety("0.2", None) == SafetyFilter(margin=0.2, teammates=True)
    with pytest.raises(SafetyFilterError, match="'off'"):
        resolve_safety("sometimes", f)
    with pytest.raises(SafetyFilterError, match="unknown"):
        SafetyFilter.from_dict({"margin": 0.1, "gain": 2})
    with pytest.raises(SafetyFilterError):
        SafetyFilter.from_dict([0.1])


def hand_scene(starts, goal, obstacles=()):
    s = Scenario(name="hand", obstacles=tuple(np.asarray(o, float) for o in obstacles),
                 starts=np.asarray(starts, float), goal=np.asarray(goal, float),
                 headings=np.zeros(3))
    return validate_scenario(s, SPEC)


def drive(scene, command, safety, steps=30):
    """Hold ``command (N, 2)`` (body frame = world frame) for ``steps`` steps."""
    w = BatchedWorld(SPEC, 1, scenes=[scene], auto_reset=False)
    obs = w.reset()
    statuses = []
    for _ in range(steps):
        a = np.asarray(command, np.float32)[None]
        if safety is not None:
            a = safety.apply(a, obs, SPEC)
        out = w.step(a)
        obs = out.obs
        statuses.append(int(out.status[0]))
    return statuses, w


def test_closed_loop_stops_short_of_a_wall_that_the_raw_command_hits():
    box = [[6.0, 3.0], [7.0, 3.0], [7.0, 7.0], [6.0, 7.0]]
    scene = hand_scene([[3.0, 5.0], [2.0, 4.0], [2.0, 6.0]], [8.5, 5.0], [box])
    command = [[0.7, 0.0], [0.0, 0.0], [0.0, 0.0]]
    raw, _ = drive(scene, command, None)
    assert EpisodeStatus.COLLISION in raw
    safe, w = drive(scene, command, SafetyFilter(margin=0.05))
    assert EpisodeStatus.COLLISION not in safe
    gap = 6.0 - float(w.positions[0, 0, 0]) - SPEC.radius
    assert 0.0 < gap < 0.15  # it closed in, and kept about the margin


def test_closed_loop_teammates_do_not_run_into_each_other():
    scene = hand_scene([[3.0, 5.0], [6.0, 5.0], [4.5, 7.5]], [4.5, 2.0])
    command = [[0.7, 0.0], [-0.7, 0.0], [0.0, 0.0]]
    raw, _ = drive(scene, command, None, steps=10)
    assert EpisodeStatus.COLLISION in raw
    safe, w = drive(scene, command, SafetyFilter(margin=0.05, teammates=True), steps=10)
    assert EpisodeStatus.COLLISION not in safe
    assert np.linalg.norm(w.positions[0, 0] - w.positions[0, 1]) > 2 * SPEC.radius


def test_an_intervention_is_a_change_of_more_than_five_centimetres_per_second() -> None:
    from mrnav_ros.core.safety import INTERVENTION, interventions

    commanded = np.array([[0.5, 0.0], [0.5, 0.0], [0.0, 0.0]])
    executed = np.array([[0.5 - 0.9 * INTERVENTION, 0.0], [0.5, 1.1 * INTERVENTION],
                         [0.0, 0.0]])
    assert interventions(commanded, executed).tolist() == [False, True, False]
    assert INTERVENTION == 0.05
