"""Rewrites the readable prefix of a truncated MCAP (a killed writer) into a valid, indexed file.

A file cut short has no summary or footer, so only a linear stream reader gets through it.
``StreamReader`` (CRCs checked) yields the schemas, channels, messages, attachments and
metadata up to the first incomplete record; they are copied in order into a new file that
``mcap.writer.Writer`` finishes with a summary and indexes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from twin.errors import RecordingError
from twin.recording.writer import CHUNK_SIZE

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RecoveryReport:
    messages: int
    channels: int
    attachments: int
    metadata: int
    stopped_by: str  # "end of file", or where the cut (an incomplete record) was found

    def as_dict(self) -> dict[str, object]:
        return {
            "messages": self.messages,
            "channels": self.channels,
            "attachments": self.attachments,
            "metadata": self.metadata,
            "stopped_by": self.stopped_by,
        }


def recover(broken: Path | str, fixed: Path | str) -> RecoveryReport:
    """Copy every complete record of ``broken`` into ``fixed`` (overwritten)."""
    broken, fixed = Path(broken), Path(fixed)
    if not broken.is_file():
        raise RecordingError(f"{broken}: no such file")
    if broken.resolve() == fixed.resolve():
        raise RecordingError(f"{fixed}: the output must be a different file from the input")
    with open(broken, "rb") as probe:
        if probe.read(8) != MCAP_MAGIC:
            raise RecordingError(f"{broken}: not an MCAP file (bad magic)")
    try:
        fixed.parent.mkdir(parents=True, exist_ok=True)
        dst = open(fixed, "wb")  # noqa: SIM115 - closed by the with block below
    except OSError as exc:
        raise RecordingError(f"{fixed}: cannot write: {exc.strerror}") from None
    counts = {"messages": 0, "channels": 0, "attachments": 0, "metadata": 0}
    stopped_by = "end of file"
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(broken, "rb") as src, dst:
        writer = Writer(dst, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        started = False
        try:
            for record in StreamReader(src, validate_crcs=True).records:
                if isinstance(record, Header):
                    writer.start(profile=record.profile, library=record.library)
                    started = True
                    continue
                if not started:
                    writer.start(profile="", library="")
                    started = True
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schema_ids.get(record.schema_id, 0),
                        record.metadata,
                    )
                    counts["channels"] += 1
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    counts["messages"] += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time,
                        record.log_time,
                        record.name,
                        record.media_type,
                        record.data,
                    )
                    counts["attachments"] += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    counts["metadata"] += 1
        except (McapError, struct.error, EOFError, ValueError) as exc:
            why = str(exc) or type(exc).__name__
            stopped_by = (
                f"incomplete record near byte {src.tell()} of {broken.stat().st_size} ({why})"
            )
        if not started:
            writer.start(profile="", library="")
        writer.finish()
    return RecoveryReport(stopped_by=stopped_by, **counts)
