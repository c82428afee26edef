"""The policy node's ROS-free decisions: freshness, safety state, goal latch, command guard."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mrnav_ros.nodes.watchdog import (
    Decision,
    GoalLatch,
    InputProblem,
    InputWatchdog,
    LatencyWindow,
    PolicyState,
    Throttle,
    centroid_distance,
    decide,
    planar_pose,
    safe_command,
    scan_problem,
    yaw_from_quaternion,
)

INPUTS = {"scan": 0.5, "pose robot1": 0.5, "pose robot2": 0.5, "goal": 0.5}


def fresh_watchdog(now: float = 10.0) -> InputWatchdog:
    wd = InputWatchdog(INPUTS)
    for name in INPUTS:
        wd.mark(name, now)
    return wd


def test_module_is_ros_free() -> None:
    code = ("import sys, mrnav_ros.nodes.watchdog; "
            "bad = [m for m in ('rclpy', 'torch', 'numba', 'onnxruntime') if m in sys.modules]; "
            "print(bad); sys.exit(bool(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_never_received_inputs_are_missing_and_waiting() -> None:
    wd = InputWatchdog(INPUTS)
    wd.mark("scan", 1.0)
    problems = wd.problems(1.1)
    assert [p.name for p in problems] == ["pose robot1", "pose robot2", "goal"]
    assert all(p.kind == "missing" and p.age is None for p in problems)
    d = decide(problems, goal_reached=False)
    assert d.state is PolicyState.WAITING and not d.drive
    assert "pose robot2 never received" in d.describe()


def test_stale_exactly_after_timeout() -> None:
    wd = fresh_watchdog(10.0)
    assert wd.problems(10.5) == []  # age == timeout: still fresh
    problems = wd.problems(10.5 + 1e-9)
    assert {p.name for p in problems} == set(INPUTS)
    assert all(p.kind == "stale" for p in problems)
    wd.mark("scan", 10.6)
    wd.mark("goal", 10.6)
    wd.mark("pose robot1", 10.6)
    problems = wd.problems(10.7)
    assert [(p.name, p.kind) for p in problems] == [("pose robot2", "stale")]
    assert problems[0].age == pytest.approx(0.7)
    d = decide(problems, goal_reached=True)  # stale beats goal reached
    assert d.state is PolicyState.STALE and not d.drive
    assert d.describe() == "stale: pose robot2 stale (0.70 s old)"


def test_stale_mixed_with_missing_is_stale() -> None:
    wd = InputWatchdog(INPUTS)
    wd.mark("scan", 0.0)
    d = decide(wd.problems(2.0), False)
    assert d.state is PolicyState.STALE
    assert [p.kind for p in d.problems] == ["stale", "missing", "missing", "missing"]


def test_invalid_input_blocks_until_a_valid_one_arrives() -> None:
    wd = fresh_watchdog(1.0)
    wd.mark("goal", 1.1, valid=False, detail="contains NaN or inf")
    (p,) = wd.problems(1.2)
    assert (p.name, p.kind) == ("goal", "invalid")
    assert p.describe() == "goal invalid (contains NaN or inf)"
    assert decide([p], False).state is PolicyState.STALE
    wd.mark("goal", 1.3)
    assert wd.problems(1.4) == []
    assert decide([], False) == Decision(PolicyState.DRIVING)
    assert decide([], True).state is PolicyState.GOAL_REACHED


def test_backwards_clock_counts_as_stale() -> None:
    wd = fresh_watchdog(100.0)
    problems = wd.problems(5.0)  # e.g. a restarted simulation's /clock
    assert {p.kind for p in problems} == {"stale"}


def test_zero_timeout_never_goes_stale_and_forget() -> None:
    wd = InputWatchdog({"goal": 0.0, "scan": 0.5})
    wd.mark("goal", 0.0)
    wd.mark("scan", 999.9)
    assert wd.problems(1000.0) == []
    assert wd.age("goal", 1000.0) == pytest.approx(1000.0)
    wd.forget("goal")
    assert wd.age("goal", 1000.0) is None
    assert wd.problems(1000.0)[0].kind == "missing"


def test_watchdog_rejects_bad_construction() -> None:
    with pytest.raises(ValueError):
        InputWatchdog({})
    with pytest.raises(ValueError):
        InputWatchdog({"scan": math.nan})


@given(st.lists(st.tuples(st.sampled_from(sorted(INPUTS)), st.floats(0, 100)), max_size=20),
       st.floats(0, 100))
def test_decision_matches_oracle(marks: list[tuple[str, float]], now: float) -> None:
    """Drive exactly when every input was marked within the timeout (a direct oracle)."""
    wd = InputWatchdog(INPUTS)
    last: dict[str, float] = {}
    for name, t in marks:
        wd.mark(name, t)
        last[name] = t
    ok = {name: name in last and 0.0 <= now - last[name] <= INPUTS[name] for name in INPUTS}
    d = decide(wd.problems(now), goal_reached=False)
    assert d.drive == all(ok.values())
    if not all(ok.values()):
        any_stale = any(name in last and not ok[name] for name in INPUTS)
        assert d.state is (PolicyState.STALE if any_stale else PolicyState.WAITING)


def test_goal_latch_holds_until_goal_moves() -> None:
    latch = GoalLatch(goal_eps=0.15)
    team = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])  # centroid (1, 1)
    assert centroid_distance(team, [1.0, 1.0]) == pytest.approx(0.0)
    assert not latch.update(team, [4.0, 5.0])
    assert latch.update(team, [1.1, 1.1])  # 0.141 <= 0.15
    assert latch.update(team + 1.0, [1.1, 1.1])  # drifted away: still reached
    assert not latch.update(team + 1.0, [1.1, 5.0])  # new goal clears it
    assert not latch.update(team, [1.0, 1.16])  # 0.16 > 0.15
    with pytest.raises(ValueError):
        GoalLatch(0.0)


def test_safe_command_clips_and_zeroes() -> None:
    assert safe_command([0.3, 0.4], 0.7) == pytest.approx((0.3, 0.4))
    x, y = safe_command([3.0, 4.0], 0.7)
    assert (x, y) == pytest.approx((0.42, 0.56))
    assert safe_command([0.3, 0.4], 0.7, drive=False) == (0.0, 0.0)
    for bad in ([math.nan, 0.1], [0.1, math.inf], [1.0], [1, 2, 3], None, "ab", [[1, 2], [3, 4]]):
        assert safe_command(bad, 0.7) == (0.0, 0.0), bad
    with pytest.raises(ValueError):
        safe_command([0.0, 0.0], math.nan)


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True,
                                                                  allow_infinity=True),
       st.floats(1e-3, 10.0))
def test_safe_command_never_nan_never_over_speed(x: float, y: float, v_max: float) -> None:
    vx, vy = safe_command([x, y], v_max)
    assert math.isfinite(vx) and math.isfinite(vy)
    assert math.hypot(vx, vy) <= v_max
    if math.isfinite(x) and math.isfinite(y) and math.hypot(x, y) <= v_max:
        assert (vx, vy) == (x, y)
    elif math.isfinite(x) and math.isfinite(y) and math.hypot(x, y) > 0:
        # direction kept
        assert vx * y == pytest.approx(vy * x, abs=1e-9 * max(1.0, abs(x), abs(y)))


@pytest.mark.parametrize("yaw", [0.0, 0.3, -2.0, math.pi - 1e-9, 1.5])
def test_yaw_from_quaternion_matches_rotation(yaw: float) -> None:
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    assert yaw_from_quaternion(*q) == pytest.approx(yaw)
    assert yaw_from_quaternion(*(3.0 * c for c in q)) == pytest.approx(yaw)  # not normalised
    assert planar_pose(1.0, 2.0, *q) == pytest.approx((1.0, 2.0, yaw))


def test_yaw_of_tilted_quaternion_is_heading_of_body_x() -> None:
    # Rotation: yaw 0.7 then a small roll 0.2 (intrinsic z-y-x): body x still at heading 0.7.
    cy, sy, cr, sr = math.cos(0.35), math.sin(0.35), math.cos(0.1), math.sin(0.1)
    q = (cy * sr, sy * sr, sy * cr, cy * cr)  # q_z(yaw) * q_x(roll)
    assert yaw_from_quaternion(*q) == pytest.approx(0.7)


def test_planar_pose_rejects_nan_and_zero_quaternion() -> None:
    assert isinstance(planar_pose(math.nan, 0.0, 0, 0, 0, 1), str)
    assert isinstance(planar_pose(0.0, 0.0, 0, 0, 0, 0), str)
    assert isinstance(planar_pose(0.0, 0.0, 0, 0, math.nan, 1), str)
    assert math.isnan(yaw_from_quaternion(0, 0, math.inf, 1))


def test_scan_problem_cases() -> None:
    ok = np.full(720, 3.0, dtype=np.float32)
    assert scan_problem(ok, -math.pi, 0.01) == ""
    assert scan_problem(np.full(720, np.inf, np.float32), -math.pi, 0.01) == ""  # free space
    assert "no ranges" in scan_problem(np.zeros(0, np.float32), -math.pi, 0.01)
    assert "finite" in scan_problem(ok, math.nan, 0.01)
    assert "finite" in scan_problem(ok, 0.0, math.inf)
    assert "zero" in scan_problem(ok, 0.0, 0.0)
    with_nan = ok.copy()
    with_nan[10] = np.nan
    assert "NaN" in scan_problem(with_nan, -math.pi, 0.01)
    assert scan_problem(with_nan, -math.pi, 0.01, allow_nan=True) == ""


def test_scan_problem_checks_the_header_against_the_data() -> None:
    # rplidar_ros / sllidar_ros: increment = (max - min) / (count - 1), in float32.
    n = 720
    a0, a1 = np.float32(-math.pi), np.float32(math.pi)
    inc = float(np.float32((a1 - a0) / (n - 1)))
    ranges = np.full(n, 3.0, np.float32)
    header = dict(angle_max=float(a1), range_min=0.15, range_max=12.0)
    assert scan_problem(ranges, float(a0), inc, **header) == ""
    # Drivers that end angle_max at the last bin's edge: one beam more or less is fine.
    assert scan_problem(np.full(n + 1, 3.0, np.float32), float(a0), inc, **header) == ""
    assert scan_problem(np.full(n - 1, 3.0, np.float32), float(a0), inc, **header) == ""
    # 1081 ranges under a 720-beam header: refused, naming both counts.
    why = scan_problem(np.full(1081, 3.0, np.float32), float(a0), inc, **header)
    assert "1081 ranges" in why and "720.0" in why
    assert "1081 ranges" not in scan_problem(np.full(1081, 3.0, np.float32), float(a0),
                                             2 * math.pi / 1080, **header)
    assert "angle_max" in scan_problem(ranges, float(a0), inc, angle_max=math.nan)
    # A reversed scan (negative increment) agrees with its header too.
    assert scan_problem(ranges, float(a1), -inc, angle_max=float(a0)) == ""
    for lo, hi in ((12.0, 0.15), (0.15, 0.15), (-0.1, 12.0), (math.nan, 12.0),
                   (0.15, math.inf), (0.15, -1.0)):
        assert "range limits" in scan_problem(ranges, float(a0), inc, angle_max=float(a1),
                                              range_min=lo, range_max=hi), (lo, hi)


def test_throttle_and_latency_window() -> None:
    th = Throttle(2.0)
    assert [th.ready(t) for t in (0.0, 1.0, 1.99, 2.0, 3.0, 4.5)] == \
        [True, False, False, True, False, True]
    th.reset()
    assert th.ready(4.6)
    assert th.ready(1.0)  # clock went backwards: let it through
    lw = LatencyWindow(size=100)
    assert math.isnan(lw.median) and math.isnan(lw.last)
    for i in range(1, 201):
        lw.add(i * 1e-3)
    assert len(lw) == 100 and lw.last == pytest.approx(0.2)
    assert lw.median == pytest.approx(np.median(np.arange(101, 201)) * 1e-3)
    assert lw.p99 == pytest.approx(np.quantile(np.arange(101, 201), 0.99) * 1e-3)


def test_problem_descriptions() -> None:
    assert InputProblem("scan", "missing").describe() == "scan never received"
    assert InputProblem("scan", "stale", 1.234).describe() == "scan stale (1.23 s old)"
    assert InputProblem("scan", "invalid", 0.1).describe() == "scan invalid (unusable)"


def test_take_pose_reads_a_pose_and_marks_the_watchdog() -> None:
    from types import SimpleNamespace

    from mrnav_ros.nodes.watchdog import take_pose

    def msg(x: float, y: float, qz: float, qw: float) -> SimpleNamespace:
        return SimpleNamespace(pose=SimpleNamespace(
            position=SimpleNamespace(x=x, y=y, z=0.0),
            orientation=SimpleNamespace(x=0.0, y=0.0, z=qz, w=qw)))

    dog = InputWatchdog({"pose robot2": 0.5})
    half = math.sqrt(0.5)
    pose = take_pose(dog, "pose robot2", 10.0, msg(1.0, 2.0, half, half))
    assert pose == pytest.approx((1.0, 2.0, math.pi / 2))
    assert dog.problems(10.1) == []
    assert take_pose(dog, "pose robot2", 10.2, msg(math.nan, 2.0, 0.0, 1.0)) is None
    (problem,) = dog.problems(10.3)
    assert "NaN" in problem.detail
    assert take_pose(dog, "pose robot2", 10.4, msg(1.0, 2.0, 0.0, 0.0)) is None
    assert "quaternion" in dog.problems(10.5)[0].detail
