"""A servo-drive emulator: three Fuji ALPHA5 Smart drives behind one Modbus TCP or RTU endpoint.

It answers from the profile's facts (see the profile's fact sheet §10): item addressing (one
32-bit item per address, two registers), the drive's function codes and exceptions 01/02/03,
broadcast to station 0 (carried out, no reply), silence for stations it does not serve, the
PA2_95 communication watchdog (CONT9-24 forced OFF), and a servo model per axis that advances
in real time. The Modbus framing (MBAP for TCP, CRC-16 for RTU) is done here rather than with
pymodbus' server, so that one transaction is handled at a time, as on an RS-485 line, and
delayed replies can never be relabelled with a later request's ids (pymodbus 3.16.1 defects 1
and 2 do not arise). Fault injection: reply delay, dropped replies, an exception code, a drive
alarm, a stalled axis, and a disconnect after N requests.
"""

from __future__ import annotations

import math
import socket
import socketserver
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.profile import Binding, DriveProfile
from drivers.servo_model import ServoAxis

FC_READ_COILS = 0x01
FC_READ = 0x03
FC_WRITE_COIL = 0x05
FC_ECHO = 0x08
FC_WRITE_COILS = 0x0F
FC_WRITE = 0x10
FC_READ_WRITE = 0x17
WRITE_FCS = frozenset({FC_WRITE_COIL, FC_WRITE_COILS, FC_WRITE, FC_READ_WRITE})
BROADCAST_FCS = WRITE_FCS

ILLEGAL_FUNCTION = 0x01
ILLEGAL_ADDRESS = 0x02
ILLEGAL_VALUE = 0x03

STATUS_COUNTS = (
    "requests",
    "writes",
    "replies",
    "dropped",
    "exceptions",
    "broadcasts",
    "unknown_station",
    "crc_errors",
    "t2_violations",
    "watchdog_trips",
)
PARAMS_PER_GROUP = 99
PA2_RESPONSE_TIME = 94
PA2_COMM_TIMEOUT = 95
IMMEDIATE_STATUS_DEFAULT = 0x01FF0000  # status HH = 01h (INC), M code HL = FFh
POSITIONING_STATUS_DEFAULT = 0x000001FF  # status LH = 01h (INC), M code LL = FFh


