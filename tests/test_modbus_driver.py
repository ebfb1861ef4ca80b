"""ModbusDriver against the real emulator: in-process and as a ``twin servo-sim`` process, over
TCP on loopback and RTU on a socat pty pair; faults, arming, bindings and timeouts."""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from conftest_modbus import (
    driver_kwargs,
    emulator_binding,
    mbpoll_read,
    mbpoll_value,
    servo_sim,
    socat_pair,
    tcp_emulator,
)

import drivers
from drivers.base import (
    CommandRejected,
    ConfigurationError,
    DriveAlarm,
    DriverError,
    FollowingErrorExceeded,
    JointCommand,
    JointState,
    LinkLost,
    NotArmed,
)
from drivers.emulator import Emulator, Faults, TcpServer
from drivers.modbus import ModbusDriver, ServoOffFailed
from drivers.modbus_link import ExceptionReply, ModbusLink, TcpEndpoint
from drivers.profile import emulator_commissioning_path
from twin.bench import bus as bench_bus

GOAL_DEG = np.array([30.0, -20.0, 15.0])
PERIOD_S = 0.01
# configure + activate take about 45 requests; faults start after this many
FAULTS_AFTER = 60


def make_driver(**kwargs: object) -> ModbusDriver:
    driver = drivers.make("modbus", **driver_kwargs(**kwargs))
    assert isinstance(driver, ModbusDriver)
    return driver


def stream_to(
    driver: ModbusDriver, goal_deg: np.ndarray, move_s: float = 0.5, settle_s: float = 0.3
) -> JointState:
    """Stream a smooth-step move to ``goal_deg`` in real time, read → write each cycle."""
    t0 = time.monotonic()
    start = driver.read(0.0, PERIOD_S).position_rad
    goal = np.radians(goal_deg)
    k = 0
    while True:
        t = time.monotonic() - t0
        state = driver.read(t, PERIOD_S)
        s = min(t / move_s, 1.0)
        driver.write(JointCommand(start + (goal - start) * (3 * s * s - 2 * s**3)), t, PERIOD_S)
        if t > move_s + settle_s:
            return state
        k += 1
        time.sleep(max(0.0, t0 + k * PERIOD_S - time.monotonic()))


def expected_units(goal_deg: np.ndarray) -> list[int]:
    axes = emulator_binding().commissioning.axes
    return [axis.to_units(float(g)) for axis, g in zip(axes, goal_deg, strict=True)]


@pytest.mark.parametrize("broadcast", [False, True], ids=["per-station", "broadcast"])
def test_session_over_tcp_reaches_the_target_and_ends_servo_off(broadcast: bool) -> None:
    with tcp_emulator() as server:
        driver = make_driver(
            host="127.0.0.1", port=server.port, armed=True, start_by_broadcast=broadcast
        )
        with drivers.session(driver):
            state = stream_to(driver, GOAL_DEG)
            assert state.in_position
            assert np.allclose(np.degrees(state.position_rad), GOAL_DEG, atol=0.01)
        status = server.emulator.status()
    feedback = [status["stations"][str(n)]["feedback_units"] for n in (1, 2, 3)]
    assert np.allclose(feedback, expected_units(GOAL_DEG), atol=1)
    assert not any(s["servo_on"] for s in status["stations"].values())
    assert status["watchdog_trips"] == 0
    assert (status["broadcasts"] > 0) == broadcast


def test_unarmed_driver_reads_but_sends_no_write(tmp_path: Path) -> None:
    with servo_sim(tmp_path, "--start-deg", "0,150,210") as sim:
        driver = make_driver(host="127.0.0.1", port=sim.port)
        driver.configure()
        measured_deg = np.degrees(driver.read(0.0, PERIOD_S).position_rad)
        assert np.allclose(measured_deg, [0.0, 150.0, 210.0], atol=1e-3)
        with pytest.raises(NotArmed, match="not armed"):
            driver.activate()
        driver.cleanup()
        status = sim.stop()
    assert status["writes"] == 0 and status["requests"] > 0
    assert "servo-sim: 0 writes received" in sim.stderr


