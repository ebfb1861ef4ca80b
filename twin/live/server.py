"""The live view: a Foxglove WebSocket server (foxglove-sdk) fed the recording's own messages.

``LiveServer`` is a ``twin.recording.sinks.MessageSink``: the run recorder's ``FanOut`` gives
it every channel (topic, ``ros2msg`` schema, ``cdr``) and the very bytes it gives the MCAP
writer, so Foxglove or Lichtblick connected to it sees exactly what the file holds.

Never in the control loop's way: ``write`` (on the loop's thread) only leaves the encoded
message, without copying it, in a ``Mailbox``; the server's own publisher thread sends what
is there every ``VIEWER_PERIOD_S`` (1/30 s): of a channel written every cycle (``/tf``,
``/joint_states``, ...) the newest message only, so a viewer gets the arm's state 30 times a
second however fast the loop runs, and every message of the others (``/events``, the latched
topics). ``Channel.log`` then only queues it for each subscribed client (the SDK drops a slow
client's oldest data when its queue is full). The recorder, which batches cycles to encode
them cheaply, hands this sink its buffered cycles every ``max_delay_s`` (1/30 s too).
A latched topic (``/robot_description``, ``/tf_static``, ``/obstacles``, ``/plan/*``) is sent
again to each client that subscribes after it was written.

``close()`` (the sink's, which the recorder calls when its file is done) sends what is left
and ends the messages; the server keeps serving the viewers until ``stop()`` (``linger``
first, so the last state stays on their screens); ``with LiveServer(...)`` stops it at the end
of the block.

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
from twin.live.mailbox import Mailbox
from twin.recording.rosmsg import LOG
from twin.recording.sinks import ROS2_MESSAGE_ENCODING, ROS2_SCHEMA_ENCODING

DEFAULT_HOST = "127.0.0.1"
SERVER_NAME = "palletizer-twin"
LIVE_HINT = "pip install 'palletizer-twin[live]' (or pip install foxglove-sdk)"
VIEWER_PERIOD_S = 1 / 30  # the publisher sends what is waiting this often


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
        self.mailbox = Mailbox()
        self.sent = 0  # messages handed to the SDK
        self._send_lock = threading.Lock()
        self._stopping = threading.Event()
        self._publisher = threading.Thread(
            target=self._publish_every_period, name="live-view publisher", daemon=True
        )
        self._publisher.start()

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
            elif schema_name != LOG:  # a state, written every cycle: the newest is enough
                self.mailbox.sample(cid)
            return cid

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Leave one message for the publisher thread (never waits for it or the clients)."""
        if self.closed:
            return
        data = data if isinstance(data, bytes) else bytes(data)  # a view is the writer's
        if channel_id in self._latched:
            with self._lock:
                self._latched[channel_id] = (log_time_ns, data)
        self.mailbox.put(channel_id, log_time_ns, data)

    def flush(self) -> None:
        """Nothing to do: the publisher sends what is waiting every ``VIEWER_PERIOD_S``."""

    def close(self) -> None:
        """Send what is left; no more messages. The server keeps serving until ``stop()``."""
        if not self.closed:
            self.closed = True
            self._publish()

    def stop(self) -> None:
        """Send what is left, close the channels and stop the server (once)."""
        if self.stopped:
            return
        self._stopping.set()
        self._publisher.join()
        self._publish()
        self.closed = self.stopped = True
        self._server.stop()
        for channel in self._channels:
            channel.close()

    # ------------------------------------------------------------ publisher thread
    def _publish_every_period(self) -> None:
        while not self._stopping.wait(VIEWER_PERIOD_S):
            self._publish()

    def _publish(self) -> None:
        with self._send_lock:
            for channel_id, log_time_ns, data in self.mailbox.take():
                self._channels[channel_id].log(data, log_time=log_time_ns)
                self.sent += 1

    # ------------------------------------------------------------ ServerListener
    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed: a latched topic's last message goes out again, with the
        publisher's next send (logged from inside this callback, it was seen lost at times:
        the subscription may not be in place yet)."""
        with self._lock:
            self.subscriptions += 1
            index = next((i for i, c in enumerate(self._channels) if c.id() == channel.id), None)
            last = self._latched.get(index) if index is not None else None
        if last is not None and not self.stopped:
            self.mailbox.put(index, *last)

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
