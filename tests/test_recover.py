"""Crash safety, tested by really killing a recording subprocess, then `twin log recover`."""

from __future__ import annotations

import io
import json
import os
import signal
import struct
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
    assert done.returncode == 6, done.stderr  # what the killed writer still held is lost
    assert "messages on 11 channels" in done.stdout
    assert "lost: after byte" in done.stdout and "never closed" in done.stdout
    assert done.stderr.startswith("twin log recover: an unknown number of messages lost in 1")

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
    assert report.finished and not report.lost and not report.repairs
    a, b = load(tmp_path / "ok.mcap"), load(tmp_path / "copy.mcap")
    assert a.counts == b.counts and np.array_equal(a.measured_rad, b.measured_rad)
    assert b.result == a.result


def _position_writes(status_file: Path) -> int:
    try:
        return int(json.loads(status_file.read_text())["writes"])
    except (OSError, ValueError, KeyError):
        return 0


def _twin_run_on_the_emulator(tmp_path: Path, log: Path, writes: int, sig: int):
    """`twin run` on the drives (servo emulator, Modbus TCP); ``sig`` once ``writes`` were made.

    Stream mode, set-points every cycle, so that the count of writes paces the signal: ``auto``
    picks segment mode (whole moves, a few writes each) when a loaded machine slows the link."""
    import time

    from twin.bench.bus import servo_sim

    with servo_sim(tmp_path, "--start-deg", "0,150,210") as sim:
        run = subprocess.Popen(
            [sys.executable, "-m", "twin", "run", "paper-free", "--driver", "modbus", "--host",
             "127.0.0.1", "--port", str(sim.port), "--commissioning", "emulator", "--arm",
             "--mode", "stream", "--log", str(log)],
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
    assert twin_cli("log", "recover", str(broken), str(fixed)).returncode == 6
    replayed = twin_cli("replay", str(fixed), "--json")
    assert replayed.returncode == 7  # incomplete: the requirement cannot be judged
    assert "incomplete recording: the run was cut at t = " in replayed.stderr
    rep = replayed.json()
    assert rep["planning_time_s"] is not None and rep["path_cost_mm"] is not None
    assert rep["cycles"] > 0 and rep["final_error_mm"] is None and rep["stopped"] is None
    assert rep["last_error_mm"] > 10.0  # mid-move: far from the target, and said so
    assert rep["driver"] == "modbus" and rep["complete"] is False and rep["lost"]


# ---------------------------------------------------------------- damaged files
@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list, dict]:
    """A finished 10 s recording flushed every second (one chunk each), and its chunk index."""
    from twin.bench.record import SyntheticRun, synthetic_info
    from twin.recording.recorder import RunRecorder

    path = tmp_path_factory.mktemp("chunks") / "run.mcap"
    info = synthetic_info()
    with RunRecorder(path, info, flush_every_cycles=100) as rec:
        SyntheticRun.make(info.robot, 1000).feed(rec, info.robot)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return path, chunks, {cid: ch.topic for cid, ch in summary.channels.items()}


def _messages(path: Path) -> set[tuple[str, int, int]]:
    with open(path, "rb") as f:
        return {
            (c.topic, m.log_time, m.sequence)
            for _s, c, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)
        }


