"""Segment mode: segments cut from a stop-and-go trajectory, synchronised axis moves, the
drives' profile keeping the straight line, the runner's schedule, the alignment of readings,
and one end-to-end run over a paced pty pair."""

from __future__ import annotations

import itertools
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest_modbus import emulator_binding, servo_sim, socat_pair
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.emulator import Emulator
from drivers.modbus_segments import (
    SegmentRunner,
    axis_moves,
    make_runner,
    path_bound_deg,
    segments_of,
)
from planner.trajectory import build
from twin.execution.segment_mode import segment_trajectory, with_dwells

V_MAX = np.radians([60.0, 60.0, 60.0])
A_MAX = np.radians([120.0, 120.0, 120.0])
WAYPOINTS_DEG = np.array([[0.0, 150.0, 210.0], [71.0, 150.0, 211.0], [120.0, 101.0, 260.0]])
BINDING = emulator_binding()
AXES = BINDING.commissioning.axes


def stop_and_go(waypoints_deg: np.ndarray, dwell_s: float = 0.1):
    stops = np.ones(len(waypoints_deg), dtype=bool)
    return with_dwells(build(np.radians(waypoints_deg), stops, V_MAX, A_MAX), dwell_s)


def test_segments_are_the_straight_moves_between_waypoints_with_dwells_between() -> None:
    traj = stop_and_go(WAYPOINTS_DEG, dwell_s=0.1)
    segments = segments_of(traj)
    assert len(segments) == 2
    first, second = segments
    assert first.start_s == 0.0
    assert second.start_s == pytest.approx(first.duration_s + 0.1)
    assert traj.duration_s == pytest.approx(second.start_s + second.duration_s)
    for segment, (a, b) in zip(segments, itertools.pairwise(WAYPOINTS_DEG), strict=True):
        assert np.allclose(np.degrees(segment.start_rad), a)
        assert np.allclose(np.degrees(segment.target_rad), b)
        for t in np.linspace(0.0, segment.duration_s, 9):
            assert np.allclose(segment.position_rad(t), traj.sample(segment.start_s + t))
    # without collision checks segment mode's trajectory keeps the waypoints of the blended one
    blended = build(np.radians(WAYPOINTS_DEG), np.array([True, False, True]), V_MAX, A_MAX)
    unchecked = segment_trajectory(blended, WAYPOINTS_DEG, V_MAX, A_MAX, 0.1)
    assert np.allclose(unchecked.waypoints_rad, blended.waypoints_rad)


@settings(max_examples=40, deadline=None)
@given(
    delta=st.lists(
        st.floats(-120.0, 120.0).map(lambda x: round(x, 3)), min_size=3, max_size=3
    ).filter(lambda d: max(abs(x) for x in d) > 2.0),
    fraction=st.floats(0.01, 0.99),
)
def test_time_at_inverts_the_profile(delta: list[float], fraction: float) -> None:
    """Every joint's command dates its sample, to the time the profile takes for half a unit
    (the readout's rounding) wherever it is a unit or more from both ends; at the ends the
    window holds the true time."""
    (segment,) = segments_of(stop_and_go(np.array([[0.0, 0.0, 0.0], delta])))
    unit = math.radians(0.001)
    t = fraction * segment.duration_s
    for j in range(3):
        span = float(segment.target_rad[j] - segment.start_rad[j])
        exact = float(segment.position_rad(t)[j])
        read = float(segment.start_rad[j]) + round((exact - segment.start_rad[j]) / unit) * unit
        dated = segment.time_at(j, read, unit)
        covered = abs(read - float(segment.start_rad[j]))
        if abs(span) <= unit or covered < unit or abs(span) - covered < unit:
            assert dated is None
            lo, hi = segment.time_window(j, read, unit)
            assert lo - 1e-9 <= t <= hi + 1e-9
        else:
            assert dated is not None
            # the dated instant's position is within half a unit (and rounding) of the truth
            moved = float(segment.position_rad(dated)[j])
            assert abs(moved - exact) <= 0.5 * unit + 1e-12
            if abs(j - int(np.argmax(np.abs(delta)))) == 0 and 0.05 < segment.progress(t) < 0.95:
                assert dated == pytest.approx(t, abs=1e-3)


