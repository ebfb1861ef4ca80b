"""Every script in examples/ runs as a user would run it (a subprocess in an empty folder) and
writes what its docstring promises, so the examples cannot rot."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from twin.recording.reader import load

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_example(name: str, cwd: Path, *args: str) -> str:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    return proc.stdout


def test_every_example_has_a_test() -> None:
    tested = {"plan_and_run.py", "sim_vs_emulator.py", "load_and_plot.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


@pytest.mark.slow
def test_plan_and_run(tmp_path: Path) -> None:
    out = run_example("plan_and_run.py", tmp_path)
    assert "requirement ≤ 6 mm: met" in out
    rec = load(tmp_path / "run.mcap")
    assert rec.metadata["scenario"] == "detour-sphere" and len(rec.t_s) > 100


@pytest.mark.slow
def test_sim_vs_emulator(tmp_path: Path) -> None:
    out = run_example("sim_vs_emulator.py", tmp_path)
    met = re.search(r"requirement met\s+(\w+)\s+(\w+)", out)
    assert met and met.groups() == ("True", "True"), out
    apart = re.search(r"final positions ([\d.]+) mm apart", out)
    assert apart and float(apart.group(1)) < 1.0
    drivers = {load(tmp_path / f"{d}.mcap").metadata["driver"] for d in ("sim", "modbus")}
    assert drivers == {"sim", "modbus"}


@pytest.mark.slow
def test_load_and_plot(tmp_path: Path) -> None:
    out = run_example("load_and_plot.py", tmp_path)
    assert "met: True" in out
    for png in ("figures/trajectory_3d.png", "figures/tracking.png", "joints.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
