"""Hypothesis strategies shared by the property tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from planner.kinematics import Palletizer


def joint_configs(robot: Palletizer | None = None) -> st.SearchStrategy[np.ndarray]:
    """Joint angles (degrees) anywhere inside the robot's inclusive limits."""
    robot = robot or Palletizer()
    return st.tuples(
        *(
            st.floats(lo, hi, allow_nan=False)
            for lo, hi in zip(robot.lower_deg, robot.upper_deg, strict=True)
        )
    ).map(np.array)
