"""The hardware path checks what the arm does (issue 10 items 1–7 and 9, issue 11 item 2).

Each test reproduces one reported case against the real emulator (``twin servo-sim`` as a
separate process on 127.0.0.1), with Debian's ``mbpoll`` or a raw socket as a second Modbus
client, and shows the new behaviour: a safety stop with exit 4 and a one-line reason, joints
never past their limits by more than one cycle's motion, no position write after the stop, and
every ``--json`` output strict JSON (no NaN). A seeded fuzz run sends random and malformed
frames and register writes from a second client during an armed run.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO, strict_json
from conftest_modbus import driver_kwargs, servo_sim, socat_pair, tcp_emulator

import drivers
from drivers.base import DriveAlarm, JointCommand, LinkLost
from drivers.emulator import Faults
from drivers.modbus import POLL_S, ModbusDriver, ServoOffFailed
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.trajectory import retime
from twin.execution.safety import MonitorLimits, MotionMonitor, SafetyStop
from twin.model.world import World
from twin.recording.reader import load

ROBOT = Palletizer()
LOWER_DEG, UPPER_DEG = np.asarray(ROBOT.lower_deg), np.asarray(ROBOT.upper_deg)
START_ARG = "0,150,210"
UNITS_PER_DEG = 1000  # the emulator commissioning's scale
CONT = 0x0000  # communication CONT word: bit0 servo ON (CONT9), bit1 START (CONT10)
IMMEDIATE_STATUS = 0x5100  # immediate value status (bit 24 = INC)
IMMEDIATE_POSITION = 0x5101
INCREMENTAL = 33488896  # 0x01FF0000: status INC, M code none
PERIOD_S = 1.0 / 60.0
LIMITS = MonitorLimits()
WATCHDOG_S = 0.5  # the emulator commissioning's PA2_95
MAX_GAP_S = WATCHDOG_S / 2  # the monitor's longest gap between two samples on these drives
MARGIN_MM = 50.0  # the built-in scenarios' collision margin: the path deviation bound
# how far a joint may get past a limit before the next cycle sees it: one bounded step
ONE_CYCLE_DEG = LIMITS.speed_slack * 60.0 * MAX_GAP_S


@dataclass
class Run:
    returncode: int
    report: dict[str, Any]
    stderr: str
    log: Path


def run_args(port: int, log: Path, scenario: str = "paper-free", *extra: str) -> list[str]:
    """An armed TCP run in stream mode (set-points every cycle, the mode these cases were
    reported in; ``auto`` would pick segment mode on a slow link, see tests/test_segments.py)."""
    return [
        sys.executable, "-m", "twin", "run", scenario, "--driver", "modbus",
        "--host", "127.0.0.1", "--port", str(port), "--commissioning", "emulator",
        "--arm", "--json", "--log", str(log), "--mode", "stream", *extra,
    ]  # fmt: skip


@contextmanager
def twin_run(port: int, log: Path, scenario: str = "paper-free") -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(
        run_args(port, log, scenario), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def finish(proc: subprocess.Popen, log: Path, timeout_s: float = 60.0) -> Run:
    out, err = proc.communicate(timeout=timeout_s)
    report = strict_json(out.decode())
    assert isinstance(report, dict)
    return Run(proc.returncode, report, err.decode(), log)


def run_to_end(port: int, log: Path, scenario: str = "paper-free") -> Run:
    with twin_run(port, log, scenario) as proc:
        return finish(proc, log)


def wait_armed(status_file: Path, timeout_s: float = 60.0) -> None:
    """Until the emulator's status file shows every drive servo ON (the run has started)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with suppress(FileNotFoundError, json.JSONDecodeError):
            stations = json.loads(status_file.read_text())["stations"].values()
            if all(s["servo_on"] for s in stations):
                return
        time.sleep(0.05)
    raise AssertionError("the run never switched the drives on")


def mbpoll_write(port: int, station: int, address: int, value: int) -> None:
    """Debian's mbpoll as a second client: one big-endian int32 written at ``address``."""
    command = ["mbpoll", "-m", "tcp", "-p", str(port), "-a", str(station), "-0", "-1"]
    command += ["-r", str(address), "-t", "4:int", "-B", "127.0.0.1", str(value)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=10)
    assert done.returncode == 0, done.stdout + done.stderr


