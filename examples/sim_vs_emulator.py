"""One plan, two drivers: the PyBullet sim and the servo drives' emulator over Modbus TCP.

    python examples/sim_vs_emulator.py [SCENARIO]   # default: paper-free

Starts ``twin servo-sim`` on a free loopback port (it powers up where the built-in scenarios
start), plans once, runs the same plan on both drivers, prints them side by side and stops the
emulator. Writes ``sim.mcap`` and ``modbus.mcap`` in the current folder (``twin compare``).
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import twin


@contextmanager
def servo_sim() -> Iterator[int]:
    """``twin servo-sim`` on 127.0.0.1, any free port; yields the port, SIGTERM at the end."""
    command = [sys.executable, "-m", "twin", "servo-sim", "--port", "0"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""  # servo-sim: ready tcp HOST:PORT ...
        if "ready" not in line:
            raise RuntimeError(f"twin servo-sim did not start: {line!r}")
        yield int(line.split()[3].rsplit(":", 1)[1])
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)


def main(name: str = "paper-free") -> int:
    scenario = twin.load_scenario(name)
    result = twin.plan(scenario, planner="hmdp")
    if not result.feasible:
        print(f"no path: {result.reason}")
        return 3
    sim = twin.run_plan(scenario, result, driver="sim", log="sim.mcap")
    with servo_sim() as port:
        drives = twin.RunOptions(
            driver="modbus", host="127.0.0.1", port=port, commissioning="emulator", arm=True
        )
        modbus = twin.run_plan(scenario, result, drives, log="modbus.mcap")
    print(f"{'':24}{'sim':>12}{'modbus':>12}")
    for label, key in (
        ("final error (mm)", "final_error_mm"),
        ("max tracking error (mm)", "max_tracking_error_mm"),
        ("duration (s)", "duration_s"),
    ):
        print(f"{label:24}{getattr(sim, key):12.3f}{getattr(modbus, key):12.3f}")
    print(f"{'requirement met':24}{sim.met!s:>12}{modbus.met!s:>12}")
    apart_mm = float(((sim.final_position_mm - modbus.final_position_mm) ** 2).sum() ** 0.5)
    print(f"final positions {apart_mm:.3f} mm apart")
    return 0 if sim.met and modbus.met else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
