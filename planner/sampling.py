"""The sampling baseline: OMPL's RRTConnect with path simplification in the continuous joint box.

``ompl`` is an optional extra (``pip install palletizer-twin[ompl]``) imported only here, when
the planner is asked for. States are joint angles in degrees inside the limits, valid when their
clearance (planner.collision, margin included) is ≥ 0; motions are checked whole by
``CollisionChecker.move_is_clear`` (one vectorised call per motion). The simplified path runs
from the exact start to the exact goal; it is densified into straight joint moves of at most one
grid step per joint (the same motions OMPL checked, so the path is unchanged), which is what is
verified (every move bisected, planner.collision) and written. Its "path cost" is the
end-effector length of that densified path, i.e. of the continuous path up to the chords of ≤
1-step moves, comparable with the grid planners' costs.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.problem import PlanningProblem


@dataclass(frozen=True)
class SamplingResult:
    waypoints_deg: np.ndarray | None  # simplified continuous path, or None
    solve_s: float
    simplify_s: float


def rrtconnect(
    problem: PlanningProblem,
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

    def valid(state: object) -> bool:
        q = np.array([state[0], state[1], state[2]])  # type: ignore[index]
        return bool(checker.clearance(q) >= 0.0)

    class MoveValidator(ob.MotionValidator):  # type: ignore[misc, name-defined]
        """Whole straight motions at once, with the collision model's exact move check."""

        def checkMotion(self, s1: object, s2: object, *_last_valid: object) -> bool:
            a = np.array([[s1[0], s1[1], s1[2]]])  # type: ignore[index]
            b = np.array([[s2[0], s2[1], s2[2]]])  # type: ignore[index]
            return bool(checker.move_is_clear(a, b)[0])

    setup.setStateValidityChecker(valid)
    info = setup.getSpaceInformation()
    validator = MoveValidator(info)
    info.setMotionValidator(validator)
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
    del validator
    points = np.array(
        [[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())]
    )
    return SamplingResult(points, t1 - t0, t2 - t1)


def densify(grid: JointGrid, waypoints_deg: np.ndarray) -> np.ndarray:
    """Points along straight segments between waypoints, ≤ one grid step per joint per move."""
    out = [waypoints_deg[:1]]
    for a, b in itertools.pairwise(waypoints_deg):
        n = max(1, int(np.ceil(np.max(np.abs(b - a) / grid.step_deg) - 1e-9)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(out)
