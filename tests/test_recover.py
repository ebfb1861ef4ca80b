"""Crash safety, tested by really killing a recording subprocess, then `twin log recover`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from twin.errors import InputError
from twin.recording.reader import load
from twin.recording.recorder import CHANNELS, RUN_METADATA
from twin.recording.recover import recover

# A recording child: synthetic cycles at 100 Hz of run time, paced at 10x real time; it prints
# each cycle's run time after recording it, so the parent knows a lower bound of what was sent.
# The signal handlers are the CLI's (twin.recording.signals), the library installs none.
CHILD = """
import sys, time
from twin.bench.record import SyntheticRun, synthetic_info
from twin.recording.signals import stop_on_signals
from twin.recording.recorder import RunRecorder
info = synthetic_info()
run = SyntheticRun.make(info.robot, 100_000)
try:
    with stop_on_signals(RunRecorder(sys.argv[1], info)) as rec:
        rec.plan(0.0, run.plan_deg, run.plan_times_s, info.robot.forward_deg(run.plan_deg))
        for k in range(len(run.t_s)):
            rec.cycle(float(run.t_s[k]), run.measured_rad[k], run.commanded_rad[k],
                      run.velocity_rad_s[k], run.ee_mm[k], 1.0, 500.0)
            print(run.t_s[k], flush=True)
            time.sleep(0.001)
except KeyboardInterrupt:
    sys.exit(130)
