"""The pipeline as a library: scenario → plan → trajectory → guard → driver → run loop → report.

A notebook's few lines (every name is also importable from ``twin``)::

    import twin
    scenario = twin.load_scenario("detour-sphere")
    result = twin.plan(scenario, planner="hmdp")          # a planner.PlanResult
    report = twin.run(scenario, driver="sim", log="run.mcap")  # a RunReport
    figures = twin.replay("run.mcap")                      # Table 4's row from the file

``RunOptions``, ``PlanOptions`` and ``LiveOptions`` validate their values when built (the CLI
builds the same objects, so both refuse the same input with the same one-line ``InputError``).

Live view: ``run(..., live=LiveOptions())`` serves the recording's messages to Foxglove while
the run goes (a simulated run is then paced at ``RunOptions.speed``, real time by default) and
keeps serving ``linger_s`` after it; ``replay_live`` plays a finished recording the same way.

Order of ``run``: build the driver and read where the arm is (read-only: nothing is written);
without ``arm`` on real drives stop there. Then plan from the scenario's start (``run_plan``
takes a plan made earlier), prepend the move from the measured position if the arm is
elsewhere, retime the path (shortcuts verified against the scenario's collision model, with a
clearance buffer when one fits, and never more than 1 % longer for the end effector than the
planned part they replace, so the executed path keeps the plan's shape), and run it with the
command guard (whole-arm model) and the twin's monitor.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import DRIVER_KINDS
from twin.errors import InputError, NoPathError, check_choice, check_range

if TYPE_CHECKING:
    from drivers.base import Driver, JointLimits
    from planner.kinematics import Palletizer
    from planner.problem import PlanResult
    from planner.trajectory import Trajectory
    from twin.analysis.compare import Comparison
    from twin.analysis.replay import Figures
    from twin.execution.loop import RunSink
    from twin.live import LiveServer, Playback
    from twin.model.scenario import Scenario
    from twin.model.world import CollisionModel, World
    from twin.recording.recorder import RunRecorder
    from twin.recording.sinks import MessageSink

PLANNERS = ("hmdp", "mdp", "mdp-label", "astar", "rrtconnect")
MOVE_CHECKS = ("conservative", "dense")
DRIVERS = tuple(DRIVER_KINDS)
SIMULATED_DRIVERS = ("sim", "mock")  # run on simulated time, need no --arm
MODES = ("auto", "segment", "stream")
SHORTCUT_BUFFER_MM = 10.0
START_TOL_DEG = 0.01
# A joint standing on its limit may read this far past it (encoder noise, quantisation); the
# run then starts from the limit itself.
MEASUREMENT_TOL_DEG = 0.1
MAX_PHYSICS_STEP_HZ = 240.0  # the sim's physics step: at most 1/240 s, a whole number per period
# RunOptions' numeric ranges: field -> (lo, hi, command-line flag, unit)
RUN_RANGES: dict[str, tuple[float, float, str, str]] = {
    "rate_hz": (1.0, 1000.0, "rate", "Hz"),
    "servo_noise_deg": (0.0, 1.0, "servo-noise-deg", "deg"),
    "servo_lag_ms": (0.0, 500.0, "servo-lag-ms", "ms"),
    "port": (0, 65535, "port", ""),
    "speed": (0.01, 100.0, "speed", "x real time"),  # None: a simulated run as fast as it goes
    "max_lengthening": (0.0, math.inf, "max-lengthening", ""),
}
SPEED_RANGE = RUN_RANGES["speed"][:2]
LINGER_RANGE_S = (0.0, 3600.0)

Progress = Callable[[str], None]


@dataclass(frozen=True)
class PlanOptions:
    """How to plan (``twin plan``'s flags); checked when built, InputError naming the field.

    ``optimum`` also runs Dijkstra on the same grid for ``optimum_cost_mm`` (seconds to tens of
    seconds on the 1° grid)."""

    planner: str = "hmdp"
    collision: str | None = None
    resolution_deg: float = 1.0
    actions: str = "combined26"
    transitions: str = "deterministic"
    p_execute: float = 0.9
    seed: int = 0
    optimum: bool = False
    move_check: str = "conservative"  # or "dense": also bisect the moves the certificate rejects
    rrt_time_limit_s: float = 2.0

    def __post_init__(self) -> None:
        from twin.model.planning import check_plan_settings

        check_choice(self.planner, PLANNERS, flag="planner", field="PlanOptions.planner")
        check_choice(
            self.move_check, MOVE_CHECKS, flag="move-check", field="PlanOptions.move_check"
        )
        if not self.rrt_time_limit_s > 0:
            raise InputError(
                f"--time-limit {self.rrt_time_limit_s:g} s must be > 0 "
                "(PlanOptions.rrt_time_limit_s)"
            )
        check_plan_settings(
            collision=self.collision,
            resolution_deg=self.resolution_deg,
            actions=self.actions,
            transitions=self.transitions,
            p_execute=self.p_execute,
        )


@dataclass(frozen=True)
class RunOptions:
    """Everything ``twin run`` takes besides the scenario; checked when built (InputError)."""

    planner: str = "hmdp"
    collision: str | None = None
    driver: str = "sim"
    host: str | None = None
    port: int = 5020
    serial: str | None = None
    baud: int = 38400
    parity: str | None = None
    stopbits: int | None = None
    profile: Path | None = None
    commissioning: Path | str | None = None  # "emulator": the one for twin servo-sim
    arm: bool = False
    gui: bool = False
    seed: int = 0
    rate_hz: float = 60.0  # at most: an RTU bus may hold less (the driver says)
    mode: str = "auto"  # segment (whole moves per segment) or stream; auto: by the link
    servo_noise_deg: float = 0.0
    servo_lag_ms: float = 0.0
    resolution_deg: float = 1.0  # the planning grid
    speed: float | None = None  # a simulated run paced at this multiple of real time
    # a shortcut may make the end-effector path this fraction longer than the part of the plan
    # it replaces (both modes); inf: the quickest certified path, whatever its length
    max_lengthening: float = 0.01

    def __post_init__(self) -> None:
        from twin.model.planning import RESOLUTION_RANGE_DEG

        check_choice(self.planner, PLANNERS, flag="planner", field="RunOptions.planner")
        check_choice(self.driver, DRIVERS, flag="driver", field="RunOptions.driver")
        check_choice(self.mode, MODES, flag="mode", field="RunOptions.mode")
        if self.collision is not None:
            from twin.model.scenario import COLLISION_MODELS

            check_choice(
                self.collision, COLLISION_MODELS, flag="collision", field="RunOptions.collision"
            )
        for name, (lo, hi, flag, unit) in RUN_RANGES.items():
            if name == "speed" and self.speed is None:
                continue
            check_range(
                getattr(self, name), lo, hi, flag=flag, field=f"RunOptions.{name}", unit=unit
            )
        check_range(
            self.resolution_deg,
            *RESOLUTION_RANGE_DEG,
            flag="resolution",
            field="RunOptions.resolution_deg",
            unit="deg",
        )
        if self.speed is not None and not self.simulated_time:
            raise InputError(
                "--speed paces a simulated run; this one runs in real time already "
                "(RunOptions.speed)"
            )
        if self.parity is not None:
            check_choice(self.parity, ("N", "E", "O"), flag="parity", field="RunOptions.parity")
        if self.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            raise InputError("--gui needs a display, and DISPLAY is not set (RunOptions.gui)")
        if self.driver == "modbus" and (self.host is None) == (self.serial is None):
            raise InputError(
                "--driver modbus needs exactly one of --host or --serial (RunOptions.host/serial)"
            )
        if self.driver == "modbus" and self.commissioning is None:
            raise InputError(
                "--driver modbus needs --commissioning FILE (the drives' stations, scale and "
                "signal bindings); use `--commissioning emulator` with twin servo-sim "
                "(RunOptions.commissioning)"
            )

    @property
    def simulated_time(self) -> bool:
        """The run goes on simulated time (as fast as it goes, or paced by ``speed``)."""
        return self.driver in SIMULATED_DRIVERS and not self.gui

    def watched(self) -> RunOptions:
        """These options for a run watched live: a simulated run paced at real time unless
        ``speed`` says otherwise."""
        if self.speed is None and self.simulated_time:
            return dataclasses.replace(self, speed=1.0)
        return self

    def plan_options(self) -> PlanOptions:
        """The planning part: planner, collision model, grid resolution and seed."""
        return PlanOptions(
            planner=self.planner,
            collision=self.collision,
            resolution_deg=self.resolution_deg,
            seed=self.seed,
        )


@dataclass(frozen=True)
class LiveOptions:
    """The live view (``--live [HOST:PORT]``, ``--live-linger S``): a Foxglove WebSocket server
    at ``address`` (loopback by default; port 0 takes a free one), up ``linger_s`` after the
    end; checked when built."""

    address: str = "127.0.0.1:8765"
    linger_s: float = 2.0

    def __post_init__(self) -> None:
        from twin.live import parse_address

        parse_address(self.address)
        check_range(
            self.linger_s,
            *LINGER_RANGE_S,
            flag="live-linger",
            field="LiveOptions.linger_s",
            unit="s",
        )


@dataclass(frozen=True)
class RunReport:
    """One run's figures: the keys of ``twin run --json`` (``to_dict``); lengths mm, times s.

    ``met`` compares ``final_error_mm`` with ``requirement_mm`` (the paper's 3 mm, or 6 mm with
    obstacles; None when there is no final position: ``final_error_reason`` says why);
    ``stopped`` is None or the one-line reason of a safety stop; ``servo_off`` is None or what
    the drives did not confirm at servo OFF; path deviation is the measured arm's distance from
    the checked path, time lag its distance from where the plan expected it then (both at the
    end effector); ``log`` is the recording's path, or None when the run was not recorded."""

    scenario: str
    planner: str
    collision: str
    driver: str
    final_error_mm: float | None
    final_error_reason: str | None
    final_position_mm: np.ndarray | None
    target_mm: np.ndarray
    final_joints_deg: np.ndarray
    requirement_mm: float
    met: bool | None
    max_tracking_error_mm: float
    max_path_deviation_mm: float
    max_path_deviation_deg: float
    max_time_lag_mm: float
    max_following_error_deg: np.ndarray
    min_clearance_mm: float | None
    planning_time_s: float
    path_cost_mm: float | None
    trajectory_duration_s: float
    waypoints_deg: np.ndarray
    duration_s: float
    wall_time_s: float
    rate_hz: float
    mode: str
    link: str | None
    segment_path_bound_deg: np.ndarray | None
    stopped: str | None
    stop_kind: str | None
    servo_off: str | None
    settled: bool
    cycles: int
    commands_sent: int
    measured_range_deg: np.ndarray | None
    log: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (lists, numbers, None for NaN), as ``twin run --json`` prints."""
        from twin.jsonable import to_jsonable

        return to_jsonable(dataclasses.asdict(self))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (``twin scenarios``) or a TOML file; ScenarioError if broken.

    Start and goal are checked to be collision-free under the scenario's collision model."""
    from twin.model.scenario import load_scenario as load

    return load(str(name_or_path))


def make_scenario(**tables: Any) -> Scenario:
    """A scenario from Python, validated like a file: the file's keys as keyword arguments.

    ``make_scenario(start={"joints_deg": [0, 150, 210]}, goal={"position_mm": [300, 2600,
    -1100]}, obstacles=[{"type": "sphere", "center_mm": [900, 600, 750], "radius_mm": 200}],
    margin_mm=50)``; start and goal are checked to be collision-free."""
    from twin.model.scenario import check_start_goal_clear, from_dict

    scenario = from_dict(dict(tables))
    check_start_goal_clear(scenario)
    return scenario


@dataclass(frozen=True)
class PoseCheck:
    """One pose of a scenario: joints (deg), point A (mm), and per link the nearest obstacle
    with its clearance in mm (margin included; negative = in collision)."""

    joints_deg: np.ndarray
    position_mm: np.ndarray
    in_collision: bool
    clearance_mm: dict[str, tuple[str, float]]


@dataclass(frozen=True)
class ScenarioCheck:
    """``twin check``'s findings: the start and goal poses under one collision model."""

    scenario: Scenario
    collision: str
    start: PoseCheck
    goal: PoseCheck

    @property
    def ok(self) -> bool:
        return not (self.start.in_collision or self.goal.in_collision)


def check(scenario: Scenario | str | Path, collision: str | None = None) -> ScenarioCheck:
    """Start and goal of a scenario with the clearance of every link (``twin check``); unlike
    ``load_scenario``, a scenario whose start or goal collides is reported, not refused."""
    from twin.model.scenario import COLLISION_MODELS
    from twin.model.scenario import load_scenario as load
    from twin.model.world import World

    if isinstance(scenario, str | Path):
        scenario = load(str(scenario), check_collisions=False)
    if collision is not None:
        check_choice(collision, COLLISION_MODELS, flag="collision", field="check(collision)")
    model = collision or scenario.collision
    with World(scenario.robot, scenario.obstacles, scenario.margin_mm) as world:
        start, goal = (
            _pose_check(world, q, model) for q in (scenario.start_deg, scenario.goal_deg)
        )
    return ScenarioCheck(scenario, model, start, goal)


def _pose_check(world: World, q_deg: np.ndarray, model: str) -> PoseCheck:
    world.set_joint_positions_deg(q_deg)
    per_link: dict[str, tuple[str, float]] = {}
    for c in world.clearances(model):  # type: ignore[arg-type]
        if c.link not in per_link or c.clearance_mm < per_link[c.link][1]:
            per_link[c.link] = (c.obstacle, float(c.clearance_mm))
    return PoseCheck(
        joints_deg=np.asarray(q_deg, dtype=float),
        position_mm=world.robot.forward_deg(q_deg),
        in_collision=any(v < 0 for _, v in per_link.values()),
        clearance_mm=per_link,
    )


def _scenario(scenario: Scenario | str | Path) -> Scenario:
    from twin.model.scenario import Scenario

    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str | Path):
        return load_scenario(scenario)
    raise InputError(f"scenario must be a Scenario, a built-in name or a path, got {scenario!r}")


