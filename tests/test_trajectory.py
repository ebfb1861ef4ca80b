"""planner.trajectory: limits respected, ends exact, shortcuts checked by the collision model."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.kinematics import Palletizer
from planner.trajectory import LengthBudget, TrajectoryError, corners, retime, segment_samples

V_MAX = np.radians([60.0, 45.0, 30.0])
A_MAX = np.radians([120.0, 90.0, 200.0])
START_DEG = np.array([0.0, 150.0, 210.0])


def grid_walk(moves: list[tuple[int, int, int]]) -> np.ndarray:
    """A grid path of unit moves from the paper's start."""
    return START_DEG + np.vstack(([0, 0, 0], np.cumsum(np.asarray(moves, dtype=float), axis=0)))


moves_strategy = st.lists(
    st.tuples(*(st.integers(-1, 1) for _ in range(3))).filter(any), min_size=1, max_size=40
)


def dense_times(duration_s: float, n: int = 2001) -> np.ndarray:
    return np.linspace(0.0, duration_s, n)


@settings(max_examples=40, deadline=None)
@given(moves_strategy)
def test_limits_and_ends_hold_for_any_grid_path(moves: list[tuple[int, int, int]]) -> None:
    path = grid_walk(moves)
    traj = retime(path, V_MAX, A_MAX)
    np.testing.assert_allclose(np.degrees(traj.sample(0.0)), path[0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(traj.sample(traj.duration_s)), path[-1], atol=1e-9)
    np.testing.assert_allclose(traj.velocity(traj.duration_s), 0.0, atol=1e-12)
    t = dense_times(traj.duration_s)
    v = traj.velocity(t)
    assert np.all(np.abs(v) <= V_MAX * (1 + 1e-9))
    assert np.all(np.abs(traj.acceleration(t)) <= A_MAX * (1 + 1e-9))
    # positions are the integral of the velocity, and the velocity never jumps
    dt = t[1] - t[0]
    q = traj.sample(t)
    trapezoid = 0.5 * (v[1:] + v[:-1]) * dt
    np.testing.assert_allclose(np.diff(q, axis=0), trapezoid, atol=float(np.max(A_MAX)) * dt**2)
    assert np.all(np.abs(np.diff(v, axis=0)) <= A_MAX * dt * (1 + 1e-6) + 1e-12)


@settings(max_examples=40, deadline=None)
@given(moves_strategy, st.lists(st.floats(-1.0, 1.1), min_size=1, max_size=20))
def test_one_time_samples_as_a_batch_of_times_does(
    moves: list[tuple[int, int, int]], fractions: list[float]
) -> None:
    traj = retime(grid_walk(moves), V_MAX, A_MAX)
    times = [f * traj.duration_s for f in fractions] + [0.0, traj.duration_s, 0]  # an int too
    batch_q, batch_v = traj.sample(np.array(times)), traj.velocity(np.array(times))
    for k, t in enumerate(times):  # the loop's one-time path, bit for bit
        np.testing.assert_array_equal(traj.sample(t), batch_q[k])
        np.testing.assert_array_equal(traj.velocity(t), batch_v[k])
    for knot in traj.knots_s:
        np.testing.assert_array_equal(traj.sample(float(knot)), traj.sample(np.array([knot]))[0])
        np.testing.assert_array_equal(traj.velocity(float(knot)), traj.velocity(knot[None])[0])


@settings(max_examples=25, deadline=None)
@given(moves_strategy)
def test_without_a_check_the_path_geometry_is_kept(moves: list[tuple[int, int, int]]) -> None:
    path = grid_walk(moves)
    traj = retime(path, V_MAX, A_MAX)
    way = np.degrees(traj.waypoints_rad)
    # every waypoint is a point of the grid path, in the same order
    idx = [0]
    for w in way[1:]:
        later = np.flatnonzero(np.all(np.abs(path[idx[-1] + 1 :] - w) < 1e-9, axis=1))
        assert len(later), f"waypoint {w} is not a later point of the path"
        idx.append(idx[-1] + 1 + int(later[0]))
    # every grid point lies on the waypoint polyline
    fine = np.vstack([segment_samples(a, b, 0.05) for a, b in itertools.pairwise(way)])
    gaps = np.min(np.linalg.norm(path[:, None, :] - fine[None], axis=2), axis=1)
    assert np.all(gaps < 0.05)


@settings(max_examples=30, deadline=None)
@given(moves_strategy)
def test_blended_trajectories_keep_the_limits_and_do_not_stop_at_vias(
    moves: list[tuple[int, int, int]],
) -> None:
    path = grid_walk(moves)
    traj = retime(path, V_MAX, A_MAX, segment_free=lambda q: True, check_step_deg=1.0)
    np.testing.assert_allclose(np.degrees(traj.sample(0.0)), path[0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(traj.sample(traj.duration_s)), path[-1], atol=1e-7)
    t = dense_times(traj.duration_s)
    v = traj.velocity(t)
    assert np.all(np.abs(v) <= V_MAX * (1 + 1e-9))
    assert np.all(np.abs(traj.acceleration(t)) <= A_MAX * (1 + 1e-9))
    dt = t[1] - t[0]
    assert np.all(np.abs(np.diff(v, axis=0)) <= A_MAX * dt * (1 + 1e-6) + 1e-12)
    assert traj.stops[0] and traj.stops[-1] and not np.any(traj.stops[1:-1])


def corner_box(q_deg: np.ndarray) -> np.ndarray:
    """Forbidden: the inside of the corner (60°, 150°) of the L-path below."""
    q = np.atleast_2d(q_deg)
    return (q[:, 0] > 30) & (q[:, 0] < 59.9) & (q[:, 1] < 149.9)


def test_a_blend_that_cuts_into_an_obstacle_becomes_a_stop() -> None:
    path = grid_walk([(1, 0, 0)] * 60 + [(0, -1, 1)] * 60)
    traj = retime(path, V_MAX, A_MAX, segment_free=lambda q: not np.any(corner_box(q)))
    np.testing.assert_allclose(np.degrees(traj.waypoints_rad), path[[0, 60, 120]], atol=1e-9)
    assert traj.stops.tolist() == [True, True, True]
    q = np.degrees(traj.sample(dense_times(traj.duration_s, 20001)))
    assert not np.any(corner_box(q))
    # with every via a stop the timing is exactly the stop-and-go one
    assert traj.duration_s == pytest.approx(retime(path, V_MAX, A_MAX).duration_s, rel=1e-12)


def test_rest_points_are_kept_and_passed_at_rest() -> None:
    """An approach from the goal back to the start, then the path: nothing may skip the start."""
    path = grid_walk([(1, -1, 1)] * 30)
    approach = np.vstack((path[-1], path))
    skipped = retime(approach, V_MAX, A_MAX, segment_free=lambda q: True)
    assert skipped.duration_s == 0.0  # goal → goal is the shortest way, unless told otherwise
    traj = retime(approach, V_MAX, A_MAX, segment_free=lambda q: True, rest_at=(1,))
    np.testing.assert_allclose(np.degrees(traj.waypoints_rad), path[[-1, 0, -1]], atol=1e-9)
    assert traj.stops.tolist() == [True, True, True]
    t = dense_times(traj.duration_s, 4001)
    at_start = t[np.argmin(np.linalg.norm(np.degrees(traj.sample(t)) - path[0], axis=1))]
    np.testing.assert_allclose(traj.velocity(at_start), 0.0, atol=1e-2)
    with pytest.raises(TrajectoryError, match="rest_at"):
        retime(approach, V_MAX, A_MAX, rest_at=(99,))


def test_corners_merges_collinear_steps_only() -> None:
    path = grid_walk([(1, -1, 1)] * 5 + [(1, 0, 0)] * 3 + [(0, 0, 0)])
    np.testing.assert_allclose(corners(path), path[[0, 5, 8]])


def test_straight_move_takes_the_slowest_joints_time() -> None:
    path = np.array([[0.0, 150.0, 210.0], [120.0, 30.0, 330.0]])
    traj = retime(path, V_MAX, A_MAX)
    # joint 3 sets the cruise speed (30°/s), joint 2 the ramps (90°/s² for its 120°)
    s_speed, s_accel = 30.0 / 120.0, 90.0 / 120.0
    expected = 1.0 / s_speed + s_speed / s_accel
    assert traj.duration_s == pytest.approx(expected, rel=1e-9)
    peak = np.max(np.abs(traj.velocity(dense_times(traj.duration_s))), axis=0)
    assert peak[2] == pytest.approx(V_MAX[2], rel=1e-9)


def blocked_box(q_deg: np.ndarray) -> np.ndarray:
    """A forbidden region in joint space: θ1 ∈ (40, 80) while θ2 ∈ (70, 110)."""
    q = np.atleast_2d(q_deg)
    return (q[:, 0] > 40) & (q[:, 0] < 80) & (q[:, 1] > 70) & (q[:, 1] < 110)


def detour_path() -> np.ndarray:
    """Around the box: first down θ2 at θ1 = 0 … 30, across, then the rest (a valid grid path)."""
    return grid_walk([(1, 0, 0)] * 30 + [(0, -1, 1)] * 120 + [(1, 0, 0)] * 90)


def test_shortcut_is_shorter_and_every_segment_is_free() -> None:
    path = detour_path()
    assert not np.any(blocked_box(path))
    calls: list[int] = []

    def free(q_deg: np.ndarray) -> bool:
        calls.append(len(q_deg))
        return not np.any(blocked_box(q_deg))

    traj = retime(path, V_MAX, A_MAX, segment_free=free, check_step_deg=0.5)
    way = np.degrees(traj.waypoints_rad)
    assert len(way) < len(corners(path)) or len(way) == 2
    np.testing.assert_allclose(way[[0, -1]], path[[0, -1]])
    q = np.degrees(traj.sample(dense_times(traj.duration_s, 20001)))
    assert not np.any(blocked_box(q))
    assert calls, "the collision check was never consulted"
    length = np.sum(np.linalg.norm(np.diff(way, axis=0), axis=1))
    assert length < np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)) - 1.0


