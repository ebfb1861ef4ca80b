"""The flat MDP: value iteration against Dijkstra, the transition model, the two layouts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.collision import CollisionChecker
from planner.grid import GridFields, JointGrid, path_cost_mm
from planner.kinematics import Palletizer
from planner.mdp import (
    CLOSER_REWARD,
    REACHED_ABOVE,
    DenseGridMDP,
    Shaping,
    TransitionModel,
    _lookup,
    build_sparse,
    greedy_sparse,
    label_setting_path,
    solve_sparse,
)
from planner.obstacles import Sphere
from planner.problem import PlanningProblem
from planner.search import shortest_path

ROBOT = Palletizer()
DETOUR = (Sphere("sphere", (901.0, 631.0, 750.0), 200.0),)


def problem(obstacles=(), res=8.0, **kw) -> PlanningProblem:
    return PlanningProblem(
        ROBOT, obstacles, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=res, **kw
    )


def solve_dense(pb: PlanningProblem):
    grid = JointGrid.for_robot(ROBOT, pb.resolution_deg)
    checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm, pb.collision)
    mdp = DenseGridMDP(pb, grid, checker)
    start, goal = tuple(grid.nearest(pb.start_deg)), tuple(grid.nearest(pb.goal_deg))
    v, sweeps = mdp.solve(goal, pb.epsilon)
    return grid, checker, mdp, v, sweeps, start, goal


@pytest.mark.parametrize("obstacles", [(), DETOUR])
@pytest.mark.parametrize("res", [6.0, 10.0])
def test_value_iteration_and_dijkstra_agree_on_the_optimum(obstacles, res) -> None:
    pb = problem(obstacles, res)
    grid, checker, mdp, v, _, start, goal = solve_dense(pb)
    path = mdp.greedy_path(v, start, goal)
    fields = GridFields(grid, ROBOT, checker)
    best, cost = shortest_path(pb, fields, np.array(start), np.array(goal))
    assert path is not None and best is not None
    vi_cost = path_cost_mm(ROBOT, grid.to_deg(path))
    assert vi_cost == pytest.approx(cost, rel=1e-5)
    # V(start) = −(path length) + the shaping's constant +10 (potential-based, path-independent)
    assert float(v[start]) == pytest.approx(-cost + CLOSER_REWARD, rel=1e-5)


def test_stochastic_model_probabilities_and_lags() -> None:
    model = TransitionModel.for_problem(problem(transitions="stochastic", p_execute=0.8))
    assert np.allclose(model.probs.sum(axis=1), 1.0)
    single = int(np.flatnonzero(np.all(model.moves == (1, 0, 0), axis=1))[0])
    assert np.allclose(model.offsets[single, 1], 0) and np.isclose(model.probs[single, 1], 0.2)
    diag = int(np.flatnonzero(np.all(model.moves == (1, -1, 1), axis=1))[0])
    lags = {tuple(o) for o in model.offsets[diag, 1:]}
    assert lags == {(0, -1, 1), (1, 0, 1), (1, -1, 0)}


def test_stochastic_values_are_no_better_than_deterministic() -> None:
    """Every realised trajectory is a deterministic path, so expected cost can only rise."""
    *_, v_det, _, start, _ = solve_dense(problem(DETOUR, 10.0))
    *_, v_sto, _, _, _ = solve_dense(problem(DETOUR, 10.0, transitions="stochastic", p_execute=0.7))
    assert v_sto[start] <= v_det[start] + 1e-3
    assert v_sto[start] > REACHED_ABOVE


@pytest.mark.parametrize("transitions", ["deterministic", "stochastic"])
def test_sparse_and_dense_layouts_give_the_same_values(transitions) -> None:
    pb = problem(DETOUR, 12.0, transitions=transitions)
    grid, checker, _, v_dense, _, _start, goal = solve_dense(pb)
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in grid.shape), indexing="ij"), -1).reshape(
        -1, 3
    )
    q = grid.to_deg(idx)
    clearance = checker.clearance(q)
    g = int(grid.ravel(np.array(goal)))
    sparse = build_sparse(
        idx,
        q,
        clearance >= 0,
        g,
        TransitionModel.for_problem(pb),
        pb,
        Shaping.for_problem(pb),
        clearance,
        checker,
    )
    v_sparse, _, _ = solve_sparse(sparse, pb.epsilon)
    v_label, _, _ = solve_sparse(sparse, pb.epsilon, order="label")
    reached = v_dense.ravel() > REACHED_ABOVE
    assert np.array_equal(reached, v_sparse > REACHED_ABOVE)
    assert np.allclose(v_sparse[reached], v_dense.ravel()[reached], rtol=1e-4, atol=0.05)
    if transitions == "deterministic":  # label-setting order reaches the same fixed point
        assert np.allclose(v_label[reached], v_sparse[reached], rtol=1e-9, atol=1e-6)


def _entered_cost(ee: np.ndarray, path: list[int], factor: np.ndarray) -> float:
    """A path's chords, each times the entry factor of the state it moves into."""
    chords = np.linalg.norm(np.diff(ee[path], axis=0), axis=1)
    return float(np.sum(chords * factor[path[1:]]))


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 10_000),
    st.floats(0.0, 0.4),
    st.sampled_from(["combined26", "table2"]),
    st.booleans(),
)
def test_label_setting_on_the_move_graph_finds_the_mdps_greedy_path_cost(
    seed, holes, actions, certified
) -> None:
    """The direct label-setting solve and the sparse MDP solved by value iteration give paths
    of the same cost, with the HMDP's entry factors (a coarse level: any move between free
    states) or with the level-0 move certificate against the detour sphere, on random state
    sets with holes; and both see the goal as unreachable together."""
    rng = np.random.default_rng(seed)
    pb = problem(DETOUR if certified else (), 12.0, actions=actions)
    grid = JointGrid.for_robot(ROBOT, pb.resolution_deg)
    every = np.stack(np.meshgrid(*(np.arange(n) for n in grid.shape), indexing="ij"), -1)
    every = every.reshape(-1, 3)
    coords = every[rng.random(len(every)) >= holes]
    start, goal = (int(i) for i in rng.choice(len(coords), 2, replace=False))
    q = grid.to_deg(coords)
    model = TransitionModel.for_problem(pb)
    if certified:
        checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm, pb.collision)
        clearance = checker.clearance(q)
        free, factor, extra = clearance >= 0, np.ones(len(coords)), (clearance, checker, None)
        assume(free[start] and free[goal])
    else:
        free = np.ones(len(coords), dtype=bool)
        factor = rng.choice([1.0, 2.0, 6.0], len(coords))
        extra = (None, None, factor)
    direct = label_setting_path(coords, q, free, start, goal, model, pb, *extra)
    mdp = build_sparse(coords, q, free, goal, model, pb, Shaping.for_problem(pb), *extra)
    _, _, qv = solve_sparse(mdp, pb.epsilon, order="label")
    swept = greedy_sparse(mdp, qv, start, max_steps=len(coords))
    assert (direct is None) == (swept is None)
    if direct is not None and swept is not None:
        ee = ROBOT.forward_deg(q)
        assert direct[0] == start and direct[-1] == goal
        assert _entered_cost(ee, direct, factor) == pytest.approx(
            _entered_cost(ee, swept, factor), rel=1e-9
        )


def test_table2_actions_reach_the_target_with_table2_moves_only() -> None:
    pb = problem(res=10.0, actions="table2")
    _grid, _, mdp, v, _, start, goal = solve_dense(pb)
    path = mdp.greedy_path(v, start, goal)
    assert path is not None
    steps = {tuple(d) for d in np.diff(path, axis=0)}
    assert steps <= {tuple(m) for m in mdp.model.moves}


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sets(st.integers(0, 999), min_size=1, max_size=200), min_size=2, max_size=3))
def test_the_successor_lookup_finds_exactly_the_keys_present(key_sets) -> None:
    """Index of key + offset among the keys, −1 where absent or outside the key space, call
    after call (the per-thread table must be emptied between them)."""
    offsets = np.array([-37, -1, 0, 1, 5, 400, 1200])
    for keys in key_sets:
        keys = np.array(sorted(keys), dtype=np.int64)[::-1]  # any order
        where = {int(k): i for i, k in enumerate(keys)}
        expected = [[where.get(int(k + o), -1) for o in offsets] for k in keys]
        assert _lookup(keys, offsets, 1000).tolist() == expected
