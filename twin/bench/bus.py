"""``twin bench bus``: control-cycle rate of the Modbus driver with three axes, TCP and RTU.

The driver streams a slow motion to ``twin servo-sim`` running as a separate process, over TCP
on loopback and over RTU on a socat pty pair, and the benchmark times whole cycles (read +
write of all three axes) and, with the bare link, a minimal cycle (one 3-item read and one
1-item write per axis). Beside them it prints the bus-time limit of a real RS-485 line at 38400
and 115200 baud computed from the frame sizes: 11-bit characters, the drive's reply delay T0
(3 characters + processing; 2.5 ms at 38400 per the manual) and the gap T2 the master leaves
after each reply. A pty ignores the baud rate, so the RTU figures show the protocol's gaps and
the software's cost, not a bus's byte times.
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

from drivers.profile import DriveProfile, load_profile

HELP = "Modbus control-cycle rate (3 axes) over TCP and RTU, beside the RS-485 bus-time limit"

BITS_PER_CHAR = 11
MANUAL_EXAMPLE_MS_AT_38400 = 32.0
# (query bytes, reply bytes) of each transaction per axis and cycle
READ_MONITORS = (8, 17)  # FC03 1006h, 3 items
READ_OUT_WORD = (8, 9)  # FC03 0100h, 1 item
WRITE_ONE_ITEM = (13, 8)  # FC10, 1 item
DRIVER_CYCLE = (READ_MONITORS, READ_OUT_WORD, WRITE_ONE_ITEM, WRITE_ONE_ITEM, WRITE_ONE_ITEM)
BROADCAST_CYCLE = (READ_MONITORS, READ_OUT_WORD, WRITE_ONE_ITEM)  # + 2 broadcasts per cycle
BROADCAST_QUERY_BYTES = 13
MINIMAL_CYCLE = (READ_MONITORS, WRITE_ONE_ITEM)
MANUAL_EXAMPLE = (WRITE_ONE_ITEM, (8, 13))  # CONT write + 2-item read (fact sheet §6)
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


def transaction_s(profile: DriveProfile, query_bytes: int, reply_bytes: int, baud: int) -> float:
    """Bus time of one transaction: both frames, the drive's reply delay T0, the gap T2.

    T0 is 3 characters plus processing; the processing time is what remains of the manual's
    shortest T0 at 38400 baud once its 3 characters are taken away."""
    char_s = BITS_PER_CHAR / baud
    processing_s = profile.t0_min_s_at_38400 - 3 * BITS_PER_CHAR / 38400
    t0_s = 3 * char_s + processing_s
    return (query_bytes + reply_bytes) * char_s + t0_s + profile.t2_s(baud)


def bus_limit(profile: DriveProfile, baud: int, axes: int = 3) -> dict[str, float]:
    """Cycle times of a real line: per-station START, broadcast START, and the minimal cycle."""

    def cycle_s(frames: tuple[tuple[int, int], ...]) -> float:
        return axes * sum(transaction_s(profile, q, r, baud) for q, r in frames)

    t2_s = profile.t2_s(baud)
    broadcast_s = BROADCAST_QUERY_BYTES * BITS_PER_CHAR / baud + t2_s  # no reply; T3 ~ T2
    cycles = {
        "driver_cycle": cycle_s(DRIVER_CYCLE),
        "broadcast_start_cycle": cycle_s(BROADCAST_CYCLE) + 2 * broadcast_s,
        "minimal_cycle": cycle_s(MINIMAL_CYCLE),
    }
    figures = {"t2_ms": t2_s * 1e3}
    for name, seconds in cycles.items():
        figures[f"{name}_ms"] = seconds * 1e3
        figures[f"{name}_hz"] = 1.0 / seconds
    return figures


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    ordered = sorted(samples_s)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    median = statistics.median(ordered)
    return {"median_ms": median * 1e3, "p95_ms": p95 * 1e3, "rate_hz": 1.0 / median}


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
        commissioning="emulator",
        armed=True,
        **driver_args,
    )


def measure(driver_args: dict[str, Any], cycles: int, broadcast: bool) -> dict[str, Any]:
    """Stream a sine on all three axes as fast as the bus allows; time cycles and tracking.

    The tracking error is the measured angle against the sine at the moment of the read, so
    it includes the cycle's latency as well as the drive's lag.
    """
    import drivers
    from drivers.base import JointCommand

    driver = _driver({**driver_args, "start_by_broadcast": broadcast})
    cycle_s: list[float] = []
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
            command = np.radians(desired_deg(time.perf_counter() - t0))
            driver.write(JointCommand(command), time.perf_counter() - t0, 0.01)
            cycle_s.append(time.perf_counter() - start)
        requests = driver.link.stats["requests"] - requests0
    return {
        "cycles": cycles,
        "requests_per_cycle": requests / cycles,
        "cycle": _percentiles(cycle_s),
        "tracking_error_deg": {
            "max": max(error_deg),
            "rms": math.sqrt(statistics.fmean(x * x for x in error_deg)),
        },
    }


def measure_minimal(driver_args: dict[str, Any], cycles: int) -> dict[str, float]:
    """The bare link: one 3-item read and one 1-item write per axis, nothing else."""
    import drivers

    driver = _driver(driver_args)
    samples_s = []
    with drivers.session(driver, activate=False):
        link = driver.link
        for _ in range(cycles):
            start = time.perf_counter()
            for station in (1, 2, 3):
                link.read_registers(station, 0x1006, 6)
                link.write_registers(station, 0x0000, [0, 0])
            samples_s.append(time.perf_counter() - start)
    return _percentiles(samples_s)


def measure_transport(
    sim: ServoSimProcess, driver_args: dict[str, Any], cycles: int
) -> dict[str, Any]:
    figures: dict[str, Any] = {
        mode: measure(driver_args, cycles, broadcast)
        for mode, broadcast in (("per_station_start", False), ("broadcast_start", True))
    }
    figures["minimal_cycle"] = measure_minimal(driver_args, max(10, cycles // 2))
    status = sim.stop()
    figures["emulator_writes"] = status["writes"]
    figures["t2_violations"] = status["t2_violations"]
    return figures


def run(args: argparse.Namespace) -> int:
    profile = load_profile()
    figures: dict[str, Any] = {
        "bench": "bus",
        "axes": 3,
        "driver_cycle": (
            "per axis: FC03 1006h (3 items), FC03 0100h, FC10 CONT (START off), "
            "FC10 immediate position, FC10 CONT (START on)"
        ),
        "broadcast_start_cycle": (
            "per axis: FC03 1006h (3 items), FC03 0100h, FC10 immediate position; "
            "plus FC10 CONT to station 0 (START off, then on) once per cycle"
        ),
        "minimal_cycle": "per axis: FC03 1006h (3 items), FC10 CONT (1 item)",
        "tracking": f"a {SINE_AMPLITUDE_DEG} deg, {SINE_HZ} Hz sine on every joint",
        "measured": {},
        "bus_limit": {str(b): bus_limit(profile, b) for b in (38400, 115200)},
        "manual_example_38400": {
            "formula_ms": 1e3 * sum(transaction_s(profile, q, r, 38400) for q, r in MANUAL_EXAMPLE),
            "manual_ms": MANUAL_EXAMPLE_MS_AT_38400,
        },
        "notes": [
            "a pty ignores baud rate and parity: RTU figures include T0 and T2 gaps and the "
            "software, but no byte times; a real RS-485 line is bounded by bus_limit",
            "servo-sim runs as a separate process; shared machines give outliers, judge medians",
            "streaming only (chained positioning data is not implemented): two variants compared",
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
            for baud in (38400, 115200):
                with (
                    socat_pair(directory) as (server_end, client_end),
                    servo_sim(
                        directory, "--serial", server_end, "--baud", str(baud), *AT_ZERO
                    ) as sim,
                ):
                    rtu_args = {"serial": client_end, "baud": baud, "parity": "N"}
                    result = measure_transport(sim, rtu_args, args.rtu_cycles)
                    figures["measured"][f"rtu_pty_{baud}"] = result
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
