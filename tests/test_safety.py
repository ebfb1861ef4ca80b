"""twin.execution.safety: every command is checked (limits, speed, collision); nothing goes out
unarmed."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import drivers
from drivers.base import JointCommand
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from twin.execution.safety import ClearanceCheck, CommandGuard, SafetyStop, Violation
from twin.model.urdf import urdf_path
from twin.model.world import World
from twin.pipeline import joint_limits

ROBOT = Palletizer()
V_MAX = np.radians(ROBOT.max_velocity_deg_s)
PERIOD_S = 0.02
START = np.radians([0.0, 150.0, 210.0])
# A sphere the arm's forearm passes through at θ = (0, 90, 270) (forearm horizontal at z = l2).
SPHERE = Sphere("ball", (1200.0, 0.0, 1501.0), 150.0)


def guard(collision: Violation | None = None, armed: bool = True) -> CommandGuard:
    g = CommandGuard(
        ROBOT.joint_names, ROBOT.lower_rad, ROBOT.upper_rad, V_MAX, collision, armed=armed
    )
    g.start_from(START, 0.0)
    return g


@pytest.fixture
def world() -> Iterator[World]:
    with World(ROBOT, [SPHERE], margin_mm=50.0) as w:
        yield w


def test_joint_limit_is_refused_naming_the_joint() -> None:
    q = START.copy()
    q[1] = np.radians(151.0)
    with pytest.raises(SafetyStop, match=r"joint2 command 151\.000° outside \[30\.000, 150\.000\]"):
        guard().check(q, PERIOD_S)


def test_speed_is_the_step_over_the_time_between_commands() -> None:
    g = guard()
    ok = START + np.array([1.0, -1.0, 1.0]) * V_MAX * PERIOD_S
    g.check(ok, PERIOD_S)
    with pytest.raises(SafetyStop) as info:
        g.check(START + np.array([0.0, 0.0, 1.2]) * V_MAX * PERIOD_S, PERIOD_S)
    assert info.value.reason == "command_speed" and "joint3" in str(info.value)
    # the same step is fine when it is spread over twice the time
    g.check(START + np.array([0.0, 0.0, 1.2]) * V_MAX * PERIOD_S, 2 * PERIOD_S)


def test_a_command_not_after_the_previous_one_is_refused() -> None:
    g = guard()
    with pytest.raises(SafetyStop) as info:
        g.check(START, 0.0)
    assert info.value.reason == "command_time" and "not after the previous one" in str(info.value)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
    st.floats(0.001, 0.1),
)
def test_check_refuses_exactly_the_commands_over_a_limit(frac: list[float], dt_s: float) -> None:
    """Offset by frac × (max step in dt): passes iff every |frac| ≤ tolerance and limits hold.
    A |frac| within 1e-9 of the speed tolerance is left out: there the guard's speed (the
    step over dt) may round to either side of it (hypothesis found 1.05 at dt 0.078125 s)."""
    q = START + np.asarray(frac) * V_MAX * dt_s
    g = guard()
    assume(np.all(np.abs(np.abs(np.asarray(frac)) - g.speed_tolerance) > 1e-9))
    tol = g.limit_tolerance_rad
    within_limits = np.all(q >= ROBOT.lower_rad - tol) and np.all(q <= ROBOT.upper_rad + tol)
    slow_enough = np.all(np.abs(frac) <= g.speed_tolerance)
    try:
        g.check(q, dt_s)
        refused = None
    except SafetyStop as exc:
        refused = exc.reason
    if within_limits and slow_enough:
        assert refused is None
    elif not within_limits:
        assert refused == "command_joint_limit"
    else:
        assert refused == "command_speed"


def test_collision_model_refuses_a_command_into_the_obstacle(world: World) -> None:
    check = ClearanceCheck(world, "body")
    inside = np.radians([0.0, 90.0, 270.0])
    assert not check.config_free(inside)
    assert check.config_free(START)
    g = guard(check.violation)
    g.check(START, PERIOD_S)
    with pytest.raises(SafetyStop, match=r"forearm -\d+\.\d mm from the margin of ball") as info:
        g.check(inside, 100.0)  # long after: the speed check passes
    assert info.value.reason == "command_collision"


def test_clearance_check_agrees_with_the_world_and_honours_the_buffer(world: World) -> None:
    rng = np.random.default_rng(7)
    qs = rng.uniform(ROBOT.lower_rad, ROBOT.upper_rad, size=(40, 3))
    check = ClearanceCheck(world, "body")
    buffered = ClearanceCheck(world, "body", buffer_mm=100.0)
    for q in qs:
        world.set_joint_positions(q)
        clearance = world.min_clearance("body").clearance_mm
        assert check.config_free(q) == (clearance >= 0.0)
        assert buffered.config_free(q) == (clearance >= 100.0)
    results = [check.config_free(q) for q in qs]
    assert check.segment_free(np.degrees(qs)) == all(results)
    assert check.segment_free(np.degrees(qs[np.asarray(results)]))


def test_unarmed_guard_writes_nothing() -> None:
    driver = drivers.make(
        "sim",
        joint_names=ROBOT.joint_names,
        limits=joint_limits(ROBOT),
        urdf_path=urdf_path(),
        initial_position_rad=START,
    )
    g = guard(armed=False)
    target = START + np.array([0.01, -0.01, 0.01])
    with drivers.session(driver):
        with pytest.raises(SafetyStop, match="not armed") as info:
            g.send(driver, JointCommand(target), 0.0, PERIOD_S)
        assert info.value.reason == "not_armed"
        for k in range(1, 30):
            q = driver.read(k * PERIOD_S, PERIOD_S).position_rad
        np.testing.assert_allclose(q, START, atol=1e-4)
    assert g.writes == 0
