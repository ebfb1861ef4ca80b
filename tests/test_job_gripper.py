"""The gripper on Modbus: the commissioning binding, the emulator's I/O station over real TCP,
and jobs through the Modbus driver against the in-process emulator (against ``twin servo-sim``:
test_job_modbus.py)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import drivers
from drivers.base import ConfigurationError, NotArmed
from drivers.emulator import Emulator, TcpServer
from drivers.modbus_gripper import GripperFailed, ModbusGripper, find_gripper, load_gripper
from drivers.profile import emulator_commissioning_path, load_binding
from tests.conftest_modbus import driver_kwargs
from tests.test_job_run import small_job
from twin.analysis.replay import job_figures
from twin.job.recording import start_job_recording
from twin.job.run import run_job
from twin.pipeline import RunOptions

EMULATOR = emulator_commissioning_path()


def commissioning(tmp_path: Path, **gripper: object) -> Path:
    """The emulator's record with its [gripper] table changed (None drops a key)."""
    text = EMULATOR.read_text()
    head, table = text.split("[gripper]\n")
    lines = [line for line in table.splitlines() if line and not line.startswith("#")]
    values = dict(line.split("#")[0].split("=", 1) for line in lines)
    values = {k.strip(): v.strip() for k, v in values.items()}
    for key, value in gripper.items():
        if value is None:
            values.pop(key, None)
        else:
            values[key] = json.dumps(value)
    path = tmp_path / "commissioning.toml"
    body = "".join(f"{k} = {v}\n" for k, v in values.items())
    path.write_text(f"{head}[gripper]\n{body}")
    return path


class Clock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def test_the_emulator_commissioning_binds_the_gripper_as_a_guess() -> None:
    g = load_gripper(EMULATOR)
    assert (g.station, g.valve_coil, g.vacuum_input) == (4, 0x0000, 0x0000)
    assert not g.confirmed  # the addresses are a guess, and say so
    assert g.station not in {a.station for a in load_binding(None, EMULATOR).commissioning.axes}


def test_a_commissioning_without_gripper_or_with_a_bad_field_is_one_line(tmp_path: Path) -> None:
    bare = tmp_path / "bare.toml"
    bare.write_text(EMULATOR.read_text().split("[gripper]")[0])
    assert find_gripper(bare) is None
    with pytest.raises(ConfigurationError, match=r"bare.toml: \[gripper\] missing"):
        load_gripper(bare)
    bad = commissioning(tmp_path, station=300)
    with pytest.raises(ConfigurationError, match=r"gripper.station: 300 is not an integer"):
        load_gripper(bad)
    clash = commissioning(tmp_path, station=2)
    with pytest.raises(ConfigurationError, match=r"gripper\.station 2 is a drive's station"):
        Emulator(load_binding(None, clash))


@settings(max_examples=25, deadline=None)
@given(
    changes=st.lists(st.floats(0.0, 0.5), min_size=1, max_size=6),
    probe=st.floats(0.0, 0.5),
)
def test_the_vacuum_follows_the_valve_after_its_delay(changes: list[float], probe: float) -> None:
    clock = Clock()
    emulator = Emulator(load_binding(None, EMULATOR), clock=clock)
    assert emulator.gripper is not None
    delay = emulator.gripper.binding.vacuum_delay_s
    valve = False
    for dt in changes:  # toggle the valve, dt apart
        clock.t_s += dt
        valve = not valve
        reply = emulator.handle(4, bytes([0x05, 0, 0, 0xFF if valve else 0, 0]))
        assert reply == bytes([0x05, 0, 0, 0xFF if valve else 0, 0])
    clock.t_s += probe
    vacuum = emulator.handle(4, bytes([0x02, 0, 0, 0, 1]))
    expected = valve if probe >= delay else not valve
    assert vacuum == bytes([0x02, 1, int(expected)])
    assert emulator.handle(4, bytes([0x01, 0, 0, 0, 1])) == bytes([0x01, 1, int(valve)])
    assert emulator.handle(4, bytes([0x02, 0, 1, 0, 1])) == bytes([0x82, 0x02])  # no such input
    assert emulator.handle(4, bytes([0x03, 0, 0, 0, 2])) == bytes([0x83, 0x01])  # not a drive