def test_a_straight_line_through_the_obstacle_is_not_taken() -> None:
    path = detour_path()
    traj = retime(path, V_MAX, A_MAX, segment_free=lambda q: not np.any(blocked_box(q)))
    assert len(traj.waypoints_rad) > 2  # start→goal directly would cross the box
    direct = retime(path, V_MAX, A_MAX, segment_free=lambda q: True)
    assert len(direct.waypoints_rad) == 2


def test_a_colliding_path_is_refused() -> None:
    with pytest.raises(TrajectoryError, match="collides"):
        retime(detour_path(), V_MAX, A_MAX, segment_free=lambda q: False)


def test_single_point_path_is_a_zero_length_hold() -> None:
    traj = retime(START_DEG[None], V_MAX, A_MAX)
    assert traj.duration_s == 0.0
    np.testing.assert_allclose(np.degrees(traj.sample(1.0)), START_DEG)
    np.testing.assert_allclose(traj.velocity(np.array([0.0, 1.0])), 0.0)


@pytest.mark.parametrize(
    ("path", "v", "a", "match"),
    [
        (np.array([[0.0, np.nan, 0.0]]), V_MAX, A_MAX, "finite"),
        (np.zeros((0, 3)), V_MAX, A_MAX, "non-empty"),
        (grid_walk([(1, 0, 0)]), np.array([1.0, 0.0, 1.0]), A_MAX, "velocity"),
        (grid_walk([(1, 0, 0)]), V_MAX, np.array([1.0, 1.0]), "acceleration"),
    ],
)
def test_bad_input_is_refused(path: np.ndarray, v: np.ndarray, a: np.ndarray, match: str) -> None:
    with pytest.raises(TrajectoryError, match=match):
        retime(path, v, a)


