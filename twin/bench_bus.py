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

HELP = "Modbus control-cycle rate (3 axes) over TCP and RTU, beside the RS-485 bus-time limit"

BITS_PER_CHAR = 11
T0_MIN_S_AT_38400 = 0.0025
MANUAL_EXAMPLE_MS_AT_38400 = 32.0
# (query bytes, reply bytes) of each transaction per axis and cycle
READ_MONITORS = (8, 17)  # FC03 1006h, 3 items
READ_OUT_WORD = (8, 9)  # FC03 0100h, 1 item
WRITE_ONE_ITEM = (13, 8)  # FC10, 1 item
DRIVER_CYCLE = (READ_MONITORS, READ_OUT_WORD, WRITE_ONE_ITEM, WRITE_ONE_ITEM, WRITE_ONE_ITEM)
MINIMAL_CYCLE = (READ_MONITORS, WRITE_ONE_ITEM)
MANUAL_EXAMPLE = (WRITE_ONE_ITEM, (8, 13))  # CONT write + 2-item read (fact sheet §6)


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


def transaction_s(query_bytes: int, reply_bytes: int, baud: int, t2_s: float) -> float:
    """Bus time of one transaction: both frames, the drive's reply delay T0, the gap T2."""
    char_s = BITS_PER_CHAR / baud
    processing_s = T0_MIN_S_AT_38400 - 3 * BITS_PER_CHAR / 38400
    t0_s = 3 * char_s + processing_s
    return (query_bytes + reply_bytes) * char_s + t0_s + t2_s


def bus_limit(baud: int, t2_s: float, axes: int = 3) -> dict[str, float]:
    def cycle_s(frames: tuple[tuple[int, int], ...]) -> float:
        return axes * sum(transaction_s(q, r, baud, t2_s) for q, r in frames)

    driver_s, minimal_s = cycle_s(DRIVER_CYCLE), cycle_s(MINIMAL_CYCLE)
    return {
        "t2_ms": t2_s * 1e3,
        "driver_cycle_ms": driver_s * 1e3,
        "driver_cycle_hz": 1.0 / driver_s,
        "minimal_cycle_ms": minimal_s * 1e3,
        "minimal_cycle_hz": 1.0 / minimal_s,
    }


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    ordered = sorted(samples_s)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    median = statistics.median(ordered)
    return {"median_ms": median * 1e3, "p95_ms": p95 * 1e3, "rate_hz": 1.0 / median}


def measure(driver_args: dict[str, Any], cycles: int) -> dict[str, Any]:
    """Stream a slow sine on all three axes; time whole cycles, then minimal link cycles."""
    import drivers
    from drivers.base import JointCommand, JointLimits

    limits = JointLimits(
        lower_rad=np.radians([-170.0] * 3),
        upper_rad=np.radians([170.0] * 3),
        max_velocity_rad_s=np.radians([60.0] * 3),
        max_effort_nm=np.full(3, 100.0),
    )
    driver = drivers.make(
        "modbus",
        joint_names=("joint1", "joint2", "joint3"),
        limits=limits,
        commissioning="emulator",
        armed=True,
        **driver_args,
    )
    cycle_s: list[float] = []
    lag_deg: list[float] = []
    with drivers.session(driver):
        t0 = time.perf_counter()
        previous = None
        for _ in range(cycles):
            start = time.perf_counter()
            t = start - t0
            state = driver.read(t, 0.01)
            if previous is not None:
                lag_deg.append(float(np.max(np.abs(np.degrees(state.position_rad - previous)))))
            command = np.radians(10.0 * math.sin(2 * math.pi * 0.5 * t)) * np.ones(3)
            driver.write(JointCommand(command), t, 0.01)
            previous = command
            cycle_s.append(time.perf_counter() - start)
        link = driver.link
        assert link is not None
        requests = link.stats["requests"]
        minimal_s = []
        for _ in range(max(10, cycles // 2)):
            start = time.perf_counter()
            for station in (1, 2, 3):
                link.read_registers(station, 0x1006, 6)
                link.write_registers(station, 0x0000, [0, 1])
            minimal_s.append(time.perf_counter() - start)
    return {
        "cycles": cycles,
        "transactions_per_cycle": 15,
        "link_requests": requests,
        "cycle": _percentiles(cycle_s),
        "minimal_cycle": _percentiles(minimal_s),
        "streaming_lag_deg": {
            "max": max(lag_deg),
            "rms": math.sqrt(statistics.fmean(x * x for x in lag_deg)),
        },
    }


def run(args: argparse.Namespace) -> int:
    from drivers.profile import load_profile

    profile = load_profile()
    figures: dict[str, Any] = {
        "bench": "bus",
        "axes": 3,
        "driver_cycle": (
            "per axis: FC03 1006h (3 items), FC03 0100h, FC10 CONT (START off), "
            "FC10 immediate position, FC10 CONT (START on)"
        ),
        "minimal_cycle": "per axis: FC03 1006h (3 items), FC10 CONT (1 item)",
        "measured": {},
        "bus_limit": {str(b): bus_limit(b, profile.t2_s(b)) for b in (38400, 115200)},
        "manual_example_38400": {
            "formula_ms": 1e3
            * sum(transaction_s(q, r, 38400, profile.t2_s(38400)) for q, r in MANUAL_EXAMPLE),
            "manual_ms": MANUAL_EXAMPLE_MS_AT_38400,
        },
        "notes": [
            "a pty ignores baud rate and parity: RTU figures include T0 and T2 gaps and the "
            "software, but no byte times; a real RS-485 line is bounded by bus_limit",
            "servo-sim runs as a separate process; shared machines give outliers, judge medians",
            "only streaming is implemented (chained positioning data is not), so no comparison",
        ],
    }
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        with servo_sim(directory) as sim:
            figures["measured"]["tcp"] = measure(
                {"host": "127.0.0.1", "port": sim.port}, args.tcp_cycles
            )
            figures["measured"]["tcp"]["emulator_writes"] = sim.stop()["writes"]
        if shutil.which("socat") is None:
            figures["measured"]["rtu_pty"] = "socat not installed"
        else:
            for baud in (38400, 115200):
                with (
                    socat_pair(directory) as (server_end, client_end),
                    servo_sim(directory, "--serial", server_end, "--baud", str(baud)) as sim,
                ):
                    driver_args = {"serial": client_end, "baud": baud, "parity": "N"}
                    result = measure(driver_args, args.rtu_cycles)
                    status = sim.stop()
                    result["emulator_writes"] = status["writes"]
                    result["t2_violations"] = status["t2_violations"]
                    figures["measured"][f"rtu_pty_{baud}"] = result
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
