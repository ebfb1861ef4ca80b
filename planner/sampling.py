"""The sampling baseline: OMPL's RRTConnect with path simplification in the continuous joint box.

``ompl`` is an optional extra (``pip install palletizer-twin[ompl]``) imported only here, when
the planner is asked for. States are joint angles in degrees inside the limits. A state is valid
when its clearance is at least the largest grid move's travel bound, so that once the path is
rasterised onto grid nodes (each within half a step of the continuous path) the nodes and the
moves between them can be certified like every other planner's (planner.collision). The
rasterised grid path is what is verified, written and costed: "path cost" for RRTConnect is the
end-effector length of that grid path, comparable with the grid planners'.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from planner.collision import CollisionChecker
from planner.grid import JointGrid, action_moves
from planner.problem import PlanningProblem


@dataclass(frozen=True)
class SamplingResult:
    waypoints_deg: np.ndarray | None  # simplified continuous path, or None
    solve_s: float
    simplify_s: float


def rrtconnect(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start_deg: np.ndarray,
    goal_deg: np.ndarray,
) -> SamplingResult:
    """Plan with RRTConnect between two configurations, then simplify the path."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise RuntimeError("the rrtconnect planner needs the optional 'ompl' package") from exc
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(problem.seed) + 1)
    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for j in range(3):
        bounds.setLow(j, float(problem.robot.lower_deg[j]))
        bounds.setHigh(j, float(problem.robot.upper_deg[j]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    moves = action_moves(problem.actions, problem.joint2_sense)
    needed_mm = float(checker.displacement_bound_mm(moves * grid.step_deg).max())

    def valid(state: object) -> bool:
        q = np.array([state[0], state[1], state[2]])  # type: ignore[index]
        return bool(checker.clearance(q) >= needed_mm)

    setup.setStateValidityChecker(valid)
    extent = float(np.linalg.norm(np.subtract(problem.robot.upper_deg, problem.robot.lower_deg)))
    setup.getSpaceInformation().setStateValidityCheckingResolution(
        0.5 * float(grid.step_deg.min()) / extent
    )
    start, goal = space.allocState(), space.allocState()
    for j in range(3):
        start[j], goal[j] = float(start_deg[j]), float(goal_deg[j])
    setup.setStartAndGoalStates(start, goal)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    t0 = time.perf_counter()
    solved = setup.solve(problem.rrt_time_limit_s)
    t1 = time.perf_counter()
    if not solved or not setup.haveExactSolutionPath():
        return SamplingResult(None, t1 - t0, 0.0)
    setup.simplifySolution(problem.rrt_time_limit_s)
    t2 = time.perf_counter()
    path = setup.getSolutionPath()
    points = np.array(
        [[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())]
    )
    return SamplingResult(points, t1 - t0, t2 - t1)


def rasterise(grid: JointGrid, waypoints_deg: np.ndarray) -> np.ndarray:
    """Grid nodes (N, 3) along straight segments between waypoints, ≤ 1 step per joint per move."""
    nodes = grid.nearest(waypoints_deg)
    out = [nodes[0]]
    for a, b in itertools.pairwise(nodes):
        steps = int(np.max(np.abs(b - a)))
        for k in range(1, steps + 1):
            out.append(np.rint(a + (b - a) * k / steps).astype(np.int64))
    return np.array(out)
