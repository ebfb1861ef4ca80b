"""``twin replay LOG --live``: a recording's messages to a live server, paced by their log times.

The channels and schemas are the recording's own (a channel is latched when the file offers
it transient_local, as rosbag2 does); messages go out as they are stored, at ``speed`` × real
time (the first message at once, the latched ones with it).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from twin.errors import RecordingError
from twin.recording.sinks import MessageSink
from twin.recording.writer import LATCHED_QOS


@dataclass(frozen=True)
class Playback:
    """What a playback sent: messages, channels, the log time they cover, the wall time taken."""

    messages: int
    channels: int
    duration_s: float  # log time covered
    wall_s: float


def play_recording(path: Path, sink: MessageSink, speed: float = 1.0) -> Playback:
    """Send every message of a finished recording to ``sink`` in log-time order, paced at
    ``speed`` × real time (the caller checks it: ``twin.pipeline.SPEED_RANGE``)."""
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary")
            ids = {
                cid: sink.add_channel(
                    ch.topic,
                    summary.schemas[ch.schema_id].name,
                    summary.schemas[ch.schema_id].data.decode(),
                    ch.message_encoding,
                    latched=ch.metadata.get("offered_qos_profiles") == LATCHED_QOS,
                )
                for cid, ch in summary.channels.items()
            }
            count, first_ns, last_ns = 0, None, None
            wall0 = time.monotonic()
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                if first_ns is None:
                    first_ns = message.log_time
                due_s = (message.log_time - first_ns) / 1e9 / speed
                delay_s = wall0 + due_s - time.monotonic()
                if delay_s > 0:
                    time.sleep(delay_s)
                sink.write(ids[channel.id], message.log_time, message.data)
                count, last_ns = count + 1, message.log_time
        except (McapError, ValueError, struct.error, EOFError) as exc:
            hint = f"try `twin log recover {path} FIXED`"
            raise RecordingError(f"{path}: not a finished MCAP recording ({exc}); {hint}") from None
    duration_s = 0.0 if first_ns is None else (last_ns - first_ns) / 1e9
    return Playback(count, len(ids), duration_s, time.monotonic() - wall0)
