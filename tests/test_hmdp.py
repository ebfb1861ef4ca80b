"""The HMDP against Dijkstra on coarse grids, and the structure of its hierarchy."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import PlanningProblem, plan
from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.hmdp import Hierarchy, solve_hmdp
from planner.kinematics import Palletizer
from planner.obstacles import Box, Sphere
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
