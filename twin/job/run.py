"""Run a job: every box's cycle planned against the stack, verified, then executed in one session.

Each motion goes through the same run loop, command guard (whole-arm model with the carried box)
and recorder as ``twin run``; the twin's mirror and the guard's checker are ``JobWorld``s that
grow with the stack and carry the gripped box. The job stops at the first motion that stops (the
reason names the box), or when a box has no path (NoPathError naming the box and what blocks it).
``from_box`` N takes boxes 1..N−1 as placed (a partial pallet) and starts from N.
On the drives every box's cycle is planned and verified before the first motion (their
watchdogs would not wait for a pick's planning between two boxes); on the sim box k+1's is
planned in a worker while box k runs (``twin.job.ahead``). Each starts where the previous one
ends, above the pick, as a box's segments start where the one before ends.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.base import DriverError
from planner.kinematics import Palletizer
from planner.obstacles import Obstacle
from planner.trajectory import Trajectory
from twin.errors import DriverFailure, InputError
from twin.execution.loop import RunSink, SimClock, WallClock, execute
from twin.execution.safety import ClearanceCheck, CommandGuard
from twin.execution.segment_mode import segment_trajectory
from twin.job.ahead import PlannedAhead
from twin.job.cycle import BoxCycle, CyclePlanner, Segment
from twin.job.layout import (
    JobCheck,
    Placement,
    box_obstacle,
    grip_point_mm,
    refuse_unbuildable,
    stack_before,
    up_mm,
)
from twin.job.session import Gripper, HeldDriver, gripper_for
from twin.job.spec import Job
from twin.job.world import JobWorld
from twin.pipeline import RunOptions, armed, make_driver, read_only_check, refuse_unarmed


@dataclass
class BoxResult:
    """One placed (or attempted) box: targets and measurements in mm, times in s."""

    number: int
    layer: int
    index: int
    target_mm: list[float]
    measured_mm: list[float] | None = None
    error_mm: float | None = None
    cycle_time_s: float | None = None
    planning_time_ms: float | None = None
    min_clearance_mm: float | None = None
    bound_s: float = 0.0
    placed: bool = False


@dataclass
class JobReport:
    job: str
    planner: str
    driver: str
    boxes_total: int
    from_box: int
    boxes: list[BoxResult] = field(default_factory=list)
    job_time_s: float = 0.0  # from the first motion (the drives: wall time; the sim: simulated)
    wall_time_s: float = 0.0  # the whole call, planning before the first motion included
    process_cpu_s: float = 0.0  # CPU time of this process meanwhile (not the planning worker's)
    bound_s: float = 0.0
    stopped: str | None = None
    log: str | None = None
    gripper_note: str | None = None  # e.g. its addresses are guesses
    mode: str = "stream"  # segment or stream, chosen as twin run chooses it
    rate_hz: float = 0.0  # the loop's rate: --rate, or less if the bus holds less
    link: str | None = None  # the driver's note on its link (bus time, rate, mode)
    preparation_wall_s: float = 0.0  # planning and verifying, before the first motion
    waited_for_planner_s: float = 0.0  # between motions, for cycles planned meanwhile (sim)
    planner_worker_lost_at: int | None = None  # the box from which this process planned (sim)

    def summary(self) -> dict[str, object]:
        """The ``twin job --json`` object."""
        placed = [b for b in self.boxes if b.placed]
        cycles = [b.cycle_time_s for b in placed if b.cycle_time_s is not None]
        plans = [b.planning_time_ms for b in self.boxes if b.planning_time_ms is not None]
        errors = [b.error_mm for b in placed if b.error_mm is not None]
        clear = [b.min_clearance_mm for b in self.boxes if b.min_clearance_mm is not None]
        return {
            "job": self.job,
            "planner": self.planner,
            "driver": self.driver,
            "boxes_total": self.boxes_total,
            "from_box": self.from_box,
            "boxes_placed": len(placed),
            "job_time_s": self.job_time_s,
            "wall_time_s": self.wall_time_s,
            "preparation_wall_s": self.preparation_wall_s,
            "waited_for_planner_s": self.waited_for_planner_s,
            "planner_worker_lost_at": self.planner_worker_lost_at,
            "real_time_factor": self.job_time_s / self.wall_time_s if self.wall_time_s else None,
            "process_cpu_s": self.process_cpu_s,
            # simulated time per CPU second of this process: the real-time factor on a core of
            # its own (the sim; the planning worker on another), however loaded the machine is
            "cpu_real_time_factor": (
                self.job_time_s / self.process_cpu_s
                if self.driver == "sim" and self.process_cpu_s
                else None
            ),
            "cycle_time_s_mean": float(np.mean(cycles)) if cycles else None,
            "cycle_time_s_max": max(cycles) if cycles else None,
            "picks_per_hour": 3600.0 * len(placed) / self.job_time_s if placed else None,
            "planning_time_ms_median": float(np.median(plans)) if plans else None,
            "planning_time_ms_max": max(plans) if plans else None,
            "max_placement_error_mm": max(errors) if errors else None,
            "min_clearance_mm": min(clear) if clear else None,
            "time_over_bound": self.job_time_s / self.bound_s if self.bound_s else None,
            "stopped": self.stopped,
            "log": self.log,
            "gripper_note": self.gripper_note,
            "mode": self.mode,
            "rate_hz": self.rate_hz,
            "link": self.link,
            "boxes": [vars(b) for b in self.boxes],
        }


@dataclass(frozen=True)
class _Cell:
    """What ``make_driver`` needs of a scenario: the robot and where the sim arm starts."""

    robot: Palletizer
    start_deg: np.ndarray


Progress = Callable[[BoxResult], None]


class JobSink(RunSink, Protocol):
    """A run sink that also takes the stack (``/obstacles``) and the job's own events."""

    def obstacles(self, t_s: float, obstacles: tuple[Obstacle, ...]) -> None: ...

    def job_event(self, t_s: float, kind: str, **fields: object) -> None: ...