def _options(cls: type, options: Any, overrides: Mapping[str, Any]) -> Any:
    if options is not None and not isinstance(options, cls):
        raise InputError(f"options must be a {cls.__name__}, got {type(options).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise InputError(f"{cls.__name__} has no field {', '.join(unknown)}")
    return dataclasses.replace(options or cls(), **overrides)


def plan(
    scenario: Scenario | str | Path,
    options: PlanOptions | None = None,
    *,
    progress: Progress | None = None,
    **overrides: Any,
) -> PlanResult:
    """Plan a path for the scenario; ``planner.PlanResult`` (``feasible`` False with a reason
    when there is no path). Options as a ``PlanOptions`` and/or its fields as keywords;
    ``progress(message)`` is called as each phase starts ("planning …", "grid optimum …")."""
    import planner
    from planner.api import with_optimum
    from twin.model.planning import problem_from_scenario
    from twin.model.scenario import check_start_goal_clear

    scenario = _scenario(scenario)
    opts: PlanOptions = _options(PlanOptions, options, overrides)
    require_planner(opts.planner)
    problem = problem_from_scenario(
        scenario,
        collision=opts.collision,
        resolution_deg=opts.resolution_deg,
        actions=opts.actions,
        transitions=opts.transitions,
        p_execute=opts.p_execute,
        seed=opts.seed,
    )
    problem = dataclasses.replace(
        problem, move_check=opts.move_check, rrt_time_limit_s=opts.rrt_time_limit_s
    )
    check_start_goal_clear(scenario, problem.collision)
    if progress is not None:
        progress(f"planning {scenario.name} with {opts.planner} ({problem.collision} model)")
    result = planner.plan(problem, opts.planner)
    if result.feasible and opts.optimum:
        if opts.planner != "astar" and progress is not None:
            progress("computing the grid optimum (Dijkstra on the same grid)")
        reference = result if opts.planner == "astar" else planner.plan(problem, "astar")
        result = with_optimum(result, reference)
    return result


def plan_summary(scenario: Scenario, result: PlanResult, options: PlanOptions) -> dict[str, Any]:
    """The ``twin plan --json`` object: scenario, collision model, resolution, plan figures."""
    return {
        "scenario": scenario.name,
        "collision": options.collision or scenario.collision,
        "resolution_deg": options.resolution_deg,
        **result.summary(),
    }


def log_plan(
    scenario: Scenario,
    result: PlanResult,
    options: PlanOptions | None = None,
    path: Path | str | None = None,
    *,
    force: bool = False,
) -> Path:
    """Record a plan (feasible or not) as a plan-only MCAP file; ``path`` None: the default
    name in ``twin.paths.logs_dir()`` (an existing file is refused unless ``force``). Returns
    the file's path."""
    from twin.recording.recorder import record_planned_path

    options = options or PlanOptions()
    summary = plan_summary(scenario, result, options)
    grid_path_deg = result.path_deg if result.feasible else np.zeros((0, 3))
    return record_planned_path(
        path,
        scenario,
        *timed_plan(grid_path_deg, scenario.robot),
        grid_path_deg=grid_path_deg,
        planner=result.planner,
        planning_time_s=result.planning_time_s,
        path_cost_mm=result.path_cost_mm,
        no_path=None if result.feasible else result.reason,
        collision=summary["collision"],
        force=force,
        resolution_deg=options.resolution_deg,
        plan_summary=summary,
    )


def run(
    scenario: Scenario | str | Path,
    options: RunOptions | None = None,
    *,
    result: PlanResult | None = None,
    sink: RunSink | None = None,
    log: Path | str | bool = False,
    force: bool = False,
    handle_signals: bool = False,
    on_note: Callable[[str], None] | None = None,
    live: LiveOptions | None = None,
    **overrides: Any,
) -> RunReport:
    """Plan the scenario and execute it on a driver (default: the PyBullet sim); a RunReport.

    Options as a ``RunOptions`` and/or its fields as keywords (``driver="mock"``). ``result``:
    execute that plan, made earlier by ``plan(...)``, instead of planning (its planner is the
    run's). ``log``: False records nothing, True records to the default file in
    ``twin.paths.logs_dir()``, a path records there (an existing file is refused unless
    ``force``); ``sink`` is your own ``RunSink`` instead. ``handle_signals``: SIGINT/SIGTERM
    while recording are logged and stop the run safely (the command line opts in; a library
    call leaves the process's handlers alone). ``on_note`` hears one line on the link (bus
    time, loop rate, execution mode) before the motion, and where the live view serves.
    ``live``: serve the recording's messages to Foxglove while the run goes (needs ``log``; a
    simulated run is paced at ``speed``, real time unless given). Raises NoPathError,
    DriverFailure, InputError; a safety stop is reported in ``stopped`` (the arm was halted)."""
    if result is not None:
        if not result.feasible:
            raise no_path_error(result)
        overrides = {**overrides, "planner": result.planner}
    opts = _options(RunOptions, options, overrides)
    return _run(_scenario(scenario), result, opts, sink, log, force, handle_signals, on_note, live)


def run_plan(
    scenario: Scenario | str | Path,
    result: PlanResult,
    options: RunOptions | None = None,
    **keywords: Any,
) -> RunReport:
    """Execute a plan made earlier (``plan(...)``) on a driver, the same path on the sim and on
    the drives: ``run(scenario, options, result=result, **keywords)``."""
    return run(scenario, options, result=result, **keywords)


def _run(
    scenario: Scenario,
    result: PlanResult | None,
    options: RunOptions,
    sink: RunSink | None,
    log: Path | str | bool,
    force: bool = False,
    handle_signals: bool = False,
    on_note: Callable[[str], None] | None = None,
    live: LiveOptions | None = None,
) -> RunReport:
    if live is not None and (log is False or log is None):
        raise InputError("the live view serves the recording's messages: give log as well")
    if log is False or log is None:
        return _execute(scenario, result, options, sink, on_note)
    if sink is not None:
        raise InputError("give either sink or log, not both")
    if live is None:
        return _record(scenario, result, options, log, force, handle_signals, on_note)
    options = options.watched()
    with open_live(live, on_note) as server:
        report = _record(scenario, result, options, log, force, handle_signals, on_note, server)
        server.linger(live.linger_s)
    return report


def _record(
    scenario: Scenario,
    result: PlanResult | None,
    options: RunOptions,
    log: Path | str | bool,
    force: bool,
    handle_signals: bool,
    on_note: Callable[[str], None] | None,
    *sinks: MessageSink,
) -> RunReport:
    from twin.recording.signals import stop_on_signals

    path = None if log is True else log
    recording = record_run(scenario, options, path, force=force, sinks=sinks)
    with stop_on_signals(recording) if handle_signals else recording as recorder:
        report = _execute(scenario, result, options, recorder, on_note)
        recorder.set_result(dataclasses.replace(report, log=str(recorder.path)).to_dict())
    # a default-named file is renamed at close when the run failed (…_STOPPED.mcap)
    return dataclasses.replace(report, log=str(recorder.path))


def record_run(
    scenario: Scenario,
    options: RunOptions,
    path: Path | str | None = None,
    *,
    force: bool = False,
    sinks: Sequence[MessageSink] = (),
) -> RunRecorder:
    """The run's recorder (a ``RunSink`` writing one MCAP file; use it in a ``with`` block);
    ``path`` None: the default name in ``twin.paths.logs_dir()``, an existing file refused
    unless ``force``. ``sinks`` (a ``LiveServer``) get the very messages the file gets."""
    from twin.recording.recorder import start_run_recording

    return start_run_recording(path, scenario, options, force=force, sinks=sinks)


def open_live(live: LiveOptions, on_note: Callable[[str], None] | None = None) -> LiveServer:
    """Start the live view's server (a ``MessageSink``; close it, or use it in a ``with``);
    ``on_note`` hears where it serves. InputError if the address is taken or foxglove-sdk is
    missing."""
    from twin.live import LiveServer, parse_address

    server = LiveServer(parse_address(live.address))
    if on_note is not None:
        where = "" if server.address.loopback else " (reachable from the network)"
        on_note(f"live view at {server.url}{where}")
    return server


def replay_live(
    path: Path | str,
    live: LiveOptions | None = None,
    *,
    speed: float = 1.0,
    on_note: Callable[[str], None] | None = None,
) -> Playback:
    """Play a finished recording to a live view (``twin replay LOG --live``) at ``speed`` ×
    real time, then keep serving ``live.linger_s``; the ``Playback`` (messages, channels,
    log time covered, wall time)."""
    from twin.live import play_recording

    check_range(speed, *SPEED_RANGE, flag="speed", field="replay_live speed", unit="x real time")
    live = live or LiveOptions()
    with open_live(live, on_note) as server:
        played = play_recording(Path(path), server, speed)
        server.linger(live.linger_s)
    return played


def _execute(
    scenario: Scenario,
    result: PlanResult | None,
    options: RunOptions,
    sink: RunSink | None,
    on_note: Callable[[str], None] | None = None,
) -> RunReport:
    from drivers.base import DriverError
    from planner.collision import CollisionChecker
    from twin.analysis.replay import requirement_mm
    from twin.errors import DriverFailure
    from twin.execution.loop import SimClock, WallClock, execute
    from twin.execution.safety import ClearanceCheck, CommandGuard
    from twin.execution.segment_mode import SegmentChecks, segment_trajectory
    from twin.model.world import World

    robot = scenario.robot
    try:
        measured_rad, mode = read_only_check(options, scenario)
    except DriverError as exc:
        raise DriverFailure(f"{options.driver} driver: {exc}") from None
    refuse_unarmed(options, measured_rad)
    if result is None:
        result = plan(scenario, options.plan_options())
        if not result.feasible:
            raise no_path_error(result)
    if sink is not None:  # logged (and flushed) now, so a crashed run still has them
        sink.event(
            0.0,
            "planned",
            planner=result.planner,
            planning_time_s=result.planning_time_s,
            path_cost_mm=result.path_cost_mm,
        )
    collision = options.collision or scenario.collision
    obstacles, margin = scenario.obstacles, scenario.margin_mm
    with (
        World(robot, obstacles, margin, gui=options.gui) as mirror,
        World(robot, obstacles, margin) as checker,
    ):
        trajectory = build_trajectory(
            result.path_deg, measured_rad, robot, checker, collision, options.max_lengthening
        )
        guard = CommandGuard.for_robot(
            robot,
            ClearanceCheck(checker, "body").violation,
            armed=armed(options),
        )
        driver = make_driver(options, scenario, mode)
        rate_hz = min(options.rate_hz, driver.preferred_rate_hz() or options.rate_hz)
        period = 1.0 / rate_hz
        if mode == "segment":
            checks = SegmentChecks(
                CollisionChecker(robot, tuple(obstacles), margin, collision),
                ClearanceCheck(checker, collision, SHORTCUT_BUFFER_MM),
                ee_path_length(robot),
                options.max_lengthening,
            )
            trajectory = segment_trajectory(
                trajectory,
                result.path_deg,
                np.radians(robot.max_velocity_deg_s),
                np.radians(robot.max_acceleration_deg_s2),
                period,
                checks,
            )
        note = driver.link_note()
        if note is not None:
            if on_note is not None:
                on_note(note)
            if sink is not None:
                sink.event(0.0, "link", message=note, mode=mode, rate_hz=rate_hz)
        realtime = options.driver not in SIMULATED_DRIVERS or options.gui
        clock = WallClock(period) if realtime else SimClock(period, speed=options.speed)
        outcome = execute(driver, trajectory, mirror, guard, clock, scenario.goal_mm, sink=sink)
    required_mm = requirement_mm(scenario.has_obstacles)
    return RunReport(
        **outcome.summary(),  # type: ignore[arg-type]
        scenario=scenario.name,
        planner=result.planner,
        collision=collision,
        requirement_mm=required_mm,
        met=None if outcome.final_error_mm is None else bool(outcome.final_error_mm <= required_mm),
        planning_time_s=result.planning_time_s,
        path_cost_mm=result.path_cost_mm,
        trajectory_duration_s=trajectory.duration_s,
        waypoints_deg=np.degrees(trajectory.waypoints_rad),
        rate_hz=rate_hz,
        mode=mode,
        link=note,
        segment_path_bound_deg=segment_path_bound_deg(driver),
    )


def replay(path: Path | str, tolerance_mm: float | None = None) -> Figures:
    """Table 4's figures from a recording alone (``twin replay``): ``twin.analysis.replay``'s
    ``Figures``; ``tolerance_mm`` overrides the 3 / 6 mm requirement."""
    from twin.analysis.replay import figures
    from twin.recording.reader import load

    return figures(load(path), tolerance_mm)


def compare(recordings: Sequence[Path | str], tolerance_mm: float | None = None) -> Comparison:
    """``twin compare``: the recordings' Table 4 figures side by side and each one's joint
    differences against the first (``twin.analysis.compare.Comparison``)."""
    from twin.analysis.compare import compare as compare_recordings
    from twin.recording.reader import load

    if len(recordings) < 2:
        raise InputError("compare needs at least two recordings")
    return compare_recordings([load(p) for p in recordings], tolerance_mm)


def load_recording(path: Path | str) -> Any:
    """A finished (or recovered) MCAP recording as arrays: ``twin.recording.reader.Recording``."""
    from twin.recording.reader import load

    return load(path)


def plot(recordings: Sequence[Path | str], out: Path | str) -> list[Path]:
    """``twin plot``'s PNG figures of recordings into the folder ``out`` (created): the 3D
    end-effector paths with the obstacles, joint angles, tracking error. Returns their paths."""
    from twin.analysis.plot import plot_all
    from twin.recording.reader import load

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    return plot_all([load(p) for p in recordings], out)


def segment_path_bound_deg(driver: Driver) -> np.ndarray | None:
    """Segment mode: per joint, how far the drives' rounding may take the arm off each
    straight segment (``drivers.modbus_segments``); None in stream mode or on the sim."""
    if driver.kind != "modbus":
        return None
    from drivers.modbus import ModbusDriver

    assert isinstance(driver, ModbusDriver)
    return driver.segment_bound_deg


def build_trajectory(
    path_deg: np.ndarray,
    measured_rad: np.ndarray,
    robot: Palletizer,
    checker: World,
    collision: CollisionModel,
    max_lengthening: float = 0.01,
) -> Trajectory:
    """Retime the plan, starting from the measured pose (approaching the start if need be).

    Shortcuts lengthen the end-effector path by at most ``max_lengthening`` over the part of
    the plan they replace. Shortcuts and blends are checked under the plan's collision model,
    first with a clearance buffer and, if the plan itself runs closer than that, without. No
    trajectory: NoPathError.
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
                max_lengthening=max_lengthening,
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


def no_path_error(result: PlanResult) -> NoPathError:
    """The error for an infeasible plan: ``NoPathError`` when the planner proved there is none
    on its grid, ``PathNotFoundError`` when it only gave up (a sampling planner's time limit)."""
    from twin.errors import PathNotFoundError

    error = NoPathError if result.proven else PathNotFoundError
    return error(f"no path ({result.planner}): {result.reason}")


def require_planner(method: str) -> None:
    """An InputError, saying how to install it, if ``method`` needs a missing optional package."""
    from twin.errors import InputError

    if method != "rrtconnect":
        return
    try:
        import ompl.geometric  # noqa: F401 - only checks that it imports
    except ImportError:
        raise InputError(
            "the rrtconnect planner needs the optional 'ompl' package, which is not installed: "
            "pip install 'palletizer-twin[ompl]'"
        ) from None


def timed_plan(path_deg: np.ndarray, robot: Palletizer) -> tuple[np.ndarray, np.ndarray]:
    """A grid path retimed within the arm's limits and sampled as the run loop samples its
    plan (``PLAN_SAMPLE_S``): (times in s, joint angles in deg), for a plan-only recording."""
    from planner.trajectory import retime
    from twin.execution.loop import PLAN_SAMPLE_S

    path_deg = np.asarray(path_deg, dtype=float).reshape(-1, 3)
    if len(path_deg) < 2:
        return np.zeros(len(path_deg)), path_deg
    v_max = np.radians(robot.max_velocity_deg_s)
    traj = retime(path_deg, v_max, np.radians(robot.max_acceleration_deg_s2))
    times = np.append(np.arange(0.0, traj.duration_s, PLAN_SAMPLE_S), traj.duration_s)
    return times, np.degrees(traj.sample(times))


def joint_limits(robot: Palletizer) -> JointLimits:
    """The limits every driver gets, from the robot description the URDF is generated from."""
    from drivers.base import JointLimits

    return JointLimits(
        lower_rad=robot.lower_rad,
        upper_rad=robot.upper_rad,
        max_velocity_rad_s=np.radians(robot.max_velocity_deg_s),
        max_effort_nm=np.asarray(robot.max_effort_nm, dtype=float),
    )


def make_driver(options: RunOptions, scenario: Scenario, mode: str = "stream") -> Driver:
    """The chosen driver, its limits from the robot description the URDF is generated from.

    The sim driver's physics step divides the control period evenly (240 Hz or finer); the
    sim and mock drivers start at the scenario's start."""
    import drivers
    from twin.model.urdf import urdf_path

    common: dict[str, Any] = {
        "joint_names": scenario.robot.joint_names,
        "limits": joint_limits(scenario.robot),
    }
    if options.driver == "mock":
        return drivers.make("mock", **common, initial_position_rad=np.radians(scenario.start_deg))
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
        stopbits=options.stopbits,
        armed=options.arm,
        mode=mode,
    )


def read_only_check(options: RunOptions, scenario: Scenario) -> tuple[np.ndarray, str]:
    """Connect, read the joints once, disconnect: nothing is written. Checks the limits.

    Returns the measured joints (rad, clipped onto the limits) and the execution mode:
    ``options.mode``, or for ``auto`` segment where the link is slow per cycle (an RTU bus, or
    a TCP link measured slow at connect), stream otherwise (and on the sim), decided in the
    same session."""
    driver = make_driver(options, scenario)
    try:
        driver.configure()
        q = np.asarray(driver.read(0.0, 1.0 / options.rate_hz).position_rad, dtype=float)
        mode = options.mode if options.mode != "auto" else _suggested_mode(driver)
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
    return np.clip(q, robot.lower_rad, robot.upper_rad), mode


def armed(options: RunOptions) -> bool:
    """May commands be sent: on a simulated driver always, on real drives only with ``arm``."""
    return options.driver in SIMULATED_DRIVERS or options.arm


def refuse_unarmed(options: RunOptions, measured_rad: np.ndarray) -> None:
    """InputError, after the read-only check, where real drives were not armed (``--arm``)."""
    if not armed(options):
        deg = ", ".join(f"{d:.3f}" for d in np.degrees(measured_rad))
        raise InputError(
            f"not armed: read-only check passed (measured joints {deg}°); "
            "refusing to move without --arm"
        )


def _suggested_mode(driver: Driver) -> str:
    """The Modbus driver's choice from its link (configured); stream for every other kind."""
    if driver.kind != "modbus":
        return "stream"
    from drivers.modbus import ModbusDriver

    assert isinstance(driver, ModbusDriver)
    return driver.suggested_mode()


def run_scenario(
    scenario: Scenario, options: RunOptions, sink: RunSink | None = None
) -> dict[str, Any]:
    """``run(...).to_dict()``, the name the benchmarks and the job runner called before ``run``."""
    return run(scenario, options, sink=sink).to_dict()
