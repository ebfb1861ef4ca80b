"""The pre-send check on the command path: nothing leaves for a drive unchecked or unarmed.

Every position command goes through ``CommandGuard.send``: it refuses to write at all unless
the run was armed, then checks the command against the joint limits, the speed limits (the
step from the previous command over the time between them) and the collision model, and only
then hands it to the driver. A refusal raises ``SafetyStop``, which the run loop turns into a
servo stop. ``SafetyStop.reason`` is a short tag for events; its message is one line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Driver, JointCommand
from planner.kinematics import Palletizer
from twin.model.world import CollisionModel, World

# None if the configuration (radians) keeps its clearance, else a one-line description.
Violation = Callable[[np.ndarray], str | None]


class SafetyStop(Exception):
    """A run must stop now; ``reason`` is the short tag, ``str(exc)`` the one-line message."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class ClearanceCheck:
    """Collision questions on a World used only for checking (never the twin's mirror).

    A configuration passes if every link keeps at least ``buffer_mm`` beyond the world's
    margin under ``model``.
    """

    world: World
    model: CollisionModel = "body"
    buffer_mm: float = 0.0

    def violation(self, q_rad: np.ndarray) -> str | None:
        self.world.set_joint_positions(q_rad)
        closest = self.world.min_clearance(self.model)
        if closest is None or closest.clearance_mm >= self.buffer_mm:
            return None
        return (
            f"{closest.link} {closest.clearance_mm:.1f} mm from the margin of {closest.obstacle} "
            f"at {np.round(np.degrees(q_rad), 2).tolist()}°"
        )

    def config_free(self, q_rad: np.ndarray) -> bool:
        return self.violation(q_rad) is None

    def segment_free(self, q_deg: np.ndarray) -> bool:
        """Every row of a (M, 3) degree array passes; stops at the first that does not."""
        return all(self.config_free(q) for q in np.radians(np.atleast_2d(q_deg)))


@dataclass
class CommandGuard:
    """Checks each command before it is written; remembers the last one for the speed check."""

    joint_names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    max_velocity_rad_s: np.ndarray
    collision: Violation | None
    armed: bool
    speed_tolerance: float = 1.05
    limit_tolerance_rad: float = 1e-9
    writes: int = field(default=0, init=False)
    _last_rad: np.ndarray | None = field(default=None, init=False)
    _last_t_s: float = field(default=0.0, init=False)

    @classmethod
    def for_robot(
        cls, robot: Palletizer, collision: Violation | None, *, armed: bool
    ) -> CommandGuard:
        """A guard with the robot description's joint and speed limits."""
        return cls(
            robot.joint_names,
            robot.lower_rad,
            robot.upper_rad,
            np.radians(robot.max_velocity_deg_s),
            collision,
            armed,
        )

    def start_from(self, q_rad: np.ndarray, t_s: float) -> None:
        """Take the measured position at activation as the previous command."""
        self._last_rad = np.asarray(q_rad, dtype=float).copy()
        self._last_t_s = float(t_s)

    def check(self, q_rad: np.ndarray, t_s: float) -> None:
        """Raise SafetyStop if the command breaks a joint limit, a speed limit or the clearance.

        ``t_s`` is the time the command is meant for (the cycle's time plus one period).
        """
        q = np.asarray(q_rad, dtype=float)
        if q.shape != self.lower_rad.shape or not np.all(np.isfinite(q)):
            raise SafetyStop(
                "command_invalid", f"command {q!r} is not {len(self.lower_rad)} angles"
            )
        tol = self.limit_tolerance_rad
        outside = (q < self.lower_rad - tol) | (q > self.upper_rad + tol)
        if np.any(outside):
            j = int(np.argmax(outside))
            raise SafetyStop(
                "command_joint_limit",
                f"{self.joint_names[j]} command {np.degrees(q[j]):.3f}° outside "
                f"[{np.degrees(self.lower_rad[j]):.3f}, {np.degrees(self.upper_rad[j]):.3f}]°",
            )
        if self._last_rad is not None:
            dt = float(t_s) - self._last_t_s
            if dt <= 0.0:
                raise SafetyStop(
                    "command_time",
                    f"command for t = {t_s:.6f} s is not after the previous one "
                    f"(t = {self._last_t_s:.6f} s); refusing a step of undefined speed",
                )
            speed = np.abs(q - self._last_rad) / dt
            too_fast = speed > self.max_velocity_rad_s * self.speed_tolerance
            if np.any(too_fast):
                j = int(np.argmax(too_fast))
                raise SafetyStop(
                    "command_speed",
                    f"{self.joint_names[j]} command step {np.degrees(speed[j]):.1f}°/s over "
                    f"its limit {np.degrees(self.max_velocity_rad_s[j]):.1f}°/s",
                )
        problem = None if self.collision is None else self.collision(q)
        if problem is not None:
            raise SafetyStop("command_collision", f"command refused: {problem}")

    def send(self, driver: Driver, command: JointCommand, t_s: float, period_s: float) -> None:
        """Check, then write: the only way a run loop sends a command to a driver.

        The command written at cycle time ``t_s`` is the set-point for ``t_s + period_s``.
        """
        if not self.armed:
            raise SafetyStop("not_armed", "not armed: refusing to write a command (give --arm)")
        self.check(command.position_rad, t_s + period_s)
        driver.write(command, t_s, period_s)
        self.writes += 1
        self._last_rad = np.asarray(command.position_rad, dtype=float).copy()
        self._last_t_s = float(t_s + period_s)
