"""The pipeline as a library: scenario → plan → trajectory → guard → driver → run loop → report.

Order of ``run_scenario``: build the driver and read where the arm is (read-only: nothing is
written); without ``arm`` on real drives stop there. Then plan from the scenario's start, prepend
the move from the measured position if the arm is elsewhere, retime the path (shortcuts verified
against the scenario's collision model, with a clearance buffer when one fits, and never more
than 1 % longer for the end effector than the planned part they replace, so the executed path
keeps the plan's shape), and run it with the command guard (whole-arm model) and the twin's
monitor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from drivers.base import Driver, JointLimits
    from planner.kinematics import Palletizer
    from planner.problem import PlanResult
    from planner.trajectory import Trajectory
    from twin.execution.loop import RunSink
    from twin.model.scenario import Scenario
    from twin.model.world import CollisionModel, World

PLANNERS = ("hmdp", "mdp", "astar", "rrtconnect")
SHORTCUT_BUFFER_MM = 10.0
START_TOL_DEG = 0.01
# A joint standing on its limit may read this far past it (encoder noise, quantisation); the
# run then starts from the limit itself.
MEASUREMENT_TOL_DEG = 0.1
MAX_PHYSICS_STEP_HZ = 240.0  # the sim's physics step: at most 1/240 s, a whole number per period


@dataclass(frozen=True)
class RunOptions:
    """Everything ``twin run`` takes besides the scenario."""

    planner: str = "hmdp"
    collision: str | None = None
    driver: str = "sim"
    host: str | None = None
    port: int = 5020
    serial: str | None = None
    baud: int = 38400
    parity: str | None = None
    profile: Path | None = None
    commissioning: Path | None = None
    arm: bool = False
    gui: bool = False
    seed: int = 0
    rate_hz: float = 60.0
    servo_noise_deg: float = 0.0
    servo_lag_ms: float = 0.0
    resolution_deg: float = 1.0
    speed: float | None = None  # a sim run paced at this multiple of real time (live view)


def run_scenario(
    scenario: Scenario, options: RunOptions, sink: RunSink | None = None
) -> dict[str, object]:
    """Plan and execute one scenario; returns the ``--json`` report (raises a TwinError)."""
    from drivers.base import DriverError
    from twin.errors import DriverFailure, InputError
    from twin.execution.loop import SimClock, WallClock, execute
    from twin.execution.safety import ClearanceCheck, CommandGuard
    from twin.model.world import World

    robot = scenario.robot
    try:
        measured_rad = read_only_check(options, scenario)
    except DriverError as exc:
        raise DriverFailure(f"{options.driver} driver: {exc}") from None
    if options.driver == "modbus" and not options.arm:
        deg = ", ".join(f"{d:.3f}" for d in np.degrees(measured_rad))
        raise InputError(
            f"not armed: read-only check passed (measured joints {deg}°); "
            "refusing to move without --arm"
        )
    plan = plan_path(scenario, options)
    if sink is not None:  # logged (and flushed) now, so a crashed run still has them
        sink.event(
            0.0,
            "planned",
            planner=plan.planner,
            planning_time_s=plan.planning_time_s,
            path_cost_mm=plan.path_cost_mm,
        )
    collision = options.collision or scenario.collision
    obstacles, margin = scenario.obstacles, scenario.margin_mm
    with (
        World(robot, obstacles, margin, gui=options.gui) as mirror,
        World(robot, obstacles, margin) as checker,
    ):
        trajectory = build_trajectory(plan.path_deg, measured_rad, robot, checker, collision)
        guard = CommandGuard.for_robot(
            robot,
            ClearanceCheck(checker, "body").violation,
            armed=options.driver == "sim" or options.arm,
        )
        period = 1.0 / options.rate_hz
        realtime = options.driver != "sim" or options.gui
        clock = WallClock(period) if realtime else SimClock(period, speed=options.speed)
        driver = make_driver(options, scenario)
        result = execute(driver, trajectory, mirror, guard, clock, scenario.goal_mm, sink=sink)
    report = result.summary()
    report.update(
        scenario=scenario.name,
        planner=plan.planner,
        collision=collision,
        planning_time_s=plan.planning_time_s,
        path_cost_mm=plan.path_cost_mm,
        trajectory_duration_s=trajectory.duration_s,
        waypoints_deg=np.degrees(trajectory.waypoints_rad),
        rate_hz=options.rate_hz,
        log=None,
    )
    return report


def build_trajectory(
    path_deg: np.ndarray,
    measured_rad: np.ndarray,
    robot: Palletizer,
    checker: World,
    collision: CollisionModel,
) -> Trajectory:
    """Retime the plan, starting from the measured pose (approaching the start if need be).

    Shortcuts and blends are checked under the plan's collision model, first with a clearance
    buffer and, if the plan itself runs closer than that, without. No trajectory: exit 3.
    """
    from planner.trajectory import TrajectoryError, retime
    from twin.errors import NoPathError
    from twin.execution.safety import ClearanceCheck

    measured_deg = np.degrees(measured_rad)
    path, rest_at = path_deg, ()
    if np.max(np.abs(measured_deg - path_deg[0])) > START_TOL_DEG:
        path, rest_at = np.vstack((measured_deg, path_deg)), (1,)
    v_max = np.radians(robot.max_velocity_deg_s)
    a_max = np.radians(robot.max_acceleration_deg_s2)
    reason = ""
    for buffer_mm in (SHORTCUT_BUFFER_MM, 0.0):
        check = ClearanceCheck(checker, collision, buffer_mm)
        try:
            return retime(
                path,
                v_max,
                a_max,
                check.segment_free,
                path_length=ee_path_length(robot),
                rest_at=rest_at,
            )
        except TrajectoryError as exc:
            reason = str(exc)
    raise NoPathError(f"no executable path: {reason}")


def ee_path_length(robot: Palletizer) -> Callable[[np.ndarray], float]:
    """The planner's cost: end-effector path length (mm) of a (M, 3) degree polyline."""

    def length(q_deg: np.ndarray) -> float:
        points = robot.forward_deg(q_deg)
        return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))

    return length


