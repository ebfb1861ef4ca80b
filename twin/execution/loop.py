"""The single run loop: read → check → write at a fixed control period, with the twin watching.

Every cycle reads the driver and hands the *measured* joints to the ``MotionMonitor``
(``twin.execution.safety``): joint limits, the measured step against the speed limits, the
cycle time, a swept whole-arm collision check of the motion since the previous sample (the
twin's mirror ends at the measured pose), the loop's own following error against the
trajectory's profile at the measurement time, and the distance from the checked path. Then it
sends the next set-point through the ``CommandGuard``. A breach, a refused command or a driver
failure (lost link, drive alarm) stops the run: servo stop then servo OFF (the driver's
``deactivate``), events to the sink (``servo_off`` only when the driver confirmed it, else
``servo_off_failed`` with what happened), and a one-line reason in ``RunResult.stopped``. After
the trajectory the loop holds the goal until the arm is in position or a timeout passes.

A late cycle delays the plan: the trajectory's time advances at most (1 + c) · T per cycle (c
the drives' speed margin, ``MonitorLimits.catch_up``), a step the drives still make within one
cycle, so after a gap the next set-point is not one they could reach only axis by axis, off
the checked path. Not when the drives run their own profile (segment mode: the driver reports
where on the trajectory they are, and the plan's time stays the wall time).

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
from twin.execution.safety import (
    CommandGuard,
    CycleFigures,
    MonitorLimits,
    MotionMonitor,
    SafetyStop,
)
from twin.model.world import World

PLAN_SAMPLE_S = 0.05
NO_CYCLE_REASON = "no cycle measured the arm: the run stopped before its first cycle"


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
        *,
        path_deviation_mm: float | None = None,
        time_lag_mm: float | None = None,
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
    """Run-loop limits: the monitor's bounds on the measured arm, the in-position test (per
    joint) and how long the goal is held for it."""

    monitor: MonitorLimits = field(default_factory=MonitorLimits)
    in_position_tol_rad: float = math.radians(0.005)
    settle_timeout_s: float = 3.0


@dataclass
class RunResult:
    """What a run achieved; ``stopped`` is None or the one-line reason of a safety stop.

    ``final_error_mm`` is None when no cycle measured the arm (``final_error_reason`` says why);
    ``servo_off`` is None when the driver confirmed servo OFF, else what happened instead.
    """

    final_error_mm: float | None
    final_error_reason: str | None
    final_position_mm: np.ndarray | None
    target_mm: np.ndarray
    max_tracking_error_mm: float
    max_path_deviation_mm: float
    max_path_deviation_deg: float
    max_time_lag_mm: float
    max_following_error_deg: np.ndarray | None
    min_clearance_mm: float | None
    duration_s: float
    wall_time_s: float
    driver: str
    stopped: str | None
    stop_kind: str | None
    servo_off: str | None
    settled: bool
    cycles: int
    commands_sent: int
    final_joints_deg: np.ndarray | None
    measured_range_deg: np.ndarray | None

    def summary(self) -> dict[str, object]:
        """The fields of ``twin run --json`` that come from the loop."""
        return {
            "final_error_mm": self.final_error_mm,
            "final_error_reason": self.final_error_reason,
            "final_position_mm": self.final_position_mm,
            "target_mm": self.target_mm,
            "max_tracking_error_mm": self.max_tracking_error_mm,
            "max_path_deviation_mm": self.max_path_deviation_mm,
            "max_path_deviation_deg": self.max_path_deviation_deg,
            "max_time_lag_mm": self.max_time_lag_mm,
            "max_following_error_deg": self.max_following_error_deg,
            "min_clearance_mm": self.min_clearance_mm,
            "duration_s": self.duration_s,
            "wall_time_s": self.wall_time_s,
            "driver": self.driver,
            "stopped": self.stopped,
            "stop_kind": self.stop_kind,
            "servo_off": self.servo_off,
            "settled": self.settled,
            "cycles": self.cycles,
            "commands_sent": self.commands_sent,
            "final_joints_deg": self.final_joints_deg,
            "measured_range_deg": self.measured_range_deg,
        }


@dataclass
class _Tally:
    max_tracking_mm: float = 0.0
    max_path_deviation_mm: float = 0.0
    max_path_deviation_deg: float = 0.0
    max_following_deg: np.ndarray | None = None
    min_clearance_mm: float = math.inf
    cycles: int = 0
    last: JointState | None = None
    low_rad: np.ndarray | None = None
    high_rad: np.ndarray | None = None

    def add(self, state: JointState, figures: CycleFigures) -> None:
        q = np.asarray(state.position_rad, dtype=float)
        self.last = state
        self.cycles += 1
        self.max_tracking_mm = max(self.max_tracking_mm, figures.time_lag_mm)
        self.max_path_deviation_mm = max(self.max_path_deviation_mm, figures.path_deviation_mm)
        self.max_path_deviation_deg = max(self.max_path_deviation_deg, figures.path_deviation_deg)
        following = figures.following_deg
        if self.max_following_deg is not None:
            following = np.maximum(self.max_following_deg, following)
        self.max_following_deg = following
        if figures.clearance_mm is not None:
            self.min_clearance_mm = min(self.min_clearance_mm, figures.clearance_mm)
        self.low_rad = q if self.low_rad is None else np.minimum(self.low_rad, q)
        self.high_rad = q if self.high_rad is None else np.maximum(self.high_rad, q)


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
        monitor = MotionMonitor(
            world,
            trajectory,
            period,
            settings.monitor,
            response_s=driver.response_s(),
            max_unwatched_s=driver.max_unwatched_s(),
        )
        driver.activate()
        driver.plan_motion(trajectory)
        t = t0 = clock.now_s()
        if sink is not None:
            send_plan(sink, robot, trajectory, t0)
            sink.event(t0, "activated", driver=driver.kind, armed=guard.armed)
        t = clock.now_s()  # the monitor's first sample after the recording's work, not before
        start_state = driver.read(t, period)
        guard.start_from(start_state.position_rad, t)
        monitor.start(start_state.position_rad, t)
        max_advance_s = (1.0 + settings.monitor.catch_up) * period
        held_s, t_previous = 0.0, t
        while True:
            t = clock.now_s()
            state = driver.read(t, period)
            read_s = clock.now_s() - t
            if state.trajectory_time_s is None:  # set-points, not the drives' own profile
                held_s += max(t - t_previous - max_advance_s, 0.0)
            t_previous = t
            tau = t - t0 - held_s
            sampled_s = t + state.sampled_after_s  # the instant the positions are for
            sampled_tau = tau + state.sampled_after_s
            plan = trajectory.sample(sampled_tau)
            _observe(monitor, state, plan, sampled_s, sampled_tau, read_s, tally, sink)
            if tau >= trajectory.duration_s:
                if _in_position(state, goal, settings):
                    settled = True
                    break
                if tau - trajectory.duration_s > settings.settle_timeout_s:
                    break
            nxt = tau + period  # the set-point is for the next read, one period on
            command = JointCommand(trajectory.sample(nxt), trajectory.velocity(nxt), nxt)
            guard.send(driver, command, t, period)
            monitor.commanded(command.position_rad)
            clock.wait_next()
        if sink is not None:
            sink.event(t, "settled" if settled else "settle_timeout", level="info")
    except SafetyStop as exc:
        stopped = (exc.reason, str(exc))
    except DriverError as exc:
        stopped = (exc.reason, f"{exc.reason}: {exc}")
    finally:
        servo_off = _safe_stop(driver, sink, t, stopped)
    wall_s = time.perf_counter() - wall0
    return _result(
        robot, tally, guard, target_mm, driver.kind, t - t0, wall_s, stopped, settled, servo_off
    )


def _observe(
    monitor: MotionMonitor,
    state: JointState,
    desired_rad: np.ndarray,
    t_s: float,
    tau_s: float,
    read_s: float,
    tally: _Tally,
    sink: RunSink | None,
) -> None:
    """Check the measured arm; the cycle is tallied and recorded before any stop is raised."""

    def record(figures: CycleFigures) -> None:
        tally.add(state, figures)
        if sink is None:
            return
        clearance = math.inf if figures.clearance_mm is None else figures.clearance_mm
        sink.cycle(
            t_s,
            np.asarray(state.position_rad, dtype=float),
            desired_rad,
            state.velocity_rad_s,
            figures.ee_position_mm,
            figures.time_lag_mm,
            clearance,
            path_deviation_mm=figures.path_deviation_mm,
            time_lag_mm=figures.time_lag_mm,
        )

    monitor.observe(state.position_rad, t_s, tau_s, record, read_s, plan_rad=desired_rad)


def _in_position(state: JointState, goal_rad: np.ndarray, settings: LoopSettings) -> bool:
    close = np.all(
        np.abs(np.asarray(state.position_rad) - goal_rad) <= settings.in_position_tol_rad
    )
    return bool(close) and state.in_position is not False


def _safe_stop(
    driver: Driver, sink: RunSink | None, t_s: float, stopped: tuple[str, str] | None
) -> str | None:
    """Servo stop then OFF (deactivate), tell the sink, close the driver.

    Returns None when the driver confirmed servo OFF, else what happened instead (one line).
    """
    if sink is not None and stopped is not None:
        sink.event(t_s, "safety_stop", level="error", reason=stopped[0], message=stopped[1])
    failure: str | None = None
    try:
        driver.deactivate()
    except DriverError as exc:
        failure = str(exc) if exc.reason == "servo_off_failed" else f"servo OFF failed: {exc}"
    finally:
        try:
            driver.cleanup()
        except DriverError as exc:
            failure = failure or f"servo OFF failed: {exc}"
    if sink is not None:
        if failure is None:
            sink.event(t_s, "servo_off", level="info")
        else:
            sink.event(t_s, "servo_off_failed", level="error", message=failure)
    return failure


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
    servo_off: str | None,
) -> RunResult:
    last = tally.last
    target = np.asarray(target_mm, dtype=float)
    q = None if last is None else np.asarray(last.position_rad, dtype=float)
    final = None if q is None else robot.forward(q)
    ranges = None
    if tally.low_rad is not None and tally.high_rad is not None:
        ranges = np.degrees(np.vstack((tally.low_rad, tally.high_rad)))
    return RunResult(
        final_error_mm=None if final is None else float(np.linalg.norm(final - target)),
        final_error_reason=None if final is not None else NO_CYCLE_REASON,
        final_position_mm=final,
        target_mm=target,
        max_tracking_error_mm=tally.max_tracking_mm,
        max_path_deviation_mm=tally.max_path_deviation_mm,
        max_path_deviation_deg=tally.max_path_deviation_deg,
        max_time_lag_mm=tally.max_tracking_mm,
        max_following_error_deg=tally.max_following_deg,
        min_clearance_mm=None if math.isinf(tally.min_clearance_mm) else tally.min_clearance_mm,
        duration_s=duration_s,
        wall_time_s=wall_s,
        driver=driver_kind,
        stopped=None if stopped is None else stopped[1],
        stop_kind=None if stopped is None else stopped[0],
        servo_off=servo_off,
        settled=settled,
        cycles=tally.cycles,
        commands_sent=guard.writes,
        final_joints_deg=None if q is None else np.degrees(q),
        measured_range_deg=ranges,
    )
