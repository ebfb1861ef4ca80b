"""Where encoded messages go: the ``MessageSink`` protocol, and ``FanOut`` to feed several.

The run recorder encodes every message once (ROS 2 CDR, ``cdr`` + ``ros2msg`` schemas) and
hands it to one ``MessageSink``. The MCAP file writer (``twin.recording.writer.McapWriter``)
is one; a live viewer (a Foxglove WebSocket server) is another; ``FanOut`` gives the same
messages to all of them, so a second consumer is attached without encoding anything twice.

Contract for an implementation:

- ``add_channel`` is called once per topic before any ``write`` on it and returns the id
  the caller then passes to ``write``; ids are the sink's own (``FanOut`` maps them).
  ``encoding`` is the message encoding (``"cdr"``), and the schema is then ``ros2msg`` text:
  the full concatenated definition, as rosbag2 writes it. ``latched`` marks a topic written
  once whose last message a late subscriber needs (ROS 2 transient_local: the URDF, the plan).
- ``write`` gets the message's log time (ns since the Unix epoch) and its bytes; it must
  not keep ``data`` beyond the call unless it copies it (it may be a view).
- ``flush`` makes what was written so far durable or visible (a file flush, a network send);
  a no-op where nothing is buffered. ``close`` ends the sink; later calls are ignored.
- A sink that fails raises; ``FanOut`` still closes the others and re-raises the first error.
- A sink may have a ``max_delay_s`` attribute: how long buffered messages may wait before
  they reach it (the run recorder then encodes its buffered cycles at least that often; a
  live view wants ~1/30 s, the file is content with the recorder's flush period).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

ROS2_MESSAGE_ENCODING = "cdr"
ROS2_SCHEMA_ENCODING = "ros2msg"


@runtime_checkable
class MessageSink(Protocol):
    """A consumer of encoded messages on named channels (see the module docstring)."""

    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_text: str,
        encoding: str,
        *,
        latched: bool = False,
    ) -> int: ...

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ChannelSpec:
    """One channel as it was announced, so a sink attached later can be told about it."""

    topic: str
    schema_name: str
    schema_text: str
    encoding: str
    latched: bool


class FanOut:
    """A ``MessageSink`` writing every message to each of its sinks, in the order given.

    ``attach`` adds a sink while messages are flowing: it is told every channel so far and
    sent the last message of each latched one, so it starts from the same state as the others.
    """

    def __init__(self, sinks: Iterable[MessageSink] = ()) -> None:
        self._sinks: list[MessageSink] = []
        self._ids: list[list[int]] = []  # per sink: our channel id -> its channel id
        self._channels: list[ChannelSpec] = []
        self._latched: dict[int, tuple[int, bytes]] = {}  # our id -> (log time, last message)
        self._latched_ids: set[int] = set()
        self._routes: list[tuple[Any, list[int]]] = []  # (sink.write, its ids): the hot path
        self.closed = False
        for sink in sinks:
            self.attach(sink)

    @property
    def sinks(self) -> tuple[MessageSink, ...]:
        return tuple(self._sinks)

    def attach(self, sink: MessageSink) -> None:
        """Add ``sink``: announce the channels so far, replay the latched messages."""
        ids = [
            sink.add_channel(c.topic, c.schema_name, c.schema_text, c.encoding, latched=c.latched)
            for c in self._channels
        ]
        for cid, (log_time_ns, data) in sorted(self._latched.items()):
            sink.write(ids[cid], log_time_ns, data)
        self._sinks.append(sink)
        self._ids.append(ids)
        self._routes.append((sink.write, ids))

    def add_channel(
        self,
        topic: str,
        schema_name: str,
        schema_text: str,
        encoding: str,
        *,
        latched: bool = False,
    ) -> int:
        spec = ChannelSpec(topic, schema_name, schema_text, encoding, latched)
        for sink, ids in zip(self._sinks, self._ids, strict=True):
            ids.append(sink.add_channel(topic, schema_name, schema_text, encoding, latched=latched))
        self._channels.append(spec)
        if latched:
            self._latched_ids.add(len(self._channels) - 1)
        return len(self._channels) - 1

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        if self.closed:
            return
        if channel_id in self._latched_ids:
            self._latched[channel_id] = (log_time_ns, bytes(data))
        for write, ids in self._routes:
            write(ids[channel_id], log_time_ns, data)

    def flush(self) -> None:
        if not self.closed:
            for sink in self._sinks:
                sink.flush()

    def close(self) -> None:
        """Close every sink, even when one fails; the first failure is raised after."""
        if self.closed:
            return
        self.closed = True
        first: BaseException | None = None
        for sink in self._sinks:
            try:
                sink.close()
            except Exception as exc:  # re-raised below, once the others are closed
                first = first or exc
        if first is not None:
            raise first