def mbap_write(sock: socket.socket, station: int, address: int, values: list[int]) -> None:
    """A raw Modbus TCP FC10 write of 32-bit items (two registers each, high word first)."""
    regs = [r for v in values for r in ((v >> 16) & 0xFFFF, v & 0xFFFF)]
    pdu = struct.pack(">BHHB", 0x10, address, len(regs), 2 * len(regs))
    pdu += struct.pack(f">{len(regs)}H", *regs)
    sock.sendall(struct.pack(">HHHB", random.randrange(65536), 0, len(pdu) + 1, station) + pdu)


def check_safety_stop(run: Run, kinds: set[str]) -> None:
    """Exit 4, one line on stderr naming the cause, joints within one cycle of their limits."""
    assert run.returncode == 4, run.stderr
    report = run.report
    assert report["stop_kind"] in kinds, report["stopped"]
    stop_line = f"twin run: safety stop: {report['stopped']}"
    assert stop_line in run.stderr.splitlines() and "Traceback" not in run.stderr
    measured = load(run.log).measured_rad
    assert len(measured) == report["cycles"]
    deg = np.degrees(measured)
    assert np.all(deg >= LOWER_DEG - ONE_CYCLE_DEG - LIMITS.limit_tolerance_deg)
    assert np.all(deg <= UPPER_DEG + ONE_CYCLE_DEG + LIMITS.limit_tolerance_deg)


def hold_writes(status: dict[str, Any], report: dict[str, Any]) -> int:
    """Position writes beyond activation (one per axis) and the run's commands (3 each)."""
    return status["writes_by_address"].get(f"0x{IMMEDIATE_POSITION:04X}", 0) - 3 * (
        1 + report["commands_sent"]
    )


def check_no_position_write_after_the_stop(status: dict[str, Any], report: dict[str, Any]) -> None:
    """Only the stop's own hold (at most one per axis, at the measured position) follows it,
    and the drives end where the twin last measured them, servo OFF."""
    assert 0 <= hold_writes(status, report) <= 3
    final_units = [status["stations"][str(n)]["feedback_units"] for n in (1, 2, 3)]
    measured_units = np.asarray(report["final_joints_deg"]) * UNITS_PER_DEG
    np.testing.assert_allclose(final_units, measured_units, atol=0.5 * UNITS_PER_DEG)
    assert not any(s["servo_on"] for s in status["stations"].values())


needs_mbpoll = pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll not installed")


