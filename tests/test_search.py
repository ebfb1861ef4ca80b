"""The exact search (the grid optimum every path cost is divided by) against plain Dijkstra."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from planner.cmap import build_map, clear_cache, collision_map
from planner.collision import CollisionChecker, edge_ok
from planner.grid import GridFields, JointGrid, action_moves, path_cost_mm
from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Sphere
from planner.problem import PlanningProblem
from planner.scenes import random_cell, wall_scene
from planner.search import (
    certified_components,
    exact_search,
    grid_graph,
    reachable,
    shortest_path,
)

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


CLUTTER = (
    Sphere("s", (901.0, 631.0, 750.0), 200.0),
    Box("b", (500.0, 2000.0, 0.0), (400.0, 400.0, 800.0)),
    Cylinder("c", (-1000.0, 2500.0, 500.0), 300.0, 1000.0),
)


@pytest.mark.parametrize("states_first", [False, True])
@pytest.mark.parametrize("obstacles", [PAPER_SPHERE, CLUTTER, wall_scene(3).obstacles])
def test_octree_map_decides_every_move_as_the_state_checked_map(obstacles, states_first) -> None:
    """Exact while the largest move bound is below REFINE_BELOW_MM (grids finer than ~3.3°),
    built alone or refining only the shell the states map leaves undecided."""
    clear_cache()
    pb = PlanningProblem(ROBOT, obstacles, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=3)
    grid = JointGrid.for_robot(ROBOT, 3.0)
    checker = CollisionChecker(ROBOT, obstacles, 50.0)
    plain = GridFields(grid, ROBOT, checker)
    states = collision_map(pb, checker, kind="states") if states_first else None
    cmap = collision_map(pb, checker)
    assert cmap.pair_evaluations < grid.size * len(checker.pairs)
    assert np.array_equal(cmap.free, plain.clearance >= 0)
    assert np.array_equal(collision_map(pb, checker, kind="states").free, cmap.free)
    if states is not None:
        cold = build_map(grid, checker, cmap.move_bound_mm, cmap.move_bound_mm)
        assert cmap.pair_evaluations < cold.pair_evaluations
    for off in action_moves():
        src = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, grid.shape, strict=True))
        dst = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, grid.shape, strict=True))
        bound = checker.displacement_bound_mm(off * grid.step_deg)
        exact = edge_ok(plain.clearance[src], plain.clearance[dst], bound)
        assert np.array_equal(edge_ok(cmap.v[src], cmap.v[dst], bound), exact)


@pytest.mark.slow
@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.just(3.0), st.floats(0.0, 3.0))
def test_exact_search_finds_the_plain_dijkstra_optimum(seed, res, guess) -> None:
    """From its own first bound and from an estimate of the optimum anywhere from 0 to 3× it
    (the HMDP's fallback passes its last route's length), the same optimum or proof."""
    pb = random_cell(seed).problem(res)
    grid = JointGrid.for_robot(ROBOT, res)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    _, plain_cost = shortest_path(pb, GridFields(grid, ROBOT, checker), start, goal)
    estimate = guess * plain_cost if np.isfinite(plain_cost) else guess * 5000.0
    for found in (
        exact_search(pb, start, goal, checker),
        exact_search(pb, start, goal, checker, estimate_mm=estimate),
    ):
        if np.isfinite(plain_cost):
            assert found.proof is None and found.cost_mm == pytest.approx(plain_cost, rel=1e-9)
            assert np.all(np.abs(np.diff(found.path, axis=0)) <= 1)
        else:
            assert found.path is None and found.proof in ("states", "moves")


def test_paper_sphere_is_proven_by_free_components_without_a_search() -> None:
    pb = PlanningProblem(
        ROBOT, PAPER_SPHERE, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=3.0
    )
    grid = JointGrid.for_robot(ROBOT, 3.0)
    found = exact_search(pb, grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg))
    assert found.path is None and found.proof == "states"
    assert "moves_map_s" not in found.stats


@pytest.mark.parametrize("res", [10.0, 8.0])
def test_a_closed_pocket_proves_no_path_and_is_everything_the_start_reaches(res) -> None:
    """Low sphere: the move certificate closes the start in (tests/test_no_path_claims.py)."""
    low = (Sphere("sphere0", (0.0, 378.0, 0.0), 100.0),)
    pb, _, fields, start, goal, path, _ = solve(low, res)
    found = exact_search(pb, start, goal)
    assert path is None and found.path is None and found.proof == "moves"
    assert found.stats["rounds"] == 0  # proven by the certified moves' components, no search
    assert np.array_equal(found.region, reachable(pb, fields, start))


@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.sampled_from([4.0, 6.0]))
def test_certified_components_are_the_plain_move_graphs_components(seed, res) -> None:
    """The components found by labelling the states far from every obstacle in C and checking
    only the thin layer's moves are those of the plain full-grid certified-move graph."""
    pb = random_cell(seed).problem(res)
    grid = JointGrid.for_robot(ROBOT, res)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    graph, _ = grid_graph(GridFields(grid, ROBOT, checker), action_moves())
    _, plain = connected_components(graph, directed=False)
    plain = plain.reshape(grid.shape)
    mine = certified_components(collision_map(pb, checker), action_moves())
    free = mine >= 0
    pairs = np.unique(np.stack([mine[free], plain[free]], axis=-1), axis=0)
    # one to one between the free states' components (the plain graph's isolated blocked
    # states are components of their own there and -1 here)
    assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
