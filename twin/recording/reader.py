"""Reads a recording (``twin.recording.recorder``'s MCAP) back into numpy arrays, needing
nothing else.

The per-cycle channels are read fast where the file allows it (chunked, with message indexes
and statistics, as our writer makes it): chunks are decompressed and CRC-checked, their
records located through the message indexes, and same-layout CDR messages decoded column-wise
with numpy (checked: bytes outside the numeric fields must not vary, or the channel falls
back to rosbags' decoder). Any other valid MCAP (unchunked, no message indexes, another
writer's layout) is read record by record through mcap's reader, with the same result. The
rest (metadata, events, the plan) goes through mcap's reader and rosbags. Times are run time
``t_s`` = (log_time − epoch_ns) / 1e9 (see the recording's ``time_base``); lengths are mm.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.summary import Summary
from numpy.lib.stride_tricks import sliding_window_view

from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere
from twin.errors import RecordingError
from twin.recording import rosmsg
from twin.recording.metadata import (
    RECOVERY_METADATA,
    RESULT_METADATA,
    RUN_METADATA,
    decode_metadata,
)

_MESSAGE_OPCODE = 0x05
_MESSAGE_INDEX_OPCODE = 0x07
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, records' byte size
# Message record: opcode u8, length u64, channel u16, sequence u32, log time u64, publish u64
_MESSAGE_PAYLOAD_AT = 1 + 8 + 2 + 4 + 8 + 8
# One channel's payloads: a (n, size) uint8 matrix when all share a size, else a list of bytes.
Payloads = np.ndarray | list[bytes]
_DECODED_TOPICS = frozenset(
    {
        "/joint_states",
        "/joint_commands",
        "/ee_pose",
        "/metrics",
        "/plan/joint_trajectory",
        "/plan/ee_path",
        "/events",
    }
)
_OBSTACLES = {"sphere": Sphere, "box": Box, "cylinder": Cylinder}


@dataclass
class PlanTrace:
    """The planned trajectory: waypoint run times (s), joint angles (deg), EE path (mm)."""

    start_s: float  # run time the trajectory starts at (the run loop's t0)
    times_s: np.ndarray
    path_deg: np.ndarray
    ee_path_mm: np.ndarray


@dataclass
class Event:
    t_s: float
    level: int
    kind: str
    fields: dict[str, Any]


def _empty(cols: int) -> np.ndarray:
    return np.zeros((0, cols))


@dataclass
class Recording:
    """One recording as arrays; per-cycle arrays share ``t_s`` when the run wrote every cycle."""

    path: Path
    metadata: dict[str, Any]
    result: dict[str, Any] | None
    robot: Palletizer
    obstacles: tuple[Obstacle, ...]
    epoch_ns: int
    joint_names: tuple[str, ...]
    counts: dict[str, int]
    attachments: dict[str, bytes]
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    measured_rad: np.ndarray = field(default_factory=lambda: _empty(3))
    velocity_rad_s: np.ndarray | None = None
    command_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    commanded_rad: np.ndarray = field(default_factory=lambda: _empty(3))
    ee_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ee_mm: np.ndarray = field(default_factory=lambda: _empty(3))
    metrics_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tracking_error_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clearance_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    plan: PlanTrace | None = None
    events: list[Event] = field(default_factory=list)
    recovery: dict[str, Any] | None = None  # what ``twin log recover`` said it lost
    end_t_s: float | None = None  # run time of the last message in the file

    @property
    def complete(self) -> bool:
        """Closed by its writer: the ``palletizer.result`` record is there."""
        return self.result is not None

    @property
    def kind(self) -> str:
        return str(self.metadata.get("kind", "run"))

    @property
    def has_obstacles(self) -> bool:
        return bool(self.metadata.get("has_obstacles", bool(self.obstacles)))

    @property
    def margin_mm(self) -> float:
        return float(self.metadata.get("margin_mm", 0.0))

    @property
    def target_mm(self) -> np.ndarray | None:
        return _array_or_none(self.metadata.get("target_mm"))

    @property
    def start_mm(self) -> np.ndarray | None:
        return _array_or_none(self.metadata.get("start_mm"))

    @property
    def label(self) -> str:
        parts = [self.metadata.get(k) for k in ("scenario", "planner", "driver")]
        return " / ".join(str(p) for p in parts if p) or self.path.stem


def _array_or_none(value: Any) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float)


# ---------------------------------------------------------------- CDR layouts
class _Cursor:
    """Walks a little-endian CDR message to find where its fields start."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 4  # after the encapsulation header

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self) -> int:
        self.align(4)
        (value,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return value

    def string(self) -> None:
        length = self.u32()
        self.pos += length

    def header(self) -> None:
        self.pos = 12  # builtin_interfaces/Time: int32 sec, uint32 nanosec
        self.string()

    def f64(self, count: int) -> tuple[int, int]:
        if count:
            self.align(8)
        start = self.pos
        self.pos += 8 * count
        return start, count

    def f64_sequence(self) -> tuple[int, int]:
        return self.f64(self.u32())


def _joint_state_regions(data: bytes) -> list[tuple[int, int]]:
    c = _Cursor(data)
    c.header()
    for _ in range(c.u32()):
        c.string()
    return [c.f64_sequence(), c.f64_sequence(), c.f64_sequence()]


def _pose_regions(data: bytes) -> list[tuple[int, int]]:
    c = _Cursor(data)
    c.header()
    return [c.f64(3), c.f64(4)]


def _float64_array_regions(data: bytes) -> list[tuple[int, int]]:
    c = _Cursor(data)
    for _ in range(c.u32()):  # layout.dim: label, size, stride
        c.string()
        c.u32()
        c.u32()
    c.u32()  # layout.data_offset
    return [c.f64_sequence()]


_STAMP_BYTES = (4, 12)


def _decode_columns(payloads: Payloads, regions_of: Any) -> list[np.ndarray] | None:
    """Float64 regions of same-layout messages as (n, count) arrays, or None if layouts differ."""
    if not len(payloads):
        return None
    if isinstance(payloads, np.ndarray):
        raw = payloads
    else:
        size = len(payloads[0])
        if any(len(p) != size for p in payloads):
            return None
        raw = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), size)
    regions = regions_of(raw[0].tobytes())
    allowed = np.zeros(raw.shape[1], dtype=bool)
    allowed[slice(*_STAMP_BYTES)] = True
    for start, count in regions:
        allowed[start : start + 8 * count] = True
    if np.any(raw[:, ~allowed] != raw[0, ~allowed]):
        return None
    return [
        np.ascontiguousarray(raw[:, start : start + 8 * count]).view("<f8").reshape(len(raw), count)
        for start, count in regions
    ]