def run_job(
    job: Job,
    options: RunOptions,
    *,
    from_box: int = 1,
    sink: JobSink | None = None,
    progress: Progress | None = None,
    check: JobCheck | None = None,
    plan_ahead: bool | None = None,
) -> JobReport:
    """Build the pallet from box ``from_box`` on (raises NoPathError, DriverFailure...).

    ``check``: the job's check if the caller has run it already (else it is run here).
    ``plan_ahead=False``: every cycle before the first motion, on the sim too (on the drives
    always: their watchdogs must not wait on the planner; the sim at simulated time plans box
    k+1 in a worker while box k runs).
    """
    plan = refuse_unbuildable(job, check).placements
    if not 1 <= from_box <= len(plan):
        raise InputError(f"--from-box {from_box} is outside [1, {len(plan)}]")
    cycles = CyclePlanner(job, plan, options.planner, options.seed)
    start = np.array(job.home_deg) if job.home_deg is not None else cycles.above_pick_deg
    report = JobReport(job.name, options.planner, options.driver, len(plan), from_box)
    cell = _Cell(job.robot, start)
    try:  # the execution mode as twin run chooses it: from the link, in a read-only session
        measured_rad, report.mode = read_only_check(options, cell)  # type: ignore[assignment]
    except DriverError as exc:
        raise DriverFailure(f"{options.driver} driver: {exc}") from None
    refuse_unarmed(options, measured_rad)
    inner = make_driver(options, cell, report.mode)  # type: ignore[arg-type]
    report.rate_hz = min(options.rate_hz, inner.preferred_rate_hz() or options.rate_hz)
    report.link = inner.link_note()
    period = 1.0 / report.rate_hz
    realtime = options.driver != "sim" or options.gui
    clock = WallClock(period) if realtime else SimClock(period, speed=options.speed)
    driver = HeldDriver(inner)
    gripper = gripper_for(inner, job)
    arm = _Arm(driver, gripper, period, report.mode == "segment")
    report.gripper_note = gripper.note
    standing = stack_before(job, plan, from_box)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with (
        JobWorld(job.robot, standing, job.margin_mm, gui=options.gui) as mirror,
        JobWorld(job.robot, standing, job.margin_mm) as checker,
    ):
        worlds = (mirror, checker)
        guard = CommandGuard.for_robot(
            job.robot, ClearanceCheck(checker, "body").violation, armed=armed(options)
        )
        if sink is not None:
            sink.job_event(
                clock.now_s(), "job_started", job=job.name, from_box=from_box, boxes_total=len(plan)
            )
            if report.link is not None:
                note = report.link
                sink.event(0.0, "link", message=note, mode=report.mode, rate_hz=report.rate_hz)
        t_first_s = clock.now_s()
        try:
            driver.configure()
            q = np.degrees(driver.read(clock.now_s(), period).position_rad)
            t_plan = time.perf_counter()
            boxes = plan[from_box - 1 :]
            # the drives' watchdogs must not wait on the planner: there, every cycle first
            worker = not realtime and plan_ahead is not False
            with PlannedAhead(cycles, boxes, q, worker=worker) as ahead:
                report.preparation_wall_s = time.perf_counter() - t_plan
                t_first_s = clock.now_s()  # the job's time counts from its first motion
                loop = _Loop(arm, worlds, guard, clock, sink)
                _run_boxes(job, plan, ahead, loop, report, progress)
                report.waited_for_planner_s = ahead.waited_s
                report.planner_worker_lost_at = ahead.worker_lost_at
        finally:
            driver.end()
    report.job_time_s = clock.now_s() - t_first_s
    report.wall_time_s = time.perf_counter() - wall0
    report.process_cpu_s = time.process_time() - cpu0
    report.bound_s = sum(b.bound_s for b in report.boxes)
    if sink is not None:
        sink.job_event(
            clock.now_s(),
            "job_finished" if report.stopped is None else "job_stopped",
            boxes_placed=sum(b.placed for b in report.boxes),
            stopped=report.stopped,
        )
    return report


