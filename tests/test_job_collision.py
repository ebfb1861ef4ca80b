"""The carried box in the planner's collision model: the octree map, the batched boxes, and
the move certificate's bound with the box turning with θ1."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner.collision as collision
from planner.cmap import collision_map
from planner.collision import CollisionChecker, edge_ok
from planner.grid import GridFields, JointGrid, action_moves
from planner.kinematics import Palletizer, Payload
from planner.obstacles import Box, Cylinder, Sphere
from planner.problem import PlanningProblem
from twin.job.checks import carrier
from twin.job.layout import placements, stack_before
from twin.job.load import load_job

JOB = load_job("eur-4x3")
LOADED = carrier(JOB)
STACK = stack_before(JOB, placements(JOB), 14)  # a finished layer as one block, and a box on it


def test_the_octree_map_with_the_carried_box_decides_every_move_as_the_state_check() -> None:
    pb = PlanningProblem(
        LOADED, STACK, JOB.margin_mm, (0, 150, 210), (120, 30, 330), resolution_deg=3
    )
    grid = JointGrid.for_robot(LOADED, 3.0)
    checker = CollisionChecker(LOADED, STACK, JOB.margin_mm)
    assert checker.pair_lipschitz_mm_per_rad.shape == (len(checker.pairs), 3)
    assert checker.link_names[-1] == "payload"
    plain = GridFields(grid, LOADED, checker)
    cmap = collision_map(pb, checker)
    assert np.array_equal(cmap.free, plain.clearance >= 0)
    for off in action_moves():
        src = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, grid.shape, strict=True))
        dst = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, grid.shape, strict=True))
        bound = checker.displacement_bound_mm(off * grid.step_deg)
        exact = edge_ok(plain.clearance[src], plain.clearance[dst], bound)
        assert np.array_equal(edge_ok(cmap.v[src], cmap.v[dst], bound), exact)


@pytest.mark.parametrize("robot", [JOB.robot, LOADED])
def test_boxes_measured_at_once_equal_pair_by_pair(robot, monkeypatch) -> None:
    q = np.random.default_rng(1).uniform([0, 30, 210], [120, 150, 330], size=(300, 3))
    checker = CollisionChecker(robot, STACK, JOB.margin_mm)
    batched = checker.pair_clearances(q)
    monkeypatch.setattr(collision, "BATCH_BOXES_BELOW", 0)
    np.testing.assert_allclose(batched, checker.pair_clearances(q), rtol=0, atol=1e-9)


@pytest.mark.parametrize("robot", [JOB.robot, LOADED])
def test_several_pairs_at_once_equal_each_alone_where_needed(robot) -> None:
    """``core_clearances`` on boxes, a cylinder and a sphere: every pair's values are its own
    ``core_clearance``'s where they are needed, and +inf where not (the lazy map asks only
    for its undecided pairs, and the boxes of every link are measured at once there)."""
    drum = Cylinder("drum", (900.0, 900.0, 300.0), 250.0, 900.0)
    others = (drum, Sphere("ball", (0.0, 1500.0, 800.0), 300.0))
    checker = CollisionChecker(robot, (*STACK, *others), JOB.margin_mm)
    rng = np.random.default_rng(2)
    q = rng.uniform([0, 30, 210], [120, 150, 330], size=(200, 3))
    cores = checker.cores(q)
    pairs = rng.permutation(len(checker.pairs))[:25]
    needed = rng.random((len(q), len(pairs))) < 0.4
    together = checker.core_clearances(cores, pairs, needed=needed)
    for col, pair in enumerate(pairs):
        alone = checker.core_clearance(cores, int(pair))
        np.testing.assert_allclose(together[needed[:, col], col], alone[needed[:, col]], atol=1e-9)
        assert np.all(np.isinf(together[~needed[:, col], col]))


@settings(max_examples=40, deadline=None)
@given(
    st.tuples(st.floats(0, 120), st.floats(30, 150), st.floats(210, 330)),
    st.tuples(*[st.floats(-3, 3)] * 3),
)
def test_each_pair_changes_less_than_its_bound_along_a_move(q, dq) -> None:
    checker = CollisionChecker(LOADED, STACK, JOB.margin_mm)
    qa = np.array(q)
    path = qa + np.linspace(0.0, 1.0, 31)[:, None] * np.array(dq)
    pairs = checker.pair_clearances(path)
    bound = np.abs(np.radians(dq)) @ checker.pair_lipschitz_mm_per_rad.T
    # Far capsule pairs get a cheap lower bound (≥ REFINE_BELOW_MM less radius and margin), not
    # their value: compare where one end at least is exact; the carried box's are always exact.
    exact = np.minimum(pairs, pairs[0]) < collision.REFINE_BELOW_MM - 200.0
    exact[:, -len(STACK) :] = True
    assert np.all((np.abs(pairs - pairs[0]) <= bound + 1e-6) | ~exact)


def test_a_turning_box_needs_more_than_the_bare_arms_bound() -> None:
    """Arm stretched out at θ1 = 0 (A at 3,700 mm), a long box (1,200 mm radial): turning θ1
    by 1° moves its bounds' side face by (3,700 + 600) mm/rad, beyond the bare arm's 3,901."""
    robot = replace(Palletizer(), payload=Payload((1200.0, 200.0, 200.0), 0.0))
    q = np.array([0.0, 30.0, 330.0])
    a = robot.forward_deg(q)
    assert np.hypot(a[0], a[1]) == pytest.approx(3700.0)
    wall = Box("wall", (a[0], 500.0, a[2] - 100.0), (400.0, 200.0, 400.0))  # 300 mm beside it
    checker = CollisionChecker(robot, (wall,), 0.0)
    before, after = checker.pair_clearances(np.array([q, q + np.array([1.0, 0.0, 0.0])]))[:, -1]
    assert before == pytest.approx(300.0)
    change = before - after
    bare = math.radians(1.0) * (robot.l2_mm + robot.l3_mm)
    assert bare < change <= math.radians(1.0) * checker.pair_lipschitz_mm_per_rad[-1, 0]
    assert change <= checker.displacement_bound_mm(np.array([1.0, 0.0, 0.0]))


def test_a_recurring_straight_move_is_checked_again_against_what_was_placed_since() -> None:
    from twin.errors import NoPathError
    from twin.job.checks import Checkers
    from twin.job.cycle import CyclePlanner
    from twin.job.layout import grip_point_mm, up_mm

    plan = placements(JOB)
    cycles = CyclePlanner(JOB, plan)
    top = grip_point_mm(JOB, np.array(JOB.pick_mm) - up_mm(JOB.box_size_mm[2] / 2.0))
    up = top + up_mm(JOB.motion.lift_mm)

    def lift(obstacles: tuple) -> object:
        checks = Checkers.build(JOB, obstacles, True, ("conveyor",))
        args = ("lift", cycles.grip_deg, up, checks, JOB.motion.speed_mm_s, True, ("conveyor",))
        return cycles.straight(*args, "box 1")

    before = STACK[:3]
    first = lift(before)
    assert lift(before).trajectory is first.trajectory  # verified once, kept
    centre = tuple(float(v) for v in up + up_mm(-JOB.motion.lift_mm / 2))
    post = Box("post", centre, (50.0, 50.0, 50.0))  # in the lifted box's way
    with pytest.raises(NoPathError, match="hits post"):
        lift((*before, post))
