"""The servo emulator: golden frames of the fact sheet over a real pty, exceptions, broadcast,
silence, the watchdog, the servo model, and Debian's mbpoll as an independent client."""

from __future__ import annotations

import math
import os
import select
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial
from conftest_modbus import (
    emulator_binding,
    mbpoll_read,
    mbpoll_value,
    rtu_emulator,
    servo_sim,
    socat_pair,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.emulator import (
    Emulator,
    Faults,
    RtuServer,
    TcpServer,
    crc16,
    mbap_frame,
    request_length,
    rtu_frame,
)
from drivers.modbus_link import ModbusLink, TcpEndpoint
from drivers.profile import ServoModelParams, load_profile
from drivers.servo_model import ServoAxis

PROFILE = load_profile()

# Golden frames from the fact sheet §7 (query, reply), in the order they are sent.
GOLDEN = [
    ("01 10 41 12 00 02 04 00 03 0D 40 BA 49", "01 10 41 12 00 02 F5 F1"),  # PA2_19 = 200000
    ("01 05 02 08 FF 00 0C 40", "01 05 02 08 FF 00 0C 40"),  # CONT9 ON
    ("01 0F 02 15 00 03 01 06 03 74", "01 0F 02 15 00 03 05 B6"),  # CONT22..24 = OFF, ON, ON
]


def frame(hex_text: str) -> bytes:
    return bytes.fromhex(hex_text)


class Clock:
    """A settable clock so the emulator's real-time model can be stepped exactly."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_crc_matches_every_golden_frame() -> None:
    frames = [q for q, _ in GOLDEN] + [r for _, r in GOLDEN]
    frames += ["01 03 10 06 00 02 20 CA", "01 03 04 00 01 86 A0 C9 EB", "01 01 03 05 00 0A AC 48"]
    frames += ["01 01 02 A5 02 43 6D", "01 10 00 00 00 02 41 C8", "01 03 10 06 00 04 A0 C8"]
    for text in frames:
        data = frame(text)
        assert crc16(data[:-2]) == data[-2] | data[-1] << 8, text
        assert rtu_frame(data[0], data[1:-2]) == data, text


def test_request_length_delimits_frames() -> None:
    assert request_length(frame("01 03 10 06 00 02 20 CA")) == 8
    assert request_length(frame(GOLDEN[0][0])) == 13
    assert request_length(frame("01 10 41")) is None


@pytest.fixture
def rtu_port(tmp_path: Path):
    with socat_pair(tmp_path) as (server_end, client_end), rtu_emulator(server_end):
        port = serial.Serial(client_end, 38400, timeout=0.3)
        yield port
        port.close()


def transact(port: serial.Serial, query: bytes) -> bytes:
    """Send one RTU query after the gap T2 a master leaves, and read exactly one reply frame
    (sized from its header)."""
    time.sleep(PROFILE.t2_s(38400) + 0.001)
    port.reset_input_buffer()
    port.write(query)
    head = port.read(3)
    if len(head) < 3:
        return head
    if head[1] & 0x80:
        rest = 2
    elif head[1] in (0x01, 0x03, 0x17):
        rest = head[2] + 2
    else:
        rest = 5
    return head + port.read(rest)


def test_golden_frames_over_a_real_pty(rtu_port) -> None:
    port = rtu_port
    for query, reply in GOLDEN:
        assert transact(port, frame(query)).hex(" ").upper() == reply
    # read PA2_19 back: the value of the manual's write example, as one 2-register item
    assert transact(port, rtu_frame(1, frame("03 41 12 00 02"))) == rtu_frame(
        1, frame("03 04 00 03 0D 40")
    )
    # CONT9 is servo ON here; ready (OUT6) and in-position (OUT7) follow, alarm (OUT8) stays off
    assert transact(port, frame("01 01 03 05 00 0A AC 48")) == rtu_frame(1, frame("01 02 03 00"))
    # the CONT word and the CONT coils are one state: CONT9, CONT23, CONT24 are ON
    cont = transact(port, rtu_frame(1, frame("03 00 00 00 02")))
    assert cont == rtu_frame(1, frame("03 04 00 00 C0 01"))
    cont_off = rtu_frame(1, frame("10 00 00 00 02 04 00 00 00 00"))
    assert transact(port, cont_off) == frame("01 10 00 00 00 02 41 C8")
    echo = rtu_frame(2, frame("08 00 00 12 34"))
    assert transact(port, echo) == echo


@pytest.mark.parametrize(
    ("pdu", "code"),
    [
        ("06 00 00 00 01", 0x01),  # FC06 is not supported
        ("04 10 06 00 02", 0x01),
        ("03 10 06 00 03", 0x03),  # odd register count
        ("03 10 06 00 00", 0x03),  # zero count
        ("03 10 06 00 5C", 0x03),  # 46 items: over the 45-item limit
        ("03 20 00 00 02", 0x02),  # start address not in the map
        ("10 10 06 00 02 04 00 00 00 01", 0x02),  # feedback position is read-only
        ("10 00 00 00 02 03 00 00 00", 0x03),  # byte count does not match
        ("10 00 00 00 02 04 00 01 00 00", 0x03),  # CONT word above FFFFh
        ("05 02 08 12 34", 0x03),  # FC05 value other than 0000h/FF00h
        ("05 03 05 FF 00", 0x02),  # OUT coils are read-only
        ("01 03 05 00 11", 0x03),  # 17 coils
        ("17 60 00 00 02 62 00 00 02 04 00 00 00 01", 0x02),  # FC17 outside 6000h..6007h
        ("08 00 01 00 00", 0x01),  # echo sub-code other than 0000h
    ],
)
def test_exceptions(pdu: str, code: int) -> None:
    emulator = Emulator(emulator_binding())
    data = frame(pdu)
    assert emulator.handle(1, data) == bytes([data[0] | 0x80, code])


def test_item_addressing_reads_holes_as_zero_and_next_address_as_next_item() -> None:
    clock = Clock()
    emulator = Emulator(emulator_binding(), clock=clock)
    emulator.handle(1, frame("10 51 01 00 04 08 00 01 86 A0 00 00 27 10"))  # position, speed
    reply = emulator.handle(1, frame("03 51 01 00 06"))
    assert reply == frame("03 0C 00 01 86 A0 00 00 27 10 00 00 00 00")
    hole = emulator.handle(1, frame("03 10 12 00 04"))  # 1012h exists, 1013h is a hole
    assert hole is not None and hole[2:] == bytes(8)


def test_broadcast_applies_without_reply_and_unknown_stations_stay_silent() -> None:
    emulator = Emulator(emulator_binding())
    assert emulator.handle(0, frame("10 00 00 00 02 04 00 00 00 01")) is None
    assert all(s.cont == 1 for s in emulator.stations.values())
    assert emulator.handle(0, frame("03 10 06 00 02")) is None
    assert emulator.handle(7, frame("03 10 06 00 02")) is None
    status = emulator.status()
    assert status["unknown_station"] == 1 and status["broadcasts"] == 2 and status["writes"] == 1


def test_watchdog_forces_cont_off_after_silence() -> None:
    clock = Clock()
    emulator = Emulator(emulator_binding(), watchdog_s=0.2, clock=clock)
    assert emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 01")) is not None  # servo ON
    clock.t = 0.15
    assert emulator.handle(1, frame("03 00 00 00 02")) == frame("03 04 00 00 00 01")
    clock.t = 0.5  # 0.35 s of silence > 0.2 s
    assert emulator.handle(1, frame("03 00 00 00 02")) == frame("03 04 00 00 00 00")
    assert emulator.status()["watchdog_trips"] == 1
    assert not emulator.stations[1].axis.servo_on


def test_injected_faults_drop_delay_and_exception() -> None:
    emulator = Emulator(
        emulator_binding(), Faults(drop_every=3, exception_code=4, after_requests=2)
    )
    read = frame("03 10 06 00 02")
    assert emulator.handle(1, read) is not None
    assert emulator.handle(1, read) is not None
    assert emulator.handle(1, read) == bytes([0x83, 0x04])
    delayed = Emulator(emulator_binding(), Faults(delay_s=0.05))
    t0 = time.perf_counter()
    assert delayed.handle(1, read) is not None
    assert time.perf_counter() - t0 >= 0.05
    dropping = Emulator(emulator_binding(), Faults(drop_every=2))
    replies = [dropping.handle(1, read) for _ in range(4)]
    assert [r is None for r in replies] == [False, True, False, True]


def test_start_edge_moves_the_axis_in_real_time_and_alarm_fault_fires() -> None:
    clock = Clock()
    emulator = Emulator(emulator_binding(), Faults(alarm_after_s=1.0), clock=clock)
    emulator.handle(1, frame("10 51 01 00 02 04 00 00 27 10"))  # target 10000 units
    emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 01"))  # servo ON
    emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 03"))  # START rising edge
    clock.t = 0.5
    fb = emulator.handle(1, frame("03 10 06 00 02"))
    assert fb == frame("03 04 00 00 27 10")
    clock.t = 1.1
    out = emulator.handle(1, frame("03 01 00 00 02"))
    assert out == frame("03 04 00 00 00 04")  # alarm (OUT8) on, ready off
    emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 04"))  # alarm reset edge
    assert not emulator.stations[1].alarm


@settings(max_examples=25, deadline=None)
@given(
    target=st.integers(-200_000, 200_000),
    speed_rpm=st.floats(100.0, 3000.0),
    accel_s=st.floats(0.01, 0.3),
)
def test_servo_axis_respects_limits_and_settles_on_target(
    target: int, speed_rpm: float, accel_s: float
) -> None:
    axis = ServoAxis(ServoModelParams(), units_per_motor_rev=10_000)
    axis.set_servo(True)
    axis.set_profile(speed_rpm, accel_s)
    axis.start(target)
    speed_units_s = speed_rpm / 60 * 10_000
    peak = 0.0
    duration = abs(target) / speed_units_s + 2 * accel_s + 0.2
    for k in range(1, math.ceil(duration / 0.01) + 1):
        axis.advance(k * 0.01)
        peak = max(peak, abs(axis.velocity_units_s))
    assert peak <= speed_units_s * (1 + 1e-9)
    assert axis.command_position_units == target
    assert abs(axis.feedback_units - target) <= 1
    assert axis.in_position


def test_encoder_quantises_to_whole_pulses() -> None:
    params = ServoModelParams(encoder_pulses_per_rev=1000)
    axis = ServoAxis(params, units_per_motor_rev=10_000)  # 10 units per pulse
    axis.motor_units = 1234.0
    assert axis.feedback_units == 1230
    axis.motor_units = -1236.0
    assert axis.feedback_units == -1240


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll not installed")
def test_mbpoll_reads_positions_from_the_servo_sim_process(tmp_path: Path) -> None:
    with servo_sim(tmp_path) as sim:
        write = ["mbpoll", "-m", "tcp", "-p", str(sim.port), "-a", "2", "-0", "-1", "-t", "4"]
        # immediate position -100000 (2 registers at item 5101h = 20737), then servo ON, START
        for reg, values in (("20737", ("65534", "31072")), ("0", ("0", "1")), ("0", ("0", "3"))):
            done = subprocess.run([*write, "-r", reg, "127.0.0.1", *values], capture_output=True)
            assert done.returncode == 0, done.stdout
        deadline = time.monotonic() + 5.0  # 27.8 motor revolutions at 3000 r/min
        while True:
            read = mbpoll_read(sim.port, station=2, reference=4103)
            assert read.returncode == 0, read.stderr
            if mbpoll_value(read, 4103) == -100000 or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert "[4103]: \t-100000" in read.stdout
        assert mbpoll_read(sim.port, station=1, reference=8193).returncode == 1  # 2000h: no item
        status = sim.stop()
    assert status["writes"] == 3
    assert status["stations"]["2"]["feedback_units"] == -100000
    assert "servo-sim: 3 writes received" in sim.stderr


@settings(max_examples=40, deadline=None)
@given(start=st.integers(0x1000, 0x1012), items=st.integers(1, 45))
def test_read_item_k_is_address_start_plus_k(start: int, items: int) -> None:
    emulator = Emulator(emulator_binding(), initial_units={1: -123456})
    reply = emulator.handle(1, bytes([0x03]) + struct.pack(">HH", start, 2 * items))
    assert reply is not None and reply[1] == 4 * items and len(reply) == 2 + 4 * items
    for k in range(items):
        single = emulator.handle(1, bytes([0x03]) + struct.pack(">HH", start + k, 2))
        expected = single[2:6] if single is not None and single[0] == 0x03 else bytes(4)
        assert reply[2 + 4 * k : 6 + 4 * k] == expected


def test_concurrent_clients_get_their_own_station_despite_delays() -> None:
    """pymodbus 3.16.1 defect 2 relabels delayed replies; this server handles one at a time."""
    initial = {1: 1000, 2: 2000, 3: 3000}
    server = TcpServer(Emulator(emulator_binding(), Faults(delay_s=0.005), initial_units=initial))
    server.start()
    wrong: list[tuple[int, int]] = []

    def poll(station: int) -> None:
        link = ModbusLink(TcpEndpoint("127.0.0.1", server.port), timeout_s=0.5)
        link.connect()
        for _ in range(20):
            (value,) = PROFILE.decode_items(link.read_registers(station, 0x1006, 2), True)
            if value != initial[station]:
                wrong.append((station, value))
        link.close()

    try:
        threads = [threading.Thread(target=poll, args=(s,)) for s in initial]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=10)
    finally:
        server.stop()
    assert wrong == []
    assert server.emulator.status()["replies"] == 60


@pytest.mark.skipif(shutil.which("mbpoll") is None, reason="mbpoll not installed")
def test_mbpoll_reads_every_station_over_rtu(tmp_path: Path) -> None:
    """One mbpoll call per station: libmodbus sends the next station's query without the
    drive's T2 gap, which this emulator (like the drive) ignores."""
    with (
        socat_pair(tmp_path) as (server_end, client_end),
        servo_sim(tmp_path, "--serial", server_end, "--start-deg", "12.5,40,210") as sim,
    ):
        values = []
        for station in (1, 2, 3):
            args = ["-m", "rtu", "-b", "38400", "-P", "none", "-a", str(station), "-r", "4103"]
            out = subprocess.run(
                ["mbpoll", *args, "-c", "1", "-t", "4:int", "-B", "-1", client_end],
                capture_output=True,
                text=True,
                timeout=20,
            )
            assert out.returncode == 0, out.stdout
            values.append(int(out.stdout.split("[4103]:")[1].split()[0]))
        status = sim.stop()
    assert values == [12500, 40000, 210000]
    assert status["writes"] == 0 and status["crc_errors"] == 0


# ---------------------------------------------------------------- the drive's wire behaviour


@pytest.fixture
def wire(request: pytest.FixtureRequest):
    """The emulator's RTU server on a pty made here (no socat in between, so the writes of
    this test reach it with their own timing); yields (master fd, server). ``request.param``
    is (baud, pace)."""
    baud, pace = getattr(request, "param", (38400, False))
    master, slave = os.openpty()
    server = RtuServer(Emulator(emulator_binding()), os.ttyname(slave), baud, "N", 1, pace=pace)
    server.start()
    try:
        yield master, server
    finally:
        server.stop()
        os.close(master)
        os.close(slave)


def read_reply(fd: int, timeout_s: float = 0.3, size: int = 256) -> bytes:
    """What arrives on ``fd`` within the timeout: ``size`` bytes, or fewer after 20 ms of
    silence following the first byte."""
    data = b""
    deadline = time.monotonic() + timeout_s
    while len(data) < size and (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([fd], [], [], min(left, 0.02) if data else left)
        if not ready:
            if data:
                break
            continue
        data += os.read(fd, size - len(data))
    return data


READ_FB = rtu_frame(1, frame("03 10 06 00 02"))


def test_frames_back_to_back_without_the_gap_are_one_bad_frame(wire) -> None:
    fd, server = wire
    os.write(fd, READ_FB + rtu_frame(2, frame("03 10 06 00 02")))
    assert read_reply(fd, 0.15) == b""
    assert server.emulator.counts["crc_errors"] == 1
    time.sleep(0.01)
    os.write(fd, READ_FB)
    assert read_reply(fd) == rtu_frame(1, frame("03 04 00 00 00 00"))


def test_a_query_inside_t2_after_a_reply_is_ignored(wire) -> None:
    fd, server = wire
    os.write(fd, READ_FB)
    assert read_reply(fd, 0.3, size=9)[:2] == b"\x01\x03"
    os.write(fd, READ_FB)  # at once: T2 (5 ms at 38400) has not passed
    assert read_reply(fd, 0.15) == b""
    assert server.emulator.counts["t2_violations"] == 1
    time.sleep(PROFILE.t2_s(38400))
    os.write(fd, READ_FB)
    assert read_reply(fd)[:2] == b"\x01\x03"


def test_reply_delay_is_t0_and_n_plus_2_times_10_ms_for_positioning_data(wire) -> None:
    fd, _ = wire
    delays = []
    queries = ((READ_FB, 9), (rtu_frame(1, frame("10 52 00 00 02 04 00 00 00 00")), 8))
    for query, size in queries:
        time.sleep(0.01)
        t0 = time.perf_counter()
        os.write(fd, query)
        reply = read_reply(fd, size=size)
        delays.append(time.perf_counter() - t0)
        assert reply[:2] == query[:2]
    assert delays[0] >= PROFILE.t0_min_s_at_38400 - 1e-4
    assert delays[1] >= (1 + 2) * 0.010 - 1e-4  # one positioning data set: (1 + 2) x 10 ms


def test_messages_over_200_bytes_are_dropped(wire) -> None:
    fd, server = wire
    items = 48  # 9 + 4 x 48 + ... = 203 bytes, a valid frame but too long for the drive
    pdu = bytes([0x10]) + struct.pack(">HHB", 0x6000, 2 * items, 4 * items) + bytes(4 * items)
    long_frame = rtu_frame(1, pdu)
    assert len(long_frame) > 200
    os.write(fd, long_frame)
    assert read_reply(fd, 0.15) == b""
    assert server.emulator.counts["too_long"] == 1


@pytest.mark.parametrize("wire", [(38400, True), (115200, True)], indirect=True)
def test_paced_line_takes_the_byte_times_of_its_baud_rate(wire) -> None:
    fd, server = wire
    samples = []
    for _ in range(8):
        time.sleep(0.012)
        t0 = time.perf_counter()
        os.write(fd, READ_FB)
        assert read_reply(fd, size=9)[:2] == b"\x01\x03"
        samples.append(time.perf_counter() - t0)
    frames_s = (8 + 9) * server.char_s
    t1_s = server.emulator.reply_delay_s(1, READ_FB[1:-2], server.baud, server.bits)
    assert sorted(samples)[len(samples) // 2] >= frames_s + t1_s - 1e-4


@pytest.mark.parametrize(
    "header",
    [
        struct.pack(">HHHB", 1, 1, 6, 1),  # protocol id 1, not Modbus
        struct.pack(">HHHB", 1, 0, 261, 1),  # length over 260
    ],
)
def test_bad_mbap_headers_close_the_connection(header: bytes) -> None:
    server = TcpServer(Emulator(emulator_binding()), "127.0.0.1", 0).start()
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as sock:
            sock.sendall(header + frame("03 10 06 00 02"))
            try:
                answer = sock.recv(64)
            except ConnectionResetError:  # closed with the PDU unread
                answer = b""
            assert answer == b""  # closed, no reply
        with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as sock:
            sock.sendall(mbap_frame(7, 1, frame("03 10 06 00 02")))
            assert sock.recv(64)[:2] == b"\x00\x07"  # a good header still gets its answer
    finally:
        server.stop()
    assert server.emulator.counts["bad_mbap"] == 1


def test_only_accepted_writes_count() -> None:
    emulator = Emulator(emulator_binding())
    assert emulator.handle(1, frame("10 10 06 00 02 04 00 00 00 01")) == bytes([0x90, 0x02])
    assert emulator.handle(0, frame("10 10 06 00 02 04 00 00 00 01")) is None
    assert emulator.status()["writes"] == 0
    assert emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 01")) == frame("10 00 00 00 02")
    assert emulator.status()["writes"] == 1


def trapezoid_units(t_s: float, distance: float, speed: float, accel_s: float) -> float:
    """Position along a trapezoid from rest to rest (the analytic reference)."""
    accel = speed / accel_s
    if distance < speed * accel_s:  # a triangle
        accel_s = math.sqrt(distance / accel)
        speed = accel * accel_s
    total_s = distance / speed + accel_s
    if t_s <= accel_s:
        return 0.5 * accel * t_s**2
    if t_s <= total_s - accel_s:
        return 0.5 * speed * accel_s + speed * (t_s - accel_s)
    rest_s = max(total_s - t_s, 0.0)
    return distance - 0.5 * accel * rest_s**2


def test_positioning_data_written_in_batch_runs_the_drives_profile() -> None:
    """Set 2 written at D001h (batch form), read back in split form at 5210h, selected with
    AD1 (CONT13) and started: the axis follows the trapezoid its data describe."""
    clock = Clock()
    emulator = Emulator(emulator_binding(), clock=clock)
    units_per_rev = 3600
    speed_rpm, accel_s, target = 500.0, 0.2, 90_000  # 30000 units/s, 0.2 s ramps, 3 s move
    record = struct.pack(">BBHiIII", 0x00, 0xFF, 0, target, round(speed_rpm * 100), 2000, 2000)
    pdu = bytes([0x10]) + struct.pack(">HHB", 0xD001, 10, 20) + record
    assert emulator.handle(1, pdu) == pdu[:5]
    split = emulator.handle(1, frame("03 52 10 00 0C"))
    assert split is not None
    assert PROFILE.decode_items(list(struct.unpack(">12H", split[2:])), True) == [
        0x00FF,
        0,
        target,
        50_000,
        2000,
        2000,
    ]
    ad1 = 1 << (13 - 9)
    emulator.handle(1, frame("10 00 00 00 02 04 00 00 00 01"))  # servo ON
    emulator.handle(1, frame("10 00 00 00 02 04 00 00") + struct.pack(">H", 0x01 | ad1))
    emulator.handle(1, frame("10 00 00 00 02 04 00 00") + struct.pack(">H", 0x03 | ad1))
    speed = speed_rpm / 60 * units_per_rev
    axis = emulator.stations[1].axis
    worst = 0.0
    for k in range(1, 36):
        clock.t = 0.1 * k
        emulator.status()
        expected = trapezoid_units(clock.t, target, speed, accel_s)
        worst = max(worst, abs(axis.command_units - expected))
    assert worst < speed * 0.002  # within two 1 ms steps of the profile
    assert axis.command_position_units == target


def test_servo_sim_refuses_a_non_loopback_host_unless_allowed(twin_cli) -> None:
    refused = twin_cli("servo-sim", "--host", "0.0.0.0", "--port", "0", "--duration-s", "0.5")
    assert refused.returncode == 2
    assert "not a loopback address" in refused.stderr and "--allow-remote" in refused.stderr
    assert "Traceback" not in refused.stderr
    bad = twin_cli("servo-sim", "--host", "not-an-address", "--duration-s", "0.5")
    assert bad.returncode == 2 and "not an IP address" in bad.stderr
    ok = twin_cli("servo-sim", "--host", "127.0.0.2", "--port", "0", "--duration-s", "0.5")
    assert ok.returncode == 0 and "servo-sim: ready tcp 127.0.0.2:" in ok.stdout


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed")
def test_servo_sim_exits_non_zero_when_its_serial_port_dies(tmp_path: Path) -> None:
    a, b = tmp_path / "ttyA", tmp_path / "ttyB"
    socat = subprocess.Popen(
        ["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 5.0
        while not (a.exists() and b.exists()) and time.monotonic() < deadline:
            time.sleep(0.02)
        sim = subprocess.Popen(
            [sys.executable, "-m", "twin", "servo-sim", "--serial", str(a)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert sim.stdout is not None
        ready = sim.stdout.readline()
        assert "ready rtu" in ready and "(paced)" in ready
    finally:
        socat.terminate()
        socat.wait(timeout=5)
    _, err = sim.communicate(timeout=10)
    assert sim.returncode == 5, err
    assert f"serial port {a}" in err and "Traceback" not in err


@settings(max_examples=200, deadline=None)
@given(
    target=st.integers(-100_000_000, 100_000_000),
    units_per_rev=st.integers(1, 10_000_000),
    pulses_per_rev=st.integers(1, 1 << 24),
)
def test_a_drive_that_truncates_its_command_readout_stays_within_the_arrival_tolerance(
    target: int, units_per_rev: int, pulses_per_rev: int
) -> None:
    """The emulated drive holding its command in whole pulses and truncating the readout to
    units: off its target by up to the commissioning's arrival tolerance, never more."""
    from dataclasses import replace

    from conftest_modbus import emulator_binding

    commissioning = replace(emulator_binding().commissioning, encoder_pulses_per_rev=pulses_per_rev)
    axis = replace(commissioning.axes[0], units_per_motor_rev=units_per_rev)
    params = ServoModelParams(encoder_pulses_per_rev=pulses_per_rev, command_readout="truncated")
    servo = ServoAxis(params, units_per_rev)
    servo.place(target)
    off = abs(servo.command_position_units - target)
    assert off <= commissioning.arrival_tolerance_units(axis)
    nearest = ServoAxis(replace(params, command_readout="nearest"), units_per_rev)
    nearest.place(target)
    assert nearest.command_position_units == target


def test_the_truncating_readout_is_off_its_target_after_a_real_move() -> None:
    """A move of the emulated axis to 1000 units ends with the command at the target inside
    but read out as 999 (3600 units, 2^20 pulses a revolution): the tolerance is needed."""
    params = ServoModelParams(command_readout="truncated")
    servo = ServoAxis(params, 3600)
    servo.set_servo(True)
    servo.start(1000)
    servo.advance(1.0)
    assert servo.command_units == 1000.0 and servo.in_position
    assert servo.command_position_units == 999
