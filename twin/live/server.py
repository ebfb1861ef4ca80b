"""The live view: a Foxglove WebSocket server (foxglove-sdk) fed the recording's own messages.

``LiveServer`` is a ``twin.recording.sinks.MessageSink``: the run recorder's ``FanOut`` gives
it every channel (topic, ``ros2msg`` schema, ``cdr``) and the very bytes it gives the MCAP
writer, so Foxglove or Lichtblick connected to it sees exactly what the file holds.

Never in the control loop's way: ``Channel.log`` only queues the message for each subscribed
client (the SDK drops a slow client's oldest data when its queue is full), and the recorder,
which batches cycles to encode them cheaply, hands this sink its buffered cycles every
``max_delay_s`` (1/30 s: a viewer gets cycles at most ~30 times a second, in small batches).
A latched topic (``/robot_description``, ``/tf_static``, ``/obstacles``, ``/plan/*``) is sent
again to each client that subscribes after it was written.

``close()`` (the sink's, which the recorder calls when its file is done) ends the messages;
the server keeps serving the viewers until ``stop()`` (``linger`` first, so the last state
stays on their screens); ``with LiveServer(...)`` stops it at the end of the block.

The SDK (0.30) speaks the protocol under its current name, subprotocol ``foxglove.sdk.v1``
(the same messages as ``foxglove.websocket.v1``, which it no longer accepts).
"""

from __future__ import annotations

import ipaddress
import threading
import time
from dataclasses import dataclass
from typing import Any

from twin.errors import InputError
from twin.recording.sinks import ROS2_MESSAGE_ENCODING, ROS2_SCHEMA_ENCODING

DEFAULT_HOST = "127.0.0.1"
SERVER_NAME = "palletizer-twin"
LIVE_HINT = "pip install 'palletizer-twin[live]' (or pip install foxglove-sdk)"
VIEWER_PERIOD_S = 1 / 30  # buffered cycles reach the viewers at least (and about) this often


@dataclass(frozen=True)
class Address:
    host: str
    port: int

    @property
    def loopback(self) -> bool:
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return self.host == "localhost"


def parse_address(text: str) -> Address:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` (host 127.0.0.1); port 0 takes any free port."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "", text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"--live {text!r}: give HOST:PORT, e.g. 127.0.0.1:8765") from None
    if not 0 <= port <= 65535:
        raise InputError(f"--live {text!r}: port {port} outside [0, 65535]")
    return Address(host, port)


class LiveServer:
    """A Foxglove WebSocket server as a ``MessageSink``; ``stop()`` (or ``with``) ends it."""

    max_delay_s = VIEWER_PERIOD_S

    def __init__(self, address: Address, *, name: str = SERVER_NAME) -> None:
        try:
            import foxglove
        except ImportError:
            raise InputError(f"--live needs the Foxglove SDK: {LIVE_HINT}") from None
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._channels: list[Any] = []
        self._latched: dict[int, tuple[int, bytes] | None] = {}  # channel id -> last message
        self._lock = threading.Lock()
        self.subscriptions = 0  # subscribe requests seen, over all clients
        try:
            self._server = foxglove.start_server(
                name=name,
                host=address.host,
                port=address.port,
                context=self._context,
                server_listener=self,
            )
        except Exception as exc:  # the SDK raises its own error types (bind failures, ...)
            raise InputError(
                f"--live {address.host}:{address.port}: cannot serve there: {exc}"
            ) from None
        self.address = Address(address.host, self._server.port)
        self.closed = False  # no more messages
        self.stopped = False

    @property
    def url(self) -> str:
        return f"ws://{self.address.host}:{self.address.port}"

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
        """Advertise a channel at once (a ``ros2msg`` schema for ``cdr`` messages)."""
        schema_encoding = ROS2_SCHEMA_ENCODING if encoding == ROS2_MESSAGE_ENCODING else ""
        channel = self._foxglove.Channel(
            topic,
            message_encoding=encoding,
            schema=self._foxglove.Schema(
                name=schema_name, encoding=schema_encoding, data=schema_text.encode()
            ),
            context=self._context,
        )
        with self._lock:
            self._channels.append(channel)
            cid = len(self._channels) - 1
            if latched:
                self._latched[cid] = None
            return cid

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Queue one message for the subscribed clients (never waits for them)."""
        if self.closed:
            return
        if channel_id in self._latched:
            with self._lock:
                self._latched[channel_id] = (log_time_ns, bytes(data))
        self._channels[channel_id].log(data, log_time=log_time_ns)

    def flush(self) -> None:
        """Nothing to do: every message is queued for the clients as it is written."""

    def close(self) -> None:
        """No more messages; the server keeps serving until ``stop()``."""
        self.closed = True

    def stop(self) -> None:
        """Close the channels and stop the server (once)."""
        if self.stopped:
            return
        self.closed = self.stopped = True
        self._server.stop()
        for channel in self._channels:
            channel.close()

    # ------------------------------------------------------------ ServerListener
    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed: a latched topic's last message goes out again."""
        with self._lock:
            self.subscriptions += 1
            index = next((i for i, c in enumerate(self._channels) if c.id() == channel.id), None)
            last = self._latched.get(index) if index is not None else None
        if last is not None:
            self._channels[index].log(last[1], log_time=last[0])

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None

    # ------------------------------------------------------------ helpers
    def linger(self, seconds: float) -> None:
        """Keep serving for ``seconds`` (the last state stays on the viewers' screens)."""
        time.sleep(max(0.0, seconds))

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
