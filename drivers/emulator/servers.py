"""The emulator's transports: Modbus TCP on a socket, Modbus RTU on a serial device.

Both handle one transaction at a time, as on an RS-485 line, so a delayed reply can never be
relabelled with a later request's ids (pymodbus 3.16.1 defects 1 and 2 do not arise).

RTU behaves like the drive on the wire: a frame ends after 3.5 character times of silence
(two frames without that gap are one bad frame, dropped), frames over 200 bytes and bad CRCs
are dropped without a reply, the reply starts T1 after the query's end (``reply_delay_s``),
and a query that starts within T2 after the end of a reply is ignored. With ``pace`` the line
has byte times: a received chunk of n bytes is taken to end n character times after it was
read (or after the previous one ended), and a reply of n bytes is handed to the port when its
last byte would have left, so 38400 and 115200 baud differ over a pty as on a wire. When the
port dies (the other end of a pty pair closed) the server stops and ``failure`` says why.

Two leniencies, for pty pairs, which keep neither write boundaries nor gaps: socat forwards
whatever has accumulated, so a broadcast (no reply; the master waits only T3 before its next
frame) and the frame after it may arrive as one chunk; and frames that queued while the
emulator was busy with a slow reply (the master gave up waiting and went on) arrive together.
Such a chunk, if it is an exact run of valid frames, is taken frame by frame and counted in
``coalesced``, and frames that queued before a reply are not judged by T2. Any other run of
frames without the gap stays one bad frame.

TCP (MBAP) is a convenience of the emulator: a header with a protocol id other than 0 or a
length over 260 is refused by closing the connection.
"""

from __future__ import annotations

import math
import os
import select
import socket
import socketserver
import threading
import time
from collections.abc import Callable

from drivers import timer_slack
from drivers.emulator.drive import Emulator
from drivers.emulator.framing import (
    MBAP_HEADER,
    RtuRequest,
    bits_per_char,
    char_time_s,
    gap_s,
    mbap_frame,
    parse_mbap,
    parse_rtu,
    rtu_frame,
    split_coalesced,
)

IDLE_POLL_S = 0.2
DRAIN_S = 1.0