@dataclass(frozen=True)
class _Loop:
    """What every motion of the job runs through: the arm, the twin's worlds (the mirror
    first, then the guard's), the command guard, the clock and the recording."""

    arm: _Arm
    worlds: tuple[JobWorld, ...]
    guard: CommandGuard
    clock: SimClock | WallClock
    sink: JobSink | None


def _run_boxes(
    job: Job,
    plan: list[Placement],
    cycles: Iterable[BoxCycle],
    loop: _Loop,
    report: JobReport,
    progress: Progress | None,
) -> None:
    """Each box's cycle in turn, the stack grown after each; up to the first stop."""
    worlds, clock, sink = loop.worlds, loop.clock, loop.sink
    for cycle in cycles:
        p = cycle.placement
        for w in worlds:
            w.sync(stack_before(job, plan, p.number))
        box = _run_box(job, cycle, loop, report)
        report.boxes.append(box)
        if progress is not None:
            progress(box)
        if report.stopped is not None:
            return
        for w in worlds:
            w.add_obstacle(box_obstacle(job, p))
        if sink is not None:
            sink.obstacles(clock.now_s(), worlds[0].obstacles)


@dataclass(frozen=True)
class _Arm:
    """The job's driver session and its gripper, and the period to read the drives at."""

    driver: HeldDriver
    gripper: Gripper
    period_s: float
    segment_mode: bool = False

    def motion(self, segment: Segment, robot: Palletizer) -> Trajectory:
        """The trajectory to execute: in segment mode the one the drives run (at rest at each
        of the segment's own verified waypoints, a period's dwell at corners:
        ``twin.execution.segment_mode``), at the segment's speed."""
        if not self.segment_mode:
            return segment.trajectory
        return segment_trajectory(
            segment.trajectory,
            segment.path_deg,
            np.radians(robot.max_velocity_deg_s) * segment.speed_scale,
            np.radians(robot.max_acceleration_deg_s2),
            self.period_s,
        )

    def signal(self, close: bool, clock: SimClock | WallClock) -> str | None:
        """Close or open the gripper; None, or why it failed (the drives were read meanwhile)."""

        def keep_alive() -> object:
            return self.driver.read(clock.now_s(), self.period_s)

        try:
            (self.gripper.grip if close else self.gripper.release)(keep_alive)
        except DriverError as exc:
            return f"{'grip' if close else 'release'}: {exc}"
        return None

    def lost_box(self) -> str | None:
        """After a motion with the box: None while the gripper still holds it (measured), else
        why the job must stop (the box fell somewhere on the motion just made)."""
        try:
            if self.gripper.holding():
                return None
        except DriverError as exc:
            return f"gripper not read after the motion: {exc}"
        return "box lost: the gripper no longer holds it (vacuum gone during the motion)"


