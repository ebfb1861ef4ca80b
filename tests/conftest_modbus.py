"""Helpers for the Modbus tests: a real socat pty pair, the emulator in-process or as a process."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.base import JointLimits
from drivers.emulator import Emulator, Faults, RtuServer, TcpServer
from drivers.profile import Binding, emulator_commissioning_path, load_binding

REPO = Path(__file__).resolve().parent.parent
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
def tcp_emulator(faults: Faults | None = None, watchdog_s: float = 0.0) -> Iterator[TcpServer]:
    """The emulator in this process on a free loopback port."""
    server = TcpServer(Emulator(emulator_binding(), faults, watchdog_s), "127.0.0.1", 0).start()
    try:
        yield server
    finally:
        server.stop()


@contextmanager
def socat_pair(directory: Path) -> Iterator[tuple[str, str]]:
    """Two linked ptys (``ttyA`` for the server, ``ttyB`` for the client) made by socat."""
    if shutil.which("socat") is None:
        pytest.skip("socat not installed")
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


@dataclass
class ServoSim:
    """A ``twin servo-sim`` process; ``stop()`` sends SIGTERM and returns its status."""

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
def servo_sim(tmp_path: Path, *args: str) -> Iterator[ServoSim]:
    """Start ``twin servo-sim`` as a separate process (TCP on a free port unless --serial)."""
    status = tmp_path / "servo-sim-status.json"
    port = [] if "--serial" in args else ["--port", "0"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin", "servo-sim", *port, "--status-file", str(status), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "ready" not in line:
        proc.kill()
        raise RuntimeError(f"servo-sim did not start: {line!r} {proc.stderr.read()!r}")
    sim = ServoSim(proc, line.strip(), status)
    try:
        yield sim
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
