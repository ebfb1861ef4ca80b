"""The mock driver: every accepted command becomes the measured state at once, no physics.

For fast tests of the run loop and the recorder, and for checking a plan's timing without a
simulator: ``read`` returns the last commanded position (the initial one before any command),
with zero following error. It keeps the interface's lifecycle and command checks, so the run
loop sees the same refusals as on real drives.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.base import ConfigurationError, Driver, JointCommand, JointState


@dataclass(kw_only=True)
class MockDriver(Driver):
    """Commands copied to state; ``initial_position_rad`` defaults to the middle of the range."""

    initial_position_rad: np.ndarray | None = None

    kind: str = field(default="mock", init=False)

    def __post_init__(self) -> None:
        self._position_rad = np.zeros(len(self.joint_names))
        self._velocity_rad_s: np.ndarray | None = None

    def _on_configure(self) -> None:
        lo, hi = self.limits.lower_rad, self.limits.upper_rad
        q = 0.5 * (lo + hi) if self.initial_position_rad is None else self.initial_position_rad
        q = np.asarray(q, dtype=float)
        if q.shape != lo.shape or np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
            raise ConfigurationError(f"mock driver: initial position {q} outside the joint limits")
        self._position_rad, self._velocity_rad_s = np.clip(q, lo, hi), None

    def _on_activate(self) -> None:
        self._velocity_rad_s = np.zeros_like(self._position_rad)

    def _on_read(self, time_s: float, period_s: float) -> JointState:
        following = None if self._velocity_rad_s is None else np.zeros_like(self._position_rad)
        return JointState(
            position_rad=self._position_rad.copy(),
            stamp_s=time_s,
            velocity_rad_s=None if self._velocity_rad_s is None else self._velocity_rad_s.copy(),
            following_error_rad=following,
            in_position=None if following is None else True,
        )

    def _on_write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        self._position_rad = np.asarray(command.position_rad, dtype=float).copy()
        velocity = command.velocity_rad_s
        self._velocity_rad_s = (
            np.zeros_like(self._position_rad)
            if velocity is None
            else np.asarray(velocity, dtype=float).copy()
        )

    def _on_deactivate(self) -> None:
        self._velocity_rad_s = None

    def _on_cleanup(self) -> None:
        self._velocity_rad_s = None