def _chunk_messages(data: bytes, chunk_index, topics: dict) -> Counter:
    """The messages in one chunk, counted per topic by mcap's own chunk reader."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    stream = ReadDataStream(io.BytesIO(data[chunk_index.chunk_start_offset + 9 :]))
    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
    return Counter(topics[r.channel_id] for r in records if isinstance(r, Message))


def _without_summary(data: bytes) -> bytes:
    """The data section only, as a killed writer leaves it (no data end, summary or footer)."""
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    return data[: summary_start - 13]  # DataEnd: opcode, length, crc = 13 bytes


@pytest.mark.parametrize("summary", [True, False], ids=["summary", "no-summary"])
def test_a_flipped_bit_loses_one_chunk_exactly(chunked, tmp_path: Path, twin_cli, summary) -> None:
    path, chunks, topics = chunked
    assert len(chunks) >= 9
    data = bytearray(path.read_bytes())
    victim = chunks[4]
    data[victim.chunk_start_offset + victim.chunk_length // 2] ^= 0x10
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data) if summary else _without_summary(bytes(data)))
    fixed = tmp_path / "fixed.mcap"
    done = twin_cli("log", "recover", str(broken), str(fixed), "--json")
    assert done.returncode == 6, done.stderr
    report = done.json()
    lost_here = _chunk_messages(path.read_bytes(), victim, topics)
    damaged = report["lost"][0]
    assert damaged["start_byte"] == victim.chunk_start_offset
    assert damaged["channels"] == dict(lost_here) and damaged["messages"] == sum(lost_here.values())
    assert (damaged["start_ns"], damaged["end_ns"]) == (
        victim.message_start_time,
        victim.message_end_time,
    )
    epoch_ns = load(path).epoch_ns  # and in run time
    assert damaged["start_s"] == pytest.approx((victim.message_start_time - epoch_ns) / 1e9)
    assert damaged["end_s"] == pytest.approx((victim.message_end_time - epoch_ns) / 1e9)
    assert 0.0 < damaged["start_s"] < damaged["end_s"] < 10.0
    assert len(report["lost"]) == (1 if summary else 2)  # + what a killed writer still held
    original, kept = _messages(path), _messages(fixed)
    assert kept < original and len(original - kept) == sum(lost_here.values())
    assert all(
        victim.message_start_time <= t <= victim.message_end_time for _, t, _ in original - kept
    )
    rec = load(fixed)
    assert rec.recovery["lost"][0]["messages"] == sum(lost_here.values())
    assert len(rec.t_s) == 1000 - lost_here["/joint_states"]


def test_a_flipped_opcode_is_repaired_by_the_chunk_crc(chunked, tmp_path: Path, twin_cli) -> None:
    path, chunks, _topics = chunked
    data = bytearray(path.read_bytes())
    data[chunks[4].chunk_start_offset] ^= 0x01  # chunk 0x06 reads as a message index 0x07
    broken, fixed = tmp_path / "broken.mcap", tmp_path / "fixed.mcap"
    broken.write_bytes(bytes(data))
    done = twin_cli("log", "recover", str(broken), str(fixed))
    assert done.returncode == 0, done.stderr
    assert f"repaired: byte {chunks[4].chunk_start_offset}: opcode 0x07 damaged" in done.stdout
    assert _messages(fixed) == _messages(path)
    # without the summary, the same: nothing but what a killed writer holds is lost
    broken.write_bytes(_without_summary(bytes(data)))
    report = recover(broken, fixed, force=True)
    assert report.repairs and [loss.why for loss in report.losses] == [
        "the file was never closed: what its writer still held is lost"
    ]
    assert _messages(fixed) == _messages(path)


def test_a_damaged_length_is_skipped_by_scanning(chunked, tmp_path: Path) -> None:
    """No summary and the chunk's own length is garbage: the next valid record is searched."""
    path, chunks, topics = chunked
    data = bytearray(_without_summary(path.read_bytes()))
    victim = chunks[4]
    data[victim.chunk_start_offset + 1 : victim.chunk_start_offset + 9] = b"\xff" * 8
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    report = recover(broken, tmp_path / "fixed.mcap")
    lost_here = _chunk_messages(path.read_bytes(), victim, topics)
    assert report.losses[0].start_byte == victim.chunk_start_offset
    assert report.losses[0].end_byte == victim.chunk_start_offset + victim.chunk_length
    assert report.losses[0].channels == dict(lost_here)
    assert len(_messages(path) - _messages(tmp_path / "fixed.mcap")) == sum(lost_here.values())