class TcpServer:
    """Modbus TCP (MBAP framing) on a port, one thread per connection."""

    def __init__(self, emulator: Emulator, host: str = "127.0.0.1", port: int = 5020) -> None:
        self.emulator = emulator
        self.failure: str | None = None  # a TCP server does not lose its port
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                outer._serve(self.request)

        class Server(socketserver.ThreadingTCPServer):
            allow_reuse_address = True
            daemon_threads = True
            block_on_close = False  # a client still connected must not hold up the stop

        self._server = Server((host, port), Handler)
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def _serve(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with sock:
            while not self.emulator.disconnected:
                raw = _recv_exact(sock, MBAP_HEADER.size)
                if raw is None:
                    return
                header = parse_mbap(raw)
                if header.problem() is not None:
                    self.emulator.count("bad_mbap")
                    return
                pdu = _recv_exact(sock, header.length - 1)
                if pdu is None:
                    return
                reply = self.emulator.handle(header.unit, pdu)
                if reply is None:
                    continue
                try:
                    sock.sendall(mbap_frame(header.transaction_id, header.unit, reply))
                except OSError:  # the client gave up waiting (a delayed reply) and left
                    return

    def start(self) -> TcpServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        try:
            chunk = sock.recv(n - len(data))
        except OSError:
            return None
        if not chunk:
            return None
        data += chunk
    return data


class RtuServer:
    """Modbus RTU on a serial device (a real port or one end of a socat pty pair)."""

    def __init__(
        self,
        emulator: Emulator,
        device: str,
        baud: int = 38400,
        parity: str = "N",
        stopbits: int = 1,
        pace: bool = False,
        on_failure: Callable[[str], None] | None = None,
    ) -> None:
        import serial

        self.emulator = emulator
        self.device = device
        self.baud = baud
        self.pace = pace
        self.bits = bits_per_char(parity, stopbits)
        self.char_s = char_time_s(baud, self.bits)
        self.gap_s = gap_s(baud, self.bits)
        self.t2_s = emulator.profile.t2_s(baud)
        self.failure: str | None = None
        self._on_failure = on_failure
        self._port = serial.Serial(device, baudrate=baud, parity=parity, stopbits=stopbits)
        self._fd = self._port.fileno()
        self._running = True
        self._drain_until_s: float | None = None
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> RtuServer:
        self._thread.start()
        return self

    def stop(self, drain_s: float = DRAIN_S) -> None:
        """Stop after answering what has already arrived (within ``drain_s``): the drives
        would go on working through queries a master sent before the emulator was stopped."""
        self._drain_until_s = time.monotonic() + drain_s
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=drain_s + 2.0)
        self._running = False
        self._port.close()

    def _idle_and_stopping(self, buf: bytearray) -> bool:
        if self._drain_until_s is None:
            return False
        if time.monotonic() > self._drain_until_s:
            return True
        return not buf and not select.select([self._fd], [], [], 0.0)[0]

    def _loop(self) -> None:
        timer_slack.tighten()  # the 3.5-character gaps and T1 waited to the microsecond
        try:
            self._receive()
        except OSError as exc:
            self._fail(f"serial port {self.device} failed: {exc.strerror or exc}")

    def _fail(self, reason: str) -> None:
        self.failure = reason
        self._running = False
        if self._on_failure is not None:
            self._on_failure(reason)

    def _receive(self) -> None:
        """Collect bytes until 3.5 character times of silence, then answer the frame.

        Bytes read in one chunk, or in chunks read before the silence deadline, are one frame.
        A chunk found only after the deadline (this thread was late) starts a new frame: the
        pty cannot say when its bytes arrived, and a master leaves at least T2 between frames.
        A query already waiting before a reply went out (the master gave up on a slow reply
        and went on) is answered, and such queued frames are split where they are an exact
        run of valid frames: only a query seen to start within T2 after a reply is ignored.
        """
        buf = bytearray()
        start_s = end_s = 0.0  # the frame's first byte and its last byte's end (line time)
        reply_end_s = -math.inf
        queued = False  # bytes were waiting before the last reply went out: sent before it
        timed = True  # the frame's start was seen as it came
        while self._running and not self._idle_and_stopping(buf):
            deadline_s = end_s + self.gap_s
            wait = deadline_s - time.monotonic() if buf else IDLE_POLL_S
            readable, _, _ = select.select([self._fd], [], [], max(wait, 0.0))
            now = time.monotonic()
            if buf and now >= deadline_s:
                frames, buf = split_coalesced(bytes(buf), unseen=not timed), bytearray()
                if len(frames) > 1:
                    self.emulator.count("coalesced", len(frames) - 1)
                if timed and start_s - reply_end_s < self.t2_s:
                    self.emulator.count("t2_violations")
                    continue
                for frame in frames:
                    request = parse_rtu(frame)
                    if isinstance(request, str):
                        self.emulator.count(request)
                        continue
                    answered = self._answer(request, end_s)
                    if answered is not None:
                        reply_end_s, queued = answered
                continue
            if not readable:
                continue
            chunk = os.read(self._fd, 4096)
            if not chunk:
                self._fail(f"serial port {self.device} closed (end of file)")
                return
            begin = max(now, end_s) if self.pace else now
            if not buf:
                start_s, timed, queued = begin, not queued, False
            buf += chunk
            end_s = begin + len(chunk) * self.char_s if self.pace else now

    def _answer(self, request: RtuRequest, query_end_s: float) -> tuple[float, bool] | None:
        """Reply T1 after the query's end. Returns when the reply's last byte left (paced) or
        when it was handed to the port, and whether the next query is exempt from T2 (bytes
        were already waiting by then, or the reply came after the master's timeout)."""
        reply = self.emulator.handle(request.station, request.pdu)
        if reply is None:
            return None
        data = rtu_frame(request.station, reply)
        t1_s = self.emulator.reply_delay_s(request.station, request.pdu, self.baud, self.bits)
        leave_s = query_end_s + t1_s + (len(data) * self.char_s if self.pace else 0.0)
        delay = leave_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        queued = bool(select.select([self._fd], [], [], 0.0)[0])
        sent_s = time.monotonic()  # before writing: a descheduled thread must not look late
        os.write(self._fd, data)
        # a reply later than the master's timeout was not waited for: its next query is not
        # judged by T2 either (the master counts its gap from its timeout, not this reply)
        late = sent_s - query_end_s > self.emulator.profile.timeout_s
        return sent_s, queued or late
