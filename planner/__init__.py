"""Path planning for the palletizer: kinematics, the joint grid, the flat MDP and the HMDP.

Pure numpy/scipy: this package imports nothing from ``drivers`` or ``twin``.
"""

from planner.kinematics import JOINT_NAMES, Palletizer

__all__ = ["JOINT_NAMES", "Palletizer"]
