"""The one module that imports pymodbus: a small, strict sync client for TCP and RTU.

pymodbus 3.16.1 defaults to 3 s timeouts with 3 blind retries (one dead drive costs ~12 s, and
a retried write can execute twice), and its sync client leaves the socket open after its
"CLOSING CONNECTION" error. This wrapper therefore uses ``retries=0`` and a short timeout,
retries only reads (idempotent) once after a reconnect with backoff, never retries writes,
closes the transport itself on every failure, and leaves the RTU inter-frame gap T2 between a
reply (or a broadcast's last byte on the line) and the next query. Over RTU a reply is taken
as its bytes arrive (``_SerialClient``), not by pymodbus's polling. Registers are 16-bit; the
profile turns them into items.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import select
import socket
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

from drivers import timer_slack
from drivers.base import DriverError, LinkLost

T = TypeVar("T")
FC05_QUERY_BYTES = 8  # station, FC, address, value, CRC

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


class ExceptionReply(DriverError):
    """The drive answered with a Modbus exception (01 FC, 02 address, 03 value)."""

    reason = "modbus_exception"

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


EXCEPTION_NAMES = {
    1: "function not supported",
    2: "bad address",
    3: "bad data",
    4: "server device failure",
}


@dataclass(frozen=True)
class TcpEndpoint:
    host: str
    port: int = 5020

    def describe(self) -> str:
        return f"tcp://{self.host}:{self.port}"


@dataclass(frozen=True)
class SerialEndpoint:
    device: str
    baud: int = 38400
    parity: str = "N"
    stopbits: int = 1

    def describe(self) -> str:
        return f"rtu:{self.device}@{self.baud}/{self.parity}/{self.stopbits}"

    @property
    def char_s(self) -> float:
        """One character on the line: start, 8 data bits, parity, stop bits."""
        return (1 + 8 + (self.parity != "N") + self.stopbits) / self.baud


class _SerialClient(ModbusSerialClient):
    """pymodbus's sync serial client, receiving as bytes arrive instead of by polling.

    pymodbus 3.16.1 polls the port every ``_recv_interval`` and ends a read only after one
    poll that found nothing new: 1 to 2 ms late per reply at 38400 baud, a tenth of the
    transaction. Here a read waits on the port (``select``) and returns what has arrived;
    pymodbus's framer asks again until the frame is complete by its length and CRC."""

    not_before_s = 0.0  # the next request is written no sooner (the T2 gap)
    sent_s = 0.0  # when the last request was written to the port
    received_s = 0.0  # when the last bytes were taken from the port

    def send(self, request: bytes, addr: tuple[str, int] | None = None) -> int:
        """Write the encoded request once the T2 gap has passed: pymodbus's own work before
        the write (encoding, locking) happens inside the gap, not after it."""
        wait_s = self.not_before_s - time.monotonic()
        if wait_s > 0:
            time.sleep(wait_s)
        self.sent_s = time.monotonic()
        return int(super().send(request, addr))

    def recv(self, size: int | None) -> bytes:
        if not self.socket:
            raise ConnectionException(str(self))
        try:
            fd = self.socket.fileno()
            if not select.select([fd], [], [], self.comm_params.timeout_connect)[0]:
                return b""
            waiting = self.socket.in_waiting
            data = self.socket.read(waiting if size is None else max(min(size, waiting), 1))
            self.received_s = time.monotonic()
            return data
        except OSError:
            self.close()
            raise ConnectionException(str(self)) from None