@contextmanager
def machine_load(busy: int) -> Iterator[None]:
    """``busy`` processes spinning ``while 1: pass`` for the duration (2 fill this 2-core
    machine), each ended by its own pid afterwards."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(busy)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait(timeout=10)


# ---------------------------------------------------------------- the bounds under load
@pytest.mark.slow
def test_a_run_on_a_heavily_loaded_machine_does_not_stop_falsely(tmp_path: Path) -> None:
    """With two busy loops beside it, an armed stream run still completes: the monitor's
    bounds (half the watchdog between samples, the measured link cycle and ramp, the collision
    margin) leave room for a loaded scheduler, and the CONT word is never rewritten between
    activation and servo OFF."""
    with machine_load(2), servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        run = run_to_end(sim.port, tmp_path / "run.mcap")
        time.sleep(0.3)
        status = sim.stop()
    assert run.returncode == 0, run.stderr
    assert run.report["stopped"] is None and run.report["settled"] and run.report["met"]
    assert run.report["max_path_deviation_mm"] <= MARGIN_MM
    assert status["watchdog_trips"] == 0 and cont_words_after_activation(status) == 0
    assert all(status["stations"][n]["servo_on_edges"] == 1 for n in ("1", "2", "3"))


# ---------------------------------------------------------------- item 1: runaways
@needs_mbpoll
@pytest.mark.slow
@pytest.mark.parametrize("busy", [0, 2])
def test_incremental_mode_from_a_second_client_is_stopped_within_a_cycle(
    tmp_path: Path, busy: int
) -> None:
    """Reported: joint 1 measured at 462.7° (limit 120°), exit 0. Now: a stop at the first
    cycle that sees the drive leave its path, long before the limit; on a loaded machine too
    (``busy`` spinning processes)."""
    with machine_load(busy), servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        with twin_run(sim.port, tmp_path / "run.mcap") as proc:
            wait_armed(sim.status_file)
            time.sleep(0.8)
            mbpoll_write(sim.port, 1, IMMEDIATE_STATUS, INCREMENTAL)
            run = finish(proc, tmp_path / "run.mcap")
        time.sleep(0.6)
        status = sim.stop()
    check_safety_stop(run, {"path_deviation", "measured_step", "following_error", "joint_limit"})
    assert run.report["stopped"].count("\n") == 0 and "bound" in run.report["stopped"]
    check_no_position_write_after_the_stop(status, run.report)
    assert np.all(np.asarray(run.report["measured_range_deg"][1]) <= UPPER_DEG + 0.1)


@pytest.mark.slow
def test_a_second_clients_target_and_start_is_stopped(tmp_path: Path) -> None:
    """Reported: a second client's own target + START gave 231 mm of tracking error, exit 0."""
    with servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        with twin_run(sim.port, tmp_path / "run.mcap") as proc:
            wait_armed(sim.status_file)
            time.sleep(0.8)
            attacks = 0
            with socket.create_connection(("127.0.0.1", sim.port), timeout=2.0) as sock:
                while proc.poll() is None and attacks < 100:  # joint 2 back to its start
                    mbap_write(sock, 2, IMMEDIATE_POSITION, [150 * UNITS_PER_DEG])
                    mbap_write(sock, 2, CONT, [1])
                    mbap_write(sock, 2, CONT, [3])  # START's rising edge
                    attacks += 1
                    time.sleep(0.01)
            run = finish(proc, tmp_path / "run.mcap")
        time.sleep(0.8)  # the attacker's last servo ON ends by the drive's watchdog
        status = sim.stop()
    check_safety_stop(run, {"path_deviation", "measured_step", "following_error"})
    assert 0 <= hold_writes(status, run.report) - attacks <= 3
    assert not any(s["servo_on"] for s in status["stations"].values())


# ---------------------------------------------------------------- item 2: slow links
@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "delay_ms", "after", "busy"),
    [
        ("paper-free", "50", "1000", 0),
        ("detour-sphere", "60", "80", 0),
        ("paper-free", "50", "1000", 2),
    ],
)
def test_a_slow_link_is_a_safety_stop(
    tmp_path: Path, scenario: str, delay_ms: str, after: str, busy: int
) -> None:
    """Reported: exit 0 with 1760 mm tracking error; 11 cycles in 5.1 s on detour-sphere.
    Also on a loaded machine (``busy`` spinning processes)."""
    faults = ("--fault-delay-ms", delay_ms, "--fault-after", after)
    with machine_load(busy), servo_sim(tmp_path, "--start-deg", START_ARG, *faults) as sim:
        run = run_to_end(sim.port, tmp_path / "run.mcap", scenario)
        time.sleep(0.6)
        status = sim.stop()
    check_safety_stop(run, {"cycle_overrun"})
    assert run.report["stopped"].startswith("cycle took ")
    assert "over the bound 250.0 ms (half the drives' watchdog; " in run.report["stopped"]
    assert 0 <= hold_writes(status, run.report) <= 3
    if run.report["min_clearance_mm"] is not None:
        assert run.report["min_clearance_mm"] >= 0.0


def test_the_clearance_covers_the_motion_between_two_samples() -> None:
    """Two samples on either side of a sphere, both clear of it: the straight motion between
    them crosses it, and the swept check says so (the sampled poses alone would not)."""
    a, b = np.array([20.0, 90.0, 270.0]), np.array([40.0, 90.0, 270.0])
    middle = ROBOT.forward_deg((a + b) / 2)
    sphere = Sphere("ball", tuple(middle), 60.0)
    traj = retime(np.vstack((a, b)), np.radians([60.0] * 3), np.radians([120.0] * 3))
    with World(ROBOT, [sphere], margin_mm=10.0) as world:
        for q in (a, b):
            world.set_joint_positions_deg(q)
            assert world.min_clearance("body").clearance_mm > 0.0
        monitor = MotionMonitor(world, traj, 1.0, MonitorLimits(path_deviation_limit_mm=1e6))
        monitor.start(np.radians(a), 0.0)
        seen: list[float | None] = []
        with pytest.raises(SafetyStop, match="inside the margin of ball") as info:
            monitor.observe(np.radians(b), 0.5, 0.5, lambda f: seen.append(f.clearance_mm))
        assert info.value.reason == "collision" and "swept" in str(info.value)
        assert seen[0] is not None and seen[0] < 0.0
        np.testing.assert_allclose(world.joint_positions(), np.radians(b), atol=1e-9)