def ee_path_length_mm(q_deg: np.ndarray) -> float:
    points = Palletizer().forward_deg(q_deg)
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def test_shortcuts_that_lengthen_the_end_effector_path_are_refused() -> None:
    """Turn the base first with the arm folded, then extend (the paper's grid optimum's shape):
    the straight joint-space line is free but 10 % longer for the end effector."""
    path = grid_walk([(1, 0, 0)] * 120 + [(0, -1, 1)] * 120)
    free = retime(path, V_MAX, A_MAX, segment_free=lambda q: True)
    kept = retime(path, V_MAX, A_MAX, segment_free=lambda q: True, path_length=ee_path_length_mm)
    assert len(free.waypoints_rad) == 2
    np.testing.assert_allclose(np.degrees(kept.waypoints_rad), path[[0, 120, 240]], atol=1e-9)
    dense = np.linspace(0.0, kept.duration_s, 4001)
    # the blend at the corner only shortens the executed path
    assert ee_path_length_mm(np.degrees(kept.sample(dense))) <= ee_path_length_mm(path)
    assert ee_path_length_mm(np.degrees(free.sample(dense))) > 1.09 * ee_path_length_mm(path)


def test_length_budget_refuses_a_jump_longer_than_the_part_it_replaces() -> None:
    """A costly bump at (5, 0, 0) that the path goes round: the straight jump across it is
    over twice the detour's length, so only an unbounded budget (or one of 200 %) takes it;
    a jump that misses the bump is shorter than what it replaces and always allowed."""
    bump = np.array([5.0, 0.0, 0.0])

    def length(samples: np.ndarray) -> float:
        mid = (samples[1:] + samples[:-1]) / 2.0
        weight = 1.0 + 30.0 * np.exp(-np.sum((mid - bump) ** 2, axis=1))
        return float(np.sum(weight * np.linalg.norm(np.diff(samples, axis=0), axis=1)))

    path = np.array([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 0.0], [10.0, 0.0, 0.0]])
    tight = LengthBudget(path, length, 0.01, 0.05)
    assert not tight.allows(0, 3)
    assert tight.allows(0, 2) and tight.allows(1, 3) and tight.allows(2, 3)
    assert LengthBudget(path, length, 2.0, 0.05).allows(0, 3)
    assert LengthBudget(path, length, math.inf, 0.05).allows(0, 3)
