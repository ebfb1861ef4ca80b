"""Closed pockets of free states (planner.pocket), the lazy map's free states in a box, and the
HMDP's "no path" answered from a pocket."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from planner import plan
from planner.cmap import collision_map
from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.hmdp import Hierarchy
from planner.kinematics import Palletizer
from planner.pocket import closed_pocket
from planner.scenes import random_cell, wall_scene

ROBOT = Palletizer()
CUBE = np.ones((3, 3, 3))


def _box_reader(free: np.ndarray):
    """free_in(lo, hi) over a hand-made free-state grid, counting the states it was asked."""
    asked = [0]

    def free_in(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        asked[0] += int(np.prod(hi - lo))
        return free[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].copy()

    return free_in, asked


def test_a_slab_pocket_at_the_grid_corner_is_found_exactly_and_an_open_goal_is_not() -> None:
    """A 6 × 6 × 60 slab at the goal's corner, walled off one state thick: the flood returns
    exactly its states and its wall, asking far fewer states than the grid holds; with a door
    in the wall the goal's component is the whole grid and nothing is claimed."""
    free = np.ones((60, 60, 60), dtype=bool)
    free[53, 53:, :] = False
    free[53:, 53, :] = False
    start, goal = np.array([0, 0, 0]), np.array([59, 59, 59])
    free_in, asked = _box_reader(free)
    pocket = closed_pocket(free_in, free.shape, start, goal, 20_000)
    assert pocket is not None and pocket.end == "goal"
    assert {tuple(s) for s in pocket.states} == {
        tuple(s) for s in np.argwhere(free[54:, 54:]) + np.array([54, 54, 0])
    }
    assert len(pocket.states) == 6 * 6 * 60 and not free[tuple(pocket.border.T)].any()
    assert asked[0] < free.size / 4
    free[53, 57, 30] = True  # a door
    assert closed_pocket(_box_reader(free)[0], free.shape, start, goal, 20_000) is None


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.2, 0.6), st.integers(200, 8000))
def test_a_pocket_is_always_the_true_component_of_its_end_and_never_holds_the_other(
    seed, density, budget
) -> None:
    """On random grids of obstacle blocks, whatever the budget: a pocket returned is exactly
    the 26-connected free component of its end (ndimage.label over the whole grid), and that
    component does not hold the other end; a small closed component around an end inside the
    first box is always found."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((8, 8, 8)) < density
    free = ~coarse.repeat(4, 0).repeat(4, 1).repeat(4, 2)[:30, :30, :30]
    start, goal = np.array([1, 1, 1]), np.array([28, 28, 28])
    free[tuple(start)] = free[tuple(goal)] = True
    labels = ndimage.label(free, structure=CUBE)[0]
    pocket = closed_pocket(_box_reader(free)[0], free.shape, start, goal, budget)
    ends = {"start": (start, goal), "goal": (goal, start)}
    if pocket is not None:
        mine, other = ends[pocket.end]
        truth = np.argwhere(labels == labels[tuple(mine)])
        assert {tuple(s) for s in pocket.states} == {tuple(s) for s in truth}
        assert labels[tuple(other)] != labels[tuple(mine)]
    for end, (mine, other) in ends.items():
        component = np.argwhere(labels == labels[tuple(mine)])
        small = np.all(component.max(axis=0) - component.min(axis=0) < 6) and np.all(
            np.abs(component - mine).max(axis=0) < 6
        )
        if small and labels[tuple(other)] != labels[tuple(mine)]:
            assert pocket is not None, end


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 40), st.integers(0, 2**16))
def test_the_lazy_maps_free_states_in_a_box_are_the_states_maps(make, seed, corner) -> None:
    """The lazy map's free states of any box, decided top down from level-3 blocks, are the
    full states map's (3° grid)."""
    pb = make(seed).problem(3.0)
    grid = JointGrid.for_robot(ROBOT, 3.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    h = Hierarchy(pb, grid, checker)
    shape = np.array(grid.shape)
    rng = np.random.default_rng(corner)
    lo = rng.integers(0, shape // 2)
    hi = rng.integers(lo + shape // 4, shape + 1)
    truth = collision_map(pb, checker, kind="states").free
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
    assert np.array_equal(h.lazy.free_states(lo, hi, 3), truth[box])


def test_the_hmdp_answers_a_closed_goal_pocket_without_the_exact_search() -> None:
    """random-26 on the 1° grid: the goal lies in a closed pocket of 4,089 free states at the
    grid's corner. The HMDP proves "no path" from the pocket, before any reroute, with the
    exact search's verdict (which labels the whole grid's states map to say so)."""
    pb = random_cell(26).problem()
    hier = plan(pb, "hmdp")
    assert not hier.feasible and hier.proven
    assert hier.stats["pocket_states"] == 4089 and "fallback" not in hier.stats
    assert "reroute_rounds" not in hier.stats and "closed pocket of 4089 free states" in hier.reason
    exact = plan(pb, "astar")
    assert not exact.feasible and exact.proven
