"""The single run loop: read → update → write at a fixed control period, with the twin watching.

Every cycle reads the driver, mirrors the measured joints into the twin's ``World`` (hardware
in the loop) and asks it for the whole-arm clearance of the *measured* arm (margin included),
samples the trajectory, checks the following error, and sends the next set-point through the
``CommandGuard``. A lost link, a drive alarm, a following error over its limit, a collision
seen by the twin or a refused command stops the run: servo stop then servo OFF (the driver's
``deactivate``), an event to the sink, and a one-line reason in ``RunResult.stopped``. After
the trajectory the loop holds the goal until the arm is in position or a timeout passes.

Time: ``SimClock`` runs as fast as the physics (simulated time), ``WallClock`` paces cycles on
the monotonic clock (real drives, or the GUI). The sink (recording) follows docs/CONTRACTS.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.base import Driver, DriverError, JointCommand, JointState
from planner.kinematics import Palletizer
from planner.trajectory import Trajectory
from twin.execution.safety import CommandGuard, SafetyStop
from twin.model.world import World

PLAN_SAMPLE_S = 0.05


class RunSink(Protocol):
    """Receives the run as it happens (the recorder implements it)."""

    def plan(
        self, t_s: float, path_deg: np.ndarray, times_s: np.ndarray, ee_path_mm: np.ndarray
    ) -> None: ...

    def cycle(
        self,
        t_s: float,
        measured_rad: np.ndarray,
        commanded_rad: np.ndarray,
        velocity_rad_s: np.ndarray | None,
        ee_position_mm: np.ndarray,
        tracking_error_mm: float,
        clearance_mm: float,
    ) -> None: ...

    def event(self, t_s: float, kind: str, level: str = "info", **fields: object) -> None: ...

    def close(self) -> None: ...


class Clock(Protocol):
    period_s: float

    def now_s(self) -> float: ...

    def wait_next(self) -> None: ...


@dataclass
class SimClock:
    """Simulated time: cycle k is at k·period, and waiting costs nothing; with ``speed``,
    cycle k waits until k·period/speed of wall time has passed (a sim run to watch live)."""

    period_s: float
    cycle: int = 0
    speed: float | None = None
    _wall0: float = field(default_factory=time.monotonic)

    def now_s(self) -> float:
        return self.cycle * self.period_s

    def wait_next(self) -> None:
        self.cycle += 1
        if self.speed is not None:
            delay_s = self._wall0 + self.cycle * self.period_s / self.speed - time.monotonic()
            if delay_s > 0:
                time.sleep(delay_s)


@dataclass
class WallClock:
    """Monotonic wall time since start; sleeps to the next period, skipping missed ones."""

    period_s: float
    _t0: float = field(default_factory=time.monotonic)
    _next: float = 0.0

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def wait_next(self) -> None:
        self._next += self.period_s
        now = self.now_s()
        if now < self._next:
            time.sleep(self._next - now)
        else:
            self._next = now


@dataclass(frozen=True)
class LoopSettings:
    """Run-loop limits. The following error is per joint; the in-position test too."""

    following_error_limit_rad: float = math.radians(3.0)
    in_position_tol_rad: float = math.radians(0.005)
    settle_timeout_s: float = 3.0


@dataclass
class RunResult:
    """What a run achieved; ``stopped`` is None or the one-line reason of a safety stop."""

    final_error_mm: float
    final_position_mm: np.ndarray
    target_mm: np.ndarray
    max_tracking_error_mm: float
    min_clearance_mm: float | None
    duration_s: float
    wall_time_s: float
    driver: str
    stopped: str | None
    stop_kind: str | None
    settled: bool
    cycles: int
    commands_sent: int
    final_joints_deg: np.ndarray

    def summary(self) -> dict[str, object]:
        """The fields of ``twin run --json`` that come from the loop."""
        return {
            "final_error_mm": self.final_error_mm,
            "final_position_mm": self.final_position_mm,
            "target_mm": self.target_mm,
            "max_tracking_error_mm": self.max_tracking_error_mm,
            "min_clearance_mm": self.min_clearance_mm,
            "duration_s": self.duration_s,
            "wall_time_s": self.wall_time_s,
            "driver": self.driver,
            "stopped": self.stopped,
            "stop_kind": self.stop_kind,
            "settled": self.settled,
            "cycles": self.cycles,
            "commands_sent": self.commands_sent,
            "final_joints_deg": self.final_joints_deg,
        }


@dataclass
class _Tally:
    max_tracking_mm: float = 0.0
    min_clearance_mm: float = math.inf
    cycles: int = 0
    last: JointState | None = None


def send_plan(sink: RunSink, robot: Palletizer, trajectory: Trajectory, t_s: float) -> None:
    """Give the sink the planned trajectory, sampled every PLAN_SAMPLE_S and at the end."""
    times = np.append(np.arange(0.0, trajectory.duration_s, PLAN_SAMPLE_S), trajectory.duration_s)
    q = trajectory.sample(times)
    sink.plan(t_s, np.degrees(q), times, robot.forward(q))


def execute(
    driver: Driver,
    trajectory: Trajectory,
    world: World,
    guard: CommandGuard,
    clock: Clock,
    target_mm: np.ndarray,
    *,
    settings: LoopSettings | None = None,
    sink: RunSink | None = None,
) -> RunResult:
    """Configure and activate ``driver``, run ``trajectory`` on it, stop safely, clean up.

    The trajectory's time 0 is the first cycle. The world is the twin's mirror (its margin is
    the monitor's margin); ``guard`` checks and sends every command.
    """
    settings = settings or LoopSettings()
    robot = world.robot
    tally = _Tally()
    wall0 = time.perf_counter()
    stopped: tuple[str, str] | None = None
    settled = False
    period = clock.period_s
    goal = trajectory.goal_rad
    t = t0 = clock.now_s()
    try:
        driver.configure()
        driver.activate()
        t = t0 = clock.now_s()
        start_state = driver.read(t, period)
        guard.start_from(start_state.position_rad, t)
        last_sent = start_state.position_rad
        if sink is not None:
            send_plan(sink, robot, trajectory, t)
            sink.event(t, "activated", driver=driver.kind, armed=guard.armed)
        while True:
            t = clock.now_s()
            tau = t - t0
            state = driver.read(t, period)
            _observe(state, trajectory.sample(tau), world, tally, sink, t)
            _check_following(state, last_sent, settings, driver.joint_names)
            if tau >= trajectory.duration_s:
                if _in_position(state, goal, settings):
                    settled = True
                    break
                if tau - trajectory.duration_s > settings.settle_timeout_s:
                    break
            nxt = tau + period  # the set-point is for the next read, one period on
            command = JointCommand(trajectory.sample(nxt), trajectory.velocity(nxt))
            guard.send(driver, command, t, period)
            last_sent = command.position_rad
            clock.wait_next()
        if sink is not None:
            sink.event(t, "settled" if settled else "settle_timeout", level="info")
    except SafetyStop as exc:
        stopped = (exc.reason, str(exc))
    except DriverError as exc:
        stopped = (exc.reason, f"{exc.reason}: {exc}")
    finally:
        _safe_stop(driver, sink, t, stopped)
    wall_s = time.perf_counter() - wall0
    return _result(robot, tally, guard, target_mm, driver.kind, t - t0, wall_s, stopped, settled)


def _observe(
    state: JointState,
    desired_rad: np.ndarray,
    world: World,
    tally: _Tally,
    sink: RunSink | None,
    t_s: float,
) -> None:
    """Mirror the measured arm into the twin, tally and report the cycle, and stop if the twin
    sees the measured arm inside an obstacle's margin (whole-arm model)."""
    robot = world.robot
    tally.last = state
    tally.cycles += 1
    q = np.asarray(state.position_rad, dtype=float)
    world.set_joint_positions(q)
    closest = world.min_clearance("body")
    clearance = closest.clearance_mm if closest is not None else math.inf
    tally.min_clearance_mm = min(tally.min_clearance_mm, clearance)
    ee = robot.forward(q)
    tracking = float(np.linalg.norm(robot.forward(desired_rad) - ee))
    tally.max_tracking_mm = max(tally.max_tracking_mm, tracking)
    if sink is not None:
        sink.cycle(t_s, q, desired_rad, state.velocity_rad_s, ee, tracking, clearance)
    if closest is not None and clearance < 0.0:
        raise SafetyStop(
            "collision",
            f"twin sees {closest.link} {-clearance:.1f} mm inside the margin of {closest.obstacle}",
        )


def _check_following(
    state: JointState, last_sent: np.ndarray, settings: LoopSettings, names: tuple[str, ...]
) -> None:
    """The drive's own following error if it reports one, else command minus measurement."""
    if state.following_error_rad is not None:
        error = np.abs(np.asarray(state.following_error_rad, dtype=float))
    else:
        error = np.abs(np.asarray(last_sent) - np.asarray(state.position_rad))
    over = error > settings.following_error_limit_rad
    if np.any(over):
        j = int(np.argmax(over))
        raise SafetyStop(
            "following_error",
            f"{names[j]} following error {math.degrees(error[j]):.2f}° over the limit "
            f"{math.degrees(settings.following_error_limit_rad):.2f}°",
        )


def _in_position(state: JointState, goal_rad: np.ndarray, settings: LoopSettings) -> bool:
    close = np.all(
        np.abs(np.asarray(state.position_rad) - goal_rad) <= settings.in_position_tol_rad
    )
    return bool(close) and state.in_position is not False


def _safe_stop(
    driver: Driver, sink: RunSink | None, t_s: float, stopped: tuple[str, str] | None
) -> None:
    """Servo stop then OFF (deactivate), tell the sink, and close the driver."""
    try:
        try:
            driver.deactivate()
        finally:
            if sink is not None:
                if stopped is not None:
                    sink.event(
                        t_s, "safety_stop", level="error", reason=stopped[0], message=stopped[1]
                    )
                sink.event(t_s, "servo_off", level="info")
    except DriverError as exc:
        if sink is not None:
            sink.event(t_s, "deactivate_failed", level="error", message=str(exc))
    finally:
        driver.cleanup()


def _result(
    robot: Palletizer,
    tally: _Tally,
    guard: CommandGuard,
    target_mm: np.ndarray,
    driver_kind: str,
    duration_s: float,
    wall_s: float,
    stopped: tuple[str, str] | None,
    settled: bool,
) -> RunResult:
    last = tally.last
    q = np.full(3, np.nan) if last is None else np.asarray(last.position_rad, dtype=float)
    final = robot.forward(q)
    return RunResult(
        final_error_mm=float(np.linalg.norm(final - target_mm)),
        final_position_mm=final,
        target_mm=np.asarray(target_mm, dtype=float),
        max_tracking_error_mm=tally.max_tracking_mm,
        min_clearance_mm=None if math.isinf(tally.min_clearance_mm) else tally.min_clearance_mm,
        duration_s=duration_s,
        wall_time_s=wall_s,
        driver=driver_kind,
        stopped=None if stopped is None else stopped[1],
        stop_kind=None if stopped is None else stopped[0],
        settled=settled,
        cycles=tally.cycles,
        commands_sent=guard.writes,
        final_joints_deg=np.degrees(q),
    )
