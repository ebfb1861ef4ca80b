"""The drive model: three emulated Fuji ALPHA5 Smart stations answering Modbus PDUs.

It answers from the profile's facts (fact sheet §10): item addressing (one 32-bit item per
address, two registers), the drive's function codes and exceptions 01/02/03, broadcast to
station 0 (carried out, no reply), silence for stations it does not serve, the PA2_95
communication watchdog (CONT9-24 forced OFF), the immediate-value and positioning-data areas
(split and batch form) and a servo model per axis that runs the latched move's trapezoidal
profile in real time. ``reply_delay_s`` gives the drive's T1 for a request. Only accepted
writes count as writes. Fault injection: reply delay, dropped replies, an exception code, a
drive alarm, a stalled axis, a disconnect after N requests, and another client's CONT = 0
landing at the worst instant (right after a read of the station's OUT word). Each station
counts its servo-ON edges.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from drivers.emulator.areas import (
    IMMEDIATE_STATUS_DEFAULT,
    POSITIONING_STATUS_DEFAULT,
    SET_FIELDS,
    batch_to_set,
    immediate_move,
    positioning_move,
    set_to_batch,
    signed32,
    valid_set_item,
)
from drivers.emulator.framing import char_time_s
from drivers.emulator.gripper import gripper_station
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
    "too_long",
    "bad_mbap",
    "coalesced",
    "t2_violations",
    "watchdog_trips",
)
PARAMS_PER_GROUP = 99
PA2_RESPONSE_TIME = 94
PA2_COMM_TIMEOUT = 95
REFERENCE_BAUD = 38400
REFERENCE_BITS = 11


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
    # this station's CONT word is cleared once, just after a reply to a read of its OUT word
    # (once ``after_requests`` have passed): another client's CONT = 0 between the run's read
    # and its next write, deterministically
    cont_off_after_read: int | None = None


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
    servo_on_edges: int = 0


class Emulator:
    """The protocol core: ``handle(station, pdu)`` returns the reply PDU, or None for silence.

    ``t0_min_s`` is the drive's shortest reply delay at 38400 baud (the profile's 2.5 ms by
    default); at other rates it is 3 character times plus the same processing time."""

    def __init__(
        self,
        binding: Binding,
        faults: Faults | None = None,
        watchdog_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        initial_units: Mapping[int, int] | None = None,
        t0_min_s: float | None = None,
        trace: bool = False,
    ) -> None:
        self.profile: DriveProfile = binding.profile
        self.binding = binding
        self.faults = faults or Faults()
        self.t0_min_s = self.profile.t0_min_s_at_38400 if t0_min_s is None else t0_min_s
        self._clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.writes_by_address: Counter[str] = Counter()
        self.disconnected = False
        # with ``trace``: (time, every axis's motor position in units) at each request, all
        # axes at one instant: the emulated arm's true path, for tests and benchmarks
        self.trace: list[tuple[float, tuple[float, ...]]] | None = [] if trace else None
        p = self.profile
        self._pa2 = p.parameter_bases["PA2"]
        self._imm = binding.immediate
        self._items_by_addr = {item.address: item for item in p.items.values()}
        self._param_addrs = {
            base + k for base in p.parameter_bases.values() for k in range(PARAMS_PER_GROUP)
        }
        self._set_bases = [
            p.positioning_base + n * p.positioning_stride for n in range(p.positioning_sets)
        ]
        self._pos_addrs = {base + k for base in self._set_bases for k in range(SET_FIELDS)}
        self._batch = range(
            p.positioning_batch_base, p.positioning_batch_base + len(self._set_bases)
        )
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
        self.gripper = gripper_station(binding.commissioning)

    def _initial_store(self) -> dict[int, int]:
        stored = {self._imm.status_mcode: IMMEDIATE_STATUS_DEFAULT}
        for base in self._set_bases:
            stored[base] = POSITIONING_STATUS_DEFAULT
            stored[base + 3] = 1  # speed 0.01 r/min, the manual's default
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
            if self.gripper is not None and station == self.gripper.binding.station:
                reply = self.gripper.handle(pdu, self.now_s())
                self.counts["exceptions" if reply[0] & 0x80 else "replies"] += 1
                if reply[0] == FC_WRITE_COIL:
                    self._count_write(FC_WRITE_COIL, pdu)
                return reply
            if station != 0 and station not in self.stations:
                self.counts["unknown_station"] += 1
                return None
            fc = pdu[0] if pdu else 0
            faulty = n > f.after_requests
            now = self.now_s()
            targets = list(self.stations.values()) if station == 0 else [self.stations[station]]
            for s in targets:
                self._catch_up(s, now)
                s.last_query_s = now
                s.timed_out = False
            if self.trace is not None:
                self._record(now)
            if faulty and f.exception_code is not None and station != 0:
                self.counts["exceptions"] += 1
                return bytes([(fc | 0x80) & 0xFF, f.exception_code])
            if station == 0:
                self.counts["broadcasts"] += 1
                if fc in BROADCAST_FCS:
                    replies = [self._dispatch(s, pdu) for s in targets]
                    if not any(r[0] & 0x80 for r in replies):
                        self._count_write(fc, pdu)
                return None
            reply = self._dispatch(targets[0], pdu)
            if reply[0] & 0x80:
                self.counts["exceptions"] += 1
            elif fc in WRITE_FCS:
                self._count_write(fc, pdu)
            elif faulty and station == f.cont_off_after_read and self._reads_out_word(pdu):
                self._set_cont(targets[0], 0)
                self.faults = replace(f, cont_off_after_read=None)
            if faulty and f.drop_every and (n - f.after_requests) % f.drop_every == 0:
                self.counts["dropped"] += 1
                return None
            if faulty and f.delay_s > 0:
                time.sleep(f.delay_s)
            self.counts["replies"] += 1
            return reply

    def _reads_out_word(self, pdu: bytes) -> bool:
        if len(pdu) != 5 or pdu[0] != FC_READ:
            return False
        address, count = struct.unpack(">HH", pdu[1:5])
        return address <= self.profile.item("comm_out").address < address + count // 2

    def _count_write(self, fc: int, pdu: bytes) -> None:
        self.counts["writes"] += 1
        address = struct.unpack(">H", pdu[1:3])[0]
        if fc == FC_READ_WRITE:
            address = struct.unpack(">H", pdu[5:7])[0]
        prefix = "coil:" if fc in (FC_WRITE_COIL, FC_WRITE_COILS) else ""
        self.writes_by_address[f"{prefix}0x{address:04X}"] += 1

    def reply_delay_s(self, station: int, pdu: bytes, baud: int, bits: int = 11) -> float:
        """T1: max(PA2_94, T0 = 3 characters + processing); for an FC10 write of n parameters
        or positioning data sets, the manual's worst case (n + 2) × 10 ms."""
        processing_s = self.t0_min_s - 3 * char_time_s(REFERENCE_BAUD, REFERENCE_BITS)
        t0_s = 3 * char_time_s(baud, bits) + max(processing_s, 0.0)
        s = self.stations.get(station)
        pa2_94_s = 0.0 if s is None else s.stored.get(self._pa2 + PA2_RESPONSE_TIME - 1, 0) / 100
        slow = self.slow_write_count(pdu)
        p = self.profile
        slow_s = (slow + p.slow_write_t1_base_sets) * p.slow_write_t1_s_per_set if slow else 0.0
        return max(pa2_94_s, t0_s, slow_s)

    def slow_write_count(self, pdu: bytes) -> int:
        """n of an FC10 write to parameters or positioning data (0 for anything else)."""
        if len(pdu) < 6 or pdu[0] != FC_WRITE:
            return 0
        address, count = struct.unpack(">HH", pdu[1:5])
        if address in self._batch:
            return count // self.profile.positioning_batch_registers
        addresses = [address + k for k in range(count // 2)]
        params = sum(a in self._param_addrs for a in addresses)
        sets = {
            (a - self.profile.positioning_base) // self.profile.positioning_stride
            for a in addresses
            if a in self._pos_addrs
        }
        return params + len(sets)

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

    def _batch_sets(self, address: int, count: int) -> range:
        """The set indices (0-based) of a batch request; checks count and range."""
        per_set = self.profile.positioning_batch_registers
        sets = count // per_set
        _check(count > 0 and count % per_set == 0, ILLEGAL_VALUE)
        _check(sets <= self.profile.max_sets_positioning, ILLEGAL_VALUE)
        first = address - self._batch.start
        _check(first + sets <= len(self._set_bases), ILLEGAL_ADDRESS)
        return range(first, first + sets)

    def _fc03(self, s: Station, pdu: bytes) -> bytes:
        address, count = struct.unpack(">HH", pdu[1:5])
        _check(len(pdu) == 5, ILLEGAL_VALUE)
        if address in self._batch:
            records = [
                set_to_batch([s.stored.get(self._set_bases[n] + k, 0) for k in range(SET_FIELDS)])
                for n in self._batch_sets(address, count)
            ]
            data = b"".join(records)
            return bytes([FC_READ, len(data)]) + data
        _check(count > 0 and count % 2 == 0, ILLEGAL_VALUE)
        _check(count <= 2 * self.profile.max_items_read, ILLEGAL_VALUE)
        _check(address in self._readable, ILLEGAL_ADDRESS)
        data = b"".join(self._encode(self._read_item(s, address + k)) for k in range(count // 2))
        return bytes([FC_READ, len(data)]) + data

    def _fc10(self, s: Station, pdu: bytes) -> bytes:
        address, count, nbytes = struct.unpack(">HHB", pdu[1:6])
        _check(nbytes == 2 * count and len(pdu) == 6 + nbytes, ILLEGAL_VALUE)
        if address in self._batch:
            sets = self._batch_sets(address, count)
            size = 2 * self.profile.positioning_batch_registers
            records = [pdu[6 + k * size : 6 + (k + 1) * size] for k in range(len(sets))]
            items = [batch_to_set(r) for r in records]
            for values in items:
                for k, raw in enumerate(values):
                    _check(valid_set_item(k, raw), ILLEGAL_VALUE)
            for n, values in zip(sets, items, strict=True):
                for k, raw in enumerate(values):
                    s.stored[self._set_bases[n] + k] = raw
            return pdu[:5]
        _check(count > 0 and count % 2 == 0, ILLEGAL_VALUE)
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
        speed_rpm = round(axis.velocity_units_s * 60 / axis.units_per_motor_rev)
        monitors = {
            "comm_cont": s.cont,
            "comm_out": self._out_word(s),
            "feedback_position": axis.feedback_units,
            "command_position": axis.command_position_units,
            "position_deviation": axis.deviation_units,
            "feedback_speed": speed_rpm,
            "command_speed": speed_rpm,
            "dc_link_voltage_max": 300,
            "dc_link_voltage_min": 300,
        }
        return monitors.get(item.name, 0)

    def _validate(self, address: int, raw: int) -> None:
        if address == self.profile.item("comm_cont").address:
            _check(raw <= 0xFFFF, ILLEGAL_VALUE)
        elif address == self._imm.position:
            _check(abs(signed32(raw)) <= 2_000_000_000, ILLEGAL_VALUE)
        elif address in (self._imm.accel_time, self._imm.decel_time):
            _check(raw <= 999_999, ILLEGAL_VALUE)
        elif address in self._pos_addrs:
            offset = (address - self.profile.positioning_base) % self.profile.positioning_stride
            _check(valid_set_item(offset, raw), ILLEGAL_VALUE)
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
            s.servo_on_edges += want_on
            s.axis.set_servo(want_on)
        if rising & sig["start"].mask and s.axis.servo_on:
            self._start(s)

    def selected_set(self, cont: int) -> int:
        """The positioning data set the AD0.. bits select (0 = immediate value)."""
        return sum(1 << k for k, n in enumerate(self.binding.data_select) if cont >> (n - 9) & 1)

    def _start(self, s: Station) -> None:
        """A START edge: latch the selected move (immediate value or set n) and run it."""
        n = self.selected_set(s.cont)
        if n == 0:
            move = immediate_move(s.stored, self._imm)
        elif n <= len(self._set_bases):
            move = positioning_move(s.stored, self._set_bases[n - 1])
        else:
            return
        s.axis.set_profile(move.speed_rpm, move.accel_time_s, move.decel_time_s)
        base = s.axis.target_units if move.incremental else 0.0
        s.axis.start(base + move.position_units)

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
                    "servo_on_edges": s.servo_on_edges,
                }
            return {
                **{k: self.counts[k] for k in STATUS_COUNTS},
                "writes_by_address": dict(self.writes_by_address),
                "disconnected": self.disconnected,
                "time_s": now,
                "stations": stations,
                "gripper": None if self.gripper is None else self.gripper.state(now),
            }

    def _record(self, now: float) -> None:
        for s in self.stations.values():
            s.axis.advance(now)
        assert self.trace is not None
        self.trace.append((now, tuple(s.axis.motor_units for s in self.stations.values())))

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counts[key] += n


class _ModbusException(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _check(ok: bool, code: int) -> None:
    if not ok:
        raise _ModbusException(code)


def _exception(fc: int, code: int) -> bytes:
    return bytes([(fc | 0x80) & 0xFF, code])