# ---------------------------------------------------------------- item 3: no re-energising
@pytest.mark.slow
def test_the_stop_after_a_watchdog_trip_never_turns_a_drive_on(tmp_path: Path) -> None:
    """Reported: after SIGSTOP of the twin for 2 s the stop sent CONT=1 and START to every
    station before CONT=0. Now the dropped drives get servo OFF and nothing else."""
    with servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        with twin_run(sim.port, tmp_path / "run.mcap") as proc:
            wait_armed(sim.status_file)
            time.sleep(0.5)
            proc.send_signal(signal.SIGSTOP)
            time.sleep(2.0)
            frozen = json.loads(sim.status_file.read_text())
            proc.send_signal(signal.SIGCONT)
            run = finish(proc, tmp_path / "run.mcap")
        time.sleep(0.6)
        status = sim.stop()
    assert frozen["watchdog_trips"] == 3 and not any(
        s["servo_on"] for s in frozen["stations"].values()
    )
    check_safety_stop(run, {"drive_alarm", "stale_readings"})

    def since_pause(key: str) -> int:
        return status["writes_by_address"].get(key, 0) - frozen["writes_by_address"].get(key, 0)

    # after the pause: no CONT broadcast (servo ON, START), exactly one servo OFF per station
    # (CONT = 0), and at most the positions of the interrupted cycle: no hold target
    assert status["broadcasts"] == frozen["broadcasts"]
    assert since_pause(f"0x{CONT:04X}") == 3
    assert since_pause(f"0x{IMMEDIATE_POSITION:04X}") <= 3
    assert status["watchdog_trips"] == 3 and not any(
        s["servo_on"] for s in status["stations"].values()
    )


def check_switched_off_stays_off(run: Run, status: dict[str, Any]) -> None:
    """The run stopped on station 2's lost ready, station 2 was switched on once (at
    activation) and never again, and only the two live axes got a hold."""
    check_safety_stop(run, {"drive_alarm"})
    assert run.report["stopped"].startswith("drive_alarm: J2 (station 2): drive no longer ready")
    assert status["stations"]["2"]["servo_on_edges"] == 1
    assert [status["stations"][n]["servo_on_edges"] for n in ("1", "3")] == [1, 1]
    assert hold_writes(status, run.report) <= 2
    assert not any(s["servo_on"] for s in status["stations"].values())


def cont_words_after_activation(status: dict[str, Any]) -> int:
    """CONT-word writes beyond activation's (alarm reset, 0, servo ON per station) and servo
    OFF's (one per station): any other would rewrite servo ON."""
    return status["writes_by_address"].get(f"0x{CONT:04X}", 0) - 3 * 3 - 3


@pytest.mark.slow
def test_a_drive_switched_off_between_read_and_write_stays_off(tmp_path: Path) -> None:
    """The worst instant for another client's CONT = 0: right after the run read station 2's
    OUT word, before the cycle's writes (the emulator clears station 2's CONT word there, the
    first time after activation). Before: every cycle's CONT write carried servo ON and undid
    it, so the run went on; now START goes through its coil, station 2 stays off and the next
    read stops the run, naming it."""
    faults = Faults(cont_off_after_read=2, after_requests=400)  # some 25 cycles in
    initial = {1: 0, 2: 150 * UNITS_PER_DEG, 3: 210 * UNITS_PER_DEG}
    with tcp_emulator(faults, initial_units=initial) as server:
        run = run_to_end(server.port, tmp_path / "run.mcap")
        time.sleep(0.6)
        status = server.emulator.status()
    assert status["requests"] > 400 and server.emulator.faults.cont_off_after_read is None
    check_switched_off_stays_off(run, status)
    assert cont_words_after_activation(status) == 0