# ---------------------------------------------------------------- raw chunk scan
def _chunk_data(stream: BinaryIO, offset: int) -> bytes:
    stream.seek(offset + 1 + 8)
    chunk = Chunk.read(ReadDataStream(stream))
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise RecordingError(f"chunk compression {chunk.compression!r} not supported")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise RecordingError(f"chunk at byte {offset}: CRC mismatch (file damaged)")
    return data


def _message_index(stream: BinaryIO, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """A MessageIndex record: (log times, offsets of the messages in the uncompressed chunk)."""
    stream.seek(offset)
    opcode, _length, _channel, size = _MESSAGE_INDEX_HEAD.unpack(
        stream.read(_MESSAGE_INDEX_HEAD.size)
    )
    if opcode != _MESSAGE_INDEX_OPCODE:
        raise RecordingError(f"byte {offset}: expected a message index (file damaged)")
    pairs = np.frombuffer(stream.read(size), dtype="<u8").reshape(-1, 2).astype(np.int64)
    return pairs[:, 0], pairs[:, 1]


def _read_indexed(
    stream: BinaryIO, summary: Summary, channel_ids: set[int]
) -> dict[int, tuple[np.ndarray, Payloads]] | None:
    """The fast path, where it applies: chunks with message indexes, and statistics whose
    per-channel counts the indexes account for; None otherwise (unchunked, no indexes)."""
    stats = summary.statistics
    if not summary.chunk_indexes or stats is None:
        return None
    found = _read_channels(stream, summary, channel_ids)
    for cid in channel_ids:
        if len(found[cid][0]) != stats.channel_message_counts.get(cid, 0):
            return None
    return found


def _read_linear(
    path: Path, stream: BinaryIO, channel_ids: set[int]
) -> tuple[dict[int, tuple[np.ndarray, Payloads]], dict[int, int]]:
    """Any valid MCAP through mcap's reader (CRCs checked): the chosen channels' log times and
    payloads in log-time order, and every channel's message count."""
    stream.seek(0)
    times: dict[int, list[int]] = {cid: [] for cid in channel_ids}
    data: dict[int, list[bytes]] = {cid: [] for cid in channel_ids}
    counts: dict[int, int] = {}
    try:
        for _schema, channel, message in make_reader(stream, validate_crcs=True).iter_messages(
            log_time_order=False
        ):
            counts[channel.id] = counts.get(channel.id, 0) + 1
            if channel.id in times:
                times[channel.id].append(message.log_time)
                data[channel.id].append(bytes(message.data))
    except (McapError, ValueError, struct.error, EOFError) as exc:
        raise RecordingError(f"{path}: cannot read the messages ({exc}): damaged") from None
    out: dict[int, tuple[np.ndarray, Payloads]] = {}
    for cid in channel_ids:
        t = np.array(times[cid], dtype=np.int64)
        order = np.argsort(t, kind="stable")
        out[cid] = (t[order], [data[cid][k] for k in order.tolist()])
    return out, counts


def _read_channels(
    stream: BinaryIO, summary: Summary, channel_ids: set[int]
) -> dict[int, tuple[np.ndarray, Payloads]]:
    """Log times and payloads of the chosen channels, found through the chunks' message indexes.

    The chunks are decompressed into one buffer; each channel's messages are then gathered
    at once: one (n, size) uint8 matrix when they share a size, else a list of bytes.
    """
    chunks: list[bytes] = []
    base = 0
    found: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {cid: [] for cid in channel_ids}
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        here = channel_ids & set(index.message_index_offsets)
        if not here:
            continue
        chunks.append(_chunk_data(stream, index.chunk_start_offset))
        for cid in here:
            times, offsets = _message_index(stream, index.message_index_offsets[cid])
            found[cid].append((times, offsets + base))
        base += len(chunks[-1])
    buffer = np.frombuffer(b"".join(chunks), dtype=np.uint8)
    out: dict[int, tuple[np.ndarray, Payloads]] = {}
    for cid, pieces in found.items():
        times = np.concatenate([t for t, _ in pieces]) if pieces else np.zeros(0, np.int64)
        offsets = np.concatenate([o for _, o in pieces]) if pieces else np.zeros(0, np.int64)
        if np.any(buffer[offsets] != _MESSAGE_OPCODE):
            raise RecordingError("a message index points outside a message record (file damaged)")
        lengths = buffer[offsets[:, None] + np.arange(1, 9)].copy().view("<u8")[:, 0]
        sizes = lengths.astype(np.int64) - (_MESSAGE_PAYLOAD_AT - 9)
        starts = offsets + _MESSAGE_PAYLOAD_AT
        payloads: Payloads
        if len(sizes) and np.all(sizes == sizes[0]):
            payloads = sliding_window_view(buffer, int(sizes[0]))[starts]
        else:
            payloads = [
                buffer[a : a + n].tobytes()
                for a, n in zip(starts.tolist(), sizes.tolist(), strict=True)
            ]
        out[cid] = (times, payloads)
    return out


# ---------------------------------------------------------------- load
def _obstacle(d: dict[str, Any]) -> Obstacle:
    kind = _OBSTACLES[d.pop("type")]
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _robot(meta: dict[str, Any]) -> Palletizer:
    params = meta.get("robot")
    if not isinstance(params, dict):
        return Palletizer()
    return Palletizer(**{k: tuple(v) if isinstance(v, list) else v for k, v in params.items()})


@dataclass(frozen=True)
class _Finished:
    """A finished recording's stream, header, summary, metadata records and attachments."""

    stream: BinaryIO
    header: Any
    summary: Summary
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]