def test_axis_moves_share_the_ramp_and_scale_speed_by_displacement() -> None:
    (_, segment) = segments_of(stop_and_go(WAYPOINTS_DEG))
    moves = axis_moves(segment, AXES, 3000.0)
    displacement = np.abs(np.degrees(segment.target_rad - segment.start_rad))
    speeds = np.array([m.speed_raw for m in moves], dtype=float)
    assert len({m.ramp_raw for m in moves}) == 1
    assert np.allclose(speeds / speeds.max(), displacement / displacement.max(), atol=1e-4)
    bound = path_bound_deg(segment, AXES, moves, skew_s=0.0)
    assert np.all(bound < 0.002)  # rounding only: 0.01 r/min of speed and one unit
    assert np.all(path_bound_deg(segment, AXES, moves, skew_s=0.02) > 1.0)  # 20 ms apart: >1°


def test_the_drives_profile_keeps_the_straight_line_within_the_bound() -> None:
    """Three emulated axes get one segment's moves and one broadcast START: at every
    millisecond their command positions lie on the straight joint-space segment."""

    class Clock:
        t = 0.0

        def __call__(self) -> float:
            return self.t

    (_, segment) = segments_of(stop_and_go(WAYPOINTS_DEG))
    moves = axis_moves(segment, AXES, 3000.0)
    start_units = {
        a.station: a.to_units(math.degrees(q)) for a, q in zip(AXES, segment.start_rad, strict=True)
    }
    clock = Clock()
    emulator = Emulator(BINDING, clock=clock, initial_units=start_units)
    profile = BINDING.profile
    for move in moves:
        values = ((move.target_units, True), (move.speed_raw, False))
        values += ((move.ramp_raw, False), (move.ramp_raw, False))
        regs = [r for v, signed in values for r in profile.encode_item(v, signed)]
        pdu = bytes([0x10]) + struct.pack(">HHB", 0x5101, 8, 16) + struct.pack(">8H", *regs)
        assert emulator.handle(move.station, pdu) == pdu[:5]
        assert emulator.handle(move.station, bytes.fromhex("10 5100 0002 04 0000 0000"))  # ABS
        assert emulator.handle(move.station, bytes.fromhex("10 0000 0002 04 0000 0001"))
    assert emulator.handle(0, bytes.fromhex("10 0000 0002 04 0000 0003")) is None  # START
    a_deg, b_deg = np.degrees(segment.start_rad), np.degrees(segment.target_rad)
    worst = np.zeros(3)
    steps = round((segment.duration_s + 0.05) * 1000)
    for k in range(1, steps):
        clock.t = k / 1000
        emulator.status()
        q = np.array(
            [emulator.stations[a.station].axis.command_units / a.units_per_deg for a in AXES]
        )
        s = np.dot(q - a_deg, b_deg - a_deg) / np.dot(b_deg - a_deg, b_deg - a_deg)
        worst = np.maximum(worst, np.abs(q - (a_deg + s * (b_deg - a_deg))))
    assert np.all(worst <= path_bound_deg(segment, AXES, moves, 0.0))
    assert np.allclose(q, b_deg)


def test_runner_uploads_ahead_and_starts_on_time_but_never_early() -> None:
    clock = [0.0]
    calls: list[str] = []

    def start() -> float:
        calls.append("START")
        return clock[0]

    traj = stop_and_go(WAYPOINTS_DEG, dwell_s=0.1)
    runner, bound = make_runner(traj, BINDING, lambda m: calls.append(f"up{m.station}"), start, 0.0)
    runner.clock = lambda: clock[0]
    assert np.all(bound < 0.002)
    runner.preload()
    assert calls == ["up1", "up2", "up3"]
    period = 0.05
    first, second = runner.segments
    for tau in np.arange(0.0, traj.duration_s + 0.2, period):
        clock[0] = tau
        if runner.started == 0 and not runner._pending:  # the second is ready: drives late
            runner.on_write(tau + 10.0, period, arrived=False)
            assert calls.count("START") == 1  # not while the drives are still on their way
        targets = [m.target_units for m in runner.moves[max(runner.started, 0)]]
        runner.on_write(tau, period, runner.arrived(targets))
    targets = [m.target_units for m in runner.moves[runner.started]]
    n = runner.tolerance_units[0]
    assert n == BINDING.commissioning.arrival_tolerance_units(AXES[0]) == 1
    assert runner.arrived(targets) and runner.arrived([targets[0] - n, *targets[1:]])
    assert not runner.arrived([targets[0] + n + 1, *targets[1:]])
    assert calls[3] == "START" and calls[4:7] == ["up1", "up2", "up3"] and calls[7] == "START"
    assert calls.count("START") == 2 and runner.done
    assert runner.started_at_s >= first.duration_s  # the second only after the first ended
    assert runner.started_at_s >= second.start_s - period / 2


