"""One driver session for a whole job, shared by the run loop's motions, and the gripper.

The run loop (``twin.execution.loop.execute``) configures, activates, stops and cleans up the
driver around each trajectory. A job runs many motions in one session: ``HeldDriver`` passes the
first configure/activate through and holds the drives between motions; the job ends the session
itself (``end``) when it finishes or a motion stops (a stop's servo OFF follows at once).

The gripper is a signal: on the sim the box hangs from the tool in PyBullet (its weight on the
arm); on the drives it is the valve coil of the commissioned I/O station, and the job waits for
the vacuum-present input before it lifts (``drivers.modbus_gripper``); other drivers have none
and are refused before anything moves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from drivers.base import ConfigurationError, Driver, JointCommand, JointState
from planner.trajectory import Trajectory
from twin.errors import DriverFailure
from twin.job.spec import Job


@dataclass
class HeldDriver:
    """A Driver for the run loop whose lifecycle spans several motions."""

    inner: Driver
    _configured: bool = field(default=False, init=False)
    _active: bool = field(default=False, init=False)

    @property
    def kind(self) -> str:
        return self.inner.kind

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.inner.joint_names

    def configure(self) -> None:
        if not self._configured:
            self.inner.configure()
            self._configured = True

    def activate(self) -> None:
        if not self._active:
            self.inner.activate()
            self._active = True

    def plan_motion(self, trajectory: Trajectory) -> None:
        self.inner.plan_motion(trajectory)

    def read(self, time_s: float, period_s: float) -> JointState:
        return self.inner.read(time_s, period_s)

    def write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        self.inner.write(command, time_s, period_s)

    def response_s(self) -> float | None:
        return self.inner.response_s()

    def max_unwatched_s(self) -> float | None:
        return self.inner.max_unwatched_s()

    def deactivate(self) -> None:
        """Between motions the drives hold their last set-point; ``end`` stops them."""

    def cleanup(self) -> None:
        """Kept open for the next motion; ``end`` closes it."""

    def end(self) -> None:
        """Servo stop and OFF, then close (the job is over or stopped)."""
        try:
            if self._active:
                self.inner.deactivate()
        finally:
            self._active = False
            self._configured = False
            self.inner.cleanup()


class Gripper(Protocol):
    """The job's gripper: ``grip`` returns once the box is held, ``release`` once it is let
    go; ``keep_alive`` is called while they wait (it reads the drives); ``holding`` says
    whether the box is still held, as measured (a vacuum lost in transfer drops the box)."""

    note: str | None

    def grip(self, keep_alive: Callable[[], object]) -> float: ...

    def release(self, keep_alive: Callable[[], object]) -> float: ...

    def holding(self) -> bool: ...


@dataclass
class PayloadGripper:
    """The sim's gripper: the box hangs from the tool in PyBullet (its weight on the arm)."""

    driver: Driver
    job: Job
    note: str | None = None

    def grip(self, keep_alive: Callable[[], object]) -> float:
        size_m = tuple(v / 1000.0 for v in self.job.box_size_mm)
        attach = self.driver.attach_payload  # type: ignore[attr-defined]
        attach(size_m, self.job.hang_mm / 1000.0, self.job.box_mass_kg)
        return 0.0

    def release(self, keep_alive: Callable[[], object]) -> float:
        self.driver.release_payload()  # type: ignore[attr-defined]
        return 0.0

    def holding(self) -> bool:
        """Always: the sim's box is a fixed attachment to the tool, it cannot slip off."""
        return True


def gripper_for(driver: Driver, job: Job) -> Gripper:
    """The driver's gripper; refuses, before anything moves, a driver without one (DriverFailure
    naming what is missing)."""
    if hasattr(driver, "attach_payload"):
        return PayloadGripper(driver, job)
    if driver.kind == "modbus":
        from drivers.modbus import ModbusDriver
        from drivers.modbus_gripper import ModbusGripper, load_gripper

        assert isinstance(driver, ModbusDriver)
        try:
            return ModbusGripper(driver, load_gripper(driver.binding.commissioning.path))
        except ConfigurationError as exc:
            raise DriverFailure(f"the gripper is not bound: {exc}") from None
    raise DriverFailure(f"the {driver.kind} driver has no gripper output")
