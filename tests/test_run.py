"""The run loop and ``twin run``: sim runs, safety stops, and end-to-end runs on ``twin servo-sim``.

The loop tests drive the real PyBullet sim driver with straight joint-space paths. The
end-to-end tests run the ``twin`` command line as a user would, against the emulator started as
a separate process (TCP on loopback, RTU on a socat pty pair), then read the emulator's
feedback positions with Debian's ``mbpoll``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from conftest import CliResult, strict_json
from conftest_modbus import mbpoll_read, mbpoll_value, servo_sim, socat_pair

import drivers
from drivers.profile import emulator_commissioning_path
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.trajectory import Trajectory, retime
from twin.execution.loop import LoopSettings, RunResult, SimClock, WallClock, execute
from twin.execution.safety import ClearanceCheck, CommandGuard
from twin.model.urdf import urdf_path
from twin.model.world import World
from twin.pipeline import joint_limits

ROBOT = Palletizer()
V_MAX = np.radians(ROBOT.max_velocity_deg_s)
A_MAX = np.radians(ROBOT.max_acceleration_deg_s2)
START_DEG = np.array([0.0, 150.0, 210.0])
GOAL_DEG = np.array([120.0, 30.0, 330.0])
PERIOD_S = 1.0 / 60.0
# On the straight joint-space line start → goal the forearm passes θ ≈ (60, 90, 270): put a
# sphere there so that the line collides (the twin must see it).
ON_THE_LINE = Sphere("ball", tuple(ROBOT.forward_deg([60.0, 90.0, 270.0])), 150.0)


@dataclass
class CollectingSink:
    """A RunSink that keeps what it is given."""

    plans: list[tuple[float, np.ndarray]] = field(default_factory=list)
    cycles: list[tuple[float, float, float]] = field(default_factory=list)
    events: list[tuple[float, str, dict[str, object]]] = field(default_factory=list)
    closed: bool = False

    def plan(
        self, t_s: float, path_deg: np.ndarray, times_s: np.ndarray, ee_path_mm: np.ndarray
    ) -> None:
        assert len(path_deg) == len(times_s) == len(ee_path_mm)
        self.plans.append((t_s, np.asarray(path_deg)))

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
    ) -> None:
        assert path_deviation_mm is not None and time_lag_mm == tracking_error_mm
        self.cycles.append((t_s, tracking_error_mm, clearance_mm))

    def event(self, t_s: float, kind: str, level: str = "info", **fields: object) -> None:
        self.events.append((t_s, kind, {"level": level, **fields}))

    def close(self) -> None:
        self.closed = True

    def kinds(self) -> list[str]:
        return [e[1] for e in self.events]


def sim_driver(**extra: object) -> drivers.Driver:
    return drivers.make(
        "sim",
        joint_names=ROBOT.joint_names,
        limits=joint_limits(ROBOT),
        urdf_path=urdf_path(),
        initial_position_rad=np.radians(START_DEG),
        **extra,
    )


def straight() -> Trajectory:
    return retime(np.vstack((START_DEG, GOAL_DEG)), V_MAX, A_MAX)


def run_sim(
    world: World,
    trajectory: Trajectory,
    *,
    guard_world: World | None = None,
    settings: LoopSettings | None = None,
    sink: CollectingSink | None = None,
    **driver_extra: object,
) -> tuple[RunResult, CommandGuard]:
    collision = None if guard_world is None else ClearanceCheck(guard_world).violation
    guard = CommandGuard(
        ROBOT.joint_names, ROBOT.lower_rad, ROBOT.upper_rad, V_MAX, collision, armed=True
    )
    result = execute(
        sim_driver(**driver_extra),
        trajectory,
        world,
        guard,
        SimClock(PERIOD_S),
        ROBOT.forward_deg(GOAL_DEG),
        settings=settings,
        sink=sink,
    )
    return result, guard


@pytest.fixture
def free_world() -> Iterator[World]:
    with World(ROBOT) as w:
        yield w


@pytest.fixture
def blocked_world() -> Iterator[World]:
    with World(ROBOT, [ON_THE_LINE], margin_mm=50.0) as w:
        yield w


# ---------------------------------------------------------------- the loop on the sim driver
def test_sim_run_reaches_the_target_and_reports_every_cycle(free_world: World) -> None:
    sink = CollectingSink()
    traj = straight()
    result, guard = run_sim(free_world, traj, sink=sink)
    assert result.stopped is None and result.settled
    assert result.final_error_mm < 1.0
    np.testing.assert_allclose(result.target_mm, ROBOT.forward_deg(GOAL_DEG))
    assert traj.duration_s <= result.duration_s < traj.duration_s + 1.0
    assert 0.0 < result.max_tracking_error_mm < 20.0
    assert result.min_clearance_mm is None  # no obstacles
    assert len(sink.plans) == 1 and len(sink.cycles) == result.cycles
    assert result.commands_sent == guard.writes == result.cycles - 1
    assert sink.kinds() == ["activated", "settled", "servo_off"]
    times = [c[0] for c in sink.cycles]
    np.testing.assert_allclose(np.diff(times), PERIOD_S)


def test_servo_lag_shows_as_tracking_error_not_as_final_error(free_world: World) -> None:
    ideal, _ = run_sim(free_world, straight())
    lagging, _ = run_sim(free_world, straight(), lag_s=0.05, noise_rad=1e-6, seed=3)
    again, _ = run_sim(free_world, straight(), lag_s=0.05, noise_rad=1e-6, seed=3)
    assert lagging.max_tracking_error_mm > 5 * ideal.max_tracking_error_mm
    assert lagging.final_error_mm < 3.0 and lagging.stopped is None
    assert again.final_error_mm == lagging.final_error_mm  # seeded: repeatable


def test_twin_sees_the_measured_arm_collide_and_stops(blocked_world: World) -> None:
    sink = CollectingSink()
    result, guard = run_sim(blocked_world, straight(), sink=sink)
    assert result.stop_kind == "collision"
    assert "inside the margin of ball" in result.stopped and "\n" not in result.stopped
    assert result.min_clearance_mm < 0.0
    assert not result.settled and result.final_error_mm > 100.0
    assert "safety_stop" in sink.kinds() and sink.kinds()[-1] == "servo_off"
    # the stop came at the first cycle inside the margin: one command per earlier cycle
    first_inside = next(i for i, c in enumerate(sink.cycles) if c[2] < 0.0)
    assert first_inside == result.cycles - 1 == guard.writes


def test_guard_refuses_the_command_before_the_arm_gets_there(blocked_world: World) -> None:
    with World(ROBOT, [ON_THE_LINE], margin_mm=50.0) as checker:
        result, _ = run_sim(blocked_world, straight(), guard_world=checker)
    assert result.stop_kind == "command_collision"
    assert result.min_clearance_mm >= 0.0  # the measured arm never entered the margin


def test_following_error_over_the_bound_stops(free_world: World) -> None:
    """A drive that trails its set-points by 200 ms stays on the path but not on time: the
    loop's own following error (against the profile) trips the stop at v·(dt + T + t_r) + 1°,
    t_r one period for a driver that states no response (the sim): 4.00° at 60 Hz, whatever
    the drive reports about itself."""
    sink = CollectingSink()
    result, _ = run_sim(free_world, straight(), sink=sink, lag_s=0.2)
    assert result.stop_kind == "following_error"
    assert result.stopped.startswith("joint") and "over the bound 4.00°" in result.stopped
    assert result.max_path_deviation_mm < 5.0 < 100.0 < result.max_time_lag_mm
    assert sink.kinds()[-2:] == ["safety_stop", "servo_off"]


def test_settle_timeout_is_reported_without_a_stop(free_world: World) -> None:
    settings = LoopSettings(in_position_tol_rad=1e-12, settle_timeout_s=0.2)
    traj = straight()
    result, _ = run_sim(free_world, traj, settings=settings, noise_rad=1e-4)
    assert result.stopped is None and not result.settled
    assert result.duration_s == pytest.approx(traj.duration_s + 0.2, abs=2 * PERIOD_S)


# ---------------------------------------------------------------- the loop on twin servo-sim
START_ARG = "0,150,210"
POSITION_ITEM = "0x5101"  # the emulator commissioning's immediate-value position
FEEDBACK_REFERENCE = 4103  # item 1006h (feedback position), mbpoll counts from 1
WATCHDOG_S = 0.5  # PA2_95 in the emulator commissioning
UNITS_PER_DEG = 1000  # the emulator commissioning's scale


def modbus_run(port: int, trajectory: Trajectory) -> RunResult:
    driver = drivers.make(
        "modbus",
        joint_names=ROBOT.joint_names,
        limits=joint_limits(ROBOT),
        commissioning=emulator_commissioning_path(),
        host="127.0.0.1",
        port=port,
        armed=True,
    )
    guard = CommandGuard(ROBOT.joint_names, ROBOT.lower_rad, ROBOT.upper_rad, V_MAX, None, True)
    with World(ROBOT) as world:
        return execute(
            driver,
            trajectory,
            world,
            guard,
            WallClock(PERIOD_S),
            ROBOT.forward(trajectory.goal_rad),
        )


def wait_for_servo_off(status_file: Path, timeout_s: float) -> None:
    """Poll servo-sim's status file until every axis is servo OFF (or the time is up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if status_file.exists():
            stations = json.loads(status_file.read_text())["stations"].values()
            if not any(s["servo_on"] for s in stations):
                return
        time.sleep(0.05)


