"""Recovers every intact record of a damaged or cut MCAP file into a new, valid, indexed one,
and says exactly what was lost.

The data section is read record by record. A chunk is kept only when it decompresses and its
CRC matches (a chunk written without a CRC cannot be checked, and is kept when it parses);
an attachment likewise. A record that does not check is skipped to the next valid record:
the next one the summary's chunk index locates (when the file has a summary), else the one
its own length points to, else the next offset where a valid record starts (a byte scan).
A record whose opcode is damaged but whose content is a chunk with a matching CRC is kept and
reported as repaired. Schemas and channels come from the summary too, so the messages of an
intact chunk are kept even when the chunk that first declared their channel is lost.

Each loss names its byte range, why, and — from the summary's chunk index or the message
index records that follow a lost chunk, or the chunk's own header — the channels with their
message counts and the time range, in run time when the ``palletizer.run`` record gives the
epoch. A file that was never closed (no summary: a killed writer) has lost whatever its writer
still held: that is a loss too, of unknown size, after the last record.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from twin.errors import RecordingError
from twin.recording.metadata import RECOVERY_METADATA, RUN_METADATA, metadata_strings
from twin.recording.writer import CHUNK_SIZE

MCAP_MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # opcode, record length
_READERS: dict[int, Callable[[ReadDataStream, int], McapRecord]] = {
    Opcode.HEADER: lambda s, _n: Header.read(s),
    Opcode.FOOTER: lambda s, _n: Footer.read(s),
    Opcode.SCHEMA: lambda s, _n: Schema.read(s),
    Opcode.CHANNEL: lambda s, _n: Channel.read(s),
    Opcode.MESSAGE: Message.read,
    Opcode.CHUNK: lambda s, _n: Chunk.read(s),
    Opcode.MESSAGE_INDEX: lambda s, _n: MessageIndex.read(s),
    Opcode.ATTACHMENT: lambda s, _n: Attachment.read(s),
    Opcode.METADATA: lambda s, _n: Metadata.read(s),
    Opcode.DATA_END: lambda s, _n: DataEnd.read(s),
}
# Records that may follow one another in a data section (chaining checks a candidate record).
_DATA_OPCODES = frozenset(_READERS) | {Opcode.CHUNK_INDEX, Opcode.STATISTICS}


@dataclass
class Loss:
    """One stretch of the source that could not be recovered, and what it held."""

    start_byte: int
    end_byte: int
    why: str
    messages: int | None = None  # None: not known
    channels: dict[str, int | None] = field(default_factory=dict)  # topic -> messages lost
    start_ns: int | None = None
    end_ns: int | None = None
    start_s: float | None = None  # run time, when the epoch is known
    end_s: float | None = None
    open_for_index: bool = True  # message index records that follow may still describe it

    def summary(self) -> str:
        where = (
            f"after byte {self.start_byte}"
            if self.end_byte == self.start_byte
            else f"bytes {self.start_byte}–{self.end_byte}"
        )
        what = "messages: unknown number" if self.messages is None else f"{self.messages} messages"
        if self.channels:
            what += " on " + ", ".join(
                topic if n is None else f"{topic} ({n})"
                for topic, n in sorted(self.channels.items())
            )
        span = ""
        if self.start_s is not None:
            span = f", t = {self.start_s:.2f}–" + (
                "…" if self.end_s is None else f"{self.end_s:.2f}"
            )
            span += " s"
        return f"{where} ({self.why}): {what}{span}"

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "open_for_index"}
        return {**out, "summary": self.summary()}


@dataclass
class RecoveryReport:
    messages: int
    channels: int
    attachments: int
    metadata: int
    chunks: int  # intact chunks copied
    finished: bool  # the source had its summary (its writer closed it)
    losses: list[Loss]
    repairs: list[str]

    @property
    def lost(self) -> bool:
        return bool(self.losses)

    @property
    def messages_lost(self) -> int | None:
        """Messages known lost; None when some loss has an unknown count."""
        counts = [loss.messages for loss in self.losses]
        return None if None in counts else sum(c for c in counts if c is not None)

    def as_dict(self) -> dict[str, object]:
        return {
            "messages": self.messages,
            "channels": self.channels,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "chunks": self.chunks,
            "finished": self.finished,
            "lost": [loss.as_dict() for loss in self.losses],
            "messages_lost": self.messages_lost,
            "repairs": self.repairs,
        }


@dataclass
class _Record:
    opcode: int
    record: McapRecord
    start: int
    end: int
    inner: list[McapRecord] = field(default_factory=list)  # a chunk's records


def _summary(data: bytes) -> Summary | None:
    """The summary section, if the file has an intact one."""
    try:
        return SeekingReader(io.BytesIO(data), validate_crcs=True).get_summary()
    except Exception:  # any damage there: recover without it
        return None


class _Scanner:
    """Walks the data section, keeping what checks and describing what does not."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.summary = _summary(data)
        self.topics: dict[int, str] = {}
        if self.summary is not None:
            self.topics = {cid: ch.topic for cid, ch in self.summary.channels.items()}
        self.chunk_starts = sorted(
            ci.chunk_start_offset for ci in (self.summary.chunk_indexes if self.summary else [])
        )

    def record_at(
        self, pos: int, opcode: int | None = None, *, chained: bool = False
    ) -> _Record | None:
        """The record starting at ``pos`` (read as ``opcode`` if given), if it checks;
        ``chained``: unless a CRC checks it, a plausible record must follow it (a candidate
        found by scanning, not reached from the previous record)."""
        data = self.data
        if pos + _HEAD.size > len(data):
            return None
        found, length = _HEAD.unpack_from(data, pos)
        opcode = found if opcode is None else opcode
        end = pos + _HEAD.size + length
        if opcode not in _READERS or end > len(data):
            return None
        stream = ReadDataStream(io.BytesIO(data[pos + _HEAD.size : end]))
        try:
            record = _READERS[opcode](stream, length)
            inner = breakup_chunk(record, validate_crc=True) if opcode == Opcode.CHUNK else []
        except Exception:  # damaged: bad lengths, UTF-8, compression, CRC
            return None
        if stream.count != length:
            return None
        if opcode == Opcode.ATTACHMENT and not _attachment_crc_ok(data[pos + 9 : end]):
            return None
        checked = opcode == Opcode.CHUNK and record.uncompressed_crc != 0
        if chained and not checked and not self._chains(end):
            return None
        return _Record(opcode, record, pos, end, inner)

    def _chains(self, pos: int) -> bool:
        """A plausible record (or the closing magic, or the end) starts at ``pos``."""
        data = self.data
        if pos == len(data) or data[pos : pos + 8] == MCAP_MAGIC:
            return True
        if pos + _HEAD.size > len(data):
            return False
        opcode, length = _HEAD.unpack_from(data, pos)
        return opcode in _DATA_OPCODES and pos + _HEAD.size + length <= len(data)

    def resync(self, pos: int) -> int:
        """Where the next valid record after the damaged one at ``pos`` starts (or the end)."""
        candidates = [p for p in self.chunk_starts if p > pos][:1]
        if pos + _HEAD.size <= len(self.data):
            _opcode, length = _HEAD.unpack_from(self.data, pos)
            candidates.append(pos + _HEAD.size + length)
        for p in sorted(c for c in candidates if c <= len(self.data)):
            if p == len(self.data) or self.record_at(p, chained=True) is not None:
                return p
        data, n = self.data, len(self.data)
        for p in range(pos + 1, n - _HEAD.size + 1):
            if data[p] in _DATA_OPCODES:
                length = int.from_bytes(data[p + 1 : p + 9], "little")
                if p + _HEAD.size + length <= n and self.record_at(p, chained=True) is not None:
                    return p
        return n

    def describe(self, start: int, end: int) -> Loss:
        """What the bytes [start, end) held, as far as the summary or the chunk header say."""
        cut = end == len(self.data) and not self._closed_at(end)
        loss = Loss(start, end, "the file ends inside this record" if cut else "damaged")
        header = self._chunk_header(start)
        if header is not None:
            loss.why = "cut inside a chunk" if cut else "chunk damaged (CRC or compression)"
            loss.start_ns, loss.end_ns = header
        if self.summary is None:
            return loss
        counts: dict[str, int] = {}
        times: list[int] = []
        for ci in self.summary.chunk_indexes:
            if not start <= ci.chunk_start_offset < end:
                continue
            loss.why = "chunk damaged (CRC or compression)"
            times += [ci.message_start_time, ci.message_end_time]
            for cid, offset in ci.message_index_offsets.items():
                index = self.record_at(offset)
                topic = self.topics.get(cid, f"channel {cid}")
                if index is None or not isinstance(index.record, MessageIndex):
                    loss.channels[topic] = None
                    continue
                counts[topic] = counts.get(topic, 0) + len(index.record.records)
        if times:
            loss.start_ns, loss.end_ns = min(times), max(times)
            loss.open_for_index = False
            loss.channels.update(counts)
            if None not in loss.channels.values():
                loss.messages = sum(counts.values())
        return loss

    def _closed_at(self, end: int) -> bool:
        return self.data[end - 8 : end] == MCAP_MAGIC and self.summary is not None

    def _chunk_header(self, pos: int) -> tuple[int, int] | None:
        """A chunk's message time range from its header alone (its data may be damaged)."""
        if pos + 9 + 16 > len(self.data) or self.data[pos] != Opcode.CHUNK:
            return None
        start_ns, end_ns = struct.unpack_from("<QQ", self.data, pos + 9)
        return (start_ns, end_ns) if start_ns <= end_ns else None


