"""The monitor's bounds are derived from what is stated, not set (issue 10, the loosened bounds):
the path deviation from the collision margin, the longest gap between two samples from the
drives' watchdog, the response allowance from the link's measured cycle and the drive's ramp."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
from conftest_modbus import driver_kwargs, tcp_emulator
from hypothesis import given, settings
from hypothesis import strategies as st

import drivers
from planner.kinematics import Palletizer
from planner.trajectory import Trajectory, retime
from twin.execution.loop import execute
from twin.execution.safety import CommandGuard, MonitorLimits, MotionMonitor, SafetyStop
from twin.model.world import World
from twin.pipeline import joint_limits

ROBOT = Palletizer()
V_MAX = np.radians(ROBOT.max_velocity_deg_s)
PERIOD_S = 1.0 / 60.0
START_DEG, GOAL_DEG = np.array([0.0, 150.0, 210.0]), np.array([30.0, 120.0, 240.0])


def trajectory() -> Trajectory:
    return retime(np.vstack((START_DEG, GOAL_DEG)), V_MAX, 2 * V_MAX)  # degrees in, rad out


@pytest.fixture(scope="module")
def world() -> Iterator[World]:
    with World(ROBOT, [], margin_mm=50.0) as w:
        yield w


@settings(max_examples=8, deadline=None)
@given(margin_mm=st.floats(1.0, 200.0))
def test_the_path_bound_is_the_collision_margin(margin_mm: float) -> None:
    with World(ROBOT, [], margin_mm=margin_mm) as w:
        monitor = MotionMonitor(w, trajectory(), PERIOD_S)
    assert monitor.bounds.path_deviation_mm == margin_mm
    assert monitor.bounds.path_deviation_source == "the collision margin"


def test_without_a_margin_the_path_bound_is_one_period_at_the_speed_limits() -> None:
    with World(ROBOT, [], margin_mm=0.0) as w:
        monitor = MotionMonitor(w, trajectory(), PERIOD_S)
        twice = MotionMonitor(w, trajectory(), 2 * PERIOD_S)
    bound = monitor.bounds.path_deviation_mm
    assert monitor.bounds.path_deviation_source == "one period at the speed limits"
    # every joint at its limit for one period, from the start pose: within the bound, and it
    # scales with the period (nearly linearly for so small a step)
    moved = ROBOT.forward_deg(START_DEG + np.degrees(V_MAX) * PERIOD_S)
    assert 0.0 < np.linalg.norm(moved - ROBOT.forward_deg(START_DEG)) <= bound
    assert twice.bounds.path_deviation_mm == pytest.approx(2 * bound, rel=0.02)


def test_limits_override_the_derived_bounds(world: World) -> None:
    limits = MonitorLimits(response_s=0.05, max_gap_s=0.1, path_deviation_limit_mm=7.0)
    monitor = MotionMonitor(
        world, trajectory(), PERIOD_S, limits, response_s=0.5, max_unwatched_s=1.0
    )
    b = monitor.bounds
    assert (b.response_s, b.max_gap_s, b.path_deviation_mm) == (0.05, 0.1, 7.0)
    assert b.max_gap_source == b.path_deviation_source == "the monitor's limit"


@pytest.mark.parametrize(("stated_s", "bound_s"), [(0.25, 0.25), (None, math.inf)])
def test_the_longest_gap_is_what_the_driver_states(
    world: World, stated_s: float | None, bound_s: float
) -> None:
    """A real drive's arm moves on between the loop's calls: a gap over half its watchdog is
    a stop. A simulated arm moves only inside them: no gap bound."""
    traj = trajectory()
    monitor = MotionMonitor(world, traj, PERIOD_S, max_unwatched_s=stated_s)
    assert monitor.bounds.max_gap_s == bound_s
    q0 = traj.sample(0.0)
    monitor.start(q0, 0.0)
    monitor.observe(q0, 0.24, 0.0)  # the arm stood still (the plan waits at its start)
    late = 0.24 + 0.26
    if stated_s is None:
        monitor.observe(q0, late, 0.0)
        return
    with pytest.raises(SafetyStop) as info:
        monitor.observe(q0, late, 0.0)
    assert info.value.reason == "cycle_overrun"
    assert str(info.value) == (
        "cycle took 260.0 ms, over the bound 250.0 ms (half the drives' watchdog; "
        "the period is 16.7 ms)"
    )


@settings(max_examples=20, deadline=None)
@given(response_s=st.one_of(st.none(), st.floats(0.0, 0.2)), debt_s=st.floats(0.0, 0.5))
def test_the_following_bound_allows_the_stated_response(
    response_s: float | None, debt_s: float
) -> None:
    """v_j · (D + T + t_r) + e_static, t_r the driver's stated response, else one period."""
    with World(ROBOT, [], margin_mm=50.0) as w:
        monitor = MotionMonitor(w, trajectory(), PERIOD_S, response_s=response_s)
    t_r = PERIOD_S if response_s is None else response_s
    expected = V_MAX * (debt_s + PERIOD_S + t_r) + math.radians(1.0)
    np.testing.assert_allclose(monitor.following_bound_rad(debt_s), expected)


