"""The one driver interface, after ros2_control's hardware interface.

Lifecycle (what each state means for a servo axis):

- ``UNCONFIGURED``: nothing open.
- ``INACTIVE`` (after ``configure``): connected and readable; servos OFF; ``read`` allowed,
  ``write`` refused.
- ``ACTIVE`` (after ``activate``): servos ON and taking position commands.
- ``deactivate`` stops the axes (hold, then servo OFF) and returns to ``INACTIVE``;
  ``cleanup`` closes everything and may be called twice.

A single run loop calls ``read`` then ``write`` once per control period. Every failure raises
a ``DriverError`` subclass, and the driver is then in a defined safe state (servos stopped or
OFF). Angles are radians, times seconds, in the URDF's joint order.
"""

from __future__ import annotations

import enum
import importlib
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits handed to a driver (the twin reads them from the URDF)."""

    lower_rad: np.ndarray
    upper_rad: np.ndarray
    max_velocity_rad_s: np.ndarray
    max_effort_nm: np.ndarray


@dataclass(frozen=True)
class JointState:
    """One measurement of the arm: positions, and what else the hardware reports."""

    position_rad: np.ndarray
    stamp_s: float
    velocity_rad_s: np.ndarray | None = None
    effort_nm: np.ndarray | None = None
    following_error_rad: np.ndarray | None = None
    in_position: bool | None = None
    # where on the trajectory the drives' own motion is at ``stamp_s`` (a driver that runs
    # whole moves knows when it started them); None: the loop's clock is the reference
    trajectory_time_s: float | None = None
    # how long after the read began the positions are for (a driver that reads the axes one
    # after the other and moves the readings to one instant says which); 0: the read's start
    sampled_after_s: float = 0.0


@dataclass(frozen=True)
class JointCommand:
    """A position target for every joint; ``trajectory_time_s`` is the trajectory time the
    target is for (a driver that runs whole moves schedules them by it)."""

    position_rad: np.ndarray
    velocity_rad_s: np.ndarray | None = None
    trajectory_time_s: float | None = None


class DriverError(RuntimeError):
    """Any driver failure. ``reason`` is a short machine-readable tag for logs and events."""

    reason = "driver_error"


class LifecycleError(DriverError):
    """A call made in the wrong lifecycle state (e.g. ``write`` before ``activate``)."""

    reason = "lifecycle"


class CommandRejected(DriverError):
    """A command outside the joint or speed limits; nothing was sent."""

    reason = "command_rejected"


class NotArmed(DriverError):
    """A write to real drives was attempted without the user arming them."""

    reason = "not_armed"


class LinkLost(DriverError):
    """No (valid) answer from a drive within the timeout."""

    reason = "link_lost"


class DriveAlarm(DriverError):
    """A drive reports an alarm."""

    reason = "drive_alarm"


class FollowingErrorExceeded(DriverError):
    """The measured position lags the command by more than the allowed following error."""

    reason = "following_error"


class ConfigurationError(DriverError):
    """The driver's configuration (profile, port, signal bindings) is incomplete or invalid."""

    reason = "configuration"


