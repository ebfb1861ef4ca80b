"""A job's per-box table from its recording alone (``/job/events``), finished or not.

The job events are flushed as they happen, so a job that was killed part-way still holds every
box it completed; the stream is read front to back without the file's summary section, which a
killed recording lacks. ``resume_from`` is the box a resumed run should start from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from twin.errors import RecordingError
from twin.recording import rosmsg


@dataclass
class JobRecord:
    """What the recording says of the job: its events and the per-box rows ("box" events)."""

    events: list[dict[str, Any]] = field(default_factory=list)
    boxes: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = True  # False when the file ends early (a killed run)

    @property
    def finished(self) -> bool:
        return any(e["kind"] == "job_finished" for e in self.events)

    @property
    def resume_from(self) -> int:
        """The first box not placed after the recorded run's first box."""
        placed = [b["number"] for b in self.boxes if b.get("placed")]
        start = next((e["from_box"] for e in self.events if e["kind"] == "job_started"), 1)
        n = start
        while n in placed:
            n += 1
        return n


def read_job(path: Path | str) -> JobRecord:
    """The job's events and per-box rows; RecordingError if it is not a job recording."""
    record = JobRecord()
    channels: dict[int, str] = {}
    try:
        with Path(path).open("rb") as f:
            try:
                for r in StreamReader(f, skip_magic=False).records:
                    if isinstance(r, Channel):
                        channels[r.id] = r.topic
                    elif isinstance(r, Message) and channels.get(r.channel_id) == "/job/events":
                        body = json.loads(rosmsg.deserialize(r.data, rosmsg.LOG).msg)
                        record.events.append(body)
                        if body["kind"] == "box":
                            record.boxes.append(body)
            except (McapError, EOFError, ValueError):
                record.complete = False
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None
    if not record.events:
        raise RecordingError(
            f"{path}: no /job/events: not a job recording (or cut before it began)"
        )
    return record