@pytest.mark.parametrize(
    ("faults", "kinds"),
    [
        (["--fault-alarm-after-s", "0.3"], {"drive_alarm"}),
        # the stalled joint leaves the path and falls behind its profile long before its drive
        # reports 5° of deviation
        (["--fault-following-error", "2"], {"path_deviation", "following_error"}),
        (["--fault-disconnect-after", "250"], {"link_lost"}),
        # a late or lost reply times out, or the retried read makes a cycle far over its period
        # or lets the arm fall behind its profile
        (["--fault-delay-ms", "400", "--fault-after", "250"], {"link_lost", "cycle_overrun"}),
        (["--fault-drop-every", "200"], {"link_lost", "cycle_overrun", "following_error"}),
        (["--fault-exception", "4", "--fault-after", "250"], {"modbus_exception"}),
    ],
)
def test_every_injected_fault_ends_in_a_safe_stop(
    tmp_path: Path, faults: list[str], kinds: set[str]
) -> None:
    with servo_sim(tmp_path, "--start-deg", START_ARG, *faults) as sim:
        result = modbus_run(sim.port, straight())
        wait_for_servo_off(sim.status_file, WATCHDOG_S + 1.0)
        status = sim.stop()
    assert result.stopped is not None and "\n" not in result.stopped
    assert result.stop_kind in kinds, result.stopped
    assert not result.settled and result.commands_sent <= result.cycles
    # servo OFF everywhere (by the driver, or by the drives' watchdog when the link is dead),
    # and no position write after the stop beyond the one hold per axis
    assert not any(s["servo_on"] for s in status["stations"].values())
    axes = len(status["stations"])
    assert status["writes_by_address"][POSITION_ITEM] <= axes * (result.commands_sent + 2)


