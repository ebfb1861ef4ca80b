"""The MCAP file as a ``MessageSink``: ros2 profile, zstd chunks, CRCs, flushed on demand.

``McapWriter`` wraps ``mcap.writer.Writer`` (see ../shared/notes/mcap-conventions.md §4 and §6):
one schema record per message type, one channel per topic with rosbag2's
``offered_qos_profiles`` (latched = reliable + transient_local, so ``ros2 bag play``
republishes it latched), an increasing ``sequence`` per channel, publish time = log time.
``flush()`` closes the open chunk and flushes the file, bounding what a SIGKILL loses.
Attachments and metadata records, which only a file has, are methods of their own.

A failed write (a full disk, a vanished device) raises one ``RecordingError`` naming the file;
the writer is then dead: later calls do nothing, and ``close()`` only releases the file.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from twin.errors import RecordingError
from twin.recording.metadata import FORMAT
from twin.recording.sinks import ROS2_MESSAGE_ENCODING, ROS2_SCHEMA_ENCODING

CHUNK_SIZE = 1 << 20

# rosbag2's offered_qos_profiles: reliable + transient_local (latched) or volatile.
_QOS = """- history: 3
  depth: 0
  reliability: 1
  durability: {durability}
  deadline:
    sec: 2147483647
    nsec: 4294967295
  lifespan:
    sec: 2147483647
    nsec: 4294967295
  liveliness: 1
  liveliness_lease_duration:
    sec: 2147483647
    nsec: 4294967295
  avoid_ros_namespace_conventions: false
"""
LATCHED_QOS = _QOS.format(durability=1)
VOLATILE_QOS = _QOS.format(durability=2)


class McapWriter:
    """One MCAP file written through ``mcap.writer.Writer``; a ``MessageSink``."""

    def __init__(
        self, path: Path | str, *, chunk_size: int = CHUNK_SIZE, profile: str = "ros2"
    ) -> None:
        self.path = Path(path)
        self.closed = False
        self.failure: str | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(self._why(exc)) from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        with self._failing():
            self._writer.start(profile=profile, library=f"palletizer-twin ({FORMAT})")

    # ------------------------------------------------------------ MessageSink
    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_text: str,
        encoding: str,
        *,
        latched: bool = False,
    ) -> int:
        if self.dead:
            return -1
        with self._failing():
            if schema_name not in self._schemas:
                schema_encoding = ROS2_SCHEMA_ENCODING if encoding == ROS2_MESSAGE_ENCODING else ""
                self._schemas[schema_name] = self._writer.register_schema(
                    schema_name, schema_encoding, schema_text.encode()
                )
            qos = LATCHED_QOS if latched else VOLATILE_QOS
            cid = self._writer.register_channel(
                topic, encoding, self._schemas[schema_name], {"offered_qos_profiles": qos}
            )
        self._sequence[cid] = 0
        return cid

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        if self.closed or self.failure is not None:
            return
        seq = self._sequence[channel_id]
        self._sequence[channel_id] = seq + 1
        try:  # inline rather than _failing(): this runs for every message
            self._writer.add_message(channel_id, log_time_ns, data, log_time_ns, seq)
        except OSError as exc:
            self._fail(exc)

    def flush(self) -> None:
        if self.dead:
            return
        with self._failing():
            self._writer.flush()

    def close(self, before_finish: Callable[[], None] | None = None) -> None:
        """Finish the file (summary and indexes) once; ``before_finish()`` may still write."""
        if self.closed:
            return
        try:
            if before_finish is not None and not self.dead:
                before_finish()
            if not self.dead:
                with self._failing():
                    self._writer.finish()
                    self._file.close()
        finally:
            self.closed = True
            self._release()

    # ------------------------------------------------------------ file-only records
    def attach(self, name: str, media_type: str, data: bytes, stamp_ns: int) -> None:
        if self.dead:
            return
        with self._failing():
            self._writer.add_attachment(stamp_ns, stamp_ns, name, media_type, data)

    def metadata(self, name: str, values: Mapping[str, str]) -> None:
        if self.dead:
            return
        with self._failing():
            self._writer.add_metadata(name, dict(values))

    # ------------------------------------------------------------ internals
    @property
    def dead(self) -> bool:
        """Closed, or failed: nothing more is written."""
        return self.closed or self.failure is not None

    @contextlib.contextmanager
    def _failing(self) -> Iterator[None]:
        """An OSError inside kills the writer and becomes one RecordingError."""
        try:
            yield
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.failure = self._why(exc)
        self._release()
        raise RecordingError(self.failure) from None

    def _release(self) -> None:
        """Close the file whatever state its buffer is in (a full disk fails the flush too)."""
        with contextlib.suppress(OSError, AttributeError):
            self._file.close()

    def _why(self, exc: OSError) -> str:
        return f"{self.path}: cannot write the recording: {exc.strerror or exc}"
