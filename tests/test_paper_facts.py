"""The paper's claims re-derived from its geometry (shared/notes/paper-analysis.md)."""

from __future__ import annotations

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from twin.paper.facts import (
    end_effector_closest,
    reference_path_lengths,
    table2_reachability,
    upper_arm_on_axis,
)

ROBOT = Palletizer()
SPHERE = Sphere("sphere", (0.0, 320.0, 1300.0), 400.0)
START, GOAL = np.array([0.0, 150.0, 210.0]), np.array([120.0, 30.0, 330.0])


def test_point_a_never_reaches_the_papers_sphere() -> None:
    fact = end_effector_closest(ROBOT, SPHERE, 50.0)
    assert fact.states == 121**3
    assert fact.colliding_states == 0
    assert 680.0 < fact.closest_mm < 700.0 and fact.inflated_radius_mm == 450.0


def test_a_sphere_that_point_a_can_reach_is_detected() -> None:
    near = Sphere("near", tuple(ROBOT.forward_deg([60, 90, 270])), 10.0)
    fact = end_effector_closest(ROBOT, near, 0.0)
    assert fact.colliding_states > 0 and fact.closest_mm < 1.0


def test_upper_arm_on_the_axis_blocks_the_whole_arm() -> None:
    fact = upper_arm_on_axis(ROBOT, SPHERE, 50.0)
    assert fact.blocked and fact.axis_distance_mm == 320.0
    far = upper_arm_on_axis(ROBOT, Sphere("far", (0.0, 1200.0, 1300.0), 400.0), 50.0)
    assert not far.blocked


def test_table2_reaches_the_target_only_with_joint2_mirrored() -> None:
    assert not table2_reachability(START, GOAL, "direct").reachable
    mirrored = table2_reachability(START, GOAL, "mirrored")
    assert mirrored.reachable and mirrored.steps == 120


def test_reference_path_lengths() -> None:
    fact = reference_path_lengths(ROBOT, START, GOAL)
    assert abs(fact.joint_diagonal_mm - 6004.0) < 2.0
    assert abs(fact.straight_line_mm - 4355.0) < 2.0