# ---------------------------------------------------------------- twin run, end to end
BOUNDS_MM = {"paper-free": 3.0, "detour-sphere": 6.0}
JSON_KEYS = {
    "final_error_mm",
    "final_position_mm",
    "target_mm",
    "max_tracking_error_mm",
    "max_path_deviation_mm",
    "max_time_lag_mm",
    "min_clearance_mm",
    "duration_s",
    "wall_time_s",
    "driver",
    "stopped",
    "scenario",
    "planner",
}
IN_POSITION_UNITS = 20  # the emulator's in-position width


def check_report(out: CliResult, scenario: str, driver: str) -> dict[str, object]:
    assert out.returncode == 0, out.stderr
    report = strict_json(out.stdout)
    assert set(report) >= JSON_KEYS
    assert report["max_path_deviation_mm"] <= report["max_time_lag_mm"]
    assert report["servo_off"] is None and report["final_error_reason"] is None
    assert report["scenario"] == scenario and report["driver"] == driver
    assert report["stopped"] is None
    assert report["final_error_mm"] <= BOUNDS_MM[scenario]
    if scenario == "detour-sphere":
        assert report["min_clearance_mm"] >= 0.0  # the measured arm never touched the margin
    return report


def goal_units() -> list[int]:
    return [round(d * UNITS_PER_DEG) for d in GOAL_DEG]


@pytest.mark.parametrize("scenario", sorted(BOUNDS_MM))
def test_twin_run_sim(twin_cli: Callable[..., CliResult], tmp_path: Path, scenario: str) -> None:
    out = twin_cli("run", scenario, "--json", "--log", str(tmp_path / "run.mcap"))
    report = check_report(out, scenario, "sim")
    assert report["duration_s"] >= report["trajectory_duration_s"]


