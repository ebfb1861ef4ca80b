"""Paths found on a growing scene start the next similar problem (planner.known_paths): the
moved path is a line of single grid moves between the new ends, the nearest path of the same
kind is offered (either way round, with or without a carried box), and the HMDP started from
one finds what the exact search finds, or runs its hierarchy where the known path is blocked
now."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import plan
from planner.grid import JointGrid
from planner.growing import GrowingScene
from planner.kinematics import Payload
from planner.known_paths import KnownPath, KnownPaths, warped_nodes
from planner.obstacles import Sphere
from planner.scenes import random_cell

SCENE = replace(random_cell(0).problem(), resolution_deg=2.0)
GRID = JointGrid.for_robot(SCENE.robot, SCENE.resolution_deg)
MOVES = np.array([m for m in np.ndindex(3, 3, 3) if m != (1, 1, 1)]) - 1


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(st.integers(0, len(MOVES) - 1), min_size=1, max_size=60),
    st.tuples(*[st.integers(0, 90)] * 3),
    st.tuples(*[st.integers(-12, 12)] * 3),
    st.tuples(*[st.integers(-12, 12)] * 3),
    st.tuples(*[st.floats(-0.5, 0.5)] * 3),
)
def test_a_moved_path_runs_in_single_grid_moves_from_the_new_start_to_the_new_goal(
    walk, first, start_shift, goal_shift, off_grid
) -> None:
    top = np.array(GRID.shape) - 1
    nodes = np.clip(np.cumsum(np.vstack([first, MOVES[walk]]), axis=0), 0, top)
    path_deg = GRID.to_deg(nodes)
    path_deg[0] += np.array(off_grid) * GRID.step_deg  # an exact end, joined to the grid
    start = np.clip(nodes[0] + start_shift, 0, top)
    goal = np.clip(nodes[-1] + goal_shift, 0, top)
    moved = warped_nodes(GRID, KnownPath(path_deg), start, goal)
    np.testing.assert_array_equal(moved[0], start)
    np.testing.assert_array_equal(moved[-1], goal)
    steps = np.abs(np.diff(moved, axis=0))
    assert np.all(steps.max(axis=1) == 1)  # one grid move each, none standing still
    assert np.all((moved >= 0) & (moved <= top))
    if not any(start_shift) and not any(goal_shift) and not any(off_grid):
        kept = np.vstack([nodes[:1], nodes[1:][np.any(np.diff(nodes, axis=0) != 0, axis=1)]])
        np.testing.assert_array_equal(moved, kept)  # the same ends: the same nodes


def test_the_nearest_known_path_of_the_same_kind_is_offered_within_its_reach() -> None:
    known = KnownPaths()
    a = np.array([[0.0, 90.0, 200.0], [10.0, 90.0, 200.0]])
    b = np.array([[0.0, 90.0, 200.0], [20.0, 90.0, 200.0]])
    known.add(SCENE, a)
    known.add(SCENE, b)
    asked = replace(SCENE, start_deg=(1.0, 90.0, 200.0), goal_deg=(18.0, 91.0, 200.0))
    near = known.nearest(asked, 5.0)
    assert near is not None and np.array_equal(near.path_deg, b)  # 2° from b, 8° from a
    assert known.nearest(asked, 1.5) is None  # b's ends are 2° away
    assert known.nearest(replace(asked, margin_mm=SCENE.margin_mm + 5.0), 5.0) is None
    assert len(known) == 2


def test_a_known_path_is_offered_backwards_and_to_the_arm_with_or_without_its_box() -> None:
    """A job's return runs its transfer's way back, without the box it carried there: the
    transfer's path, reversed, is the nearest known path of the return (its tube is checked
    as any other, so the carried box's path stands for the empty arm's and back)."""
    known = KnownPaths()
    loaded = replace(SCENE.robot, payload=Payload((300.0, 300.0, 200.0), 0.0))
    there = np.array([[0.0, 90.0, 200.0], [5.0, 91.0, 200.0], [10.0, 92.0, 200.0]])
    known.add(replace(SCENE, robot=loaded), there)
    back = replace(SCENE, start_deg=(10.0, 92.0, 200.0), goal_deg=(0.5, 90.0, 200.0))
    near = known.nearest(back, 1.0)
    assert near is not None and np.array_equal(near.path_deg, there[::-1])
    forth = replace(SCENE, start_deg=(0.0, 90.0, 200.0), goal_deg=(11.0, 92.0, 200.0))
    near = known.nearest(forth, 1.0)
    assert near is not None and np.array_equal(near.path_deg, there)
    assert known.nearest(replace(back, goal_deg=(3.0, 90.0, 200.0)), 1.0) is None


def _goal_moved(deg: tuple[float, float, float]) -> tuple[float, float, float]:
    return tuple(float(g + d) for g, d in zip(SCENE.goal_deg, deg, strict=True))  # type: ignore[return-value]


def test_a_problem_next_to_a_solved_one_starts_from_its_path_and_finds_the_optimum_or_near() -> (
    None
):
    scene = GrowingScene()
    first = plan(SCENE, "hmdp", scene=scene)
    assert first.feasible and "warm_start" not in first.stats and len(scene.paths) == 1
    nearby = replace(SCENE, goal_deg=_goal_moved((-6.0, 4.0, -4.0)))
    warm = plan(nearby, "hmdp", scene=scene)
    assert warm.feasible and warm.stats["warm_start"] == 1.0
    assert warm.states < first.states  # one tube at level 0, no descent
    optimum = plan(nearby, "astar")
    assert warm.path_cost_mm <= 1.05 * optimum.path_cost_mm
    np.testing.assert_allclose(warm.path_deg[[0, -1]], [nearby.start_deg, nearby.goal_deg])


def test_a_known_path_blocked_by_a_new_obstacle_gives_way_to_the_hierarchy() -> None:
    scene = GrowingScene()
    first = plan(SCENE, "hmdp", scene=scene)
    middle = first.path_deg[len(first.path_deg) // 2]
    centre = SCENE.robot.forward_deg(middle)
    grown = replace(
        SCENE,
        obstacles=(*SCENE.obstacles, Sphere("new_box", tuple(centre), 150.0)),
        goal_deg=_goal_moved((-2.0, 2.0, 0.0)),
    )
    found = plan(grown, "hmdp", scene=scene)
    exact = plan(grown, "astar")
    assert found.stats["warm_start"] == 0.0  # tried: the tube around the known path closed
    assert found.feasible == exact.feasible
    if found.feasible:
        assert found.path_cost_mm <= 1.05 * exact.path_cost_mm
        assert found.stats["descents"] >= 1  # the hierarchy found it