def _attachment_crc_ok(body: bytes) -> bool:
    (crc,) = struct.unpack_from("<I", body, len(body) - 4)
    return crc == 0 or zlib.crc32(body[:-4]) == crc


class _Copier:
    """Writes what the scanner keeps into the new file, mapping schema and channel ids."""

    def __init__(self, writer: Writer, scanner: _Scanner) -> None:
        self.writer = writer
        self.scanner = scanner
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, int] = {}
        self.counts = {"messages": 0, "channels": 0, "attachments": 0, "metadata": 0, "chunks": 0}
        self.epoch_ns: int | None = None
        self.last_ns: int | None = None
        self.unknown_channel: dict[int, int] = {}

    def take(self, rec: _Record, losses: list[Loss]) -> None:
        record = rec.record
        if isinstance(record, Chunk):
            for inner in rec.inner:
                self.take(_Record(0, inner, rec.start, rec.end), losses)
            self.counts["chunks"] += 1
            if losses:
                losses[-1].open_for_index = False
        elif isinstance(record, Schema):
            self.schema(record)
        elif isinstance(record, Channel):
            self.channel(record)
        elif isinstance(record, Message):
            self.message(record)
        elif isinstance(record, MessageIndex):
            if losses and losses[-1].open_for_index:  # it indexes the chunk just lost
                _count_index(losses[-1], record, self.scanner.topics)
        elif isinstance(record, Attachment):
            self.writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
            self.counts["attachments"] += 1
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, record.metadata)
            self.counts["metadata"] += 1
            if record.name == RUN_METADATA and record.metadata.get("epoch_ns", "").isdigit():
                self.epoch_ns = int(record.metadata["epoch_ns"])

    def schema(self, record: Schema) -> None:
        if record.id not in self.schemas:
            self.schemas[record.id] = self.writer.register_schema(
                record.name, record.encoding, record.data
            )

    def channel(self, record: Channel) -> None:
        if record.id in self.channels:
            return
        self.scanner.topics.setdefault(record.id, record.topic)
        self.channels[record.id] = self.writer.register_channel(
            record.topic,
            record.message_encoding,
            self.schemas.get(record.schema_id, 0),
            record.metadata,
        )
        self.counts["channels"] += 1

    def message(self, record: Message) -> None:
        cid = self.channels.get(record.channel_id)
        if cid is None:  # its channel record was lost, and there is no summary to name it
            self.unknown_channel[record.channel_id] = (
                self.unknown_channel.get(record.channel_id, 0) + 1
            )
            return
        self.writer.add_message(
            cid, record.log_time, record.data, record.publish_time, record.sequence
        )
        self.counts["messages"] += 1
        self.last_ns = (
            record.log_time if self.last_ns is None else max(self.last_ns, record.log_time)
        )


