"""Generated scenes, and feasibility agreement between the HMDP, the exact search and a dense
reference check on them (5° grid, so the property test stays fast)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import plan
from planner.collision import CollisionChecker
from planner.obstacles import Box
from planner.scenes import GOAL_DEG, START_DEG, random_cell, wall_scene
from planner.verify import verify_path


@pytest.mark.parametrize("make", [random_cell, wall_scene])
def test_scenes_are_seeded_and_leave_start_and_goal_clear(make) -> None:
    a, b, other = make(3), make(3), make(4)
    assert a == b and a.obstacles != other.obstacles
    pb = a.problem(5.0)
    checker = CollisionChecker(pb.robot, pb.obstacles, pb.margin_mm)
    assert np.all(checker.clearance(np.array([START_DEG, GOAL_DEG])) >= 0)


def test_random_cells_hold_one_to_six_obstacles_and_walls_four_boxes_round_a_door() -> None:
    counts = {len(random_cell(k).obstacles) for k in range(30)}
    assert counts <= set(range(1, 7)) and len(counts) >= 4
    wall = wall_scene(0)
    assert all(isinstance(b, Box) for b in wall.obstacles) and len(wall.obstacles) == 4
    assert len({b.center_mm[0] for b in wall.obstacles}) == 1  # one plane x = x0


@pytest.mark.slow
@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 1000))
def test_hmdp_exact_and_dense_reference_agree_on_feasibility(make, seed) -> None:
    scene = make(seed)
    pb = scene.problem(5.0)
    exact, hier = plan(pb, "astar"), plan(pb, "hmdp")
    dense = plan(scene.problem(5.0, move_check="dense"), "astar")
    assert hier.feasible == exact.feasible and hier.proven == exact.proven, scene
    if exact.feasible:
        assert verify_path(pb, hier.path_deg).ok
        assert hier.path_cost_mm >= exact.path_cost_mm - 1e-6
        assert dense.feasible and dense.path_cost_mm <= exact.path_cost_mm + 1e-6
    elif exact.proven:
        assert not dense.feasible  # a proof under the conservative check holds for the dense one
    else:  # "not found": only the start's joining or the conservative check is in doubt
        assert "joined" in exact.reason or "conservative move check" in exact.reason
