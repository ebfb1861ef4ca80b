"""Bus timing: the manual's example cycle, and properties of the pure functions."""

from __future__ import annotations

import itertools
import os
import select
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.bus_timing import (
    DriveTiming,
    LineFormat,
    broadcast_items,
    cycle_s,
    loop_rate_hz,
    plan_cycle,
    read_items,
    transaction_s,
    write_items,
    write_positioning_sets,
)
from drivers.modbus_link import ModbusLink, SerialEndpoint
from drivers.profile import load_profile

PROFILE = load_profile()
BAUDS = st.sampled_from(PROFILE.baudrates)
FORMATS = st.sampled_from([("N", 1), ("E", 1), ("O", 1), ("N", 2), ("E", 2)])


def drive(baud: int) -> DriveTiming:
    return DriveTiming(PROFILE.t0_min_s_at_38400, PROFILE.t2_s(baud))


def test_character_format_bits() -> None:
    assert LineFormat(38400, "E", 1).bits_per_char == 11
    assert LineFormat(38400, "N", 2).bits_per_char == 11
    assert LineFormat(38400, "N", 1).bits_per_char == 10
    assert LineFormat(38400, "E", 1).describe() == "38400 8E1"


def test_manual_example_cycle_at_38400() -> None:
    """CONT write (13 B, reply 8 B) + read of 2 monitors (8 B, reply 13 B): the manual
    gives about 32 ms per write + read per axis with its rounded 5 ms gaps."""
    line = LineFormat(38400, "E", 1)
    total = cycle_s([write_items(1), read_items(2)], line, drive(38400))
    assert write_items(1).query_bytes == 13 and read_items(2).reply_bytes == 13
    assert total == pytest.approx(0.032, rel=0.2)
    # the T1 at 38400 is the manual's shortest T0
    assert drive(38400).t1_s(line) == pytest.approx(PROFILE.t0_min_s_at_38400)


def test_positioning_data_writes_wait_n_plus_2_times_10_ms() -> None:
    line = LineFormat(38400, "E", 1)
    assert drive(38400).t1_s(line, slow_sets=3) == pytest.approx(0.050)
    one = transaction_s(write_positioning_sets(1), line, drive(38400))
    assert one > 0.030 + 29 * line.char_s


@given(baud=BAUDS, fmt=FORMATS, items=st.integers(1, 45))
def test_a_transaction_is_its_bytes_plus_the_drive_gaps(baud: int, fmt, items: int) -> None:
    line = LineFormat(baud, *fmt)
    timing = drive(baud)
    tx = read_items(items)
    expected = (8 + 5 + 4 * items) * line.char_s + timing.t1_s(line) + timing.t2_s
    assert transaction_s(tx, line, timing) == pytest.approx(expected)
    # a broadcast of the same query length costs less than a write that is answered
    assert transaction_s(broadcast_items(items), line, timing) < transaction_s(
        write_items(items), line, timing
    )
    # T2 is never shorter than the 3.5 characters of silence that end a frame
    assert transaction_s(broadcast_items(1), line, timing) >= 13 * line.char_s + line.gap_s


@given(fmt=FORMATS, n_axes=st.integers(1, 31), status_every=st.integers(1, 10))
def test_faster_lines_give_shorter_cycles_and_faster_loops(
    fmt, n_axes: int, status_every: int
) -> None:
    plans = []
    for baud in sorted(PROFILE.baudrates):
        line = LineFormat(baud, *fmt)
        txs = [read_items(1)] * n_axes + [read_items(1), write_items(4)]
        plans.append(plan_cycle(txs, line, drive(baud), n_axes, status_every))
    cycles = [p.bus_s for p in plans]
    assert cycles == sorted(cycles, reverse=True)
    assert all(a.rate_hz <= b.rate_hz for a, b in itertools.pairwise(plans))
    for p in plans:
        assert p.rate_hz * p.bus_s <= 1.0
        assert p.status_delay_s == pytest.approx(status_every / p.rate_hz)
        assert f"{n_axes} axes" in p.describe()