"""

LOSS_BOUND_S = 1.5


def _record_until(path: Path, t_stop_s: float, sig: int, *args: str) -> tuple[float, int]:
    """Start the child, wait until it has recorded t_stop_s of run time, send ``sig``."""
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), *args],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
    )
    seen = -1.0
    try:
        for line in child.stdout:
            seen = float(line)
            if seen >= t_stop_s:
                os.kill(child.pid, sig)
                break
        child.stdout.read()
        code = child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
    return seen, code


def test_sigkill_loses_at_most_the_last_flush_and_recover_fixes_it(
    tmp_path: Path, twin_cli
) -> None:
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    seen_s, code = _record_until(broken, 3.05, signal.SIGKILL)
    assert code == -signal.SIGKILL and seen_s >= 3.05
    with pytest.raises(InputError, match="recover"):
        load(broken)
    done = twin_cli("log", "recover", str(broken), str(fixed))
    assert done.returncode == 0, done.stderr
    assert "messages on 11 channels" in done.stdout

    with open(fixed, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        counts = Counter(c.topic for _s, c, _m in reader.iter_messages())
        assert RUN_METADATA in {m.name for m in reader.iter_metadata()}
        assert "urdf/palletizer.urdf" in {a.name for a in reader.iter_attachments()}
    for topic in ("/robot_description", "/tf_static", "/obstacles", "/plan/joint_trajectory"):
        assert counts[topic] == 1
    assert set(counts) == set(CHANNELS) - {"/events"}  # the child wrote no events
    with AnyReader([fixed]) as reader:
        decoded = sum(1 for c, _t, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
    assert decoded == sum(counts.values())

    rec = load(fixed)
    assert rec.t_s[-1] >= seen_s - LOSS_BOUND_S
    assert np.allclose(np.diff(rec.t_s), 0.01)  # a contiguous prefix, nothing skipped
    assert counts["/joint_states"] == len(rec.t_s) == counts["/joint_commands"]


def test_sigterm_closes_a_complete_file_with_the_stop_in_it(tmp_path: Path) -> None:
    """The handler raises SystemExit between two writes; the with block closes the file."""
    path = tmp_path / "terminated.mcap"
    seen_s, code = _record_until(path, 0.5, signal.SIGTERM)
    assert code == 128 + signal.SIGTERM
    rec = load(path)  # finished: summary and index present
    assert rec.t_s[-1] >= seen_s
    assert rec.result["stopped"] == "SIGTERM"
    assert rec.events[-2].kind == "signal" and rec.events[-2].fields == {"signal": "SIGTERM"}
    assert rec.events[-1].kind == "closed" and rec.result["outcome"] == "failed"


def test_sigint_closes_the_file_too(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mcap"
    _seen, code = _record_until(path, 0.3, signal.SIGINT)
    assert code == 130
    assert load(path).result["stopped"] == "SIGINT"


def test_recover_refuses_bad_input(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        recover(tmp_path / "missing.mcap", tmp_path / "out.mcap")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(InputError, match="not an MCAP file"):
        recover(text, tmp_path / "out.mcap")
    with pytest.raises(InputError, match="different file"):
        recover(text, text)


def test_recover_of_a_finished_file_keeps_everything(tmp_path: Path) -> None:
    from twin.bench.record import SyntheticRun, synthetic_info
    from twin.recording.recorder import RunRecorder

    info = synthetic_info()
    with RunRecorder(tmp_path / "ok.mcap", info) as rec:
        SyntheticRun.make(info.robot, 50).feed(rec, info.robot)
    report = recover(tmp_path / "ok.mcap", tmp_path / "copy.mcap")
    assert report.stopped_by == "end of file"
    a, b = load(tmp_path / "ok.mcap"), load(tmp_path / "copy.mcap")
    assert a.counts == b.counts and np.array_equal(a.measured_rad, b.measured_rad)
    assert b.result == a.result


def _position_writes(status_file: Path) -> int:
    try:
        return int(json.loads(status_file.read_text())["writes"])
    except (OSError, ValueError, KeyError):
        return 0


def _twin_run_on_the_emulator(tmp_path: Path, log: Path, writes: int, sig: int):
    """`twin run` on the drives (servo emulator, Modbus TCP); ``sig`` once ``writes`` were made."""
    import time

    from twin.bench.bus import servo_sim

    with servo_sim(tmp_path, "--start-deg", "0,150,210") as sim:
        run = subprocess.Popen(
            [sys.executable, "-m", "twin", "run", "paper-free", "--driver", "modbus", "--host",
             "127.0.0.1", "--port", str(sim.port), "--commissioning", "emulator", "--arm",
             "--log", str(log)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        deadline = time.monotonic() + 30.0
        while _position_writes(sim.status_file) < writes and time.monotonic() < deadline:
            time.sleep(0.2)  # until the arm is moving (the emulator's status file counts writes)
        assert run.poll() is None, run.communicate()[1]  # still moving when signalled
        run.send_signal(sig)
        _out, err = run.communicate(timeout=30)
        status = sim.stop()
    return run.returncode, err, status


def test_interrupted_twin_run_on_the_drives_leaves_a_finished_log(tmp_path: Path) -> None:
    """SIGINT mid-move: the drives are stopped, the stop is logged, the file is complete."""
    log = tmp_path / "interrupted.mcap"
    code, err, status = _twin_run_on_the_emulator(tmp_path, log, 40, signal.SIGINT)
    assert code == 130, err
    rec = load(log)
    kinds = [e.kind for e in rec.events]
    assert "signal" in kinds and kinds.index("signal") < kinds.index("servo_off")
    assert rec.result["stopped"] == "SIGINT"
    assert 0 < len(rec.t_s) == rec.counts["/joint_states"]
    assert not any(s["servo_on"] for s in status["stations"].values())


def test_killed_twin_run_recovers_into_a_replayable_log(tmp_path: Path, twin_cli) -> None:
    """SIGKILL mid-move (after the first second): recover, then replay without the result."""
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    code, err, _status = _twin_run_on_the_emulator(tmp_path, broken, 500, signal.SIGKILL)
    assert code == -signal.SIGKILL, err
    assert twin_cli("log", "recover", str(broken), str(fixed)).returncode == 0
    rep = twin_cli("replay", str(fixed), "--json").json()
    assert rep["planning_time_s"] is not None and rep["path_cost_mm"] is not None
    assert rep["cycles"] > 0 and rep["final_error_mm"] is not None
    assert rep["driver"] == "modbus"
