"""``twin bench bus``: the Modbus driver's measured cycle against the computed bus limit.

Two kinds of figure, side by side in one run, and never confused:

- **computed** (``drivers.bus_timing``, profile §6): the bus time of the driver's own cycle on
  a real RS-485 line, from the frame sizes, 11-bit characters (8E1, or 8N2 where a pty refuses
  parity), the drive's reply delay T1 and the gap T2; the loop rate that bus holds.
- **measured**: the driver's read + write cycle, as fast as it goes, against ``twin servo-sim``
  in its own process: over TCP on loopback, and over RTU on a socat pty pair *paced* at the
  baud rate (the emulator takes and gives bytes at 11 bits a byte, answers after T1 and
  ignores a query inside T2), at 38400 and 115200 baud. ``fraction_of_limit`` = computed /
  measured cycle time: 1.0 means the loop runs as fast as the bus allows.

Cycles measured: streaming (bus-aware reads, then the immediate position and START by
broadcast or per station), and the monitoring cycle of segment mode (the reads alone).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers import modbus_cycle
from drivers.bus_timing import DriveTiming, LineFormat, Transaction, cycle_s
from drivers.profile import DriveProfile, load_profile

HELP = "Modbus cycle (3 axes) over TCP and paced RTU, measured against the computed bus limit"

BAUDS = (38400, 115200)
PTY_FORMAT = ("N", 2)  # 11 bits a character like 8E1; a pty refuses parity (EINVAL)
AXES = 3
MANUAL_EXAMPLE_MS_AT_38400 = 32.0
PACED_WATCHDOG_S = 1.5
SINE_AMPLITUDE_DEG = 10.0
SINE_HZ = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    parser.add_argument("--tcp-cycles", type=int, default=300, help="cycles over TCP")
    parser.add_argument("--rtu-cycles", type=int, default=40, help="cycles per RTU setting")


@dataclass
class ServoSimProcess:
    """A ``twin servo-sim`` child process; ``stop()`` sends SIGTERM and returns its status."""

    proc: subprocess.Popen[str]
    ready_line: str
    status_file: Path
    stderr: str = ""

    @property
    def port(self) -> int:
        return int(self.ready_line.split()[3].rsplit(":", 1)[1])

    def stop(self) -> dict[str, Any]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        _, self.stderr = self.proc.communicate(timeout=10)
        return json.loads(self.status_file.read_text())


AT_ZERO = ("--start-deg", "0,0,0")  # the bench's axes move around 0 (limits ±170°)


@contextmanager
def servo_sim(directory: Path, *args: str) -> Iterator[ServoSimProcess]:
    """Start ``twin servo-sim`` (TCP on a free loopback port unless ``--serial``)."""
    status = directory / "servo-sim-status.json"
    port = [] if "--serial" in args else ["--port", "0"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin", "servo-sim", *port, "--status-file", str(status), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    line = proc.stdout.readline()
    if "ready" not in line:
        proc.kill()
        raise RuntimeError(f"servo-sim did not start: {line!r} {proc.stderr.read()!r}")
    sim = ServoSimProcess(proc, line.strip(), status)
    try:
        yield sim
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)


@contextmanager
def socat_pair(directory: Path) -> Iterator[tuple[str, str]]:
    """Two linked ptys made by socat: (server end, client end)."""
    a, b = directory / "ttyA", directory / "ttyB"
    proc = subprocess.Popen(
        ["socat", "-d", "-d", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 5.0
        while not (a.exists() and b.exists()):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("socat did not create the pty pair")
            time.sleep(0.02)
        yield str(a), str(b)
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def drive_timing(profile: DriveProfile, baud: int) -> DriveTiming:
    return DriveTiming(
        profile.t0_min_s_at_38400,
        profile.t2_s(baud),
        slow_write_s_per_set=profile.slow_write_t1_s_per_set,
        slow_write_base_sets=profile.slow_write_t1_base_sets,
    )


def transaction_s(profile: DriveProfile, query_bytes: int, reply_bytes: int, baud: int) -> float:
    """Bus time of one transaction at 11-bit characters: both frames, T1, then T2."""
    from drivers.bus_timing import transaction_s as bus_transaction_s

    tx = Transaction("", query_bytes, reply_bytes)
    return bus_transaction_s(tx, LineFormat(baud, "E", 1), drive_timing(profile, baud))


def bus_limit(profile: DriveProfile, baud: int, axes: int = AXES) -> dict[str, float]:
    """Computed cycle times on a real 8E1 line: the driver's streaming cycles (per-station
    START, broadcast START), segment mode's worst cycle and its reads alone, and the
    minimal cycle (one feedback read and one CONT write per axis)."""
    line, drive = LineFormat(baud, "E", 1), drive_timing(profile, baud)
    reads = modbus_cycle.read_transactions(axes)
    cycles = {
        "driver_cycle": reads + modbus_cycle.write_transactions("stream", axes, False, line, drive),
        "broadcast_start_cycle": reads
        + modbus_cycle.write_transactions("stream", axes, True, line, drive),
        "segment_cycle": reads
        + modbus_cycle.write_transactions("segment", axes, True, line, drive),
        "segment_reads_cycle": reads,
        "minimal_cycle": [
            tx for _ in range(axes) for tx in (reads[0], modbus_cycle.write_items_cont())
        ],
    }
    figures = {"t2_ms": drive.t2_s * 1e3}
    for name, txs in cycles.items():
        seconds = cycle_s(txs, line, drive)
        figures[f"{name}_ms"] = seconds * 1e3
        figures[f"{name}_hz"] = 1.0 / seconds
    return figures


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    ordered = sorted(samples_s)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    median = statistics.median(ordered)
    return {"median_ms": median * 1e3, "p95_ms": p95 * 1e3, "rate_hz": 1.0 / median}


def paced_commissioning(
    folder: Path, watchdog_s: float = PACED_WATCHDOG_S, command_readout: str = "nearest"
) -> Path:
    """The emulator's commissioning record with a longer PA2_95 time-over: on a paced 38400
    bus activation sets up one axis after the other (~0.15 s each, the PA2_95 write alone
    takes T1 = 30 ms), and 0.5 s can expire on the first while the others are set up.
    ``command_readout``: how the emulated drives report their command position
    (``ServoModelParams.command_readout``; "truncated": off a reached target by a unit)."""
    from drivers.profile import emulator_commissioning_path

    def line_of(line: str) -> str:
        if line.startswith("timeout_s"):
            return f"timeout_s = {watchdog_s}"
        if line == "[servo_model]":
            return f'{line}\ncommand_readout = "{command_readout}"'
        return line

    lines = emulator_commissioning_path().read_text().splitlines()
    text = "\n".join(line_of(line) for line in lines)
    path = folder / "commissioning-paced.toml"
    path.write_text(text + "\n")
    return path


def _driver(driver_args: dict[str, Any]) -> Any:
    import drivers
    from drivers.base import JointLimits

    limits = JointLimits(
        lower_rad=np.radians([-170.0] * 3),
        upper_rad=np.radians([170.0] * 3),
        max_velocity_rad_s=np.radians([60.0] * 3),
        max_effort_nm=np.full(3, 100.0),
    )
    return drivers.make(
        "modbus",
        joint_names=("joint1", "joint2", "joint3"),
        limits=limits,
        armed=True,
        **{"commissioning": "emulator", **driver_args},
    )


def measure(
    driver_args: dict[str, Any], cycles: int, broadcast: bool, write: bool = True
) -> dict[str, Any]:
    """Stream a sine on all three axes as fast as the bus allows (or, without ``write``, only
    read, as segment mode does between its uploads); time cycles and tracking.

    The tracking error is the measured angle against the sine at the moment of the read, so
    it includes the cycle's latency as well as the drive's lag.
    """
    import drivers
    from drivers.base import JointCommand

    driver = _driver({**driver_args, "start_by_broadcast": broadcast})
    cycle_times_s: list[float] = []
    error_deg: list[float] = []

    with drivers.session(driver):
        origin_deg = np.degrees(driver.read(0.0, 0.01).position_rad)

        def desired_deg(t: float) -> np.ndarray:
            return origin_deg + SINE_AMPLITUDE_DEG * math.sin(2 * math.pi * SINE_HZ * t)

        requests0 = driver.link.stats["requests"]
        t0 = time.perf_counter()
        for _ in range(cycles):
            start = time.perf_counter()
            state = driver.read(start - t0, 0.01)
            error = np.degrees(state.position_rad) - desired_deg(start - t0)
            error_deg.append(float(np.max(np.abs(error))))
            if write:
                command = np.radians(desired_deg(time.perf_counter() - t0))
                driver.write(JointCommand(command), time.perf_counter() - t0, 0.01)
            cycle_times_s.append(time.perf_counter() - start)
        requests = driver.link.stats["requests"] - requests0
    figures: dict[str, Any] = {
        "cycles": cycles,
        "requests_per_cycle": requests / cycles,
        "cycle": _percentiles(cycle_times_s),
    }
    if write:
        figures["tracking_error_deg"] = {
            "max": max(error_deg),
            "rms": math.sqrt(statistics.fmean(x * x for x in error_deg)),
        }
    return figures


def measure_minimal(driver_args: dict[str, Any], cycles: int) -> dict[str, float]:
    """The bare link: one feedback read and one 1-item CONT write per axis, nothing else."""
    import drivers

    driver = _driver(driver_args)
    samples_s = []
    with drivers.session(driver, activate=False):
        link = driver.link
        for _ in range(cycles):
            start = time.perf_counter()
            for station in (1, 2, 3):
                link.read_registers(station, 0x1006, 4)
                link.write_registers(station, 0x0000, [0, 0])
            samples_s.append(time.perf_counter() - start)
    return _percentiles(samples_s)


CYCLES = {  # name: (broadcast START, writes)
    "per_station_start": (False, True),
    "broadcast_start": (True, True),
    "segment_reads": (True, False),
}
LIMIT_OF = {
    "per_station_start": "driver_cycle_ms",
    "broadcast_start": "broadcast_start_cycle_ms",
    "segment_reads": "segment_reads_cycle_ms",
    "minimal_cycle": "minimal_cycle_ms",
}


def measure_transport(
    sim: ServoSimProcess,
    driver_args: dict[str, Any],
    cycles: int,
    limit: dict[str, float] | None = None,
) -> dict[str, Any]:
    figures: dict[str, Any] = {
        name: measure(driver_args, cycles, broadcast, write)
        for name, (broadcast, write) in CYCLES.items()
    }
    figures["minimal_cycle"] = measure_minimal(driver_args, max(10, cycles // 2))
    if limit is not None:
        for name, key in LIMIT_OF.items():
            cycle = figures[name] if name == "minimal_cycle" else figures[name]["cycle"]
            cycle["computed_ms"] = limit[key]
            cycle["fraction_of_limit"] = limit[key] / cycle["median_ms"]
    status = sim.stop()
    figures["emulator_writes"] = status["writes"]
    figures["t2_violations"] = status["t2_violations"]
    figures["coalesced"] = status["coalesced"]
    return figures


def run(args: argparse.Namespace) -> int:
    profile = load_profile()
    limits = {baud: bus_limit(profile, baud) for baud in BAUDS}
    figures: dict[str, Any] = {
        "bench": "bus",
        "axes": AXES,
        "which_is_which": (
            "bus_limit and computed_ms: computed bus time of a real RS-485 line (frames at "
            "11 bits a byte, T1, T2); median_ms: measured cycle of the driver against the "
            "emulator; fraction_of_limit = computed / measured"
        ),
        "cycles": {
            "per_station_start": "bus-aware reads; per axis CONT, immediate position, CONT",
            "broadcast_start": "bus-aware reads; per axis immediate position; 2 CONT broadcasts",
            "segment_reads": "bus-aware reads only (segment mode between uploads)",
            "minimal_cycle": "per axis FC03 1006h (2 items), FC10 CONT (1 item)",
            "bus_aware_reads": (
                "per axis FC03 1006h..1007h (feedback, command position); one axis in turn "
                "1006h..1008h and its OUT word 0100h"
            ),
        },
        "tracking": f"a {SINE_AMPLITUDE_DEG} deg, {SINE_HZ} Hz sine on every joint",
        "measured": {},
        "bus_limit": {str(b): limit for b, limit in limits.items()},
        "manual_example_38400": {
            "formula_ms": 1e3
            * (transaction_s(profile, 13, 8, 38400) + transaction_s(profile, 8, 13, 38400)),
            "manual_ms": MANUAL_EXAMPLE_MS_AT_38400,
        },
        "notes": [
            "RTU over a socat pty pair paced by twin servo-sim at 8N2 (11 bits a byte, as 8E1: "
            "the pty refuses parity); TCP has no computed limit",
            "servo-sim runs as a separate process; shared machines give outliers, judge medians",
        ],
    }
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        with servo_sim(directory, *AT_ZERO) as sim:
            tcp_args = {"host": "127.0.0.1", "port": sim.port}
            figures["measured"]["tcp"] = measure_transport(sim, tcp_args, args.tcp_cycles)
        if shutil.which("socat") is None:
            figures["measured"]["rtu_pty"] = "socat not installed"
        else:
            parity, stopbits = PTY_FORMAT
            for baud in BAUDS:
                line = ["--serial", "", "--baud", str(baud), "--parity", parity]
                with socat_pair(directory) as (server_end, client_end):
                    line[1] = server_end
                    with servo_sim(directory, *line, "--stopbits", str(stopbits), *AT_ZERO) as sim:
                        rtu_args = {
                            "serial": client_end,
                            "baud": baud,
                            "parity": parity,
                            "stopbits": stopbits,
                            "commissioning": paced_commissioning(directory),
                        }
                        result = measure_transport(sim, rtu_args, args.rtu_cycles, limits[baud])
                figures["measured"][f"rtu_pty_{baud}"] = result
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