def _in_order(stream: BinaryIO) -> NonSeekingReader:
    stream.seek(0)
    return NonSeekingReader(stream, validate_crcs=True)


@contextmanager
def _open_finished(path: Path) -> Iterator[_Finished]:
    """Open a recording with its summary (CRCs checked); a one-line RecordingError otherwise."""
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            # records the summary does not index are found by reading the file in order
            metas = reader if summary.metadata_indexes else _in_order(stream)
            metadata = {m.name: dict(m.metadata) for m in metas.iter_metadata()}
            files = reader if summary.attachment_indexes else _in_order(stream)
            attachments = {a.name: bytes(a.data) for a in files.iter_attachments()}
        except (McapError, ValueError, struct.error, EOFError) as exc:
            hint = f"try `twin log recover {path} FIXED`"
            raise RecordingError(f"{path}: not a finished MCAP recording ({exc}); {hint}") from None
        yield _Finished(stream, header, summary, metadata, attachments)


def load(path: Path | str) -> Recording:
    """Read a finished recording; a file without a summary asks for ``twin log recover``."""
    path = Path(path)
    with _open_finished(path) as opened:
        stream, summary, meta_records = opened.stream, opened.summary, opened.metadata
        attachments = opened.attachments
        meta = decode_metadata(meta_records.get(RUN_METADATA, {}))
        result = meta_records.get(RESULT_METADATA)
        by_topic = {ch.topic: cid for cid, ch in summary.channels.items()}
        stats = summary.statistics
        counts = {
            ch.topic: (stats.channel_message_counts.get(cid, 0) if stats else 0)
            for cid, ch in summary.channels.items()
        }
        wanted = {cid for name, cid in by_topic.items() if name in _DECODED_TOPICS}
        scanned = _read_indexed(stream, summary, wanted)
        if scanned is None:  # not our writer's layout: mcap's own reader, record by record
            scanned, all_counts = _read_linear(path, stream, wanted)
            counts = {ch.topic: all_counts.get(cid, 0) for cid, ch in summary.channels.items()}
    epoch_ns = int(meta.get("epoch_ns", 0) or (stats.message_start_time if stats else 0))
    end_ns = max((int(t[-1]) for t, _p in scanned.values() if len(t)), default=None)
    if stats is not None and stats.message_count:
        end_ns = int(stats.message_end_time)
    rec = Recording(
        path=path,
        metadata=meta,
        result=None if result is None else decode_metadata(result),
        robot=_robot(meta),
        obstacles=tuple(_obstacle(dict(d)) for d in meta.get("obstacles", [])),
        epoch_ns=epoch_ns,
        joint_names=tuple(meta.get("joint_names", ("joint1", "joint2", "joint3"))),
        counts=counts,
        attachments=attachments,
        recovery=(
            None
            if RECOVERY_METADATA not in meta_records
            else decode_metadata(meta_records[RECOVERY_METADATA])
        ),
        end_t_s=None if end_ns is None else (end_ns - epoch_ns) / 1e9,
    )

    def topic(name: str) -> tuple[np.ndarray, Payloads]:
        times, payloads = scanned.get(by_topic.get(name, -1), (np.zeros(0, dtype=np.int64), []))
        return (times - epoch_ns) / 1e9, payloads

    _fill_cycles(rec, topic)
    _fill_plan(rec, topic)
    t_ev, logs = topic("/events")
    for t, raw in zip(t_ev, logs, strict=True):
        msg = rosmsg.deserialize(raw, rosmsg.LOG)
        body = decode_metadata({"m": msg.msg})["m"]
        body = body if isinstance(body, dict) else {"text": body}
        body.pop("t_s", None)
        rec.events.append(Event(float(t), int(msg.level), str(body.pop("kind", "")), body))
    return rec