def crc16(data: bytes) -> int:
    """CRC-16/Modbus (polynomial A001h reflected, initial FFFFh); sent low byte first."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def rtu_frame(station: int, pdu: bytes) -> bytes:
    """Station + PDU + CRC (low byte first)."""
    body = bytes([station]) + pdu
    return body + struct.pack("<H", crc16(body))


def char_time_s(baud: int, bits_per_char: int = 11) -> float:
    return bits_per_char / baud


@dataclass(frozen=True)
class Faults:
    """Injected faults. Delay, drop and exception apply once ``after_requests`` have passed."""

    delay_s: float = 0.0
    drop_every: int = 0
    exception_code: int | None = None
    after_requests: int = 0
    alarm_after_s: float | None = None
    stall_station: int | None = None
    fault_station: int = 1
    disconnect_after: int | None = None


@dataclass
class Station:
    """One emulated drive: its CONT word, stored data, alarm state and servo axis."""

    number: int
    axis: ServoAxis
    stored: dict[int, int] = field(default_factory=dict)
    cont: int = 0
    alarm: bool = False
    alarm_fired: bool = False
    servo_on_since_s: float | None = None
    last_query_s: float | None = None
    timed_out: bool = False


class Emulator:
    """The protocol core: ``handle(station, pdu)`` returns the reply PDU, or None for silence."""

    def __init__(
        self,
        binding: Binding,
        faults: Faults | None = None,
        watchdog_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        initial_units: Mapping[int, int] | None = None,
    ) -> None:
        self.profile: DriveProfile = binding.profile
        self.binding = binding
        self.faults = faults or Faults()
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.writes_by_address: Counter[str] = Counter()
        self.disconnected = False
        p = self.profile
        self._pa2 = p.parameter_bases["PA2"]
        self._imm = binding.immediate
        self._items_by_addr = {item.address: item for item in p.items.values()}
        self._param_addrs = {
            base + k for base in p.parameter_bases.values() for k in range(PARAMS_PER_GROUP)
        }
        self._pos_addrs = {
            p.positioning_base + n * p.positioning_stride + k
            for n in range(p.positioning_sets)
            for k in range(6)
        }
        self._free_read = set(range(p.free_read_range[0], p.free_read_range[1] + 1))
        self._free_write = set(range(p.free_write_range[0], p.free_write_range[1] + 1))
        self._imm_addrs = set(self._imm.addresses())
        self._writable = (
            {i.address for i in p.items.values() if i.writable}
            | self._param_addrs
            | self._pos_addrs
            | self._free_write
            | self._imm_addrs
        )
        self._readable = (
            set(self._items_by_addr)
            | self._param_addrs
            | self._pos_addrs
            | self._free_read
            | self._imm_addrs
        )
        self.stations: dict[int, Station] = {}
        for axis in binding.commissioning.axes:
            servo = ServoAxis(binding.commissioning.servo_model, axis.units_per_motor_rev)
            station = Station(axis.station, servo, stored=self._initial_store())
            station.axis.stalled = self.faults.stall_station == axis.station
            station.axis.place((initial_units or {}).get(axis.station, 0))
            self.stations[axis.station] = station
        for station in self.stations.values():
            station.stored[self._pa2 + PA2_COMM_TIMEOUT - 1] = round(watchdog_s * 100)

    def _initial_store(self) -> dict[int, int]:
        p = self.profile
        stored = {self._imm.status_mcode: IMMEDIATE_STATUS_DEFAULT}
        for n in range(p.positioning_sets):
            stored[p.positioning_base + n * p.positioning_stride] = POSITIONING_STATUS_DEFAULT
        return stored

    def now_s(self) -> float:
        return self._clock() - self._t0

    # ------------------------------------------------------------------ requests

    def handle(self, station: int, pdu: bytes) -> bytes | None:
        """Carry out one request as the addressed drive would; None means no reply."""
        with self._lock:
            if self.disconnected:
                return None
            self.counts["requests"] += 1
            n = self.counts["requests"]
            f = self.faults
            if f.disconnect_after is not None and n > f.disconnect_after:
                self.disconnected = True
                return None
            if station != 0 and station not in self.stations:
                self.counts["unknown_station"] += 1
                return None
            fc = pdu[0] if pdu else 0
            if fc in WRITE_FCS:
                self.counts["writes"] += 1
            faulty = n > f.after_requests
            now = self.now_s()
            targets = list(self.stations.values()) if station == 0 else [self.stations[station]]
            for s in targets:
                self._catch_up(s, now)
                s.last_query_s = now
                s.timed_out = False
            if faulty and f.exception_code is not None and station != 0:
                self.counts["exceptions"] += 1
                return bytes([(fc | 0x80) & 0xFF, f.exception_code])
            if station == 0:
                self.counts["broadcasts"] += 1
                if fc in BROADCAST_FCS:
                    for s in targets:
                        self._dispatch(s, pdu)
                return None
            reply = self._dispatch(targets[0], pdu)
            if reply[0] & 0x80:
                self.counts["exceptions"] += 1
            if faulty and f.drop_every and (n - f.after_requests) % f.drop_every == 0:
                self.counts["dropped"] += 1
                return None
            if faulty and f.delay_s > 0:
                time.sleep(f.delay_s)
            self.counts["replies"] += 1
            return reply

    def _dispatch(self, s: Station, pdu: bytes) -> bytes:
        fc = pdu[0] if pdu else 0
        handler = {
            FC_READ: self._fc03,
            FC_WRITE: self._fc10,
            FC_READ_COILS: self._fc01,
            FC_WRITE_COIL: self._fc05,
            FC_WRITE_COILS: self._fc0f,
            FC_ECHO: self._fc08,
            FC_READ_WRITE: self._fc17,
        }.get(fc)
        if handler is None:
            return _exception(fc, ILLEGAL_FUNCTION)
        try:
            return handler(s, pdu)
        except _ModbusException as exc:
            return _exception(fc, exc.code)
        except struct.error:
            return _exception(fc, ILLEGAL_VALUE)

    def _fc03(self, s: Station, pdu: bytes) -> bytes:
        address, count = struct.unpack(">HH", pdu[1:5])
        _check(len(pdu) == 5 and count > 0 and count % 2 == 0, ILLEGAL_VALUE)
        _check(count <= 2 * self.profile.max_items_read, ILLEGAL_VALUE)
        _check(address in self._readable, ILLEGAL_ADDRESS)
        data = b"".join(self._encode(self._read_item(s, address + k)) for k in range(count // 2))
        return bytes([FC_READ, len(data)]) + data

    def _fc10(self, s: Station, pdu: bytes) -> bytes:
        address, count, nbytes = struct.unpack(">HHB", pdu[1:6])
        _check(count > 0 and count % 2 == 0 and nbytes == 2 * count, ILLEGAL_VALUE)
        _check(len(pdu) == 6 + nbytes, ILLEGAL_VALUE)
        addresses = [address + k for k in range(count // 2)]
        slow = any(a in self._param_addrs or a in self._pos_addrs for a in addresses)
        limit = self.profile.max_items_write_params if slow else self.profile.max_items_write
        _check(count <= 2 * limit, ILLEGAL_VALUE)
        _check(all(a in self._writable for a in addresses), ILLEGAL_ADDRESS)
        regs = struct.unpack(f">{count}H", pdu[6 : 6 + nbytes])
        values = self.profile.decode_items(list(regs), signed=False)
        for a, v in zip(addresses, values, strict=True):
            self._validate(a, v)
        for a, v in zip(addresses, values, strict=True):
            self._write_item(s, a, v)
        self.writes_by_address[f"0x{address:04X}"] += 1
        return pdu[:5]

    def _coil_range(self, writable: bool) -> set[int]:
        p = self.profile
        cont = {p.cont_coil_base + n - 1 for n in range(9, 25)}
        if writable:
            return cont
        hw_cont = {p.cont_coil_base + n - 1 for n in range(1, 6)}
        outs = {p.out_coil_base + n - 1 for n in range(1, 22) if not 3 < n < 6}
        return cont | hw_cont | outs

    def _read_coil(self, s: Station, address: int) -> bool:
        p = self.profile
        n_cont = address - p.cont_coil_base + 1
        if 9 <= n_cont <= 24:
            return bool(s.cont >> (n_cont - 9) & 1)
        n_out = address - p.out_coil_base + 1
        if 6 <= n_out <= 21:
            return bool(self._out_word(s) >> (n_out - 6) & 1)
        return False

    def _fc01(self, s: Station, pdu: bytes) -> bytes:
        address, count = struct.unpack(">HH", pdu[1:5])
        _check(len(pdu) == 5 and 1 <= count <= self.profile.max_coils, ILLEGAL_VALUE)
        _check(address in self._coil_range(writable=False), ILLEGAL_ADDRESS)
        bits = 0
        for k in range(count):
            bits |= self._read_coil(s, address + k) << k
        nbytes = math.ceil(count / 8)
        return bytes([FC_READ_COILS, nbytes]) + bits.to_bytes(nbytes, "little")

    def _fc05(self, s: Station, pdu: bytes) -> bytes:
        address, value = struct.unpack(">HH", pdu[1:5])
        _check(address in self._coil_range(writable=True), ILLEGAL_ADDRESS)
        _check(len(pdu) == 5 and value in (0x0000, 0xFF00), ILLEGAL_VALUE)
        bit = 1 << (address - self.profile.cont_coil_base - 8)
        self._set_cont(s, (s.cont | bit) if value else (s.cont & ~bit))
        self.writes_by_address[f"coil:0x{address:04X}"] += 1
        return pdu[:5]

    def _fc0f(self, s: Station, pdu: bytes) -> bytes:
        address, count, nbytes = struct.unpack(">HHB", pdu[1:6])
        _check(1 <= count <= self.profile.max_coils, ILLEGAL_VALUE)
        _check(nbytes == math.ceil(count / 8) and len(pdu) == 6 + nbytes, ILLEGAL_VALUE)
        writable = self._coil_range(writable=True)
        _check(all(address + k in writable for k in range(count)), ILLEGAL_ADDRESS)
        bits = int.from_bytes(pdu[6 : 6 + nbytes], "little")
        cont = s.cont
        for k in range(count):
            mask = 1 << (address + k - self.profile.cont_coil_base - 8)
            cont = (cont | mask) if bits >> k & 1 else (cont & ~mask)
        self._set_cont(s, cont)
        self.writes_by_address[f"coil:0x{address:04X}"] += 1
        return pdu[:5]

    def _fc08(self, s: Station, pdu: bytes) -> bytes:
        _check(len(pdu) == 5, ILLEGAL_VALUE)
        _check(pdu[1:3] == b"\x00\x00", ILLEGAL_FUNCTION)
        return pdu

    def _fc17(self, s: Station, pdu: bytes) -> bytes:
        r_addr, r_count, w_addr, w_count, nbytes = struct.unpack(">HHHHB", pdu[1:10])
        _check(r_count > 0 and r_count % 2 == 0 and r_count <= 32, ILLEGAL_VALUE)
        _check(w_count % 2 == 0 and w_count <= 16 and nbytes == 2 * w_count, ILLEGAL_VALUE)
        _check(len(pdu) == 10 + nbytes, ILLEGAL_VALUE)
        reads = [r_addr + k for k in range(r_count // 2)]
        writes = [w_addr + k for k in range(w_count // 2)]
        _check(all(a in self._free_read for a in reads), ILLEGAL_ADDRESS)
        _check(all(a in self._free_write for a in writes), ILLEGAL_ADDRESS)
        regs = struct.unpack(f">{w_count}H", pdu[10 : 10 + nbytes])
        for a, v in zip(writes, self.profile.decode_items(list(regs), False), strict=True):
            s.stored[a] = v
        if writes:
            self.writes_by_address[f"0x{w_addr:04X}"] += 1
        data = b"".join(self._encode(s.stored.get(a, 0)) for a in reads)
        return bytes([FC_READ_WRITE, len(data)]) + data

    # ------------------------------------------------------------------ data items

    def _encode(self, raw: int) -> bytes:
        return struct.pack(">2H", *self.profile.encode_item(raw & 0xFFFFFFFF, signed=False))

    def _read_item(self, s: Station, address: int) -> int:
        item = self._items_by_addr.get(address)
        if item is None:
            return s.stored.get(address, 0)
        axis = s.axis
        monitors = {
            "comm_cont": s.cont,
            "comm_out": self._out_word(s),
            "feedback_position": axis.feedback_units,
            "command_position": axis.command_position_units,
            "position_deviation": axis.deviation_units,
            "feedback_speed": round(axis.velocity_units_s * 60 / axis.units_per_motor_rev),
            "command_speed": round(axis.velocity_units_s * 60 / axis.units_per_motor_rev),
            "dc_link_voltage_max": 300,
            "dc_link_voltage_min": 300,
        }
        return monitors.get(item.name, 0)

    def _validate(self, address: int, raw: int) -> None:
        signed = raw - 2**32 if raw & 0x80000000 else raw
        if address == self.profile.item("comm_cont").address:
            _check(raw <= 0xFFFF, ILLEGAL_VALUE)
        elif address == self._imm.position:
            _check(abs(signed) <= 2_000_000_000, ILLEGAL_VALUE)
        elif address in (self._imm.accel_time, self._imm.decel_time):
            _check(raw <= 999_999, ILLEGAL_VALUE)
        elif address == self._pa2 + PA2_COMM_TIMEOUT - 1:
            _check(raw <= 999, ILLEGAL_VALUE)
        elif address == self._pa2 + PA2_RESPONSE_TIME - 1:
            _check(raw <= 100, ILLEGAL_VALUE)

    def _write_item(self, s: Station, address: int, raw: int) -> None:
        if address == self.profile.item("comm_cont").address:
            self._set_cont(s, raw)
        else:
            s.stored[address] = raw

    def _out_word(self, s: Station) -> int:
        sig = self.binding.signals
        ready = s.axis.servo_on and not s.alarm
        states = {
            "ready": ready,
            "in_position": ready and s.axis.in_position,
            "alarm": s.alarm,
        }
        word = 0
        for role, on in states.items():
            if on == sig[role].active_high:
                word |= sig[role].mask
        return word

    def _set_cont(self, s: Station, cont: int) -> None:
        """Apply a new CONT word: edges of alarm reset and START, the level of servo ON."""
        sig = self.binding.signals
        old, s.cont = s.cont, cont
        rising = cont & ~old
        if rising & sig["alarm_reset"].mask and s.alarm:
            s.alarm = False
        want_on = bool(cont & sig["servo_on"].mask) and not s.alarm
        if want_on and not s.axis.servo_on and s.servo_on_since_s is None:
            s.servo_on_since_s = self.now_s()
        if want_on != s.axis.servo_on:
            s.axis.set_servo(want_on)
        if rising & sig["start"].mask and s.axis.servo_on:
            self._start(s)

    def _start(self, s: Station) -> None:
        imm = self._imm
        status = s.stored.get(imm.status_mcode, IMMEDIATE_STATUS_DEFAULT) >> 24 & 0xFF
        raw = s.stored.get(imm.position, 0)
        position = raw - 2**32 if raw & 0x80000000 else raw
        speed_rpm = s.stored.get(imm.speed, 0) / 100.0
        s.axis.set_profile(speed_rpm, s.stored.get(imm.accel_time, 0) / 10_000.0)
        target = s.axis.target_units + position if status & 1 else position
        s.axis.start(target)

    def _catch_up(self, s: Station, now: float) -> None:
        """Advance a station to ``now``, firing the watchdog and the injected alarm on time."""
        events: list[tuple[float, str]] = []
        watchdog_s = s.stored.get(self._pa2 + PA2_COMM_TIMEOUT - 1, 0) / 100.0
        silent = s.last_query_s is not None and now - s.last_query_s > watchdog_s
        if watchdog_s > 0 and silent and s.cont and not s.timed_out:
            assert s.last_query_s is not None
            events.append((s.last_query_s + watchdog_s, "watchdog"))
        f = self.faults
        if (
            f.alarm_after_s is not None
            and s.number == f.fault_station
            and s.servo_on_since_s is not None
            and not s.alarm_fired
            and now >= s.servo_on_since_s + f.alarm_after_s
        ):
            events.append((s.servo_on_since_s + f.alarm_after_s, "alarm"))
        for t, kind in sorted(events):
            s.axis.advance(t)
            if kind == "watchdog":
                self.counts["watchdog_trips"] += 1
                s.timed_out = True
                self._set_cont(s, 0)
            else:
                s.alarm = s.alarm_fired = True
                s.axis.set_servo(False)
        s.axis.advance(now)

    def status(self) -> dict[str, Any]:
        """Counts and each axis's state (positions in drive units), for tests and scripts."""
        with self._lock:
            now = self.now_s()
            stations = {}
            for number, s in self.stations.items():
                self._catch_up(s, now)
                stations[str(number)] = {
                    "feedback_units": s.axis.feedback_units,
                    "command_units": s.axis.command_position_units,
                    "target_units": round(s.axis.target_units),
                    "deviation_units": s.axis.deviation_units,
                    "servo_on": s.axis.servo_on,
                    "alarm": s.alarm,
                    "cont": s.cont,
                }
            return {
                **{k: self.counts[k] for k in STATUS_COUNTS},
                "writes_by_address": dict(self.writes_by_address),
                "disconnected": self.disconnected,
                "time_s": now,
                "stations": stations,
            }

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counts[key] += n

    def response_delay_s(self, station: int) -> float:
        """PA2_94 (0.01 s units) of the station: the drive's configured reply delay."""
        s = self.stations.get(station)
        return 0.0 if s is None else s.stored.get(self._pa2 + PA2_RESPONSE_TIME - 1, 0) / 100.0