class ModbusLink:
    """Request/response on one bus, one transaction at a time."""

    def __init__(
        self,
        endpoint: TcpEndpoint | SerialEndpoint,
        timeout_s: float = 0.1,
        t2_s: float = 0.0,
        reconnect_attempts: int = 3,
        backoff_s: float = 0.05,
    ) -> None:
        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self.t2_s = t2_s
        self.reconnect_attempts = reconnect_attempts
        self.backoff_s = backoff_s
        self.stats: Counter[str] = Counter()
        self._last_reply_s = 0.0
        self.last_sent_s = 0.0  # when the last request was written (a retry's)
        self.answered = True  # did the last transaction get an answer (a reply or an exception)
        self._contact_s: dict[int, float] = {}
        self._silence_limit_s: float | None = None
        self.first_silence: tuple[int, float] | None = None
        self._reply_s_total = 0.0
        self._client: ModbusTcpClient | ModbusSerialClient = self._new_client()

    def _new_client(self) -> ModbusTcpClient | ModbusSerialClient:
        ep = self.endpoint
        if isinstance(ep, TcpEndpoint):
            return ModbusTcpClient(ep.host, port=ep.port, timeout=self.timeout_s, retries=0)
        return _SerialClient(
            ep.device,
            baudrate=ep.baud,
            parity=ep.parity,
            stopbits=ep.stopbits,
            bytesize=8,
            timeout=self.timeout_s,
            retries=0,
        )

    def connect(self) -> None:
        """Open the transport, retrying with doubling backoff; LinkLost if it stays closed
        (naming the serial port's own error when it is one)."""
        delay = self.backoff_s
        for attempt in range(self.reconnect_attempts + 1):
            if self._client.connect():
                self._prepare_transport()
                return
            self.close()
            if attempt < self.reconnect_attempts:
                self.stats["reconnect_waits"] += 1
                time.sleep(delay)
                delay *= 2
        why = self._serial_open_error()
        raise LinkLost(f"cannot open {self.endpoint.describe()}" + (f": {why}" if why else ""))

    def _serial_open_error(self) -> str:
        """Why pyserial cannot open the serial endpoint with its settings ("" if it can, or
        for TCP): pymodbus only logs it."""
        ep = self.endpoint
        if not isinstance(ep, SerialEndpoint):
            return ""
        import serial

        settings_error: type[BaseException] = OSError
        with contextlib.suppress(ImportError):
            import termios  # pyserial's tcsetattr raises termios.error, not an OSError

            settings_error = termios.error
        try:
            serial.Serial(
                ep.device, baudrate=ep.baud, parity=ep.parity, stopbits=ep.stopbits, timeout=0
            ).close()
        except (serial.SerialException, ValueError) as exc:
            return _short(exc)
        except settings_error as exc:
            number, text = exc.args if len(exc.args) == 2 else (None, str(exc))
            code = errno.errorcode.get(number, "") if isinstance(number, int) else ""
            return (
                f"the device refused the line settings {ep.baud} 8{ep.parity}{ep.stopbits} "
                f"({text}{', ' + code if code else ''})"
            )
        return ""

    def _prepare_transport(self) -> None:
        """TCP: no Nagle delay (a broadcast gets no reply to flush it). Serial: drop bytes
        left on the line, so that a late reply cannot answer the next query, and wait the
        T2 gaps without the kernel's timer slack (``drivers.timer_slack``: this thread)."""
        transport = getattr(self._client, "socket", None)
        if transport is None:
            return
        if isinstance(self.endpoint, SerialEndpoint):
            transport.reset_input_buffer()
            timer_slack.tighten()
        else:
            transport.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self, abort: bool = False) -> None:
        """Close the socket or serial port (pymodbus' own error path does not). ``abort``
        (after a failed transaction): a serial port first discards output not yet sent. A
        request already delivered cannot be recalled (a TCP server that was not reading, e.g.
        a stopped process, still finds it in its socket when it resumes)."""
        transport = getattr(self._client, "socket", None)
        if abort and transport is not None and isinstance(self.endpoint, SerialEndpoint):
            with contextlib.suppress(OSError, AttributeError, ValueError):
                transport.reset_output_buffer()
        self._client.close()
        if transport is not None:
            with contextlib.suppress(OSError):
                transport.close()
        self._client = self._new_client()

    def reset_gaps(self, limit_s: float | None) -> None:
        """Watch the silences per station afresh from now: ``first_silence`` will be the first
        (station, seconds) a station went without a query for longer than ``limit_s``."""
        now = time.monotonic()
        self._contact_s = dict.fromkeys(self._contact_s, now)
        self._silence_limit_s = limit_s
        self.first_silence = None

    def silence_over_limit(self) -> tuple[int, float] | None:
        """The first silence over the limit since ``reset_gaps``, or a station silent that long
        up to now, or None."""
        if self.first_silence is not None or self._silence_limit_s is None:
            return self.first_silence
        now = time.monotonic()
        for station, contact_s in self._contact_s.items():
            if now - contact_s > self._silence_limit_s:
                return station, now - contact_s
        return None

    def mean_reply_s(self) -> float:
        """Mean duration of a transaction so far."""
        return self._reply_s_total / max(self.stats["requests"], 1)

    def _touch(self, station: int) -> None:
        now = time.monotonic()
        previous = self._contact_s.get(station)
        limit = self._silence_limit_s
        late = previous is not None and limit is not None and now - previous > limit
        if late and self.first_silence is None:
            assert previous is not None
            self.first_silence = (station, now - previous)
        self._contact_s[station] = now

    def read_registers(self, station: int, address: int, count: int) -> list[int]:
        """FC03; retried once after a reconnect if no answer came."""
        reply = self._call(
            lambda: self._client.read_holding_registers(address, count=count, device_id=station),
            f"station {station} read 0x{address:04X}",
            retry=True,
            station=station,
        )
        if len(reply.registers) != count:
            raise LinkLost(
                f"station {station} read 0x{address:04X}: {len(reply.registers)} registers"
            )
        return list(reply.registers)

    def write_registers(self, station: int, address: int, values: Sequence[int]) -> None:
        """FC10; never retried (a retried write may execute twice)."""
        self._call(
            lambda: self._client.write_registers(address, list(values), device_id=station),
            f"station {station} write 0x{address:04X}",
            retry=False,
            station=station,
        )

    def write_coil(self, station: int, address: int, on: bool) -> None:
        """FC05 (one CONT signal, the others untouched); never retried."""
        self._call(
            lambda: self._client.write_coil(address, on, device_id=station),
            f"station {station} write coil 0x{address:04X}",
            retry=False,
            station=station,
        )

    def broadcast_coil(self, station: int, address: int, on: bool) -> None:
        """FC05 to the broadcast station: every drive on the line sets the signal, none replies.

        The gap before the next query (T3, taken as T2) runs from the frame's end on the wire:
        the write returns once the port has the bytes, before a serial line has sent them."""

        def request() -> None:
            self._client.write_coil(address, on, device_id=station, no_response_expected=True)

        try:
            self._transact(request, query_bytes=FC05_QUERY_BYTES)
        except (ModbusException, OSError, LinkLost) as exc:
            raise self._lost(f"broadcast coil 0x{address:04X}", exc) from None
        self.stats["broadcasts"] += 1

    def write_io_coil(self, station: int, address: int, on: bool) -> None:
        """FC05 to an I/O station (its silences are not watched: it has no drive watchdog);
        never retried."""
        self._call(
            lambda: self._client.write_coil(address, on, device_id=station),
            f"station {station} write coil 0x{address:04X}",
            retry=False,
        )

    def read_io_bits(self, station: int, address: int, count: int, *, discrete: bool) -> list[bool]:
        """FC02 (``discrete`` inputs) or FC01 (coils) of an I/O station (not watched, as
        ``write_io_coil``); retried once like a register read."""
        read = self._client.read_discrete_inputs if discrete else self._client.read_coils
        reply = self._call(
            lambda: read(address, count=count, device_id=station),
            f"station {station} read {'input' if discrete else 'coil'} 0x{address:04X}",
            retry=True,
        )
        return [bool(b) for b in reply.bits[:count]]

    def echo(self, station: int, value: int) -> int:
        """FC08 sub-code 0000h with two data bytes; returns the echoed value."""
        reply = self._call(
            lambda: self._client.diag_query_data(value.to_bytes(2, "big"), device_id=station),
            f"station {station} echo",
            retry=True,
        )
        message = reply.message
        return message if isinstance(message, int) else int.from_bytes(bytes(message or b""), "big")

    def _call(
        self, request: Callable[[], T], what: str, retry: bool, station: int | None = None
    ) -> T:
        """One transaction; a read (``retry``) gets one more try after a reconnect. The
        station's silence clock restarts when the request goes out."""
        if station is not None:
            self._touch(station)
        try:
            reply: Any = self._transact(request)
        except (ModbusException, OSError, LinkLost) as exc:
            if not retry:
                raise self._lost(what, exc) from None
            self.stats["read_retries"] += 1
            time.sleep(self.backoff_s)
            try:
                reply = self._transact(request)
            except (ModbusException, OSError, LinkLost) as again:
                raise self._lost(what, again) from None
        if reply.isError():
            code = getattr(reply, "exception_code", 0)
            name = EXCEPTION_NAMES.get(code, "unknown")
            raise ExceptionReply(f"{what}: exception {code:02X}h ({name})", code)
        return reply

    def _transact(self, request: Callable[[], T], query_bytes: int = 0) -> T:
        """Send after the T2 gap (over RTU the client waits for it just before its write);
        on any failure close the transport before re-raising.
        ``query_bytes`` (a request without a reply): the transaction ends when that many
        bytes have left on the line, not before."""
        not_before_s = self._last_reply_s + self.t2_s
        if isinstance(self._client, _SerialClient):
            self._client.not_before_s = not_before_s  # waited for at the write itself
        else:
            wait_s = not_before_s - time.monotonic()
            if wait_s > 0:
                time.sleep(wait_s)
        self.stats["requests"] += 1
        sent_s = time.monotonic()
        try:
            if not self._client.connected:
                self.connect()
            reply = request()
        except (ModbusException, OSError, LinkLost):
            self.stats["failures"] += 1
            self.answered = False
            self.close(abort=True)
            raise
        finally:
            sent_s = max(sent_s, getattr(self._client, "sent_s", 0.0))
            self.last_sent_s = sent_s
            # a reply ended when its last bytes were taken from the port (not after decoding)
            ended_s = time.monotonic() if query_bytes else self._reply_taken_s(sent_s)
            self._last_reply_s = max(ended_s, sent_s + query_bytes * self._char_s)
            self._reply_s_total += self._last_reply_s - sent_s
        self.answered = True
        return reply

    def _reply_taken_s(self, sent_s: float) -> float:
        taken_s = getattr(self._client, "received_s", 0.0)
        return taken_s if taken_s > sent_s else time.monotonic()

    @property
    def _char_s(self) -> float:
        return self.endpoint.char_s if isinstance(self.endpoint, SerialEndpoint) else 0.0

    @property
    def last_end_s(self) -> float:
        """When (``time.monotonic``) the last transaction ended on the line: its reply's
        arrival, or a broadcast's last byte."""
        return self._last_reply_s

    def _lost(self, what: str, exc: BaseException) -> LinkLost:
        if isinstance(exc, ModbusIOException):
            why = f"no reply within {self.timeout_s * 1000:.0f} ms"
        elif isinstance(exc, LinkLost):
            why = str(exc)
        else:
            why = _short(exc)
        return LinkLost(f"{what}: no answer from {self.endpoint.describe()} ({why})")


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:120]