def _count_index(loss: Loss, index: MessageIndex, topics: dict[int, str]) -> None:
    topic = topics.get(index.channel_id, f"channel {index.channel_id}")
    loss.channels[topic] = (loss.channels.get(topic) or 0) + len(index.records)
    loss.messages = sum(n for n in loss.channels.values() if n is not None)
    times = [t for t, _offset in index.records]
    if times:
        loss.start_ns = min(times + ([loss.start_ns] if loss.start_ns is not None else []))
        loss.end_ns = max(times + ([loss.end_ns] if loss.end_ns is not None else []))


def _open_output(fixed: Path, force: bool) -> BinaryIO:
    if fixed.exists() and not force:
        raise RecordingError(f"{fixed}: exists; give another name, or --force to overwrite it")
    if fixed.is_dir():
        raise RecordingError(f"{fixed}: is a folder; give a file name such as fixed.mcap")
    try:
        fixed.parent.mkdir(parents=True, exist_ok=True)
        return open(fixed, "wb")  # closed by recover()
    except OSError as exc:
        raise RecordingError(f"{fixed}: cannot write: {exc.strerror or exc}") from None


def recover(broken: Path | str, fixed: Path | str, *, force: bool = False) -> RecoveryReport:
    """Copy every intact record of ``broken`` into ``fixed``; the report lists what was lost.

    ``fixed`` must not exist unless ``force``; it gets a ``palletizer.recovery`` metadata
    record with the losses, so a replay of it can say what is missing.
    """
    broken, fixed = Path(broken), Path(fixed)
    if not broken.is_file():
        raise RecordingError(f"{broken}: no such file")
    if fixed.exists() and broken.resolve() == fixed.resolve():
        raise RecordingError(f"{fixed}: the output must be a different file from the input")
    data = broken.read_bytes()
    if data[:8] != MCAP_MAGIC:
        raise RecordingError(f"{broken}: not an MCAP file (bad magic)")
    dst = _open_output(fixed, force)
    try:
        with dst:
            report = _copy(data, dst, broken)
    except OSError as exc:
        if fixed.is_file():
            fixed.unlink()
        raise RecordingError(f"{fixed}: cannot write: {exc.strerror or exc}") from None
    return report


