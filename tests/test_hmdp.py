"""The HMDP against Dijkstra on coarse grids, the structure of its hierarchy, its on-demand
collision map and its rerouting on clusters refined along the route."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from planner import PlanningProblem, cells, hmdp, plan
from planner.cells import CellGraph
from planner.cmap import collision_map
from planner.collision import CollisionChecker, edge_ok
from planner.grid import JointGrid, action_moves, path_cost_mm
from planner.hmdp import (
    ROUTE_ENTRY_FACTOR,
    Hierarchy,
    HierarchyResult,
    _straighten,
    _tube,
    reroute,
    solve_hmdp,
)
from planner.kinematics import Palletizer
from planner.obstacles import Box, Sphere
from planner.scenes import random_cell, wall_scene
from planner.search import exact_search
from planner.verify import verify_path

ROBOT = Palletizer()
# On coarse grids a cluster spans 20-30° per joint, and the coarse level may pass an obstacle
# on the other side than the optimum; measured worst case over 260 random layouts at
# 8°-15° was 1.37x. On the 1° grid `twin bench plan` measures ≤ 1.05x.
COARSE_BOUND = 1.6

sphere = st.builds(
    lambda c, r: Sphere("sphere", c, r),
    st.tuples(st.floats(-3000, 3500), st.floats(-1000, 3500), st.floats(-1500, 2500)),
    st.floats(100, 900),
)
box = st.builds(
    lambda c, s: Box("box", c, s),
    st.tuples(st.floats(-3000, 3500), st.floats(-1000, 3500), st.floats(-1500, 2500)),
    st.tuples(*[st.floats(100, 1500)] * 3),
)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    st.lists(st.one_of(sphere, box), min_size=1, max_size=2), st.sampled_from([10.0, 12.0, 15.0])
)
def test_hmdp_agrees_with_dijkstra_on_feasibility_and_stays_near_the_optimum(
    obstacles, res
) -> None:
    named = tuple(
        type(o)(f"{o.name}{i}", *(getattr(o, f) for f in o.__dataclass_fields__ if f != "name"))
        for i, o in enumerate(obstacles)
    )
    pb = PlanningProblem(ROBOT, named, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=res)
    exact, hier = plan(pb, "astar"), plan(pb, "hmdp")
    assert hier.feasible == exact.feasible, (hier.reason, exact.reason)
    if exact.feasible:
        assert verify_path(pb, hier.path_deg).ok
        assert hier.path_cost_mm <= COARSE_BOUND * exact.path_cost_mm
        assert hier.path_cost_mm >= exact.path_cost_mm - 1e-6  # nothing beats the optimum
    else:
        assert hier.proven == exact.proven
        named_cause = hier.blocking is not None or "joined" in hier.reason
        assert named_cause or "collision" in hier.reason or "conservative" in hier.reason


def test_hmdp_touches_a_small_fraction_of_the_full_grid() -> None:
    pb = PlanningProblem(ROBOT, (), 50.0, (0, 150, 210), (120, 30, 330))
    grid = JointGrid.for_robot(ROBOT, 1.0)
    checker = CollisionChecker(ROBOT, (), 50.0)
    result = solve_hmdp(pb, grid, checker, grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg))
    assert result.path is not None
    assert result.states < 0.01 * grid.size
    assert result.top_clusters == 8**3 and len(result.cluster_sequence) >= 2
    assert np.all(np.abs(np.diff(result.path, axis=0)) <= 1)


def _members(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    axes = (np.arange(a, b + 1) for a, b in zip(lo, hi, strict=True))
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_free_clusters_are_certified_and_blocked_clusters_collide_everywhere() -> None:
    obstacle = Sphere("sphere", (901.0, 631.0, 750.0), 700.0)
    pb = PlanningProblem(
        ROBOT, (obstacle,), 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=2.0
    )
    grid = JointGrid.for_robot(ROBOT, 2.0)
    checker = CollisionChecker(ROBOT, (obstacle,), 50.0)
    h = Hierarchy(pb, grid, checker)
    level = 1
    ext = h.extent(level)
    blocks = np.stack(np.meshgrid(*(np.arange(n) for n in ext), indexing="ij"), -1).reshape(-1, 3)
    _, blocked, mixed = h.classify(level, blocks)
    assert blocked.any() and mixed.any() and (~blocked & ~mixed).any()
    lo, hi = h.block_range(level, blocks)
    for k in np.flatnonzero(~blocked & ~mixed)[::7]:
        assert checker.clearance(grid.to_deg(_members(lo[k], hi[k]))).min() >= h.move_bound_mm / 2
    for k in np.flatnonzero(blocked):
        assert checker.clearance(grid.to_deg(_members(lo[k], hi[k]))).max() < 0


@settings(max_examples=4, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 1000), st.sampled_from([1, 2]))
def test_a_cluster_is_marked_centre_hit_exactly_when_its_centre_collides(make, seed, level) -> None:
    pb = make(seed).problem(2.0)
    grid = JointGrid.for_robot(ROBOT, 2.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    h = Hierarchy(pb, grid, checker)
    ext = h.extent(level)
    blocks = np.stack(np.meshgrid(*(np.arange(n) for n in ext), indexing="ij"), -1).reshape(-1, 3)
    centre, blocked, _ = h.classify(level, blocks)
    hit = h.lazy.centre_hit(level, blocks)
    collides = checker.clearance(centre) < 0
    assert collides[~blocked].any()  # the scenes have mixed clusters around their obstacles
    assert np.array_equal(hit[~blocked], collides[~blocked])


def test_hmdp_and_flat_mdp_share_the_stochastic_model() -> None:
    obstacle = Sphere("sphere", (901.0, 631.0, 750.0), 200.0)
    pb = PlanningProblem(
        ROBOT,
        (obstacle,),
        50.0,
        (0, 150, 210),
        (120, 30, 330),
        resolution_deg=6.0,
        transitions="stochastic",
        p_execute=0.8,
    )
    hier, flat = plan(pb, "hmdp"), plan(pb, "mdp")
    assert hier.feasible and flat.feasible
    assert verify_path(pb, hier.path_deg).ok and verify_path(pb, flat.path_deg).ok


@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 1000))
def test_lazy_map_values_decide_every_state_and_move_like_the_exact_clearance(make, seed) -> None:
    pb = make(seed).problem(1.0)
    grid = JointGrid.for_robot(ROBOT, 1.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    h = Hierarchy(pb, grid, checker)
    states = np.random.default_rng(seed).integers(0, grid.shape, (1500, 3))
    v = h.state_clearance(states)
    c = checker.clearance(grid.to_deg(states))
    mb = h.move_bound_mm
    assert np.array_equal(v < 0, c < 0)
    near = (c >= 0) & (c < mb)
    np.testing.assert_allclose(v[near], c[near], rtol=0, atol=1e-9)
    assert np.all(v[c >= mb] >= mb)
    assert np.array_equal(h.state_clearance(states), v)  # remembered, not re-evaluated


def _cells_on_3_degrees(pb: PlanningProblem) -> tuple:
    """The 3° grid, checker, start and goal nodes and a fresh cell graph of a problem."""
    grid = JointGrid.for_robot(ROBOT, 3.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    h = Hierarchy(pb, grid, checker)
    graph = CellGraph(grid, ROBOT, h.lazy, action_moves(), ROUTE_ENTRY_FACTOR)
    return grid, checker, start, goal, graph


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 20))
def test_clusters_refined_along_the_route_leave_no_route_only_when_there_is_no_path(
    make, seed
) -> None:
    pb = make(seed).problem(3.0)
    grid, checker, start, goal, graph = _cells_on_3_degrees(pb)
    route = graph.route(start, goal, grid.size, 10**12)  # no budget: it ends on its own
    exact = exact_search(pb, start, goal, checker)
    if route.states is None:
        assert exact.path is None
    else:
        inside = {tuple(s) for s in route.states}
        assert tuple(start) in inside and tuple(goal) in inside


@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 40), st.sampled_from([0, 1000]))
def test_the_refined_cells_keep_their_owner_grid_and_exactly_the_touching_edges(
    make, seed, band_after
) -> None:
    """After the rounds (with the band of near routes split from the first round, or never),
    the owner grid holds each live cell on its box and nothing else, and the searched graph's
    edges are exactly the touching live pairs of the brute-force box test, both ways, single
    states joined only by moves the certificate passes."""
    pb = make(seed).problem(3.0)
    grid, _, start, goal, graph = _cells_on_3_degrees(pb)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(cells, "BAND_AFTER", band_after)
        graph.route(start, goal, grid.size, 10**12)
    live = np.flatnonzero(graph.alive)
    n0, n1, n2 = grid.shape
    expected = np.full(grid.shape, -1)
    for c in live:
        lo, hi = graph.lo[c], graph.hi[c] + 1
        expected[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = c
    assert np.array_equal(graph.owner[:n0, :n1, :n2], expected)
    a, b = np.triu_indices(len(live), 1)
    a, b = live[a], live[b]
    touch = np.all((graph.lo[a] <= graph.hi[b] + 1) & (graph.lo[b] <= graph.hi[a] + 1), axis=1)
    single = (graph.level[a] == 0) & (graph.level[b] == 0)
    offset = np.clip(graph.lo[b] - graph.lo[a] + 1, 0, 2)  # a touching pair's is in 0..2
    bounds = graph.bounds[tuple(offset.T)]
    passes = edge_ok(graph.value[a], graph.value[b], bounds) & np.isfinite(bounds)
    keep = touch & (~single | passes)
    want = {(int(x), int(y)) for x, y in zip(a[keep], b[keep], strict=True)}
    forward, backward = graph._graphs(True)  # the graphs the searches run on: live cells
    rows, cols = forward.nonzero()
    have = {(int(x), int(y)) for x, y in zip(rows, cols, strict=True)}
    assert len(have) == len(rows) == 2 * len(want)  # each pair once, both ways
    assert {(x, y) for x, y in have if x < y} == want
    assert (backward != forward.T).nnz == 0  # the reverse: every weight of the transpose


def test_a_closed_corridor_is_passed_by_the_second_descent_without_the_exact_search() -> None:
    """wall-31: the first descent, kept off the obstacles' cores, finds no corridor through the
    door; the second, pricing every mixed cluster alike, does."""
    pb = wall_scene(31).problem()
    hier, exact = plan(pb, "hmdp"), plan(pb, "astar")
    assert hier.feasible and hier.stats["descents"] == 2 and "fallback" not in hier.stats
    assert verify_path(pb, hier.path_deg).ok
    assert exact.path_cost_mm - 1e-6 <= hier.path_cost_mm <= 1.05 * exact.path_cost_mm


def test_the_reroute_alone_finds_the_door_of_a_wall() -> None:
    pb = wall_scene(3).problem(2.0)
    grid = JointGrid.for_robot(ROBOT, 2.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    h = Hierarchy(pb, grid, checker)
    result = HierarchyResult(None, 0, [], 0, h.top + 1)
    path = reroute(h, start, goal, result)
    assert path is not None and result.stats["reroute_rounds"] > 0
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], goal)
    assert verify_path(pb, grid.to_deg(path)).ok


def test_the_clusters_prove_the_paper_sphere_has_no_path_without_the_exact_search() -> None:
    """The paper's sphere (whole arm): the coarse levels' components separate start and goal.
    The proof's border clusters all collide, its walls are joint values where no grid state is
    free, and the answer is the exact search's: no path, proven, the upper arm as the cause."""
    obstacle = Sphere("sphere", (0.0, 320.0, 1300.0), 400.0)  # the paper's §4.5 sphere
    pb = PlanningProblem(ROBOT, (obstacle,), 50.0, (0, 150, 210), (120, 30, 330))
    hier, exact = plan(pb, "hmdp"), plan(pb, "astar")
    assert not hier.feasible and hier.proven and not exact.feasible and exact.proven
    assert "proof_level" in hier.stats and "fallback" not in hier.stats
    assert "joint2 must pass" in hier.reason and hier.blocking == ("upper_arm", "sphere")
    grid = JointGrid.for_robot(ROBOT, 1.0)
    checker = CollisionChecker(ROBOT, (obstacle,), 50.0)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    result = solve_hmdp(pb, grid, checker, start, goal)
    proof = result.proof
    assert result.path is None and proof is not None and proof.walls
    assert len(proof.border_deg) and checker.clearance(proof.border_deg).max() < 0
    free = collision_map(pb, checker, kind="states").free
    for joint, k in proof.walls:
        assert not np.take(free, k, axis=joint).any()
        assert min(start[joint], goal[joint]) < k < max(start[joint], goal[joint])


