"""The monitor's swept check asks for the poses between two samples only where the clearances at
both ends do not cover the motion: the travel bound holds on the twin's PyBullet geometry (the
arm, and the carried box), a crossing between two clear samples is still caught, a world that
changed since the last sample is swept in full, and a motion far from everything asks for its
end alone."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.kinematics import Palletizer
from planner.obstacles import Box, Sphere
from planner.trajectory import retime
from twin.execution.safety import MonitorLimits, MotionMonitor, SafetyStop
from twin.job.load import load_job
from twin.job.world import JobWorld

ROBOT = Palletizer()
JOB = load_job("eur-4x3")
A_DEG, B_DEG = np.array([20.0, 90.0, 270.0]), np.array([28.0, 90.0, 270.0])
FAR = Box("far", (-3000.0, -3000.0, 2500.0), (200.0, 200.0, 200.0))
BALL = Sphere("ball", tuple(ROBOT.forward_deg((A_DEG + B_DEG) / 2)), 20.0)  # on the way


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    st.tuples(*[st.floats(0.0, 1.0)] * 3),
    st.tuples(*[st.floats(-4.0, 4.0)] * 3),
    st.tuples(*[st.floats(-700.0, 700.0)] * 3),
    st.floats(50.0, 400.0),
    st.booleans(),
)
def test_no_clearance_changes_by_more_than_the_travel_bound(
    where, dq_deg, offset_mm, size_mm, carrying
) -> None:
    lo, hi = np.array(ROBOT.lower_deg), np.array(ROBOT.upper_deg)
    q0 = lo + np.array(where) * (hi - lo)
    q1 = np.clip(q0 + np.array(dq_deg), lo, hi)
    centre = tuple(ROBOT.forward_deg(q0) + np.array(offset_mm))
    near = [Sphere("s", centre, size_mm), Box("b", centre, (size_mm, 2 * size_mm, size_mm))]
    with JobWorld(ROBOT, near, JOB.margin_mm) as world:
        if carrying:
            world.grip(JOB.payload)
        world.set_joint_positions(np.radians(q0))
        c0 = world.min_clearance().clearance_mm
        world.set_joint_positions(np.radians(q1))
        c1 = world.min_clearance().clearance_mm
        assume(max(c0, c1) < 900.0)  # both within the query's range (farther reads as 1 m)
        assert abs(c1 - c0) <= world.travel_bound_mm(np.radians(q1 - q0)) + 1e-3


def _monitor(world: JobWorld) -> MotionMonitor:
    traj = retime(np.vstack((A_DEG, B_DEG)), np.radians([60.0] * 3), np.radians([120.0] * 3))
    return MotionMonitor(world, traj, 1.0, MonitorLimits(path_deviation_limit_mm=1e6))


def _asked(world: JobWorld) -> list[int]:
    """Counts the world's closest-pair queries (one entry per call)."""
    calls: list[int] = []
    query = world.min_clearance

    def counted(model: str = "body") -> object:
        calls.append(1)
        return query(model)  # type: ignore[arg-type]

    world.min_clearance = counted  # type: ignore[method-assign]
    return calls


def test_a_crossing_between_two_clear_samples_is_caught_after_a_clear_cycle() -> None:
    with JobWorld(ROBOT, [FAR, BALL], margin_mm=10.0) as world:
        for q in (A_DEG, B_DEG):
            world.set_joint_positions_deg(q)
            assert world.min_clearance().clearance_mm > 0.0  # both samples are clear
        monitor = _monitor(world)
        monitor.start(np.radians(A_DEG), 0.0)
        monitor.observe(np.radians(A_DEG), 0.0, 0.0)  # the start's clearance is now known
        with pytest.raises(SafetyStop, match="inside the margin of ball") as info:
            monitor.observe(np.radians(B_DEG), 0.5, 0.5)
        assert info.value.reason == "collision" and "swept" in str(info.value)


def test_a_world_that_grew_since_the_last_sample_is_swept_in_full() -> None:
    with JobWorld(ROBOT, [FAR], margin_mm=10.0) as world:
        monitor = _monitor(world)
        monitor.start(np.radians(A_DEG), 0.0)
        monitor.observe(np.radians(A_DEG), 0.0, 0.0)  # 990 mm clear: far from everything
        world.add_obstacle(BALL)  # a box placed since: the clearance known at A is stale
        with pytest.raises(SafetyStop, match="inside the margin of ball"):
            monitor.observe(np.radians(B_DEG), 0.5, 0.5)


def test_a_motion_far_from_everything_asks_for_its_end_alone() -> None:
    step = np.array([2.0, -2.0, 2.0])  # 8 poses at 0.25° (or 9: rounding), without the bound
    with JobWorld(ROBOT, [FAR], margin_mm=10.0) as world:
        monitor = _monitor(world)
        monitor.start(np.radians(A_DEG), 0.0)
        monitor.observe(np.radians(A_DEG), 0.0, 0.0)
        calls = _asked(world)
        figures = monitor.observe(np.radians(A_DEG + step), 0.1, 0.1)
        assert len(calls) == 1
        world.set_joint_positions_deg(A_DEG + step)
        assert figures.clearance_mm == pytest.approx(world.min_clearance().clearance_mm)
        world.add_obstacle(replace(FAR, name="far too", center_mm=(3000.0, -3000.0, 2500.0)))
        calls.clear()  # the world changed: the next motion is swept pose by pose
        monitor.observe(np.radians(A_DEG + 2 * step), 0.2, 0.2)
        assert len(calls) >= 8  # the end and the poses between, 0.25° apart
