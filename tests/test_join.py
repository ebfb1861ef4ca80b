"""Exact ends joined to the grid (planner.api._join): each end goes to the nearest corner of
its grid cell whose straight joining move is clear, whether the nearest corner joins or not,
and an end that no corner joins is refused by name."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.api import _corners, _join, _NoPath
from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.kinematics import Palletizer
from planner.obstacles import Sphere

ROBOT = Palletizer()
GRID = JointGrid.for_robot(ROBOT, 2.0)
Q = (60.0, 90.0, 270.0)


def _reference(checker: CollisionChecker, q: np.ndarray) -> np.ndarray | None:
    """The first corner, nearest first, whose joining move passes on its own."""
    for corner in _corners(GRID, q):
        if checker.move_is_clear(q[None], GRID.to_deg(corner[None]))[0]:
            return corner
    return None


def _checker_touching(q: np.ndarray, radius_mm: float, offset: np.ndarray) -> CollisionChecker:
    """A sphere beside the arm's end effector at q, so that some corners' moves hit it."""
    tip = ROBOT.forward_deg(q[None])[0]
    return CollisionChecker(ROBOT, (Sphere("ball", tuple(tip + offset), radius_mm),), 10.0)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    st.tuples(*[st.floats(0.05, 1.95)] * 3),
    st.tuples(*[st.floats(0.05, 1.95)] * 3),
    st.floats(100.0, 400.0),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
)
def test_each_end_joins_the_nearest_corner_whose_move_is_clear(a, b, radius, direction) -> None:
    start = np.array(Q) + np.array(a)
    goal = np.array(Q) + np.array([10.0, -10.0, 6.0]) + np.array(b)
    unit = np.array(direction) / max(np.linalg.norm(direction), 1e-9)
    checker = _checker_touching(start, radius, unit * (radius + 140.0))
    clearance = checker.clearance(np.array([start, goal]))
    if np.any(clearance < 0):
        return  # an end in collision never reaches the join
    expected = {"start": _reference(checker, start), "goal": _reference(checker, goal)}
    ends = {"start": start, "goal": goal}
    clear = dict(zip(ends, clearance, strict=True))
    if any(v is None for v in expected.values()):
        with pytest.raises(_NoPath, match="cannot be joined to the grid"):
            _join(GRID, checker, ends, clear)
        return
    joined = _join(GRID, checker, ends, clear)
    for node, label in zip(joined, ends, strict=True):
        np.testing.assert_array_equal(node, expected[label])


def test_an_end_on_a_node_is_that_node_and_the_other_end_still_joins() -> None:
    start = np.array(Q)  # a grid node
    goal = np.array(Q) + np.array([0.7, 1.3, 0.4])
    checker = CollisionChecker(ROBOT, (), 10.0)
    clear = dict(zip(("start", "goal"), checker.clearance(np.array([start, goal])), strict=True))
    joined = _join(GRID, checker, {"start": start, "goal": goal}, clear)
    np.testing.assert_array_equal(joined[0], GRID.nearest(start))
    np.testing.assert_array_equal(joined[1], _corners(GRID, goal)[0])


def test_the_nearest_corner_blocked_the_join_takes_the_next_clear_one() -> None:
    """At least one case of the property above where the nearest corner's move hits: the
    sphere placed on the side of the nearest corner."""
    q = np.array(Q) + np.array([1.6, 1.6, 1.6])
    nearest = _corners(GRID, q)[0]
    tip, near_tip = ROBOT.forward_deg(np.array([q, GRID.to_deg(nearest)]))
    toward = (near_tip - tip) / np.linalg.norm(near_tip - tip)
    for gap in np.linspace(0.0, 60.0, 61):
        checker = CollisionChecker(
            ROBOT, (Sphere("ball", tuple(tip + toward * (250.0 + gap)), 120.0),), 10.0
        )
        c = float(checker.clearance(q[None])[0])
        if c < 0 or checker.move_is_clear(q[None], GRID.to_deg(nearest[None]))[0]:
            continue
        expected = _reference(checker, q)
        assert expected is not None and not np.array_equal(expected, nearest)
        joined = _join(GRID, checker, {"goal": q}, {"goal": c})
        np.testing.assert_array_equal(joined[0], expected)
        return
    pytest.fail("no sphere placement blocked the nearest corner alone")