def test_unbound_signals_refuse_motion_before_any_write(tmp_path: Path) -> None:
    text = emulator_commissioning_path().read_text()
    unbound = tmp_path / "unbound.toml"
    unbound.write_text(text.replace("[signals]", "[unused]").replace("[immediate_value]", "[x]"))
    with tcp_emulator() as server:
        driver = make_driver(host="127.0.0.1", port=server.port, armed=True, commissioning=unbound)
        driver.configure()
        with pytest.raises(ConfigurationError, match="servo_on, start, alarm_reset") as info:
            driver.activate()
        assert "immediate_value" in str(info.value) and "\n" not in str(info.value)
        driver.cleanup()
        assert server.emulator.status()["writes"] == 0


def test_servo_sim_process_tcp_then_mbpoll_reads_the_target(tmp_path: Path) -> None:
    goal = np.array([-12.5, 8.0, 40.0])
    with servo_sim(tmp_path) as sim:
        driver = make_driver(host="127.0.0.1", port=sim.port, armed=True)
        with drivers.session(driver):
            stream_to(driver, goal)
        if shutil.which("mbpoll"):
            for station, units in zip((1, 2, 3), expected_units(goal), strict=True):
                value = mbpoll_value(mbpoll_read(sim.port, station, 4103), 4103)
                assert abs(value - units) <= 2, (station, value, units)
        status = sim.stop()
    assert status["writes"] > 0
    assert f"servo-sim: {status['writes']} writes received" in sim.stderr


def test_rtu_over_a_socat_pty_pair_reaches_the_target(tmp_path: Path) -> None:
    with (
        socat_pair(tmp_path) as (server_end, client_end),
        servo_sim(tmp_path, "--serial", server_end, "--baud", "115200") as sim,
    ):
        driver = make_driver(serial=client_end, baud=115200, parity="N", armed=True)
        with drivers.session(driver):
            state = stream_to(driver, GOAL_DEG, move_s=0.6, settle_s=0.4)
        status = sim.stop()
    assert np.allclose(np.degrees(state.position_rad), GOAL_DEG, atol=0.01)
    feedback = [status["stations"][str(n)]["feedback_units"] for n in (1, 2, 3)]
    assert np.allclose(feedback, expected_units(GOAL_DEG), atol=2)
    assert status["crc_errors"] == 0 and status["t2_violations"] == 0


@pytest.mark.parametrize(
    ("faults", "error", "watchdog_needed"),
    [
        (Faults(drop_every=7, after_requests=FAULTS_AFTER), LinkLost, False),
        (Faults(delay_s=0.3, after_requests=FAULTS_AFTER), LinkLost, False),
        (Faults(exception_code=3, after_requests=FAULTS_AFTER), ExceptionReply, True),
        (Faults(alarm_after_s=0.2, fault_station=2), DriveAlarm, False),
        (Faults(stall_station=3), FollowingErrorExceeded, False),
        (Faults(disconnect_after=FAULTS_AFTER + 20), LinkLost, True),
    ],
    ids=["drop", "delay", "exception", "alarm", "stall", "disconnect"],
)
def test_every_fault_ends_in_a_safe_stop_and_no_further_writes(
    faults: Faults, error: type[DriverError], watchdog_needed: bool
) -> None:
    with tcp_emulator(faults) as server:
        emulator = server.emulator
        driver = make_driver(host="127.0.0.1", port=server.port, armed=True)
        driver.configure()
        driver.activate()
        with pytest.raises(error) as info:
            stream_to(driver, GOAL_DEG, move_s=1.5, settle_s=1.0)
        message = str(info.value)
        assert message and "\n" not in message
        writes = emulator.status()["writes"]
        with pytest.raises(DriverError, match="stopped after"):
            driver.write(JointCommand(np.radians(GOAL_DEG)), 9.0, PERIOD_S)
        try:  # a drive that cannot answer cannot confirm servo OFF: deactivate says so
            driver.deactivate()
        except ServoOffFailed as exc:
            assert "servo OFF not confirmed" in str(exc) and "\n" not in str(exc)
        driver.cleanup()
        if watchdog_needed:  # the link is unusable: the drive's own PA2_95 time-over acts
            time.sleep(0.6)
        status = emulator.status()
    assert status["writes"] == writes
    assert not any(s["servo_on"] for s in status["stations"].values()), status["stations"]