def test_the_modbus_driver_states_its_response_and_its_watch_window() -> None:
    """Response: one streamed cycle's measured link time plus the commissioned ramp (20 ms);
    the longest gap: half the commissioned watchdog (0.5 s)."""
    with tcp_emulator() as server:
        driver = drivers.make("modbus", **driver_kwargs(host="127.0.0.1", port=server.port))
        assert driver.response_s() is None  # not measured before configure
        driver.configure()
        try:
            measured_s = driver.measured_cycle_s
            assert measured_s is not None and measured_s > 0.0
            assert driver.response_s() == pytest.approx(measured_s + 0.020)
            assert driver.max_unwatched_s() == pytest.approx(0.25)
        finally:
            driver.cleanup()


def test_the_axis_lead_is_what_axis_by_axis_motion_explains(world: World) -> None:
    """Joints at the same speed limit: a step of (2°, 1°, 0°) runs 2 time units on joint 1,
    1 on joint 2, whose half-way lead over the chord is 1° · (1 − 1/2) = 0.5°."""
    monitor = MotionMonitor(world, trajectory(), PERIOD_S)
    q0 = np.radians(START_DEG)
    monitor.start(q0, 0.0)
    np.testing.assert_allclose(monitor.axis_lead_rad(), 0.0)
    monitor.commanded(q0 + np.radians([2.0, 1.0, 0.0]))
    np.testing.assert_allclose(np.degrees(monitor.axis_lead_rad()), [0.0, 0.5, 0.0], atol=1e-12)


@dataclass
class GapClock:
    """Simulated time with one gap of ``gap_s`` before cycle ``at_cycle``."""

    period_s: float
    at_cycle: int
    gap_s: float
    cycle: int = 0

    def now_s(self) -> float:
        return self.cycle * self.period_s + (self.gap_s if self.cycle >= self.at_cycle else 0.0)

    def wait_next(self) -> None:
        self.cycle += 1


@dataclass
class SetPoints:
    """A RunSink keeping the plan's set-point of each cycle."""

    desired_rad: list[np.ndarray] = field(default_factory=list)

    def plan(self, t_s: float, path_deg: np.ndarray, times_s: np.ndarray, ee: np.ndarray) -> None:
        return None

    def cycle(
        self,
        t_s: float,
        measured_rad: np.ndarray,
        commanded_rad: np.ndarray,
        *_: object,
        **__: object,
    ) -> None:
        self.desired_rad.append(np.asarray(commanded_rad, dtype=float))

    def event(self, t_s: float, kind: str, level: str = "info", **fields: object) -> None:
        return None

    def close(self) -> None:
        return None


@pytest.mark.parametrize("gap_periods", [1.0, 10.0])
def test_a_late_cycle_delays_the_plan_instead_of_making_it_jump(
    world: World, gap_periods: float
) -> None:
    """The plan's time advances at most (1 + c) · T per cycle: after a gap of 10 periods the
    next set-point is at most 1.2 periods of motion on, and the run still completes."""
    traj = trajectory()
    driver = drivers.make(
        "mock",
        joint_names=ROBOT.joint_names,
        limits=joint_limits(ROBOT),
        initial_position_rad=traj.sample(0.0),
    )
    guard = CommandGuard.for_robot(ROBOT, None, armed=True)
    sink = SetPoints()
    clock = GapClock(PERIOD_S, at_cycle=20, gap_s=gap_periods * PERIOD_S)
    result = execute(driver, traj, world, guard, clock, ROBOT.forward(traj.goal_rad), sink=sink)
    assert result.stopped is None and result.settled
    steps_deg = np.degrees(np.abs(np.diff(np.array(sink.desired_rad), axis=0)))
    one_period_deg = np.degrees(V_MAX) * PERIOD_S
    assert np.all(steps_deg <= (1.0 + MonitorLimits().catch_up) * one_period_deg + 1e-9)