def test_the_gripper_over_tcp_waits_for_the_vacuum_and_refuses_unarmed(tmp_path: Path) -> None:
    path = commissioning(tmp_path, vacuum_timeout_s=0.3)
    emulator = Emulator(load_binding(None, path))
    assert emulator.gripper is not None
    server = TcpServer(emulator, "127.0.0.1", 0).start()
    try:
        kwargs = driver_kwargs(host="127.0.0.1", port=server.port, commissioning=path)
        unarmed = drivers.make("modbus", **kwargs)
        unarmed.configure()
        with pytest.raises(NotArmed):
            ModbusGripper(unarmed, load_gripper(path)).grip(lambda: None)
        unarmed.cleanup()
        assert emulator.status()["writes"] == 0  # nothing written unarmed

        armed = drivers.make("modbus", **kwargs, armed=True)
        armed.configure()
        gripper = ModbusGripper(armed, load_gripper(path))
        polls: list[int] = []
        assert armed.link is not None
        armed.link.reset_gaps(1e-9)  # every station is now "late" at its next query
        t0 = time.monotonic()
        waited = gripper.grip(lambda: polls.append(1))
        took_s = time.monotonic() - t0  # from the valve's write, when the vacuum starts to build
        silent = armed.link.silence_over_limit()  # the I/O station is no drive: not watched
        assert silent is None or silent[0] in (1, 2, 3)
        assert gripper.vacuum() and emulator.status()["gripper"]["valve"]
        # it waited, reading (the wait counts from the valve's read-back, one round trip later)
        assert took_s >= emulator.gripper.binding.vacuum_delay_s and 0.0 < waited <= took_s
        assert polls
        gripper.release(lambda: None)
        assert not gripper.vacuum()
        emulator.gripper.vacuum_fails = True  # no box under the pad
        with pytest.raises(GripperFailed, match=r"station 4: vacuum not present 0\.3 s after"):
            gripper.grip(lambda: None)
        armed.cleanup()
    finally:
        server.stop()
    assert emulator.status()["writes_by_address"]["coil:0x0000"] == 3


def armed_on_emulator(port: int) -> RunOptions:
    """The job's run options for the emulator's TCP server on 127.0.0.1, armed."""
    return RunOptions(
        driver="modbus", host="127.0.0.1", port=port, commissioning=EMULATOR, arm=True
    )


@pytest.mark.slow
def test_a_job_whose_vacuum_never_builds_stops_naming_the_box(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    emulator = Emulator(load_binding(None, EMULATOR), initial_units={1: 0, 2: 150_000, 3: 210_000})
    assert emulator.gripper is not None
    emulator.gripper.vacuum_fails = True
    server = TcpServer(emulator, "127.0.0.1", 0).start()
    try:
        options = armed_on_emulator(server.port)
        with start_job_recording(tmp_path / "stopped.mcap", job, options, 1) as recorder:
            report = run_job(job, options, sink=recorder)
            recorder.set_result(report.summary())
        status = emulator.status()
    finally:
        server.stop()
    assert report.stopped is not None
    assert report.stopped.startswith("box 1 (layer 1, index 1), grip: gripper station 4: vacuum")
    assert not any(b.placed for b in report.boxes)
    assert not any(s["servo_on"] for s in status["stations"].values())  # stopped safely
    replayed = job_figures(tmp_path / "stopped.mcap")  # the stop, from the recording alone
    assert replayed.verdict == "stopped" and replayed.stopped == report.stopped
    assert replayed.boxes_placed == 0 and replayed.resume_from == 1


def test_a_box_dropped_in_transfer_by_a_second_client_stops_the_job(tmp_path: Path) -> None:
    """A hostile second Modbus client closes the valve while the box is carried: the vacuum
    goes, the job stops after that motion naming the box, and the box is not called placed."""
    import threading
    import time

    from pymodbus.client import ModbusTcpClient

    job = small_job(tmp_path)
    emulator = Emulator(load_binding(None, EMULATOR), initial_units={1: 0, 2: 150_000, 3: 210_000})
    gripper = emulator.gripper
    assert gripper is not None
    server = TcpServer(emulator, "127.0.0.1", 0).start()
    done = threading.Event()

    def drop_the_box() -> None:
        while not done.is_set() and not gripper.valve:  # wait for the grip
            time.sleep(0.01)
        time.sleep(0.3)  # the job has lifted and is on its way
        other = ModbusTcpClient("127.0.0.1", port=server.port)
        other.connect()
        other.write_coil(gripper.binding.valve_coil, False, device_id=gripper.binding.station)
        other.close()

    hostile = threading.Thread(target=drop_the_box, daemon=True)
    hostile.start()
    try:
        options = armed_on_emulator(server.port)
        report = run_job(job, options)
        status = emulator.status()
    finally:
        done.set()
        hostile.join(timeout=5)
        server.stop()
    assert report.stopped is not None and report.stopped.startswith("box 1 (layer 1, index 1)")
    assert "box lost" in report.stopped
    assert not any(b.placed for b in report.boxes)
    assert not any(s["servo_on"] for s in status["stations"].values())  # stopped safely
