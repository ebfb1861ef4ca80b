"""Independent check of every returned path: limits, step size, collisions, exact ends.

Rules (each failure is reported by name):
- ``shape``: an (N ≥ 1, 3) array of finite angles in degrees;
- ``limits``: every state inside the robot's inclusive joint limits;
- ``step``: no joint moves more than one grid step between consecutive states;
- ``state_collision``: every state has clearance ≥ 0 (margin included);
- ``move_collision``: every straight joint move between consecutive states is collision-free at
  every point (``CollisionChecker.move_is_clear``: Lipschitz certificate with bisection);
- ``start`` / ``goal``: the first and last states are exactly the problem's start and goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.problem import PlanningProblem

ANGLE_TOL_DEG = 1e-6


@dataclass(frozen=True)
class Verification:
    ok: bool
    failures: list[str] = field(default_factory=list)


def verify_path(
    problem: PlanningProblem, path_deg: np.ndarray, checker: CollisionChecker | None = None
) -> Verification:
    """Check a joint path against every rule above; ``failures`` names the broken ones."""
    checker = checker or CollisionChecker(
        problem.robot, problem.obstacles, problem.margin_mm, problem.collision
    )
    path = np.asarray(path_deg, dtype=float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) == 0 or not np.all(np.isfinite(path)):
        return Verification(False, ["shape: expected an (N >= 1, 3) array of finite degrees"])
    failures: list[str] = []
    inside = problem.robot.within_limits(path, tol_deg=ANGLE_TOL_DEG)
    if not inside.all():
        failures.append(f"limits: state {int(np.argmin(inside))} is outside the joint limits")
    step = JointGrid.for_robot(problem.robot, problem.resolution_deg).step_deg
    if len(path) > 1:
        jumps = np.abs(np.diff(path, axis=0)) > step + ANGLE_TOL_DEG
        if jumps.any():
            failures.append(f"step: move {int(np.argmax(jumps.any(axis=1)))} exceeds one grid step")
    clearance = checker.clearance(path)
    clear = clearance >= 0
    if not clear.all():
        bad = int(np.argmin(clear))
        failures.append(f"state_collision: state {bad} hits {checker.closest_pair(path[bad])}")
    if len(path) > 1:
        ends = (clearance[:-1], clearance[1:])
        moves_ok = checker.move_is_clear(path[:-1], path[1:], ends_clearance=ends)
        if not moves_ok.all():
            failures.append(f"move_collision: move {int(np.argmin(moves_ok))} is not clear")
    if not np.allclose(path[0], problem.start_deg, atol=ANGLE_TOL_DEG, rtol=0):
        failures.append("start: the path does not begin at the start")
    if not np.allclose(path[-1], problem.goal_deg, atol=ANGLE_TOL_DEG, rtol=0):
        failures.append("goal: the path does not end at the goal")
    return Verification(not failures, failures)