def _joint_columns(payloads: Payloads) -> tuple[np.ndarray, np.ndarray | None]:
    cols = _decode_columns(payloads, _joint_state_regions)
    if cols is None:
        msgs = [rosmsg.deserialize(p, rosmsg.JOINT_STATE) for p in payloads]
        position = np.array([m.position for m in msgs], dtype=float).reshape(len(msgs), -1)
        velocity = [m.velocity for m in msgs]
        has_v = bool(msgs) and all(len(v) == position.shape[1] for v in velocity)
        return position, (np.array(velocity, dtype=float) if has_v else None)
    position, velocity, _effort = cols
    return position, (velocity if velocity.shape[1] else None)


def _metric_columns(payloads: Payloads) -> dict[str, np.ndarray]:
    """The /metrics columns by name (the first dimension's label lists them)."""
    if not len(payloads):
        return {}
    first = rosmsg.deserialize(payloads[0], rosmsg.FLOAT64_ARRAY)
    names = first.layout.dim[0].label.split(",") if first.layout.dim else []
    cols = _decode_columns(payloads, _float64_array_regions)
    if cols is None:
        msgs = [rosmsg.deserialize(p, rosmsg.FLOAT64_ARRAY) for p in payloads]
        values = np.array([m.data for m in msgs], dtype=float).reshape(len(msgs), -1)
    else:
        values = cols[0]
    return {name: values[:, i] for i, name in enumerate(names) if i < values.shape[1]}


