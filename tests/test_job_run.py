"""A job end to end on the sim arm (real PyBullet, real MCAP): placement, resume, recording."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from twin.errors import RecordingError
from twin.job.load import parse_job
from twin.job.plot import plot_pallet
from twin.job.recording import start_job_recording
from twin.job.replay import read_job
from twin.job.run import run_job
from twin.job.spec import Job
from twin.pipeline import RunOptions
from twin.recording.recover import recover

EUR = Path(__file__).resolve().parent.parent / "twin" / "jobs" / "eur-4x3.toml"
THREE = "[[-266.7, 450], [0, 450], [266.7, 450]]"
EXIT_NOT_MET, EXIT_UNJUDGED = 6, 7  # twin replay's exit codes (README, twin replay --help)


def twin(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twin.cli.app", *args], capture_output=True, text=True, timeout=120
    )


def small_job(tmp_path: Path) -> Job:
    text = EUR.read_text()
    text = text[: text.index("[[layers]]")] + f'[[layers]]\nkind = "list"\nboxes_mm = {THREE}\n'
    path = tmp_path / "three.toml"
    path.write_text(text)
    return parse_job(path, text)


@pytest.mark.slow
def test_job_places_every_box_and_resumes_to_the_same_stack(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    log = tmp_path / "job.mcap"
    with start_job_recording(log, job, RunOptions(), 1) as rec:
        full = run_job(job, RunOptions(), sink=rec)
        rec.set_result(full.summary())
    assert full.stopped is None
    assert [b.placed for b in full.boxes] == [True, True, True]
    assert max(b.error_mm for b in full.boxes) < 2.0
    assert min(b.min_clearance_mm for b in full.boxes) >= 0.0

    resumed = run_job(job, RunOptions(), from_box=3)
    assert resumed.stopped is None and [b.number for b in resumed.boxes] == [3]
    np.testing.assert_allclose(resumed.boxes[0].measured_mm, full.boxes[2].measured_mm, atol=0.5)
    assert resumed.boxes[0].target_mm == full.boxes[2].target_mm

    with log.open("rb") as f:
        reader = make_reader(f)
        topics: dict[str, int] = {}
        job_events = []
        for _, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/job/events":
                job_events.append(message.data)
        f.seek(0)
        attachments = [a.name for a in make_reader(f).iter_attachments()]
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert topics["/obstacles"] == 1 + 3  # the cell, then once per placement
    assert len(job_events) == 1 + 3 * 3 + 1  # started, (picked, placed, box) per box, finished
    assert "scenario/three.toml" in attachments
    boxes = json.loads(meta["palletizer.result"]["boxes"])
    assert [b["number"] for b in boxes] == [1, 2, 3]
    assert all(b["error_mm"] < 2.0 for b in boxes)
    assert [b["number"] for b in read_job(log).boxes] == [1, 2, 3]
    png = plot_pallet(log, tmp_path / "pallet.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # twin replay: the per-box table from the recording alone, judged per box
    out = twin("replay", str(log), "--json")
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    assert table["verdict"] == "met" and table["boxes_total"] == 3
    assert [b["measured_mm"] for b in table["boxes"]] == [b.measured_mm for b in full.boxes]
    worst = max(b.error_mm for b in full.boxes)
    assert table["max_placement_error_mm"] == pytest.approx(worst)
    out = twin("replay", str(log), "--tolerance", f"{worst * 0.99}")
    assert out.returncode == EXIT_NOT_MET and "not met: box" in out.stderr


@pytest.mark.slow
def test_a_killed_jobs_recording_keeps_its_boxes_and_resumes(tmp_path: Path) -> None:
    small_job(tmp_path)
    log = tmp_path / "killed.mcap"
    cmd = [sys.executable, "-m", "twin.cli.app", "job", str(tmp_path / "three.toml"), "--log"]
    proc = subprocess.Popen([*cmd, str(log)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if log.exists() and log.stat().st_size and _boxes(log) >= 1:
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    record = read_job(log)
    assert 1 <= len(record.boxes) < 3 and not record.finished
    assert record.resume_from == len(record.boxes) + 1
    fixed = tmp_path / "fixed.mcap"
    recover(log, fixed)
    again = read_job(fixed)
    assert again.complete and [b["number"] for b in again.boxes] == [
        b["number"] for b in record.boxes
    ]
    out = twin("replay", str(fixed), "--json")
    assert out.returncode == EXIT_UNJUDGED, out.stderr
    table = json.loads(out.stdout)
    assert table["boxes"] == record.boxes and not table["finished"]
    assert table["resume_from"] == len(record.boxes) + 1


def _boxes(log: Path) -> int:
    try:
        return len(read_job(log).boxes)
    except RecordingError:
        return 0
