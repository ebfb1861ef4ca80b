"""Path planning for the palletizer: kinematics, the joint grid, the flat MDP and the HMDP.

Pure numpy/scipy (OMPL optional, imported lazily): this package imports nothing from
``drivers`` or ``twin``. ``plan``, ``PlanningProblem`` and ``PlanResult`` are loaded on first
use, so importing ``planner.kinematics`` stays light.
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
