"""The one module that imports pymodbus: a small, strict sync client for TCP and RTU.

pymodbus 3.16.1 defaults to 3 s timeouts with 3 blind retries (one dead drive costs ~12 s, and
a retried write can execute twice), and its sync client leaves the socket open after its
"CLOSING CONNECTION" error. This wrapper therefore uses ``retries=0`` and a short timeout,
retries only reads (idempotent) once after a reconnect with backoff, never retries writes,
closes the transport itself on every failure, and leaves the RTU inter-frame gap T2 between a
reply and the next query. Registers are 16-bit; the profile turns them into items.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ModbusException, ModbusIOException

from drivers.base import DriverError, LinkLost

T = TypeVar("T")

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


class ExceptionReply(DriverError):
    """The drive answered with a Modbus exception (01 FC, 02 address, 03 value)."""

    reason = "modbus_exception"

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


EXCEPTION_NAMES = {1: "function not supported", 2: "bad address", 3: "bad data"}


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
        self._client: ModbusTcpClient | ModbusSerialClient = self._new_client()

    def _new_client(self) -> ModbusTcpClient | ModbusSerialClient:
        ep = self.endpoint
        if isinstance(ep, TcpEndpoint):
            return ModbusTcpClient(ep.host, port=ep.port, timeout=self.timeout_s, retries=0)
        return ModbusSerialClient(
            ep.device,
            baudrate=ep.baud,
            parity=ep.parity,
            stopbits=ep.stopbits,
            bytesize=8,
            timeout=self.timeout_s,
            retries=0,
        )

    def connect(self) -> None:
        """Open the transport, retrying with doubling backoff; LinkLost if it stays closed."""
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
        raise LinkLost(f"cannot open {self.endpoint.describe()}")

    def _prepare_transport(self) -> None:
        """TCP: no Nagle delay (a broadcast gets no reply to flush it). Serial: drop bytes
        left on the line, so that a late reply cannot answer the next query."""
        transport = getattr(self._client, "socket", None)
        if transport is None:
            return
        if isinstance(self.endpoint, SerialEndpoint):
            transport.reset_input_buffer()
            # pymodbus 3.16.1 polls a serial reply every max(4 characters, 1 ms) and needs one
            # unchanged poll to end it: up to 2 ms late at 115200. Poll every 1.5 characters
            # (RTU's t1.5: no gap inside a frame is longer); the frame ends by length and CRC.
            char_s = (1 + 8 + (self.endpoint.parity != "N") + self.endpoint.stopbits) / (
                self.endpoint.baud
            )
            self._client._recv_interval = max(1.5 * char_s, 1e-4)
        else:
            transport.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def close(self) -> None:
        """Close the socket or serial port (pymodbus' own error path does not)."""
        self._client.close()
        transport = getattr(self._client, "socket", None)
        if transport is not None:
            with contextlib.suppress(OSError):
                transport.close()
        self._client = self._new_client()

    def read_registers(self, station: int, address: int, count: int) -> list[int]:
        """FC03; retried once after a reconnect if no answer came."""
        reply = self._call(
            lambda: self._client.read_holding_registers(address, count=count, device_id=station),
            f"station {station} read 0x{address:04X}",
            retry=True,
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
        )

    def broadcast_registers(self, station: int, address: int, values: Sequence[int]) -> None:
        """FC10 to the broadcast station: every drive on the line carries it out, none replies."""

        def request() -> None:
            self._client.write_registers(
                address, list(values), device_id=station, no_response_expected=True
            )

        try:
            self._transact(request)
        except (ModbusException, OSError, LinkLost) as exc:
            raise self._lost(f"broadcast write 0x{address:04X}", exc) from None
        self.stats["broadcasts"] += 1

    def echo(self, station: int, value: int) -> int:
        """FC08 sub-code 0000h with two data bytes; returns the echoed value."""
        reply = self._call(
            lambda: self._client.diag_query_data(value.to_bytes(2, "big"), device_id=station),
            f"station {station} echo",
            retry=True,
        )
        message = reply.message
        return message if isinstance(message, int) else int.from_bytes(bytes(message or b""), "big")

    def _call(self, request: Callable[[], T], what: str, retry: bool) -> T:
        """One transaction; a read (``retry``) gets one more try after a reconnect."""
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

    def _transact(self, request: Callable[[], T]) -> T:
        """Send after the T2 gap; on any failure close the transport before re-raising."""
        self._respect_t2()
        self.stats["requests"] += 1
        try:
            if not self._client.connected:
                self.connect()
            return request()
        except (ModbusException, OSError, LinkLost):
            self.stats["failures"] += 1
            self.close()
            raise
        finally:
            self._last_reply_s = time.monotonic()

    def _lost(self, what: str, exc: BaseException) -> LinkLost:
        if isinstance(exc, ModbusIOException):
            why = f"no reply within {self.timeout_s * 1000:.0f} ms"
        elif isinstance(exc, LinkLost):
            why = str(exc)
        else:
            why = _short(exc)
        return LinkLost(f"{what}: no answer from {self.endpoint.describe()} ({why})")

    def _respect_t2(self) -> None:
        wait = self._last_reply_s + self.t2_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:120]
