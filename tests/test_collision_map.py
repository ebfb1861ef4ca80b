"""The collision model: hand-computed clearances, conservative segment distances, move checks."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import cmap_store
from planner.cmap import add_obstacle, cache_key, clear_cache, collision_map
from planner.collision import (
    CYLINDER_TOL_MM,
    CollisionChecker,
    CylinderRows,
    edge_ok,
    point_signed_distance,
    segment_box_distance,
    segment_cylinder_distance,
    segment_signed_distance,
)
from planner.grid import action_moves
from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Sphere
from planner.problem import PlanningProblem
from planner.scenes import wall_scene

ROBOT = Palletizer()
PAPER_SPHERE = Sphere("sphere", (0.0, 320.0, 1300.0), 400.0)
CLUTTER = (
    Sphere("s", (901.0, 631.0, 750.0), 200.0),
    Box("b", (500.0, 2000.0, 0.0), (400.0, 400.0, 800.0)),
    Cylinder("c", (-1000.0, 2500.0, 500.0), 300.0, 1000.0),
)


def test_upper_arm_on_the_z_axis_is_320_mm_from_the_paper_sphere() -> None:
    checker = CollisionChecker(ROBOT, (PAPER_SPHERE,), 50.0, "body")
    pairs = dict(
        zip(checker.pairs, checker.pair_clearances(np.array([0.0, 90.0, 270.0])), strict=True)
    )
    # upper arm: segment (0,0,0)-(0,0,1501); distance 320, minus 400 + 50 margin + 100 radius
    assert np.isclose(pairs[("upper_arm", "sphere")], 320 - 400 - 50 - 100)
    assert checker.clearance(np.array([0.0, 90.0, 270.0])) < 0


def test_end_effector_model_checks_point_a_only() -> None:
    q = np.array([0.0, 150.0, 210.0])
    a = ROBOT.forward_deg(q)
    sphere = Sphere("s", (a[0], a[1] + 300.0, a[2]), 200.0)
    ee = CollisionChecker(ROBOT, (sphere,), 50.0, "ee")
    body = CollisionChecker(ROBOT, (sphere,), 50.0, "body")
    assert np.isclose(ee.clearance(q), 300 - 200 - 50)
    assert ee.pairs == [("end_effector", "s")]
    assert np.isclose(body.pair_clearances(q)[2], 300 - 200 - 50 - ROBOT.end_effector_radius_mm)


def test_box_and_cylinder_distances_by_hand() -> None:
    box = Box("b", (0.0, 0.0, 0.0), (200.0, 400.0, 600.0))
    assert np.isclose(point_signed_distance(box, np.array([300.0, 0.0, 0.0])), 200.0)
    assert np.isclose(point_signed_distance(box, np.array([103.0, 203.0, 0.0])), np.hypot(3, 3))
    assert np.isclose(point_signed_distance(box, np.array([0.0, 0.0, 250.0])), -50.0)
    # a segment parallel to the box's x face, 500 mm out, spanning past the box
    seg = segment_signed_distance(
        box, np.array([600.0, -900.0, 0.0]), np.array([600.0, 900.0, 0.0])
    )
    assert 500.0 - 1e-9 <= seg <= 500.0 + 1e-9
    cyl = Cylinder("c", (1000.0, 0.0, 0.0), 100.0, 400.0)
    assert np.isclose(point_signed_distance(cyl, np.array([1400.0, 0.0, 0.0])), 300.0)
    assert np.isclose(
        point_signed_distance(cyl, np.array([1000.0, 400.0, 500.0])), np.hypot(300, 300)
    )
    assert np.isclose(point_signed_distance(cyl, np.array([1000.0, 0.0, 150.0])), -50.0)


obstacle_strategy = st.one_of(
    st.builds(
        lambda c, r: Sphere("s", c, r), st.tuples(*[st.floats(-2000, 2000)] * 3), st.floats(50, 800)
    ),
    st.builds(
        lambda c, s: Box("b", c, s),
        st.tuples(*[st.floats(-2000, 2000)] * 3),
        st.tuples(*[st.floats(50, 1500)] * 3),
    ),
    st.builds(
        lambda c, r, h: Cylinder("c", c, r, h),
        st.tuples(*[st.floats(-2000, 2000)] * 3),
        st.floats(50, 600),
        st.floats(50, 2000),
    ),
)


@settings(max_examples=60, deadline=None)
@given(obstacle_strategy, st.tuples(*[st.floats(-2500, 2500)] * 6))
def test_segment_distance_is_conservative_and_tight(obstacle, ends) -> None:
    p0, p1 = np.array(ends[:3]), np.array(ends[3:])
    got = float(segment_signed_distance(obstacle, p0, p1))
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    sampled = point_signed_distance(obstacle, p0 + t * (p1 - p0)).min()
    slack = np.linalg.norm(p1 - p0) / 4000  # sampling can miss the minimum by this much
    assert got <= sampled + 1e-6
    if sampled < 600:  # below the refinement threshold the value is (nearly) exact
        assert got >= sampled - slack - 0.05


def dense_segment_distance(obstacle, p0, p1, samples=20_001) -> np.ndarray:
    """Reference: the least point distance over densely sampled points of each segment, and
    how far below it the true minimum can lie (1-Lipschitz: half the sample spacing)."""
    t = np.linspace(0.0, 1.0, samples)[:, None, None]
    sampled = point_signed_distance(obstacle, p0 + t * (p1 - p0)).min(axis=0)
    return sampled, np.linalg.norm(p1 - p0, axis=-1) / (2 * (samples - 1))


coordinate = st.floats(-2500, 2500)
# Segments with some coordinates shared by both ends (parallel to a face or an axis: the
# closed form's divisions by zero) as often as general ones.
segment_ends = st.tuples(*[coordinate] * 3).flatmap(
    lambda p0: st.tuples(st.just(p0), st.tuples(*[st.one_of(st.just(v), coordinate) for v in p0]))
)


@settings(max_examples=150, deadline=None)
@given(
    st.tuples(*[st.floats(-2000, 2000)] * 3),
    st.tuples(*[st.floats(1, 1500)] * 3),
    st.lists(segment_ends, min_size=1, max_size=8),
)
def test_closed_form_box_distance_matches_a_dense_reference(centre, size, ends) -> None:
    box = Box("b", centre, size)
    p0 = np.array([e[0] for e in ends], dtype=float)
    p1 = np.array([e[1] for e in ends], dtype=float)
    got = segment_box_distance(p0 - np.array(centre), p1 - p0, np.array(size) / 2.0)
    sampled, spacing = dense_segment_distance(box, p0, p1)
    assert np.all(got <= sampled + 1e-6)  # attained: never above any point of the segment
    assert np.all(got >= sampled - spacing - 1e-6)  # and nothing lower lies between samples
    # one box per segment, (N, 3) half extents, gives the same values
    halves = np.broadcast_to(np.array(size) / 2.0, p0.shape)
    assert np.allclose(segment_box_distance(p0 - np.array(centre), p1 - p0, halves), got)


# a cylinder (centre, radius, height, mm) and segments (their ends) to measure against it
CYLINDER_CASE = (
    st.tuples(*[st.floats(-2000, 2000)] * 3),
    st.floats(1, 800),
    st.floats(1, 2000),
    st.lists(segment_ends, min_size=1, max_size=8),
)


@settings(max_examples=150, deadline=None)
@given(*CYLINDER_CASE)
def test_cylinder_distance_matches_a_dense_reference(centre, radius, height, ends) -> None:
    cylinder = Cylinder("c", centre, radius, height)
    p0 = np.array([e[0] for e in ends], dtype=float)
    p1 = np.array([e[1] for e in ends], dtype=float)
    got = segment_cylinder_distance(cylinder, p0, p1 - p0)
    sampled, spacing = dense_segment_distance(cylinder, p0, p1)
    assert np.all(got <= sampled + 1e-9)  # a lower bound: never above any point of the segment
    assert np.all(got >= sampled - spacing - CYLINDER_TOL_MM - 1e-9)  # and within tolerance


@settings(max_examples=100, deadline=None)
@given(*CYLINDER_CASE, st.lists(st.floats(-500, 1500), min_size=1, max_size=4))
def test_a_cylinder_search_stopped_at_its_decisions_decides_them_as_the_exact_one(
    centre, radius, height, ends, thresholds
) -> None:
    """Several cylinders at once (one per row) and thresholds per row: the search may stop
    early, but its lower bound is on the same side of every threshold as the exact search's
    value (up to that one's tolerance), and never above it."""
    p0 = np.array([e[0] for e in ends], dtype=float)
    p1 = np.array([e[1] for e in ends], dtype=float)
    n = len(p0)
    radii = radius * np.linspace(0.5, 1.5, n)
    cylinders = CylinderRows(np.tile(np.array(centre), (n, 1)), radii, np.full(n, height / 2.0))
    at = np.tile(np.array(thresholds), (n, 1))
    fast = segment_cylinder_distance(cylinders, p0, p1 - p0, decisions_mm=at)
    exact = np.array(
        [
            segment_cylinder_distance(Cylinder("c", centre, r, height), a[None], (b - a)[None])[0]
            for r, a, b in zip(radii, p0, p1, strict=True)
        ]
    )
    assert np.all(fast <= exact + CYLINDER_TOL_MM + 1e-9)
    settled = np.abs(exact[:, None] - at) > CYLINDER_TOL_MM + 1e-9  # not within the tolerance
    assert np.array_equal((fast[:, None] >= at)[settled], (exact[:, None] >= at)[settled])


def test_cylinder_distance_by_hand_through_along_the_axis_and_past_the_rim() -> None:
    cyl = Cylinder("c", (0.0, 0.0, 0.0), 100.0, 400.0)
    cases = {  # segment ends: true signed distance
        ((300.0, -500.0, 0.0), (300.0, 500.0, 0.0)): 200.0,  # parallel to the side, beside it
        ((-500.0, 0.0, 0.0), (500.0, 0.0, 0.0)): -100.0,  # through the axis, mid-height
        ((0.0, 0.0, -900.0), (0.0, 0.0, 900.0)): -100.0,  # along the axis
        ((0.0, 0.0, 500.0), (0.0, 0.0, 900.0)): 300.0,  # above the top, on the axis
        ((400.0, 0.0, 600.0), (400.0, 0.0, 900.0)): float(np.hypot(300.0, 400.0)),  # past the rim
    }
    for (a, b), want in cases.items():
        got = float(segment_cylinder_distance(cyl, np.array([a]), np.array([b]) - np.array([a]))[0])
        assert want - CYLINDER_TOL_MM - 1e-9 <= got <= want + 1e-9, (a, b, got)


def test_box_distance_by_hand_inside_parallel_and_through() -> None:
    half = np.array([100.0, 200.0, 300.0])
    a = np.array([[0.0, 0.0, 0.0], [150.0, -900.0, 0.0], [-500.0, 0.0, 0.0], [0.0, 0.0, 400.0]])
    b = np.array([[10.0, 0.0, 0.0], [0.0, 1800.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    got = segment_box_distance(a, b, half)
    # inside from the centre: deepest at t = 0, 100 mm from the x faces; parallel 50 mm out;
    # through the centre: −100 (the x faces); a point 100 mm above the top face
    assert np.allclose(got, [-100.0, 50.0, -100.0, 100.0])


@settings(max_examples=40, deadline=None)
@given(
    st.tuples(st.floats(0, 120), st.floats(30, 150), st.floats(210, 330)),
    st.tuples(*[st.floats(-2, 2)] * 3),
)
def test_displacement_bound_covers_every_arm_point(q, dq) -> None:
    checker = CollisionChecker(ROBOT, (), 0.0)
    qa, qb = np.array(q), np.array(q) + np.array(dq)
    bound = checker.displacement_bound_mm(qb - qa)
    t = np.linspace(0, 1, 21)[:, None]
    pts = ROBOT.link_points(np.radians(qa + t * (qb - qa)))  # (21, 3, 3): shoulder, elbow, A
    for s in np.linspace(0, 1, 5):  # points along both links
        upper = s * pts[:, 1]
        fore = pts[:, 1] + s * (pts[:, 2] - pts[:, 1])
        for track in (upper, fore):
            assert np.max(np.linalg.norm(track - track[0], axis=1)) <= bound + 1e-9


def test_move_check_rejects_a_move_through_an_obstacle_between_clear_ends() -> None:
    qa, qb = np.array([0.0, 150.0, 210.0]), np.array([0.0, 150.0, 250.0])
    mid = ROBOT.forward_deg((qa + qb) / 2)
    thin = Sphere("thin", tuple(mid), 10.0)
    checker = CollisionChecker(ROBOT, (thin,), 0.0, "ee")
    assert checker.clearance(qa) > 0 and checker.clearance(qb) > 0
    assert not checker.move_is_clear(qa[None], qb[None])[0]
    far = CollisionChecker(ROBOT, (Sphere("far", (0.0, 0.0, -5000.0), 10.0),), 0.0, "ee")
    assert far.move_is_clear(qa[None], qb[None])[0]


def test_edge_certificate() -> None:
    assert edge_ok(np.array(60.0), np.array(50.0), 100.0)
    assert not edge_ok(np.array(40.0), np.array(50.0), 100.0)
    assert not edge_ok(np.array(-1.0), np.array(500.0), 100.0)


def test_blocker_names_the_link_nearest_the_base_when_links_tie() -> None:
    checker = CollisionChecker(ROBOT, (PAPER_SPHERE,), 50.0, "body")
    wall = np.array([[t1, 90.0, t3] for t1 in range(0, 121, 10) for t3 in range(210, 331, 10)])
    assert checker.blocker(wall) == ("upper_arm", "sphere")


def small_problem(obstacles, res: float = 6.0) -> PlanningProblem:
    return PlanningProblem(
        ROBOT, obstacles, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=res
    )


def decisions(cmap) -> list[np.ndarray]:
    """Every state's and every move's verdict under a map."""
    grid, out = cmap.grid, [cmap.free]
    for off in action_moves():
        src = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, grid.shape, strict=True))
        dst = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, grid.shape, strict=True))
        bound = cmap.checker.displacement_bound_mm(off * grid.step_deg)
        out.append(edge_ok(cmap.v[src], cmap.v[dst], bound))
    return out