class _ModbusException(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _check(ok: bool, code: int) -> None:
    if not ok:
        raise _ModbusException(code)


def _exception(fc: int, code: int) -> bytes:
    return bytes([(fc | 0x80) & 0xFF, code])


# ---------------------------------------------------------------------- transports


class TcpServer:
    """Modbus TCP (MBAP framing) on a loopback port, one thread per connection."""

    def __init__(self, emulator: Emulator, host: str = "127.0.0.1", port: int = 5020) -> None:
        self.emulator = emulator
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                outer._serve(self.request)

        class Server(socketserver.ThreadingTCPServer):
            allow_reuse_address = True
            daemon_threads = True

        self._server = Server((host, port), Handler)
        self.host, self.port = self._server.server_address[:2]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    def _serve(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with sock:
            while not self.emulator.disconnected:
                header = _recv_exact(sock, 7)
                if header is None:
                    return
                tid, pid, length, unit = struct.unpack(">HHHB", header)
                pdu = _recv_exact(sock, length - 1) if length > 1 else b""
                if pdu is None:
                    return
                reply = self.emulator.handle(unit, pdu)
                if reply is None:
                    continue
                try:
                    sock.sendall(struct.pack(">HHHB", tid, pid, len(reply) + 1, unit) + reply)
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


def request_length(buf: bytes) -> int | None:
    """Length of the RTU request frame at the start of ``buf``, or None if not yet known."""
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc in (0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08):
        return 8
    if fc in (0x0F, 0x10):
        return 9 + buf[6] if len(buf) >= 7 else None
    if fc == 0x17:
        return 13 + buf[10] if len(buf) >= 11 else None
    return None


class RtuServer:
    """Modbus RTU on a serial device (a real port or one end of a socat pty pair).

    Frames are delimited by length (known function codes) or by silence; a bad CRC is dropped
    without a reply. The reply waits max(PA2_94, T0 = 3.5 character times). A query that comes
    sooner than T2 after the previous reply is counted in ``t2_violations`` (a pty delivers
    bytes at once, so the reply's end is taken as the moment it was handed to the port).
    """

    def __init__(
        self,
        emulator: Emulator,
        device: str,
        baud: int = 38400,
        parity: str = "N",
        stopbits: int = 1,
    ) -> None:
        import serial

        self.emulator = emulator
        self.baud = baud
        self._t2_s = emulator.profile.t2_s(baud)
        self._gap_s = max(3.5 * char_time_s(baud), 0.002)
        self._port = serial.Serial(
            device, baudrate=baud, parity=parity, stopbits=stopbits, timeout=self._gap_s
        )
        self._running = True
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> RtuServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self._port.close()

    def _loop(self) -> None:
        buf = b""
        first_byte_s = last_byte_s = reply_end_s = 0.0
        while self._running:
            try:
                chunk = self._port.read(max(1, self._port.in_waiting))
            except Exception:
                return
            now = time.monotonic()
            if chunk:
                if not buf:
                    first_byte_s = now
                buf += chunk
                last_byte_s = now
            while buf:
                need = request_length(buf)
                if need is not None and len(buf) >= need:
                    frame, buf = buf[:need], buf[need:]
                elif not chunk and now - last_byte_s >= self._gap_s:
                    frame, buf = buf, b""
                else:
                    break
                if first_byte_s - reply_end_s < self._t2_s:
                    self.emulator.count("t2_violations")
                reply_end_s = self._answer(frame) or reply_end_s
                first_byte_s = now

    def _answer(self, frame: bytes) -> float | None:
        if len(frame) < 4 or crc16(frame[:-2]) != struct.unpack("<H", frame[-2:])[0]:
            self.emulator.count("crc_errors")
            return None
        station = frame[0]
        reply = self.emulator.handle(station, frame[1:-2])
        if reply is None:
            return None
        time.sleep(max(self.emulator.response_delay_s(station), 3.5 * char_time_s(self.baud)))
        sent_s = time.monotonic()  # before writing: a descheduled thread must not look late
        self._port.write(rtu_frame(station, reply))
        self._port.flush()
        return sent_s