def _copy(data: bytes, dst: BinaryIO, source: Path) -> RecoveryReport:
    scanner = _Scanner(data)
    writer = Writer(dst, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
    copier = _Copier(writer, scanner)
    losses: list[Loss] = []
    repairs: list[str] = []
    first = scanner.record_at(8)
    pos = 8
    if first is not None and isinstance(first.record, Header):
        writer.start(profile=first.record.profile, library=first.record.library)
        pos = first.end
    else:
        writer.start(profile="", library="")
    if scanner.summary is not None:
        for schema in scanner.summary.schemas.values():
            copier.schema(schema)
        for channel in scanner.summary.channels.values():
            copier.channel(channel)
    finished = False
    while pos < len(data):
        if pos == len(data) - 8 and data[pos:] == MCAP_MAGIC:
            break
        rec = None
        if data[pos] != Opcode.CHUNK:  # a chunk whose opcode is damaged? Its CRC tells.
            rec = scanner.record_at(pos, Opcode.CHUNK)
            if rec is not None and rec.record.uncompressed_crc != 0:
                repairs.append(
                    f"byte {pos}: opcode 0x{data[pos]:02x} damaged; the record is a chunk "
                    "whose CRC matches, kept"
                )
            else:
                rec = None
        rec = rec or scanner.record_at(pos)
        if rec is None:
            nxt = scanner.resync(pos)
            losses.append(scanner.describe(pos, nxt))
            pos = nxt
            continue
        if isinstance(rec.record, DataEnd):
            finished = scanner.summary is not None
            break
        copier.take(rec, losses)
        pos = rec.end
    if not finished and not (losses and losses[-1].end_byte == len(data)):
        losses.append(
            Loss(
                len(data),
                len(data),
                "the file was never closed: what its writer still held is lost",
                start_ns=copier.last_ns,
            )
        )
    for cid, n in copier.unknown_channel.items():
        losses.append(Loss(0, 0, f"channel {cid}'s record was lost", n, {f"channel {cid}": n}))
    for loss in losses:
        if copier.epoch_ns is not None:
            if loss.start_ns is not None:
                loss.start_s = (loss.start_ns - copier.epoch_ns) / 1e9
            if loss.end_ns is not None:
                loss.end_s = (loss.end_ns - copier.epoch_ns) / 1e9
    report = RecoveryReport(finished=finished, losses=losses, repairs=repairs, **copier.counts)
    writer.add_metadata(
        RECOVERY_METADATA,
        metadata_strings(
            {
                "source": str(source),
                "finished": finished,
                "messages": report.messages,
                "lost": [loss.as_dict() for loss in losses],
                "repairs": repairs,
            }
        ),
    )
    writer.finish()
    return report