def _status(sim) -> dict:
    """The emulator's status file, read again until it parses (it is rewritten as it runs)."""
    for _ in range(50):
        with contextlib.suppress(json.JSONDecodeError):
            return json.loads(sim.status_file.read_text())
        time.sleep(0.02)
    raise AssertionError(f"{sim.status_file}: never a whole JSON document")


@pytest.mark.parametrize(
    "fault_args",
    [("--fault-delay-ms", "150"), ("--fault-drop-every", "5")],
    ids=["delay", "drop"],
)
def test_rtu_faults_end_in_link_lost_and_servo_off(
    tmp_path: Path, fault_args: tuple[str, str]
) -> None:
    after = ("--fault-after", str(FAULTS_AFTER))
    with (
        socat_pair(tmp_path) as (server_end, client_end),
        servo_sim(tmp_path, "--serial", server_end, "--baud", "115200", *fault_args, *after) as sim,
    ):
        driver = make_driver(serial=client_end, baud=115200, parity="N", armed=True)
        driver.configure()
        driver.activate()
        with pytest.raises(LinkLost, match="no answer"):
            stream_to(driver, GOAL_DEG, move_s=1.5, settle_s=1.0)
        with contextlib.suppress(ServoOffFailed):  # replies too late to confirm it
            driver.deactivate()
        driver.cleanup()
        # A link that no longer answers in time gets no servo-OFF write (it would only queue):
        # the drives then go OFF by their own watchdog (PA2_95, 0.5 s in the emulator).
        deadline = time.monotonic() + 3.0
        while any(s["servo_on"] for s in _status(sim)["stations"].values()):
            assert time.monotonic() < deadline, _status(sim)["stations"]
            time.sleep(0.1)
        status = sim.stop()
    assert not any(s["servo_on"] for s in status["stations"].values()), status["stations"]
    assert status["crc_errors"] == 0


def test_timeouts_are_short() -> None:
    with tcp_emulator(Faults(delay_s=1.0, after_requests=9)) as server:
        driver = make_driver(host="127.0.0.1", port=server.port, timeout_s=0.05)
        driver.configure()
        t0 = time.perf_counter()
        with pytest.raises(LinkLost, match="no answer"):
            driver.read(0.0, PERIOD_S)
        elapsed_s = time.perf_counter() - t0
        driver.cleanup()
    # one read retried once: 2 x 50 ms plus backoff, far from pymodbus' 3 s x 4 default
    assert elapsed_s < 0.9


def test_nothing_listening_is_a_quick_link_lost() -> None:
    with tcp_emulator() as server:
        port = server.port
    driver = make_driver(host="127.0.0.1", port=port)
    with pytest.raises(LinkLost, match="cannot open"):
        driver.configure()