def lagged_motor(segment, t_s: float, lag_s: float = 0.01) -> np.ndarray:
    """A motor trailing the drive's command through a first-order lag, simulated in 0.1 ms
    steps (not the runner's closed form)."""
    motor, dt = 0.0, 1e-4
    for k in range(round(t_s / dt)):
        motor += (segment.progress((k + 0.5) * dt) - motor) * (1.0 - math.exp(-dt / lag_s))
    return segment.start_rad + (segment.target_rad - segment.start_rad) * motor


def test_the_lagged_profile_is_a_first_order_lag_of_the_drives_command() -> None:
    (_, segment) = segments_of(stop_and_go(WAYPOINTS_DEG))
    for t in (0.003, 0.2, 0.5, 0.9, 1.3, segment.duration_s + 0.02):
        expected = lagged_motor(segment, t)
        got = segment.start_rad + (segment.target_rad - segment.start_rad) * (
            segment.lagged_progress(t, 0.01)
        )
        assert np.allclose(got, expected, atol=math.radians(0.002)), t


def test_align_moves_readings_taken_at_different_times_to_one_instant() -> None:
    """Three axes read 30 ms apart, a motor 10 ms behind its command: the readings are moved
    to the middle sample's instant, in the cruise (where the lag is learnt) and in the
    arrival, where two axes' commands have stopped and the bus dates them."""
    (_, segment) = segments_of(stop_and_go(WAYPOINTS_DEG))
    runner = SegmentRunner([segment], [[]], lambda m: None, lambda: 0.0)
    runner.started, runner.started_at_s = 0, 10.0
    for times, bus_error_s in (([0.60, 0.63, 0.66], 0.005), ([1.28, 1.31, 1.34], 0.0)):
        command = np.array([segment.position_rad(t)[j] for j, t in enumerate(times)])
        measured = np.array([lagged_motor(segment, t)[j] for j, t in enumerate(times)])
        samples = [10.0 + t + bus_error_s for t in times]  # the bus's estimate
        aligned, at_s = runner.align_rad(measured, command, samples)
        assert at_s == pytest.approx(10.0 + times[1], abs=1e-4)
        expected = lagged_motor(segment, times[1])
        assert np.allclose(aligned, expected, atol=math.radians(0.003)), times
        assert not np.allclose(measured, expected, atol=math.radians(0.1))
    unit = math.radians(0.001)
    assert segment.time_at(2, float(command[2]), unit) is None  # arrived: dated by the bus


