"""Path planning for the palletizer: kinematics, the joint grid, the flat MDP and the HMDP.

``plan(problem, method)`` with method "hmdp" (planner.hmdp), "mdp" (flat value iteration,
planner.mdp), "astar" (Dijkstra, the grid optimum, planner.search) or "rrtconnect" (OMPL,
planner.sampling). All share the grid (planner.grid), the collision model with its move
certificate (planner.collision) and the verification of every returned path (planner.verify).

"Path cost" in this project is the end effector's path length in mm: the sum of the chords
between consecutive joint states. The MDPs' reward is the paper's eq. 9 (+10 for approaching
the target, as a potential-based term that cannot change the best path; −20 for a stopped
colliding move) minus this step cost, so their best policy is the shortest end-effector path.

numpy/scipy, with numba for the inner loops of planner.kernels (OMPL optional, imported
lazily): this package imports nothing from ``drivers`` or ``twin``. ``plan``,
``PlanningProblem`` and ``PlanResult`` are loaded on first use, so importing
``planner.kinematics`` stays light (numba loads with the collision checks).
"""

from __future__ import annotations

import importlib
from typing import Any

from planner.kinematics import JOINT_NAMES, Palletizer

_LAZY = {
    "plan": "planner.api",
    "METHODS": "planner.api",
    "PlanningProblem": "planner.problem",
    "PlanResult": "planner.problem",
}

__all__ = ["JOINT_NAMES", "METHODS", "Palletizer", "PlanResult", "PlanningProblem", "plan"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")
