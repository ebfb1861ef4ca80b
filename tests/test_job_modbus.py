"""Jobs through the Modbus driver against ``twin servo-sim``: a pallet of two layers over TCP,
and a job over a paced RTU line, where the execution mode is chosen as ``twin run`` chooses it
(segment mode on RTU)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest_modbus import socat_pair
from tests.test_job_run import EUR, THREE
from twin.bench.bus import paced_commissioning, servo_sim
from twin.job.replay import read_job


def job_file(tmp_path: Path, boxes_mm: str, layers: int) -> Path:
    """The built-in eur-4x3's cell with ``layers`` layers of the listed boxes."""
    text = EUR.read_text()
    layer = f'[[layers]]\nkind = "list"\nboxes_mm = {boxes_mm}\ncount = {layers}\n'
    path = tmp_path / "job.toml"
    path.write_text(text[: text.index("[[layers]]")] + layer)
    return path


def twin_job(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twin.cli.app", "job", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_a_two_layer_pallet_through_modbus_tcp_places_every_box(tmp_path: Path) -> None:
    """Six boxes in two layers (the second on the first): every box within 2 mm, no collision
    seen by the twin, the stack state in the recording, the drives left servo OFF."""
    job, log = job_file(tmp_path, THREE, 2), tmp_path / "job.mcap"
    with servo_sim(tmp_path) as sim:  # stream named: auto picks segments on a slowed link
        out = twin_job(
            str(job), "--driver", "modbus", "--host", "127.0.0.1", "--port", str(sim.port),
            "--commissioning", "emulator", "--arm", "--rate", "30", "--mode", "stream", "--json",
            "--log", str(log),
        )  # fmt: skip
        status = sim.stop()
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["stopped"] is None and report["mode"] == "stream"
    assert report["boxes_placed"] == report["boxes_total"] == 6
    assert [b["layer"] for b in report["boxes"]] == [1, 1, 1, 2, 2, 2]
    assert report["max_placement_error_mm"] <= 2.0 and report["min_clearance_mm"] >= 0.0
    assert all(b["measured_mm"][2] > report["boxes"][0]["measured_mm"][2] + 150.0
               for b in report["boxes"][3:])  # fmt: skip
    assert "are guesses" in report["gripper_note"]
    assert status["writes_by_address"]["coil:0x0000"] == 12  # the valve: on and off per box
    assert status["gripper"]["valve"] is False
    assert not any(s["servo_on"] for s in status["stations"].values())
    recorded = read_job(log)
    assert recorded.finished and recorded.resume_from == 7 and len(recorded.boxes) == 6


@pytest.mark.slow
def test_a_job_over_rtu_runs_in_segment_mode_as_twin_run_chooses(tmp_path: Path) -> None:
    """Over a paced RTU line at 38400 the job takes segment mode and the bus's rate, as twin
    run does, and places its box within 2 mm."""
    job, log = job_file(tmp_path, "[[0, 450]]", 1), tmp_path / "job.mcap"
    line = ("--baud", "38400", "--parity", "N", "--stopbits", "2")
    commissioning = paced_commissioning(tmp_path)
    with (
        socat_pair(tmp_path) as (server_end, client_end),
        servo_sim(tmp_path, "--serial", server_end, *line) as sim,
    ):
        out = twin_job(
            str(job), "--driver", "modbus", "--serial", client_end, *line,
            "--commissioning", str(commissioning), "--arm", "--json", "--log", str(log),
        )  # fmt: skip
        status = sim.stop()
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["mode"] == "segment" and "mode segment" in report["link"]
    assert report["rate_hz"] < 60.0  # the rate the bus holds
    assert report["stopped"] is None and report["boxes_placed"] == 1
    assert report["max_placement_error_mm"] <= 2.0 and report["min_clearance_mm"] >= 0.0
    assert status["crc_errors"] == 0
    assert not any(s["servo_on"] for s in status["stations"].values())


def test_an_unarmed_job_on_the_drives_refuses_before_any_write(tmp_path: Path) -> None:
    """As twin run: the read-only check runs, then one line, exit 2, nothing written."""
    job = job_file(tmp_path, THREE, 1)
    with servo_sim(tmp_path) as sim:
        out = twin_job(
            str(job), "--driver", "modbus", "--host", "127.0.0.1", "--port", str(sim.port),
            "--commissioning", "emulator", "--log", str(tmp_path / "job.mcap"),
        )  # fmt: skip
        status = sim.stop()
    assert out.returncode == 2, out.stderr
    last = out.stderr.strip().splitlines()[-1]  # after the progress bar's 0 of 3
    assert last.startswith("twin job: not armed") and "--arm" in last
    assert "Traceback" not in out.stderr
    assert status["writes"] == 0 and status["requests"] > 0