@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.integers(0, 40), st.sampled_from(["conservative", "dense"]))
def test_a_reroute_left_without_a_route_answers_as_the_exact_search_does(seed, check) -> None:
    """On the 3° grid the certificate closes many random cells. Where the clusters refined
    along the route leave no route, the HMDP answers without the exact search: no path, as
    the exact search says, proven only where it is (a dense check of the moves the certificate
    refused out of the start's clusters passes none); under the dense check a passing move
    sends it to the exact search instead. The blocked clusters it names all collide."""
    pb = replace(random_cell(seed).problem(3.0), move_check=check)
    grid = JointGrid.for_robot(ROBOT, 3.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    solved = solve_hmdp(pb, grid, checker, start, goal)
    hier, exact = plan(pb, "hmdp"), plan(pb, "astar")
    assert hier.feasible == exact.feasible
    if "cell_proof" not in hier.stats:
        return
    proof = solved.proof
    assert proof is not None and solved.path is None and "fallback" not in hier.stats
    assert not exact.feasible and (exact.proven or not hier.proven)
    if proof.cut is not None:  # some refused move passes densely: no path under the certificate
        assert check == "conservative" and not hier.proven and proof.cut.passed > 0
        assert "conservative move check" in hier.reason and "dense" in hier.reason
    else:
        assert hier.proven and "proven on clusters refined along the route" in hier.reason
        assert len(proof.border_deg) and checker.clearance(proof.border_deg).max() < 0


def test_cells_left_without_a_route_name_colliding_borders_and_refused_moves_out() -> None:
    """The paper's sphere on the 3° grid, rerouted with no budget: no route is left; the
    dropped cells the separation names collide at their centres, and its cut holds only
    moves of the action set between clear states that the certificate refuses, counted by
    the dense check it was given (in batches, until one has a move that passes)."""
    obstacle = Sphere("sphere", (0.0, 320.0, 1300.0), 400.0)
    pb = PlanningProblem(
        ROBOT, (obstacle,), 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=3.0
    )
    grid, checker, start, goal, graph = _cells_on_3_degrees(pb)
    asked = []

    def dense(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        asked.append(len(a))
        return checker.move_is_clear(grid.to_deg(a), grid.to_deg(b))

    route = graph.route(start, goal, grid.size, 10**12, dense)
    sep, cut = route.separation, route.refused_cut
    assert route.states is None and sep is not None and cut is not None
    assert len(sep.border_deg) and checker.clearance(sep.border_deg).max() < 0
    a, b = grid.to_deg(sep.cut_from), grid.to_deg(sep.cut_to)
    step = sep.cut_to - sep.cut_from
    assert len(step) and np.all(np.abs(step).max(axis=1) == 1)
    ca, cb = checker.clearance(a), checker.clearance(b)
    assert np.all(ca >= 0) and np.all(cb >= 0)
    assert not edge_ok(ca, cb, checker.displacement_bound_mm(b - a)).any()
    assert sum(asked) == cut.checked and cut.total == len(a)  # checked in batches
    assert cut.passed == int(checker.move_is_clear(a[: cut.checked], b[: cut.checked]).sum())


def test_a_no_path_cell_is_answered_by_the_reroute_without_the_exact_search() -> None:
    """random-23 on the 1° grid: neither descent finds a corridor, the coarse levels do not
    separate start and goal, and the reroute leaves no route: the answer comes from the
    cells, without the exact search's full map (0.2 s against its 0.7 s)."""
    pb = random_cell(23).problem()
    hier = plan(pb, "hmdp")
    assert not hier.feasible and "cell_proof" in hier.stats and "fallback" not in hier.stats
    assert "under the conservative move check" in hier.reason and hier.proven is False


def test_a_corridor_that_closes_on_a_passable_scene_is_not_taken_for_a_proof() -> None:
    """random-8 needs the reroute (both descents fail) but has a path: the components of the
    coarse levels must not separate start and goal there."""
    pb = random_cell(8).problem()
    hier = plan(pb, "hmdp")
    assert hier.feasible and hier.stats.get("reroute_rounds", 0) > 0
    assert "proof_level" not in hier.stats


def test_the_route_check_takes_the_shorter_way_round_the_obstacles() -> None:
    """random-37: the descent goes round the obstacles on the longer side (1.11x the grid
    optimum, which no straightening undoes); the clusters refined along the route find the
    shorter way, and it is kept."""
    pb = random_cell(37).problem()
    hier, exact = plan(pb, "hmdp"), plan(pb, "astar")
    assert hier.feasible and hier.stats["descents"] == 1 and hier.stats["check_kept"] == 1.0
    assert verify_path(pb, hier.path_deg).ok
    assert exact.path_cost_mm - 1e-6 <= hier.path_cost_mm <= 1.05 * exact.path_cost_mm


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.sampled_from([random_cell, wall_scene]), st.integers(0, 200))
def test_the_route_check_returns_the_descents_path_or_a_shorter_certified_one(make, seed) -> None:
    """On the 3° grid: whatever the check finds, the path it returns joins the same ends by
    certified moves and is never longer than the descent's."""
    pb = make(seed).problem(3.0)
    grid = JointGrid.for_robot(ROBOT, 3.0)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    start, goal = grid.nearest(pb.start_deg), grid.nearest(pb.goal_deg)
    h = Hierarchy(pb, grid, checker)
    result = HierarchyResult(None, 0, [], 0, h.top + 1)
    found = hmdp._descend(h, start, goal, result, hmdp.DEEP_ENTRY_FACTOR)
    if found is None:
        return  # no descent path to check on this scene
    path, _ = _straighten(h, 0, found, np.zeros(len(found), bool), start, goal, result)
    checked = hmdp._check_route(h, start, goal, path, result)
    assert np.array_equal(checked[0], start) and np.array_equal(checked[-1], goal)
    assert verify_path(
        replace(pb, start_deg=tuple(grid.to_deg(start)), goal_deg=tuple(grid.to_deg(goal))),
        grid.to_deg(checked),
    ).ok
    cost = path_cost_mm(ROBOT, grid.to_deg(path))
    assert path_cost_mm(ROBOT, grid.to_deg(checked)) <= cost + 1e-6
    assert (result.stats["check_kept"] == 1.0) == (not np.array_equal(checked, path))


def test_a_route_search_ends_where_its_route_runs_along_a_given_path_or_grows_too_long() -> None:
    """The free 3° cell: refined to the end, the route holds no mixed cell; asked for a route
    another way than the HMDP's path, or shorter than nothing, it ends in its first round
    without states; another way than a path far off, it is refined to the end."""
    grid = JointGrid.for_robot(ROBOT, 3.0)
    start, goal = grid.nearest((0, 150, 210)), grid.nearest((120, 30, 330))
    pb = PlanningProblem(ROBOT, (), 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=3.0)
    checker = CollisionChecker(ROBOT, (), 50.0)
    h = Hierarchy(pb, grid, checker)
    moves = action_moves(pb.actions, pb.joint2_sense)
    hmdp_path = solve_hmdp(pb, grid, checker, start, goal).path
    assert hmdp_path is not None

    def route(**limits: object) -> cells.CellRoute:
        graph = CellGraph(grid, ROBOT, h.lazy, moves, ROUTE_ENTRY_FACTOR)
        return graph.route(start, goal, grid.size, grid.size, **limits)  # type: ignore[arg-type]

    full = route()
    assert full.states is not None and full.length_mm is not None
    along, short = route(along=cKDTree(hmdp_path)), route(cap_mm=full.length_mm)
    assert along.states is None and along.rounds == 1 and along.separation is None
    assert short.states is None and short.rounds == 1
    far = hmdp_path + np.array([0, 0, 28])  # a path nowhere near the route
    assert route(along=cKDTree(far)).states is not None


def test_straightening_slides_a_joint_by_joint_path_to_the_optimum_of_a_free_cell() -> None:
    """The paper's move as three single-joint sweeps (1.99× the optimum) on the free 3° grid:
    reaching one state further where a round moved the path, the straightening slides it all
    the way within its rounds (a tube of one state alone stops at 1.15×), and the path stays
    a certified one between the same nodes, never longer than it was."""
    grid = JointGrid.for_robot(ROBOT, 3.0)
    start, goal = grid.nearest((0, 150, 210)), grid.nearest((120, 30, 330))
    ends = tuple(grid.to_deg(start)), tuple(grid.to_deg(goal))
    pb = PlanningProblem(ROBOT, (), 50.0, *ends, resolution_deg=3.0)
    checker = CollisionChecker(ROBOT, (), 50.0)
    sweeps = [start]
    for joint in range(3):
        while sweeps[-1][joint] != goal[joint]:
            step = sweeps[-1].copy()
            step[joint] += np.sign(goal[joint] - step[joint])
            sweeps.append(step)
    path = np.array(sweeps)
    h = Hierarchy(pb, grid, checker)
    flat = np.zeros(len(path), dtype=bool)
    result = HierarchyResult(None, 0, [], 0, h.top + 1)
    straight, _ = _straighten(h, 0, path, flat, start, goal, result)
    cost = path_cost_mm(ROBOT, grid.to_deg(straight))
    optimum = exact_search(pb, start, goal, checker).cost_mm
    assert np.array_equal(straight[0], start) and np.array_equal(straight[-1], goal)
    assert verify_path(pb, grid.to_deg(straight)).ok
    assert cost <= path_cost_mm(ROBOT, grid.to_deg(path)) and cost <= 1.01 * optimum


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(*[st.integers(-1, 1)] * 3), min_size=1, max_size=40),
    st.tuples(*[st.integers(0, 60)] * 3),
    st.integers(0, 2),
    st.integers(0, 2),
    st.sampled_from([0, 10**9]),
)
def test_a_tube_holds_the_blocks_near_its_centres_in_key_order(
    steps, first, level, radius, mask_factor
) -> None:
    """Every block of the level within ``radius`` (per joint) of a centre, inside the level,
    each once, sorted by key, whether collected by the mask over the box or by sorting."""
    pb = PlanningProblem(ROBOT, (), 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=2.0)
    h = Hierarchy(pb, JointGrid.for_robot(ROBOT, 2.0), CollisionChecker(ROBOT, (), 50.0))
    ext = h.extent(level)
    centres = np.clip(np.array(first) + np.cumsum(steps, axis=0), 0, ext - 1)
    near = {
        tuple(int(v) for v in c + d)
        for c in centres
        for d in itertools.product(range(-radius, radius + 1), repeat=3)
    }
    expected = sorted(b for b in near if all(0 <= v < n for v, n in zip(b, ext, strict=True)))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(hmdp, "TUBE_MASK_FACTOR", mask_factor)
        assert [tuple(b) for b in _tube(h, level, centres, radius).tolist()] == expected