@given(bus_s=st.floats(1e-4, 5.0), margin=st.floats(1.0, 3.0))
def test_loop_rate_holds_the_bus_with_its_margin(bus_s: float, margin: float) -> None:
    rate = loop_rate_hz(bus_s, margin)
    limit = 1.0 / (bus_s * margin)
    assert 0.0 < rate <= limit + 1e-9
    assert rate >= min(limit, 1.0) - 1e-9
    if limit >= 20.0:
        assert rate % 5.0 == 0.0 and rate > limit - 5.0
    elif limit >= 1.0:
        assert rate == float(int(limit))


def test_loop_rate_refuses_nonsense() -> None:
    with pytest.raises(ValueError):
        loop_rate_hz(0.0)
    with pytest.raises(ValueError):
        loop_rate_hz(0.01, margin=0.5)


@pytest.mark.parametrize("baud", [9600, 38400])
def test_the_gap_after_a_broadcast_runs_from_the_frame_end_on_the_line(baud: int) -> None:
    """A broadcast's write returns once the port has the bytes; its frame ends on the line
    8 characters later (FC05, the START coil), and T3 (as T2) runs from there: the next
    frame cannot leave before the end of the first plus T2 plus its own bytes."""
    master, slave = os.openpty()
    link = ModbusLink(SerialEndpoint(os.ttyname(slave), baud, "N", 2), t2_s=PROFILE.t2_s(baud))
    try:
        link.connect()
        frame_s = 8 * link.endpoint.char_s
        before_s = time.monotonic()
        link.broadcast_coil(0, 0x0209, True)
        first_end_s = link.last_end_s
        link.broadcast_coil(0, 0x0209, True)
        assert first_end_s >= before_s + frame_s
        assert link.last_end_s >= first_end_s + link.t2_s + frame_s
        sent = b""
        while select.select([master], [], [], 0.2)[0]:
            sent += os.read(master, 64)
        assert sent == 2 * sent[:8] and sent[:2] == b"\x00\x05"  # both frames, nothing else
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_a_reply_arriving_in_pieces_is_taken_whole_as_soon_as_it_is_complete() -> None:
    """The RTU link reads a reply as its bytes arrive (no polling): a reply that comes in
    three pieces is assembled by the frame's length and CRC, not cut at the first piece."""
    from drivers.emulator.framing import rtu_frame

    master, slave = os.openpty()
    link = ModbusLink(SerialEndpoint(os.ttyname(slave), 38400, "N", 2), t2_s=0.0)
    reply = rtu_frame(1, bytes.fromhex("0308") + bytes(range(1, 9)))

    def drive() -> None:
        select.select([master], [], [], 2.0)
        os.read(master, 64)
        for piece in (reply[:3], reply[3:9], reply[9:]):
            os.write(master, piece)
            time.sleep(0.01)

    try:
        link.connect()
        thread = threading.Thread(target=drive)
        thread.start()
        registers = link.read_registers(1, 0x1006, 4)
        thread.join()
        assert registers == [0x0102, 0x0304, 0x0506, 0x0708]
        assert link.stats["read_retries"] == 0
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_tightened_timer_slack_is_the_threads_own_and_inherited() -> None:
    """``drivers.timer_slack.tighten`` sets the calling thread's slack (read back with
    PR_GET_TIMERSLACK), and a thread started after it inherits it; other threads keep theirs."""
    import ctypes
    import sys
    import threading

    import pytest

    from drivers import timer_slack

    if not sys.platform.startswith("linux"):
        pytest.skip("timer slack is a Linux setting")
    libc = ctypes.CDLL(None)
    pr_get_timerslack = 30
    seen: dict[str, int] = {}

    def worker() -> None:
        seen["before"] = libc.prctl(pr_get_timerslack, 0, 0, 0, 0)
        assert timer_slack.tighten()
        seen["after"] = libc.prctl(pr_get_timerslack, 0, 0, 0, 0)
        child = threading.Thread(
            target=lambda: seen.__setitem__("child", libc.prctl(pr_get_timerslack, 0, 0, 0, 0))
        )
        child.start()
        child.join()

    main_before = libc.prctl(pr_get_timerslack, 0, 0, 0, 0)
    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert seen["before"] == main_before  # a new thread starts with its creator's slack
    assert seen["after"] == seen["child"] == timer_slack.SLACK_NS
    assert libc.prctl(pr_get_timerslack, 0, 0, 0, 0) == main_before  # the caller's alone