def _run_box(job: Job, cycle: BoxCycle, loop: _Loop, report: JobReport) -> BoxResult:
    """One box's cycle through the loop: its motions, the grip and the release, checked."""
    arm, worlds, guard, clock, sink = loop.arm, loop.worlds, loop.guard, loop.clock, loop.sink
    p = cycle.placement
    target = grip_point_mm(job, np.array(p.center_mm))
    box = BoxResult(
        p.number,
        p.layer,
        p.index,
        [float(v) for v in p.center_mm],
        planning_time_ms=1000.0 * cycle.planning_time_s,
        bound_s=sum(s.bound_s for s in cycle.segments),
    )
    t_start = clock.now_s()
    clearance = math.inf
    for k, seg in enumerate(cycle.segments):
        for w in worlds:
            if seg.carrying:
                w.grip(job.payload, seg.rest_on)
            else:
                w.release()
        end_mm = job.robot.forward(seg.trajectory.goal_rad)
        motion = arm.motion(seg, job.robot)
        result = execute(arm.driver, motion, worlds[0], guard, clock, end_mm, sink=sink)
        if result.min_clearance_mm is not None:
            clearance = min(clearance, result.min_clearance_mm)
        if result.stopped is not None:
            report.stopped = f"{p.label}, {seg.name}: {result.stopped}"
            break
        lost = seg.carrying and k > cycle.grip_after and arm.lost_box()
        if lost:
            report.stopped = f"{p.label}, {seg.name}: {lost}"
            break
        if k == cycle.grip_after:
            failed = arm.signal(True, clock)
            if failed is not None:
                report.stopped = f"{p.label}, {failed}"
                break
            if sink is not None:
                sink.job_event(clock.now_s(), "picked", box=p.number, layer=p.layer, index=p.index)
        if k == cycle.release_after:
            measured = job.robot.forward(np.radians(result.final_joints_deg))
            centre = measured - up_mm(job.hang_mm + job.box_size_mm[2] / 2.0)
            failed = arm.signal(False, clock)
            if failed is not None:
                report.stopped = f"{p.label}, {failed}"
                break
            box.measured_mm = [float(v) for v in centre]
            box.error_mm = float(np.linalg.norm(measured - target))
            box.placed = True
            if sink is not None:
                sink.job_event(
                    clock.now_s(),
                    "placed",
                    box=p.number,
                    layer=p.layer,
                    index=p.index,
                    target_mm=box.target_mm,
                    measured_mm=box.measured_mm,
                    error_mm=box.error_mm,
                )
    box.min_clearance_mm = None if math.isinf(clearance) else clearance
    if report.stopped is None:
        box.cycle_time_s = clock.now_s() - t_start
    if sink is not None:
        sink.job_event(clock.now_s(), "box", **vars(box))
    return box