def test_command_checks_limits_and_speed_before_sending() -> None:
    with tcp_emulator() as server:
        driver = make_driver(
            host="127.0.0.1", port=server.port, armed=True, start_by_broadcast=False
        )
        with drivers.session(driver):
            driver.read(0.0, PERIOD_S)
            # immediate speed: the joint limit (90 °/s = 1500 r/min at gear 100) + 20 %
            stored = server.emulator.stations[1].stored
            assert stored[emulator_binding().immediate.speed] == 1800_00
            writes = server.emulator.status()["writes"]
            with pytest.raises(CommandRejected, match="joint1"):
                driver.write(JointCommand(np.radians([175.0, 0.0, 0.0])), 0.0, PERIOD_S)
            with pytest.raises(CommandRejected, match="measured position"):
                driver.write(JointCommand(np.radians([20.0, 0.0, 0.0])), 0.0, PERIOD_S)
            driver.write(JointCommand(np.radians([0.5, 0.0, 0.0])), 0.0, PERIOD_S)
            with pytest.raises(CommandRejected, match="previous command"):
                driver.write(JointCommand(np.radians([5.0, 0.0, 0.0])), 0.01, PERIOD_S)
            assert server.emulator.status()["writes"] == writes + 9


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({}, "exactly one of host"),
        ({"host": "127.0.0.1", "serial": "/dev/null"}, "exactly one of host"),
        ({"serial": "/dev/null", "baud": 12345}, "baud 12345 not one of"),
        ({"host": "127.0.0.1", "parity": "X"}, "parity"),
        ({"host": "127.0.0.1", "joint_names": ("a", "b")}, "3 axes for 2 joints"),
        ({"host": "127.0.0.1", "timeout_s": 3.0}, "timeout_s"),
    ],
)
def test_bad_construction_is_a_configuration_error(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        drivers.make("modbus", **driver_kwargs(**kwargs))


def test_scale_round_trip_in_the_driver_reading() -> None:
    with tcp_emulator() as server:
        driver = make_driver(host="127.0.0.1", port=server.port, armed=True)
        with drivers.session(driver):
            state = stream_to(driver, np.array([1.0, 0.0, -1.0]), move_s=0.2, settle_s=0.2)
    deg = np.degrees(state.position_rad)
    step_deg = 1 / emulator_binding().commissioning.axes[0].units_per_deg
    assert math.isclose(deg[0], 1.0, abs_tol=2 * step_deg)
    assert math.isclose(deg[2], -1.0, abs_tol=2 * step_deg)


def test_bus_limit_uses_the_manuals_frame_times() -> None:
    # fact sheet §6: a 13-byte query takes about 3.7 ms and an 8-byte reply 2.3 ms at 38400
    profile = emulator_binding().profile
    frames_s = bench_bus.transaction_s(profile, 13, 8, 38400) - 0.0025 - 0.005  # T0, T2
    assert frames_s == pytest.approx(0.0037 + 0.0023, abs=1e-4)
    slow, fast = bench_bus.bus_limit(profile, 38400), bench_bus.bus_limit(profile, 115200)
    assert slow["driver_cycle_ms"] > fast["driver_cycle_ms"] > fast["minimal_cycle_ms"]


def test_bench_bus_prints_json_figures(tmp_path: Path, twin_cli) -> None:
    out = tmp_path / "bus.json"
    result = twin_cli("bench", "bus", "--tcp-cycles", "20", "--rtu-cycles", "4", "--json", str(out))
    assert result.returncode == 0, result.stderr
    figures = json.loads(out.read_text())
    tcp = figures["measured"]["tcp"]
    assert tcp["per_station_start"]["requests_per_cycle"] == 15
    assert tcp["broadcast_start"]["requests_per_cycle"] == 11
    assert tcp["broadcast_start"]["cycle"]["rate_hz"] > 0 and tcp["emulator_writes"] > 0
    assert set(figures["bus_limit"]) == {"38400", "115200"}


def test_link_reconnects_with_backoff_after_the_server_went_away() -> None:
    first = TcpServer(Emulator(emulator_binding(), Faults(disconnect_after=1)), "127.0.0.1", 0)
    first.start()
    port = first.port
    link = ModbusLink(TcpEndpoint("127.0.0.1", port), timeout_s=0.1, backoff_s=0.02)
    link.connect()
    assert link.read_registers(1, 0x1006, 2) == [0, 0]
    with pytest.raises(LinkLost):  # the emulator went dead: both tries fail
        link.read_registers(1, 0x1006, 2)
    first.stop()
    second = TcpServer(Emulator(emulator_binding(), initial_units={1: 7}), "127.0.0.1", port)
    second.start()
    try:
        assert link.read_registers(1, 0x1006, 2) == [0, 7]
    finally:
        link.close()
        second.stop()
    assert link.stats["read_retries"] >= 1 and link.stats["failures"] >= 2