@pytest.mark.parametrize("kind", ["moves", "states"])
def test_adding_one_obstacle_decides_as_a_full_build(kind) -> None:
    *walls, placed = wall_scene(1).obstacles  # a box placed beside a cylinder and a wall
    before = (*walls, Cylinder("c", (900.0, 600.0, 700.0), 250.0, 900.0))
    clear_cache()
    grown = add_obstacle(small_problem(tuple(before), 3.0), placed, kind)
    assert grown.source == "added" and grown.checker.obstacles[-1] == placed
    assert collision_map(small_problem((*before, placed), 3.0), kind=kind) is grown
    clear_cache()
    full = collision_map(small_problem((*before, placed), 3.0), kind=kind)
    assert full.source == "built"
    assert grown.pair_evaluations < full.pair_evaluations
    if kind == "states":
        assert np.array_equal(grown.free, full.free)
    else:
        for mine, theirs in zip(decisions(grown), decisions(full), strict=True):
            assert np.array_equal(mine, theirs)


def test_disk_cache_serves_the_same_map_and_ignores_corrupt_or_foreign_files(
    tmp_path, monkeypatch
) -> None:
    monkeypatch.setenv(cmap_store.ENV, str(tmp_path))
    pb = small_problem(CLUTTER)
    clear_cache()
    built = collision_map(pb)
    [stored] = tmp_path.glob("*.npz")
    clear_cache()
    loaded = collision_map(pb)
    assert built.source == "built" and loaded.source == "disk"
    assert np.array_equal(loaded.v, built.v) and loaded.exact_states == built.exact_states
    stored.write_bytes(stored.read_bytes()[:1000])  # truncated by a crash
    clear_cache()
    assert collision_map(pb).source == "built" and np.array_equal(collision_map(pb).v, built.v)
    other = small_problem(CLUTTER[:1])
    clear_cache()
    collision_map(other)
    [foreign] = set(tmp_path.glob("*.npz")) - {stored}
    foreign.replace(stored)  # a file under the wrong name (say, a hash collision)
    clear_cache()
    assert collision_map(pb).source == "built"
    assert not list(tmp_path.glob("*.tmp"))


def test_concurrent_writers_of_one_map_leave_a_readable_file(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv(cmap_store.ENV, str(tmp_path))
    pb = small_problem(CLUTTER)
    clear_cache()
    cmap = collision_map(pb)
    key = cache_key(pb, "moves")
    figures = {"build_s": 0.0, "exact_states": 1, "pair_evaluations": 2}
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(lambda _: cmap_store.save(key, cmap.v, figures), range(16)))
    v, stored = cmap_store.load(key, cmap.grid.shape)
    assert np.array_equal(v, cmap.v) and stored == figures
    assert len(list(tmp_path.glob("*.npz"))) == 1 and not list(tmp_path.glob("*.tmp"))


def test_disk_cache_is_off_unless_enabled(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(cmap_store.ENV, raising=False)
    assert cmap_store.cache_dir() is None
    monkeypatch.setenv(cmap_store.ENV, "on")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cmap_store.cache_dir() == tmp_path / "palletizer-twin" / "cmap"
