"""The joint grid and the action sets."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.grid import (
    JointGrid,
    action_moves,
    index_box,
    path_cost_mm,
    unique_keys,
    walls_between,
)
from planner.kinematics import Palletizer

ROBOT = Palletizer()


def test_paper_grid_has_121_cubed_states_with_limits_on_nodes() -> None:
    grid = JointGrid.for_robot(ROBOT, 1.0)
    assert grid.shape == (121, 121, 121)
    assert grid.size == 1_771_561
    assert grid.is_node((0, 150, 210)) and grid.is_node((120, 30, 330))
    assert np.allclose(grid.axis_deg(1)[[0, -1]], (30.0, 150.0))


@given(st.floats(0.5, 40.0))
def test_any_resolution_keeps_both_limits_and_never_exceeds_the_step(res: float) -> None:
    grid = JointGrid.for_robot(ROBOT, res)
    for j in range(3):
        axis = grid.axis_deg(j)
        assert np.isclose(axis[0], ROBOT.lower_deg[j]) and np.isclose(axis[-1], ROBOT.upper_deg[j])
        assert np.all(np.diff(axis) <= res + 1e-9)


@settings(max_examples=50)
@given(st.tuples(st.integers(0, 120), st.integers(0, 120), st.integers(0, 120)))
def test_index_round_trips(idx: tuple[int, int, int]) -> None:
    grid = JointGrid.for_robot(ROBOT, 1.0)
    assert tuple(grid.unravel(grid.ravel(np.array(idx)))) == idx
    assert tuple(grid.nearest(grid.to_deg(np.array(idx)))) == idx


def test_combined_moves_are_the_26_non_null_steps() -> None:
    moves = action_moves("combined26")
    assert len(moves) == 26 == len({tuple(m) for m in moves})
    assert not np.any(np.all(moves == 0, axis=1))
    assert np.all(np.abs(moves) <= 1)


def test_table2_mirrored_makes_move_1_the_diagonal_and_the_target_reachable() -> None:
    mirrored = action_moves("table2", "mirrored")
    assert tuple(mirrored[0]) == (1, -1, 1)
    direct = action_moves("table2", "direct")
    # the target needs Δ = (+, −, +): with "direct" no move lowers θ2 while raising θ3
    assert not np.any((direct[:, 1] < 0) & (direct[:, 2] > 0))
    assert np.all(mirrored[:, 0] == 1) and np.all(direct[:, 0] == 1)


def test_path_cost_is_the_sum_of_end_effector_chords() -> None:
    diagonal = np.array([(0, 150, 210)]) + np.arange(121)[:, None] * np.array([1, -1, 1])
    ee = ROBOT.forward_deg(diagonal)
    assert np.isclose(
        path_cost_mm(ROBOT, diagonal), np.sum(np.linalg.norm(np.diff(ee, axis=0), axis=1))
    )
    # the joint-space diagonal start -> target moves A about 6,004 mm (shared notes)
    assert abs(path_cost_mm(ROBOT, diagonal) - 6004) < 5


def test_walls_between_are_the_empty_slabs_strictly_between_start_and_goal() -> None:
    free = np.ones((6, 5, 4), dtype=bool)
    free[3] = False  # joint 1 at index 3: nothing free
    free[:, 0] = False  # joint 2 at index 0: outside the span start → goal
    free[:, :, 2] = False  # joint 3 at index 2: between
    assert walls_between(free, np.array([1, 1, 0]), np.array([5, 3, 3])) == [(0, 3), (2, 2)]
    assert walls_between(free, np.array([3, 1, 0]), np.array([5, 3, 1])) == []  # 3 is the start


def test_index_box_lists_every_index_once_in_row_major_order() -> None:
    box = index_box(np.array([2, 3, 4]))
    assert box.shape == (24, 3) and np.array_equal(box[0], [0, 0, 0])
    assert np.array_equal(box[-1], [1, 2, 3]) and len({tuple(b) for b in box}) == 24
    assert np.array_equal(box[1], [0, 0, 1])


@given(st.lists(st.integers(-(2**62), 2**62), max_size=300), st.integers(1, 3))
def test_unique_keys_are_numpys_unique_keys(keys: list[int], columns: int) -> None:
    """Sorted, distinct, flat and int64 as np.unique's, for any shape (a 2-D array of keys per
    block and neighbour, an empty one)."""
    rows = np.array(keys[: len(keys) // columns * columns], dtype=np.int64).reshape(-1, columns)
    got, want = unique_keys(rows), np.unique(rows)
    assert got.dtype == want.dtype and np.array_equal(got, want)