@settings(max_examples=30, deadline=None)
@given(
    first_s=st.floats(0.0, 1.3),
    bus_errors_s=st.lists(st.floats(-0.03, 0.03), min_size=3, max_size=3),
)
def test_a_moving_axis_is_dated_by_its_command_whatever_the_bus_says(
    first_s: float, bus_errors_s: list[float]
) -> None:
    """Samples 20 ms apart with the bus's dating off by up to 30 ms each (TCP on a loaded
    machine: only a transaction's middle), on the ramps and near the ends: the aligned pose
    is on the lagged profile at its instant within 20 units (0.02°). That is the command's
    rounding and the lag model's error, up to about 7 units at cruise and 16 units in the
    arrival, where the bus dates the arrived axes inside their windows (15,600 cases probed);
    dated by the bus, 30 ms at cruise speed would be over 1,000 units."""
    (_, segment) = segments_of(stop_and_go(WAYPOINTS_DEG))
    runner = SegmentRunner([segment], [[]], lambda m: None, lambda: 0.0)
    runner.started, runner.started_at_s = 0, 10.0
    runner._lag_s = dict.fromkeys(range(3), 0.01)  # as learnt at cruise
    unit = math.radians(0.001)
    times = [min(first_s + 0.02 * k, segment.duration_s) for k in range(3)]
    exact = np.array([segment.position_rad(t)[j] for j, t in enumerate(times)])
    command = segment.start_rad + np.round((exact - segment.start_rad) / unit) * unit
    measured = np.array([lagged_motor(segment, t)[j] for j, t in enumerate(times)])
    samples = [10.0 + t + e for t, e in zip(times, bus_errors_s, strict=True)]
    aligned, at_s = runner.align_rad(measured, command, samples)
    assert at_s is not None
    truth = lagged_motor(segment, at_s - 10.0)
    assert np.all(np.abs(aligned - truth) <= 20 * unit)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "link"),
    [("paper-free", "38400"), ("detour-sphere", "38400"), ("detour-sphere", "115200"),
     ("detour-sphere", "tcp"), ("corner-sphere", "38400")],
)  # fmt: skip
def test_segment_mode_keeps_the_path_over_paced_rtu_and_tcp(
    tmp_path: Path, twin_cli, scenario: str, link: str
) -> None:
    """The issue's figures on a paced pty pair (11 bits a byte) and over TCP: the twin's own
    path deviation and the emulated arm's true one within 2 mm, final error within 1 mm, no
    stop (the swept check saw no collision), motion time within half again of the sim's run of
    the same timed trajectory: a bound a shared host keeps. The 10 % goal is the benchmark's
    figure (``twin bench segments``: motion_time_vs_sim, measured side by side); quiet, this
    test's runs measure 1.00-1.09."""
    import json

    from twin.bench.bus import paced_commissioning
    from twin.bench.segments import CORNER_SCENARIO, figures_of

    if scenario == CORNER_SCENARIO.stem:  # a sphere keeps a corner: two moves, two STARTs
        scenario = str(CORNER_SCENARIO)
    trace, log = tmp_path / "trace.csv", tmp_path / "run.mcap"
    start = ("--start-deg", "0,150,210", "--trace", str(trace))
    common = ("--commissioning", str(paced_commissioning(tmp_path)), "--arm", "--log", str(log))
    if link == "tcp":
        with servo_sim(tmp_path, *start) as sim:
            args = ("--driver", "modbus", "--host", "127.0.0.1", "--port", str(sim.port))
            run = twin_cli("run", scenario, *args, *common, "--mode", "segment", "--json")
            status = sim.stop()
    else:
        line = ("--baud", link, "--parity", "N", "--stopbits", "2")
        with (
            socat_pair(tmp_path) as (server_end, client_end),
            servo_sim(tmp_path, "--serial", server_end, *line, *start) as sim,
        ):
            args = ("--driver", "modbus", "--serial", client_end, *line)
            run = twin_cli("run", scenario, *args, *common, "--json")
            status = sim.stop()
        assert f"rtu {link} 8N2: 3 axes" in run.stderr and "mode segment" in run.stderr
    assert run.returncode == 0, run.stderr
    figures = figures_of(json.loads(run.stdout), trace)
    assert figures["mode"] == "segment" and figures["stopped"] is None
    assert figures["true_path_deviation_mm"] <= 2.0
    assert figures["path_deviation_mm"] <= 2.0  # the twin's own figure, from its samples
    assert figures["final_error_mm"] <= 1.0 and figures["swept_collisions"] == 0
    assert status["crc_errors"] == 0 and status["writes"] > 0
    sim_run = twin_cli("run", scenario, "--mode", "segment", "--json")
    assert sim_run.returncode == 0, sim_run.stderr
    assert figures["motion_time_s"] <= 1.5 * json.loads(sim_run.stdout)["duration_s"]


@pytest.mark.slow
def test_drives_that_round_their_command_otherwise_still_chain_segments(
    tmp_path: Path, twin_cli
) -> None:
    """Emulated drives that truncate their command readout (off a reached target by a unit)
    and a scene that keeps a corner: the next START goes out within the arrival tolerance, the
    run ends on the goal, not on the settle timeout, and keeps the issue's figures."""
    import json

    from twin.bench.bus import paced_commissioning
    from twin.bench.segments import CORNER_SCENARIO, figures_of

    trace, log = tmp_path / "trace.csv", tmp_path / "run.mcap"
    commissioning = paced_commissioning(tmp_path, command_readout="truncated")
    start = ("--start-deg", "0,150,210", "--trace", str(trace))
    with servo_sim(tmp_path, *start, "--commissioning", str(commissioning)) as sim:
        args = ("--driver", "modbus", "--host", "127.0.0.1", "--port", str(sim.port))
        common = ("--commissioning", str(commissioning), "--arm", "--log", str(log))
        run = twin_cli("run", str(CORNER_SCENARIO), *args, *common, "--mode", "segment", "--json")
        sim.stop()
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert len(report["waypoints_deg"]) >= 3  # a corner: the second START needed the tolerance
    figures = figures_of(report, trace)
    assert figures["stopped"] is None and figures["final_error_mm"] <= 1.0
    assert figures["motion_time_s"] <= 1.10 * report["trajectory_duration_s"]
    assert figures["true_path_deviation_mm"] <= 2.0 and figures["swept_collisions"] == 0


def test_the_runner_says_where_on_the_trajectory_the_drives_are() -> None:
    (first, second) = segments_of(stop_and_go(WAYPOINTS_DEG))
    runner = SegmentRunner([first, second], [[], []], lambda m: None, lambda: 0.0)
    assert runner.trajectory_time_s(5.0) is None  # nothing started yet
    runner.started, runner.started_at_s = 1, 7.0  # the second segment, started late
    assert runner.trajectory_time_s(7.5) == pytest.approx(second.start_s + 0.5)
    assert runner.trajectory_time_s(99.0) == pytest.approx(second.start_s + second.duration_s)
