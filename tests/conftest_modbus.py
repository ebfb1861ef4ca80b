"""Helpers for the Modbus tests: a real socat pty pair, the emulator in-process or as a process."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.base import JointLimits
from drivers.emulator import Emulator, Faults, RtuServer, TcpServer
from drivers.profile import Binding, emulator_commissioning_path, load_binding
from twin.bench import bus as bench_bus

JOINTS = ("joint1", "joint2", "joint3")


def limits() -> JointLimits:
    return JointLimits(
        lower_rad=np.radians([-170.0, -90.0, -120.0]),
        upper_rad=np.radians([170.0, 90.0, 120.0]),
        max_velocity_rad_s=np.radians([90.0, 90.0, 90.0]),
        max_effort_nm=np.array([200.0, 200.0, 200.0]),
    )


def emulator_binding() -> Binding:
    return load_binding(None, emulator_commissioning_path())


def driver_kwargs(**extra: Any) -> dict[str, Any]:
    """Arguments for drivers.make("modbus", ...) against the emulator."""
    return {
        "joint_names": JOINTS,
        "limits": limits(),
        "commissioning": emulator_commissioning_path(),
        **extra,
    }


@contextmanager
def tcp_emulator(
    faults: Faults | None = None,
    watchdog_s: float = 0.0,
    initial_units: dict[int, int] | None = None,
) -> Iterator[TcpServer]:
    """The emulator in this process on a free loopback port (axes at ``initial_units``)."""
    emulator = Emulator(emulator_binding(), faults, watchdog_s, initial_units=initial_units)
    server = TcpServer(emulator, "127.0.0.1", 0).start()
    try:
        yield server
    finally:
        server.stop()


@contextmanager
def socat_pair(directory: Path) -> Iterator[tuple[str, str]]:
    """Two linked ptys (``ttyA`` for the server, ``ttyB`` for the client) made by socat."""
    if shutil.which("socat") is None:
        pytest.skip("socat not installed")
    with bench_bus.socat_pair(directory) as pair:
        yield pair


@contextmanager
def rtu_emulator(device: str, faults: Faults | None = None) -> Iterator[RtuServer]:
    server = RtuServer(Emulator(emulator_binding(), faults), device, 38400, "N", 1).start()
    try:
        yield server
    finally:
        server.stop()


def mbpoll_read(port: int, station: int, reference: int) -> subprocess.CompletedProcess[str]:
    """One Debian mbpoll poll of 2 registers as a big-endian int32 (``-r`` counts from 1)."""
    args = ["-m", "tcp", "-p", str(port), "-a", str(station), "-r", str(reference), "-c", "2"]
    command = ["mbpoll", *args, "-t", "4:int", "-B", "-1", "127.0.0.1"]
    return subprocess.run(command, capture_output=True, text=True, timeout=10)


def mbpoll_value(out: subprocess.CompletedProcess[str], reference: int) -> int:
    """The int32 value mbpoll printed for ``reference``."""
    return int(out.stdout.split(f"[{reference}]:")[1].split()[0])


@contextmanager
def servo_sim(directory: Path, *args: str) -> Iterator[bench_bus.ServoSimProcess]:
    """``twin servo-sim`` as a separate process (TCP on a free port unless --serial), at 0 units
    unless ``--start-deg`` is given: these tests' limits are around 0, not the paper's."""
    start = () if "--start-deg" in args else ("--start-deg", "0,0,0")
    with bench_bus.servo_sim(directory, *start, *args) as sim:
        yield sim