@pytest.mark.slow
def test_a_drive_switched_off_by_another_client_is_not_switched_back_on(tmp_path: Path) -> None:
    """A second client watches station 2's CONT word and writes CONT = 0 as soon as it sees
    the cycle's first START write (START dropped, servo ON still set): inside the cycle's
    write phase, where a CONT word carrying servo ON would switch the drive back on."""
    with servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        with twin_run(sim.port, tmp_path / "run.mcap") as proc:
            wait_armed(sim.status_file)
            time.sleep(0.5)
            attacks = switch_off_at_start_edges(sim.port, proc, station=2)
            run = finish(proc, tmp_path / "run.mcap")
        time.sleep(0.6)
        status = sim.stop()
    assert attacks >= 1
    check_switched_off_stays_off(run, status)


def switch_off_at_start_edges(port: int, proc: subprocess.Popen, station: int) -> int:
    """Poll ``station``'s CONT word; each time START is seen falling with servo ON still set,
    write CONT = 0. Returns how many CONT = 0 writes were sent (until the run ends, 5 s)."""
    attacks, was_started = 0, False
    deadline = time.monotonic() + 5.0
    with socket.create_connection(("127.0.0.1", port), timeout=2.0) as sock:
        while proc.poll() is None and time.monotonic() < deadline:
            word = mbap_read_item(sock, station, CONT)
            servo_on, started = bool(word & 1), bool(word & 2)
            if servo_on and was_started and not started:
                mbap_write(sock, station, CONT, [0])
                sock.recv(64)
                attacks += 1
            was_started = started
    return attacks


def mbap_read_item(sock: socket.socket, station: int, address: int) -> int:
    """A raw Modbus TCP FC03 read of one 32-bit item; the reply's value."""
    pdu = struct.pack(">BHH", 0x03, address, 2)
    sock.sendall(struct.pack(">HHHB", random.randrange(65536), 0, len(pdu) + 1, station) + pdu)
    reply = sock.recv(64)
    assert len(reply) == 7 + 2 + 4, reply.hex()
    return struct.unpack(">I", reply[9:13])[0]


# ---------------------------------------------------------------- item 4: refused servo OFF
@pytest.mark.slow
def test_a_refused_servo_off_is_retried_and_reported(tmp_path: Path) -> None:
    """Reported: every servo-OFF write got an exception reply and the recording said
    ``servo_off``. Now: retried, and stderr, the report and /events say what happened."""
    faults = ("--fault-exception", "4", "--fault-after", "1000")
    with servo_sim(tmp_path, "--start-deg", START_ARG, *faults) as sim:
        run = run_to_end(sim.port, tmp_path / "run.mcap")
        time.sleep(0.8)  # the drives' own watchdog switches them off
        status = sim.stop()
    check_safety_stop(run, {"modbus_exception"})
    servo_off = run.report["servo_off"]
    assert servo_off.startswith("servo OFF not confirmed: J1 (station 1) refused 3 times")
    assert "exception 04h" in servo_off and "watchdog" in servo_off and "\n" not in servo_off
    assert f"twin run: {servo_off}" in run.stderr.splitlines()
    kinds = [e.kind for e in load(run.log).events]
    assert "servo_off_failed" in kinds and "servo_off" not in kinds
    assert status["watchdog_trips"] == 3


# ---------------------------------------------------------------- item 5: activation
@pytest.mark.slow
def test_activation_on_a_slow_link_keeps_every_watchdog(tmp_path: Path) -> None:
    """Reported: ``--fault-delay-ms 30``: "drives not ready 1.00 s after servo ON", station 1's
    watchdog expiring while 2 and 3 were set up. Now activation passes without a trip, and the
    run stops for its slow cycles instead."""
    with servo_sim(tmp_path, "--start-deg", START_ARG, "--fault-delay-ms", "30") as sim:
        run = run_to_end(sim.port, tmp_path / "run.mcap")
        status = sim.stop()
    check_safety_stop(run, {"cycle_overrun"})
    assert status["watchdog_trips"] == 0
    assert "activated" in [e.kind for e in load(run.log).events]