def plan_path(scenario: Scenario, options: RunOptions) -> PlanResult:
    """Run the chosen planner on the scenario; no path raises NoPathError."""
    import planner
    from twin.errors import NoPathError
    from twin.model.planning import problem_from_scenario

    problem = problem_from_scenario(
        scenario,
        collision=options.collision,
        resolution_deg=options.resolution_deg,
        seed=options.seed,
    )
    result = planner.plan(problem, options.planner)
    if not result.feasible or len(result.path_deg) == 0:
        raise NoPathError(f"no path ({result.planner}): {result.reason}")
    return result


def joint_limits(robot: Palletizer) -> JointLimits:
    from drivers.base import JointLimits

    return JointLimits(
        lower_rad=robot.lower_rad,
        upper_rad=robot.upper_rad,
        max_velocity_rad_s=np.radians(robot.max_velocity_deg_s),
        max_effort_nm=np.asarray(robot.max_effort_nm, dtype=float),
    )


def make_driver(options: RunOptions, scenario: Scenario) -> Driver:
    """The chosen driver, its limits from the robot description the URDF is generated from.

    The sim driver's physics step divides the control period evenly (240 Hz or finer)."""
    import drivers
    from twin.model.urdf import urdf_path

    common = {"joint_names": scenario.robot.joint_names, "limits": joint_limits(scenario.robot)}
    if options.driver == "sim":
        period_s = 1.0 / options.rate_hz
        substeps = max(1, math.ceil(period_s * MAX_PHYSICS_STEP_HZ))
        return drivers.make(
            "sim",
            **common,
            urdf_path=urdf_path(),
            initial_position_rad=np.radians(scenario.start_deg),
            physics_step_s=period_s / substeps,
            seed=options.seed,
            noise_rad=math.radians(options.servo_noise_deg),
            lag_s=options.servo_lag_ms / 1000.0,
        )
    return drivers.make(
        "modbus",
        **common,
        profile=options.profile,
        commissioning=options.commissioning,
        host=options.host,
        port=options.port,
        serial=options.serial,
        baud=options.baud,
        parity=options.parity,
        armed=options.arm,
    )


def read_only_check(options: RunOptions, scenario: Scenario) -> np.ndarray:
    """Connect, read the joints once, disconnect: nothing is written. Checks the limits."""
    from twin.errors import InputError

    driver = make_driver(options, scenario)
    try:
        driver.configure()
        q = np.asarray(driver.read(0.0, 1.0 / options.rate_hz).position_rad, dtype=float)
    finally:
        driver.cleanup()
    robot = scenario.robot
    tol = math.radians(MEASUREMENT_TOL_DEG)
    outside = (q < robot.lower_rad - tol) | (q > robot.upper_rad + tol)
    if np.any(outside):
        j = int(np.argmax(outside))
        raise InputError(
            f"measured {robot.joint_names[j]} = {math.degrees(q[j]):.3f}° is outside "
            f"[{robot.lower_deg[j]}, {robot.upper_deg[j]}]°; bring the arm into range first"
        )
    return np.clip(q, robot.lower_rad, robot.upper_rad)