def _fill_cycles(rec: Recording, topic: Any) -> None:
    t, payloads = topic("/joint_states")
    if len(payloads):
        rec.t_s = t
        rec.measured_rad, rec.velocity_rad_s = _joint_columns(payloads)
    t, payloads = topic("/joint_commands")
    if len(payloads):
        rec.command_t_s = t
        rec.commanded_rad = _joint_columns(payloads)[0]
    t, payloads = topic("/ee_pose")
    if len(payloads):
        cols = _decode_columns(payloads, _pose_regions)
        if cols is None:
            msgs = [rosmsg.deserialize(p, rosmsg.POSE_STAMPED).pose.position for p in payloads]
            xyz_m = np.array([(p.x, p.y, p.z) for p in msgs], dtype=float)
        else:
            xyz_m = cols[0]
        rec.ee_t_s, rec.ee_mm = t, xyz_m * 1000.0
    t, payloads = topic("/metrics")
    metrics = _metric_columns(payloads)
    rec.metrics_t_s = t
    rec.tracking_error_mm = metrics.get("tracking_error_mm", np.full(len(t), np.nan))
    rec.clearance_mm = metrics.get("clearance_mm", np.full(len(t), np.nan))


def _fill_plan(rec: Recording, topic: Any) -> None:
    t, payloads = topic("/plan/joint_trajectory")
    if not len(payloads):
        return
    traj = rosmsg.deserialize(payloads[-1], rosmsg.JOINT_TRAJECTORY)
    times = np.array(
        [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in traj.points], dtype=float
    ) + float(t[-1])
    path_deg = np.degrees(np.array([p.positions for p in traj.points], dtype=float).reshape(-1, 3))
    _, paths = topic("/plan/ee_path")
    ee = np.zeros((0, 3))
    if len(paths):
        msg = rosmsg.deserialize(paths[-1], rosmsg.PATH)
        ee = (
            np.array(
                [(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in msg.poses],
                dtype=float,
            ).reshape(-1, 3)
            * 1000.0
        )
    rec.plan = PlanTrace(start_s=float(t[-1]), times_s=times, path_deg=path_deg, ee_path_mm=ee)


def summarize(path: Path | str) -> dict[str, Any]:
    """Channels (type, message count), duration, metadata keys and attachment names; whether
    the writer closed it (``complete``), its ``outcome``, and what a recovery lost."""
    with _open_finished(Path(path)) as opened:
        header, summary = opened.header, opened.summary
        metadata = {name: sorted(values) for name, values in opened.metadata.items()}
        result = decode_metadata(opened.metadata.get(RESULT_METADATA, {}))
        recovery = decode_metadata(opened.metadata.get(RECOVERY_METADATA, {}))
    stats = summary.statistics
    counts = stats.channel_message_counts if stats else {}
    span_ns = (stats.message_end_time - stats.message_start_time) if stats else 0
    return {
        "profile": header.profile,
        "duration_s": span_ns / 1e9,
        "channels": [
            {
                "topic": ch.topic,
                "type": summary.schemas[ch.schema_id].name if ch.schema_id else "",
                "messages": counts.get(cid, 0),
            }
            for cid, ch in sorted(summary.channels.items())
        ],
        "metadata": metadata,
        "attachments": [a.name for a in summary.attachment_indexes],
        "complete": RESULT_METADATA in metadata,
        "outcome": result.get("outcome"),
        "stopped": result.get("stopped"),
        "recovered_from": recovery.get("source"),
        "lost": [loss.get("summary") for loss in recovery.get("lost", [])],
    }