@pytest.mark.slow
def test_a_watchdog_trip_during_activation_names_the_silent_station() -> None:
    with tcp_emulator(Faults(delay_s=0.2)) as server:
        driver = drivers.make(
            "modbus", **driver_kwargs(host="127.0.0.1", port=server.port, armed=True, timeout_s=0.5)
        )
        driver.configure()
        with pytest.raises(DriveAlarm) as info:
            driver.activate()
        driver.cleanup()
        status = server.emulator.status()
    message = str(info.value)
    assert re.fullmatch(
        r"drives not ready 1\.00 s after servo ON: J(\d) \(station \1\) went \d\.\d\d s "
        r"without a query, over its watchdog 0\.50 s \(PA2_95; a reply takes 2\d\d ms\)",
        message,
    ), message
    assert status["watchdog_trips"] >= 1


# ---------------------------------------------------------------- item 6: pace and ownership
def test_the_stop_sequence_polls_at_the_bus_pace() -> None:
    """Reported: 846 FC03 in 116 ms. Now one round of reads per POLL_S at most."""
    with tcp_emulator() as server:
        driver = drivers.make(
            "modbus", **driver_kwargs(host="127.0.0.1", port=server.port, armed=True)
        )
        assert isinstance(driver, ModbusDriver)
        driver.configure()
        driver.activate()
        q = driver.read(0.0, PERIOD_S).position_rad
        for k in range(1, 10):  # move away so that the stop has to wait for the motors
            driver.read(k * PERIOD_S, PERIOD_S)
            driver.write(JointCommand(q + np.radians(0.5) * k), k * PERIOD_S, PERIOD_S)
        before = server.emulator.status()["requests"]
        t0 = time.monotonic()
        driver.deactivate()
        elapsed_s = time.monotonic() - t0
        driver.cleanup()
        requests = server.emulator.status()["requests"] - before
    rounds = elapsed_s / POLL_S + 2
    assert requests <= 6 * rounds + 9 + 12  # reads per round, the live check, hold + OFF


@pytest.mark.slow
def test_no_request_of_the_stop_waits_in_a_dead_link(tmp_path: Path) -> None:
    """Reported: three servo-OFF writes reached a resumed emulator 1.06 s after the twin
    exited. Now a station that does not answer gets a read probe, not a write."""
    with servo_sim(tmp_path) as sim:  # at 0° (the test limits are ±90° for joint 2)
        driver = drivers.make(
            "modbus", **driver_kwargs(host="127.0.0.1", port=sim.port, armed=True)
        )
        driver.configure()
        driver.activate()
        for k in range(25):  # reads only (the watchdog is fed) until the status file is current
            driver.read(k * 0.05, 0.05)
            time.sleep(0.05)
        baseline = json.loads(sim.status_file.read_text())["writes"]
        os.kill(sim.proc.pid, signal.SIGSTOP)
        try:
            with pytest.raises(LinkLost):
                driver.read(2.0, 0.05)
            with pytest.raises(ServoOffFailed, match="no answer, nothing sent") as info:
                driver.deactivate()
            driver.cleanup()
        finally:
            os.kill(sim.proc.pid, signal.SIGCONT)
        time.sleep(1.2)
        status = sim.stop()
    assert "J1 (station 1) no answer, nothing sent, J2" in str(info.value)
    assert status["writes"] == baseline  # nothing of the stop sequence waited in the line


# ---------------------------------------------------------------- item 7: JSON
@pytest.mark.slow
def test_an_alarm_at_servo_on_reports_null_with_a_reason_not_nan(tmp_path: Path) -> None:
    with servo_sim(tmp_path, "--start-deg", START_ARG, "--fault-alarm-after-s", "0") as sim:
        run = run_to_end(sim.port, tmp_path / "run.mcap")
        sim.stop()
    assert run.returncode == 4 and run.report["stop_kind"] == "drive_alarm"
    assert run.report["final_error_mm"] is None and run.report["final_position_mm"] is None
    assert run.report["final_error_reason"].startswith("no cycle measured the arm")
    assert run.report["cycles"] == 0 and run.report["commands_sent"] == 0


