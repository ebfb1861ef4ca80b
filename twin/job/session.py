"""One driver session for a whole job, shared by the run loop's motions, and the gripper.

The run loop (``twin.execution.loop.execute``) configures, activates, stops and cleans up the
driver around each trajectory. A job runs many motions in one session: ``HeldDriver`` passes the
first configure/activate through and holds the drives between motions; the job ends the session
itself (``end``) when it finishes or a motion stops (a stop's servo OFF follows at once).

The gripper is a signal: on the sim the box hangs from the tool in PyBullet (its weight on the
arm); on other drivers there is no gripper output here yet and ``grip`` refuses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.base import Driver, JointCommand, JointState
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


def require_gripper(driver: Driver) -> None:
    """Refuse, before anything moves, a driver with no gripper output."""
    if not hasattr(driver, "attach_payload"):
        raise DriverFailure(f"the {driver.kind} driver has no gripper output")


def grip(driver: Driver, job: Job) -> None:
    """Close the gripper on the job's box."""
    require_gripper(driver)
    attach = driver.attach_payload  # type: ignore[attr-defined]
    size_m = tuple(v / 1000.0 for v in job.box_size_mm)
    attach(size_m, job.hang_mm / 1000.0, job.box_mass_kg)


def release(driver: Driver) -> None:
    """Open the gripper."""
    release_payload = getattr(driver, "release_payload", None)
    if release_payload is not None:
        release_payload()