@dataclass
class Driver(ABC):
    """Base class holding the lifecycle bookkeeping; subclasses implement the ``_on_*`` hooks."""

    joint_names: tuple[str, ...]
    limits: JointLimits
    state: Lifecycle = field(default=Lifecycle.UNCONFIGURED, init=False)

    kind: str = field(default="abstract", init=False)

    def configure(self) -> None:
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._on_configure()
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        self._require(Lifecycle.INACTIVE, "activate")
        self._on_activate()
        self.state = Lifecycle.ACTIVE

    def read(self, time_s: float, period_s: float) -> JointState:
        if self.state is Lifecycle.UNCONFIGURED:
            raise LifecycleError("read() before configure()")
        return self._on_read(time_s, period_s)

    def write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        self._require(Lifecycle.ACTIVE, "write")
        self.check_command(command)
        self._on_write(command, time_s, period_s)

    def deactivate(self) -> None:
        if self.state is Lifecycle.ACTIVE:
            try:
                self._on_deactivate()
            finally:
                self.state = Lifecycle.INACTIVE

    def cleanup(self) -> None:
        if self.state is Lifecycle.UNCONFIGURED:
            return
        try:
            self.deactivate()
        finally:
            try:
                self._on_cleanup()
            finally:
                self.state = Lifecycle.UNCONFIGURED

    def plan_motion(self, trajectory: Any) -> None:
        """Called once after ``activate``, before the first write, with the trajectory to run
        (a ``planner.trajectory.Trajectory``). A driver that executes whole moves (the Modbus
        driver's segment mode) takes them from it; by default nothing happens."""
        return None

    def preferred_rate_hz(self) -> float | None:
        """The loop rate this driver's link holds, if it knows one (an RTU bus does)."""
        return None

    def link_note(self) -> str | None:
        """One line on the link's timing and mode, to say at start (None: nothing to say)."""
        return None

    def response_s(self) -> float | None:
        """How long after a cycle's read the arm may still be on its way to the set-point
        written then (the link's writes and the drive's ramp), once configured; None: not
        stated (the run loop then allows one control period)."""
        return None

    def max_unwatched_s(self) -> float | None:
        """The longest the arm may run between two samples (a real drive moves on between
        the loop's calls); None: the arm moves only inside them (a simulated arm)."""
        return None

    def check_command(self, command: JointCommand) -> None:
        """Refuse a command outside the joint limits (the last line of defence in the driver)."""
        q = np.asarray(command.position_rad, dtype=float)
        if q.shape != (len(self.joint_names),) or not np.all(np.isfinite(q)):
            raise CommandRejected(
                f"command must be {len(self.joint_names)} finite angles, got {q!r}"
            )
        bad = (q < self.limits.lower_rad - 1e-9) | (q > self.limits.upper_rad + 1e-9)
        if np.any(bad):
            j = int(np.argmax(bad))
            raise CommandRejected(
                f"{self.joint_names[j]} command {np.degrees(q[j]):.3f}° outside "
                f"[{np.degrees(self.limits.lower_rad[j]):.3f}, "
                f"{np.degrees(self.limits.upper_rad[j]):.3f}]°"
            )

    def _require(self, expected: Lifecycle, call: str) -> None:
        if self.state is not expected:
            raise LifecycleError(
                f"{call}() needs state {expected.value}, driver is {self.state.value}"
            )

    @abstractmethod
    def _on_configure(self) -> None: ...

    @abstractmethod
    def _on_activate(self) -> None: ...

    @abstractmethod
    def _on_read(self, time_s: float, period_s: float) -> JointState: ...

    @abstractmethod
    def _on_write(self, command: JointCommand, time_s: float, period_s: float) -> None: ...

    @abstractmethod
    def _on_deactivate(self) -> None: ...

    @abstractmethod
    def _on_cleanup(self) -> None: ...


DRIVER_KINDS: dict[str, str] = {
    "sim": "drivers.sim:SimDriver",
    "modbus": "drivers.modbus:ModbusDriver",
    "mock": "drivers.mock:MockDriver",
}


def make(kind: str, **params: Any) -> Driver:
    """Build a driver by name (a key of ``DRIVER_KINDS``), importing its module only when chosen."""
    try:
        target = DRIVER_KINDS[kind]
    except KeyError:
        raise ConfigurationError(
            f"unknown driver {kind!r}; choose one of {', '.join(DRIVER_KINDS)}"
        ) from None
    module_name, class_name = target.split(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    return cls(**params)


@contextmanager
def session(driver: Driver, *, activate: bool = True) -> Iterator[Driver]:
    """configure (and activate), yield, then deactivate and clean up whatever happened."""
    try:
        driver.configure()
        if activate:
            driver.activate()
        yield driver
    finally:
        driver.cleanup()