@pytest.mark.parametrize(
    ("scenario", "power_up"),
    [("paper-free", START_ARG), ("detour-sphere", "5,145,215")],  # the second needs an approach
)
def test_twin_run_modbus_tcp_then_mbpoll_reads_the_target(
    twin_cli: Callable[..., CliResult], tmp_path: Path, scenario: str, power_up: str
) -> None:
    with servo_sim(tmp_path, "--start-deg", power_up) as sim:
        out = twin_cli(
            "run", scenario, "--driver", "modbus", "--host", "127.0.0.1", "--port",
            str(sim.port), "--commissioning", "emulator", "--arm", "--json",
            "--log", str(tmp_path / "run.mcap"),
        )  # fmt: skip
        report = check_report(out, scenario, "modbus")
        # the trajectory starts where the arm is and, if that is not the start, rests there
        measured = [float(v) for v in power_up.split(",")]
        begins = [measured] if power_up == START_ARG else [measured, START_DEG.tolist()]
        np.testing.assert_allclose(report["waypoints_deg"][: len(begins)], begins, atol=1e-6)
        polled = [
            mbpoll_value(mbpoll_read(sim.port, station, FEEDBACK_REFERENCE), FEEDBACK_REFERENCE)
            for station in (1, 2, 3)
        ]
        status = sim.stop()
    np.testing.assert_allclose(polled, goal_units(), atol=IN_POSITION_UNITS)
    assert not any(s["servo_on"] for s in status["stations"].values())


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll not installed")
def test_twin_run_modbus_rtu_over_a_socat_pty_pair(
    twin_cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    scenario, baud = "detour-sphere", "115200"
    # a pty pair carries a streamed cycle in about 65 ms: run the loop at a rate it can hold
    with socat_pair(tmp_path) as (server_tty, client_tty):
        serial = ["--baud", baud, "--parity", "N"]
        with servo_sim(tmp_path, "--serial", server_tty, *serial, "--start-deg", START_ARG) as sim:
            out = twin_cli(
                "run", scenario, "--driver", "modbus", "--serial", client_tty, *serial,
                "--commissioning", "emulator", "--arm", "--json", "--rate", "20",
                "--log", str(tmp_path / "run.mcap"),
            )  # fmt: skip
            check_report(out, scenario, "modbus")
            polled = []
            for station in (1, 2, 3):
                read = subprocess.run(
                    ["mbpoll", "-m", "rtu", "-b", baud, "-P", "none", "-a", str(station),
                     "-r", str(FEEDBACK_REFERENCE), "-c", "2", "-t", "4:int", "-B", "-1",
                     client_tty],
                    capture_output=True, text=True, timeout=10,
                )  # fmt: skip
                assert read.returncode == 0, read.stdout + read.stderr
                polled.append(mbpoll_value(read, FEEDBACK_REFERENCE))
            sim.stop()
    np.testing.assert_allclose(polled, goal_units(), atol=IN_POSITION_UNITS)


def test_unarmed_modbus_run_refuses_and_writes_nothing(
    twin_cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    with servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        out = twin_cli(
            "run", "paper-free", "--driver", "modbus", "--host", "127.0.0.1", "--port",
            str(sim.port), "--commissioning", "emulator", "--log", str(tmp_path / "run.mcap"),
        )  # fmt: skip
        status = sim.stop()
    assert out.returncode == 2
    assert "not armed" in out.stderr and "--arm" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert status["writes"] == 0 and status["requests"] > 0  # it did read
    assert "servo-sim: 0 writes received" in sim.stderr


def test_no_path_exits_3_with_the_planners_reason(
    twin_cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    out = twin_cli("run", "paper-sphere", "--log", str(tmp_path / "run.mcap"))
    assert out.returncode == 3
    assert len(out.stderr.strip().splitlines()) == 1 and "no path" in out.stderr


def test_a_path_the_whole_arm_cannot_take_ends_in_a_safety_stop(
    twin_cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    """Planned with the paper's end-effector model, executed on the whole arm: the guard stops."""
    out = twin_cli(
        "run", "paper-sphere", "--collision", "ee", "--json", "--log", str(tmp_path / "r.mcap")
    )
    assert out.returncode == 4
    report = strict_json(out.stdout)
    assert report["stop_kind"] == "command_collision"
    assert "mm from the margin of sphere" in report["stopped"]
    assert report["min_clearance_mm"] >= 0.0  # stopped before the arm entered the margin
    assert out.stderr.strip().splitlines() == [f"twin run: safety stop: {report['stopped']}"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rate", "0"], "--rate 0.0 Hz outside [1, 1000]"),
        (["--driver", "modbus"], "needs exactly one of --host or --serial"),
        (["--gui"], "--gui needs a display"),
    ],
)
def test_bad_options_are_one_line_errors(
    twin_cli: Callable[..., CliResult],
    monkeypatch: pytest.MonkeyPatch,
    args: list[str],
    message: str,
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    out = twin_cli("run", "paper-free", *args)
    assert out.returncode == 2 and message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