# ---------------------------------------------------------------- item 9: RTU settings
def test_rtu_parity_a_pty_refuses_names_the_cause(tmp_path: Path) -> None:
    """Reported: "cannot open rtu:…@115200/E/1" without pyserial's cause (EINVAL)."""
    with socat_pair(tmp_path) as (_, client_tty):
        out = subprocess.run(
            [sys.executable, "-m", "twin", "run", "paper-free", "--driver", "modbus",
             "--serial", client_tty, "--baud", "115200", "--parity", "E",
             "--commissioning", "emulator", "--log", str(tmp_path / "run.mcap")],
            capture_output=True, text=True, timeout=60, cwd=REPO,
        )  # fmt: skip
    assert out.returncode == 5
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "@115200/E/1: the device refused the line settings 115200 8E1" in lines[0]
    assert "EINVAL" in lines[0]


# ---------------------------------------------------------------- fuzz: a hostile second client
FUZZ_ADDRESSES = (CONT, 0x0100, 0x1006, 0x415E, 0x415D, IMMEDIATE_STATUS, IMMEDIATE_POSITION)
FUZZ_COILS = (0x0208, 0x0209, 0x020A, 0x0305)  # servo ON, START, alarm reset; OUT6 (read-only)


def fuzz_frames(rng: random.Random) -> bytes:
    """One hostile message: random bytes, a bad MBAP header, or a plausible FC03/FC10/FC05."""
    kind = rng.randrange(6)
    tid, station = rng.randrange(65536), rng.choice((0, 1, 2, 3, 7, 247))
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 40))
    if kind == 1:  # wrong protocol id, lengths that lie
        pdu = rng.randbytes(rng.randrange(0, 12))
        length = rng.choice((0, 1, len(pdu) + 1, len(pdu) + 9))
        return struct.pack(">HHHB", tid, rng.randrange(1, 65536), length, station) + pdu
    address = rng.choice(FUZZ_ADDRESSES) + rng.choice((0, 0, 1, rng.randrange(65536)))
    address &= 0xFFFF
    if kind == 2:
        pdu = struct.pack(">BHH", 0x03, address, rng.choice((1, 2, 4, 200)))
    elif kind == 5:  # a CONT coil: servo ON, START, alarm reset from another client
        coil = rng.choice((*FUZZ_COILS, rng.randrange(65536)))
        pdu = struct.pack(">BHH", 0x05, coil, rng.choice((0x0000, 0xFF00, rng.randrange(65536))))
    else:
        value = rng.choice((0, 1, 3, 4, INCREMENTAL, rng.randrange(2**32)))
        regs = [(value >> 16) & 0xFFFF, value & 0xFFFF]
        pdu = struct.pack(">BHHB2H", 0x10, address, 2, 4, *regs)
    return struct.pack(">HHHB", tid, 0, len(pdu) + 1, station) + pdu


def fuzz(port: int, seed: int, duration_s: float) -> int:
    """Send hostile messages for ``duration_s``; returns how many were sent."""
    rng = random.Random(seed)
    sent = 0
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        with suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2) as sock:
            for _ in range(rng.randrange(1, 6)):
                sock.sendall(fuzz_frames(rng))
                sent += 1
                time.sleep(rng.uniform(0.0, 0.15))
            with suppress(OSError):
                sock.recv(512)
    return sent


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_a_hostile_second_client_never_gets_an_unsafe_exit_0(tmp_path: Path, seed: int) -> None:
    log = tmp_path / "run.mcap"
    with servo_sim(tmp_path, "--start-deg", START_ARG) as sim:
        with twin_run(sim.port, log) as proc:
            wait_armed(sim.status_file)
            sent = fuzz(sim.port, seed, duration_s=4.0)
            run = finish(proc, log)
        time.sleep(0.6)
        status = sim.stop()
    assert sent > 10
    assert run.returncode in (0, 4), run.stderr
    if run.returncode == 4:
        check_safety_stop(run, {run.report["stop_kind"]})
        assert not any(s["servo_on"] for s in status["stations"].values())
        return
    report = run.report
    assert report["stopped"] is None and report["servo_off"] is None
    deg = np.degrees(load(log).measured_rad)
    assert np.all(deg >= LOWER_DEG - LIMITS.limit_tolerance_deg)
    assert np.all(deg <= UPPER_DEG + LIMITS.limit_tolerance_deg)
    assert report["max_path_deviation_mm"] <= MARGIN_MM
    assert report["final_error_mm"] <= 3.0 and math.isfinite(report["final_error_mm"])
