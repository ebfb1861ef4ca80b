"""Dijkstra, the grid optimum every path cost is divided by."""

from __future__ import annotations

import numpy as np
import pytest

from planner.collision import CollisionChecker
from planner.grid import GridFields, JointGrid, action_moves, path_cost_mm
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.problem import PlanningProblem
from planner.search import reachable, shortest_path

ROBOT = Palletizer()
DETOUR = (Sphere("sphere", (901.0, 631.0, 750.0), 200.0),)
PAPER_SPHERE = (Sphere("sphere", (0.0, 320.0, 1300.0), 400.0),)


def solve(obstacles, res, **kw):
    pb = PlanningProblem(
        ROBOT, obstacles, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=res, **kw
    )
    grid = JointGrid.for_robot(ROBOT, res)
    fields = GridFields(grid, ROBOT, CollisionChecker(ROBOT, obstacles, 50.0))
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    return pb, grid, fields, start, goal, *shortest_path(pb, fields, start, goal)


def test_path_is_contiguous_certified_and_costed_by_chords() -> None:
    _, grid, fields, start, goal, path, cost = solve(DETOUR, 5.0)
    assert tuple(path[0]) == tuple(start) and tuple(path[-1]) == tuple(goal)
    assert np.all(np.abs(np.diff(path, axis=0)) <= 1)
    assert cost == pytest.approx(path_cost_mm(ROBOT, grid.to_deg(path)))
    assert np.all(fields.clearance[tuple(path.T)] >= 0)


def test_an_obstacle_on_the_free_optimum_forces_a_longer_path() -> None:
    free_cost = solve((), 4.0)[-1]
    detour_cost = solve(DETOUR, 4.0)[-1]
    assert detour_cost > free_cost * 1.01


def test_paper_sphere_leaves_no_whole_arm_path_and_the_goal_unreachable() -> None:
    pb, _, fields, start, goal, path, cost = solve(PAPER_SPHERE, 5.0)
    assert path is None and cost == float("inf")
    assert not reachable(pb, fields, start)[tuple(goal)]


def test_table2_graph_is_directed_and_uses_only_its_moves() -> None:
    *_, path, _ = solve((), 10.0, actions="table2")
    allowed = {tuple(m) for m in action_moves("table2")}
    assert {tuple(d) for d in np.diff(path, axis=0)} <= allowed


@pytest.mark.slow
def test_full_grid_free_optimum_is_5080_mm_in_191_moves() -> None:
    *_, path, cost = solve((), 1.0)
    assert len(path) - 1 == 191
    assert abs(cost - 5080) < 1.0
