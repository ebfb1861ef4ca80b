"""Segment shortcutting: the grid path merged into the quickest chain of certified straight
segments, against the planner's real collision checker and the twin's PyBullet model."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.collision import CollisionChecker
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.segments import fewest_stops
from planner.trajectory import build, corners, segment_samples, stop_segment_duration_s
from twin.execution.safety import ClearanceCheck
from twin.execution.segment_mode import SegmentChecks, segment_trajectory
from twin.model.world import World
from twin.pipeline import ee_path_length

V_MAX = np.radians([60.0, 60.0, 60.0])
A_MAX = np.radians([120.0, 120.0, 120.0])
ROBOT = Palletizer()
# a sphere across the straight joint line from START to GOAL: the direct move is not clear
START_DEG = np.array([0.0, 150.0, 210.0])
GOAL_DEG = np.array([120.0, 30.0, 330.0])


def chain_time_s(waypoints_deg: np.ndarray, dwell_s: float) -> float:
    moves = [
        stop_segment_duration_s(np.radians(b - a), V_MAX, A_MAX) + dwell_s
        for a, b in itertools.pairwise(waypoints_deg)
    ]
    return float(np.sum(moves))


def grid_walk(points_deg: np.ndarray) -> np.ndarray:
    """A staircase through the points, one joint at a time (a grid path with many corners)."""
    path = [points_deg[0]]
    for b in points_deg[1:]:
        for j in range(3):
            step = path[-1].copy()
            step[j] = b[j]
            if not np.allclose(step, path[-1]):
                path.append(step)
    return np.asarray(path)


def blocking_sphere() -> Sphere:
    middle = ROBOT.forward_deg(0.5 * (START_DEG + GOAL_DEG))
    return Sphere("sphere", tuple(float(v) for v in middle), 150.0)


def test_a_free_space_staircase_becomes_one_straight_move() -> None:
    path = grid_walk(np.array([START_DEG, [60.0, 100.0, 250.0], GOAL_DEG]))
    checker = CollisionChecker(ROBOT, (), 0.0)
    way = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear)
    assert np.allclose(way, [START_DEG, GOAL_DEG])
    assert chain_time_s(way, 0.1) < chain_time_s(corners(path), 0.1)


def test_an_obstacle_on_the_line_keeps_a_corner_and_every_merge_is_certified() -> None:
    sphere = blocking_sphere()
    checker = CollisionChecker(ROBOT, (sphere,), 20.0)
    assert not checker.move_is_clear(START_DEG, GOAL_DEG)[0]
    # around the sphere: through a pose the checker clears, as a staircase
    via = next(
        np.array(v)
        for v in ([0.0, 60.0, 300.0], [120.0, 150.0, 210.0], [0.0, 30.0, 330.0])
        if checker.move_is_clear(START_DEG, v)[0] and checker.move_is_clear(v, GOAL_DEG)[0]
    )
    path = grid_walk(np.array([START_DEG, via, GOAL_DEG]))
    way = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear)
    assert 3 <= len(way) < len(corners(path))
    assert np.allclose(way[0], START_DEG) and np.allclose(way[-1], GOAL_DEG)
    assert np.all(checker.move_is_clear(way[:-1], way[1:]))


def test_a_merge_the_confirmation_refuses_is_not_used() -> None:
    path = grid_walk(np.array([START_DEG, [60.0, 100.0, 250.0], GOAL_DEG]))
    checker = CollisionChecker(ROBOT, (), 0.0)
    refused: list[tuple[float, ...]] = []

    def confirm(a: np.ndarray, b: np.ndarray) -> bool:
        ok = not (np.allclose(a, START_DEG) and np.allclose(b, GOAL_DEG))
        if not ok:
            refused.append(tuple(a))
        return ok

    way = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear, confirm)
    assert refused and len(way) >= 3
    assert not (np.allclose(way[0], START_DEG) and np.allclose(way[1], GOAL_DEG))


@settings(max_examples=25, deadline=None)
@given(
    vias=st.lists(
        st.tuples(st.floats(0.0, 120.0), st.floats(40.0, 150.0), st.floats(210.0, 320.0)),
        min_size=1,
        max_size=3,
    ),
    dwell_s=st.floats(0.0, 0.2),
)
def test_the_chain_is_certified_and_never_slower_than_the_corners(
    vias: list[tuple[float, float, float]], dwell_s: float
) -> None:
    checker = CollisionChecker(ROBOT, (blocking_sphere(),), 20.0)
    path = grid_walk(np.vstack((START_DEG, np.round(vias), GOAL_DEG)))
    way = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear, dwell_s=dwell_s)
    points = corners(path)
    assert np.allclose(way[0], points[0]) and np.allclose(way[-1], points[-1])
    # each waypoint is one of the path's corners, in order; each merged move is certified
    index = [int(np.argmin(np.linalg.norm(points - w, axis=1))) for w in way]
    assert index == sorted(index) and np.allclose(points[index], way)
    for (a, b), (i, j) in zip(itertools.pairwise(way), itertools.pairwise(index), strict=True):
        assert j == i + 1 or checker.move_is_clear(a, b)[0]
    assert chain_time_s(way, dwell_s) <= chain_time_s(points, dwell_s) + 1e-9


def test_segment_trajectory_with_the_checks_stays_clear_in_the_twin() -> None:
    sphere = blocking_sphere()
    path = grid_walk(np.array([START_DEG, [0.0, 60.0, 300.0], GOAL_DEG]))
    staircase = build(np.radians(corners(path)), np.ones(len(corners(path)), bool), V_MAX, A_MAX)
    with World(ROBOT, (sphere,), 20.0) as world:
        checks = SegmentChecks(
            CollisionChecker(ROBOT, (sphere,), 20.0),
            ClearanceCheck(world, "body", 10.0),
            ee_path_length(ROBOT),
            0.01,
        )
        traj = segment_trajectory(staircase, path, V_MAX, A_MAX, 0.05, checks)
        way = np.degrees(traj.waypoints_rad)
        assert len(way) < len(corners(path))
        assert traj.duration_s < staircase.duration_s
        for a, b in itertools.pairwise(way):
            assert checks.twin.segment_free(segment_samples(a, b, 0.25))
        samples = np.degrees(traj.sample(np.linspace(0.0, traj.duration_s, 400)))
        assert ClearanceCheck(world, "body").segment_free(samples)


def test_a_merge_is_at_most_one_percent_longer_at_the_end_effector_than_the_plan() -> None:
    """paper-free's planned path curves at the end effector; its straight joint move is
    certified clear but much longer there: capped, the chain keeps the plan's length."""
    import twin

    scenario = twin.load_scenario("paper-free")
    path = twin.plan(scenario).path_deg
    checker = CollisionChecker(ROBOT, (), 0.0)
    length = ee_path_length(ROBOT)

    def chain_length_mm(waypoints_deg: np.ndarray) -> float:
        return sum(
            length(segment_samples(a, b, 0.25)) for a, b in itertools.pairwise(waypoints_deg)
        )

    planned_mm = chain_length_mm(corners(path))
    free = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear)
    capped = fewest_stops(path, V_MAX, A_MAX, checker.move_is_clear, path_length=length)
    assert chain_length_mm(free) > 1.01 * planned_mm
    assert chain_length_mm(capped) <= 1.01 * planned_mm + 1e-6


def test_max_lengthening_chooses_between_the_plans_path_and_the_quickest_one() -> None:
    """The same run option rules both modes: by default the plan's path (its corners kept),
    with inf the quickest certified chain (paper-free: one straight joint move)."""
    import twin

    result = twin.plan("paper-free")
    runs = {
        (mode, ml): twin.run_plan(
            "paper-free", result, driver="mock", mode=mode, max_lengthening=ml
        )
        for mode in ("segment", "stream")
        for ml in (0.01, math.inf)
    }
    assert len(runs["segment", 0.01].waypoints_deg) == len(corners(result.path_deg))
    for mode in ("segment", "stream"):
        quick, planned = runs[mode, math.inf], runs[mode, 0.01]
        assert len(quick.waypoints_deg) == 2
        assert quick.trajectory_duration_s < planned.trajectory_duration_s
