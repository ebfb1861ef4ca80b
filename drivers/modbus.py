"""``ModbusDriver``: three servo drives, one station per axis, over Modbus RTU or TCP.

Lifecycle on the drives:

- ``configure``: connect, FC08 echo check per station, read feedback (no writes).
- ``activate``: only with ``armed=True`` (otherwise ``NotArmed`` and nothing is sent; an
  unarmed driver is a read-only monitor: ``configure`` + ``read``). Refuses with
  ``ConfigurationError`` while a signal or address is only the profile's guess. In phases
  across the stations, so that every watchdog is fed: the watchdog time (PA2_95, if
  commissioned) and the immediate-value data (ABS, speed, accel) of all axes with CONT = 0,
  alarm reset of each, servo ON of each, then it waits for ready; a timeout names the first
  station that went longer than its watchdog without a query.
- ``write``: streams the targets: per axis START OFF, immediate-value position, START ON
  (the rising edge makes the drive take the new target). With ``start_by_broadcast`` (only
  for a line that carries nothing but these drives) the two START writes go to station 0
  once for all axes: 5 instead of 9 writes per cycle. Servo ON is written once, at
  activation: after it, START (and the servo stop's START) goes through its own CONT coil
  (FC05 on CONTn = 0200h + n − 1, profile §4.5), never through the CONT word, so a drive that
  another client or its watchdog switched off stays off and the next read sees it lose ready
  (a stop naming the station). A START is only written on a reading younger than half the
  watchdog (``ReadingsStale`` otherwise): the arm was not watched meanwhile.
- ``read``: per axis feedback/command position and deviation (1006h..1008h) and the OUT word
  (ready, in-position, alarm), every cycle; alarm, lost ready and a deviation above
  ``max_following_error_deg`` raise. On RTU the cycle is bus-aware (``drivers.modbus_cycle``):
  feedback of every axis each cycle, the full reading and OUT word of one axis in turn.
- ``mode="segment"`` (``drivers.modbus_segments``): each straight segment of the trajectory
  given to ``plan_motion`` runs as one synchronised move of the drives' own profile.
- ``deactivate``: servo stop (a moving arm gets its measured position as an absolute target,
  a settled one keeps its own), wait for the motors to catch up (polling every ``POLL_S``),
  then servo OFF. The hold goes only to drives that answer with servo ON, ready and no
  alarm, through the START coil: a stop never turns a drive on or starts a dropped one.
  Servo OFF is retried, sent only while the link answers (a dead link gets read probes,
  never queued writes), and ``ServoOffFailed`` says which drive did not confirm it. Any
  ``DriverError`` during a cycle triggers the same safe stop at once; after it the driver
  sends nothing more.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers import modbus_cycle
from drivers.base import (
    CommandRejected,
    ConfigurationError,
    DriveAlarm,
    Driver,
    DriverError,
    FollowingErrorExceeded,
    JointCommand,
    JointState,
    Lifecycle,
    LifecycleError,
    LinkLost,
    NotArmed,
)
from drivers.bus_timing import CyclePlan, DriveTiming, LineFormat, cycle_s
from drivers.modbus_link import ModbusLink, SerialEndpoint, TcpEndpoint
from drivers.modbus_segments import AxisMove, SegmentRunner, make_runner
from drivers.profile import AxisScale, Binding, load_binding

ECHO_BASE = 0x5A00
IMMEDIATE_STATUS_ABS = 0x00FF0000  # status HH = 0 (bit0 = 0: ABS), M code HL = FFh (none)
SPEED_MARGIN = 1.2
VELOCITY_SLACK = 1.5
SETTLED_DEVIATION_UNITS = 1
STALE_READING_S = 0.25  # without a commissioned watchdog
POLL_S = 0.01  # the stop sequence's and activation's polling pace (bus replies come first)
SERVO_OFF_TRIES = 3
READ_QUERY_BYTES = 8  # an FC03 query: station, FC, address, count, CRC


class ReadingsStale(DriverError):
    """The last reading is too old to write a CONT word on (a drive may have dropped since)."""

    reason = "stale_readings"


class ServoOffFailed(DriverError):
    """A drive did not confirm servo OFF after the retries; the message says which and why."""

    reason = "servo_off_failed"


@dataclass(frozen=True)
class AxisReading:
    """One axis's feedback in drive units and its OUT word."""

    feedback_units: int
    command_units: int
    deviation_units: int
    out_word: int


@dataclass
class ModbusDriver(Driver):
    """Position streaming to Fuji ALPHA5 Smart drives (or the emulator) through the profile."""

    profile: Path | None = None
    commissioning: Path | str | None = None  # a file, or "emulator" for the built-in one
    host: str | None = None
    port: int = 5020
    serial: str | None = None
    baud: int = 38400
    parity: str | None = None
    stopbits: int | None = None
    armed: bool = False
    timeout_s: float = 0.1
    max_following_error_deg: float = 5.0
    ready_timeout_s: float = 1.0
    hold_time_s: float = 0.2
    start_by_broadcast: bool | None = None  # None: as the commissioning record says
    mode: str = "stream"  # or "segment": whole moves per trajectory segment
    kind: str = field(default="modbus", init=False)
    bus_plan: CyclePlan | None = field(default=None, init=False)
    measured_cycle_s: float | None = field(default=None, init=False)
    segment_bound_deg: np.ndarray | None = field(default=None, init=False)
    _reads: modbus_cycle.ReadSchedule | None = field(default=None, init=False)
    _segments: SegmentRunner | None = field(default=None, init=False)
    _read_started_s: float = field(default=0.0, init=False)
    _sample_s: list[float] = field(default_factory=list, init=False)
    binding: Binding = field(init=False)
    link: ModbusLink | None = field(default=None, init=False)
    stopped_by: DriverError | None = field(default=None, init=False)
    servo_off_failure: str | None = field(default=None, init=False)
    _last_command_rad: np.ndarray | None = field(default=None, init=False)
    _last_command_s: float = field(default=0.0, init=False)
    _last_readings: list[AxisReading] = field(default_factory=list, init=False)
    _last_read_s: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        if (self.host is None) == (self.serial is None):
            raise ConfigurationError(
                "modbus driver: give exactly one of host (TCP) or serial (RTU)"
            )
        if not 0.001 <= self.timeout_s <= 2.0:
            raise ConfigurationError(f"modbus driver: timeout_s {self.timeout_s} not in [0.001, 2]")
        self.binding = load_binding(self.profile, self.commissioning)
        p = self.binding.profile
        if self.parity is None:
            self.parity = p.parity
        if self.stopbits is None:
            self.stopbits = p.stopbits
        if self.parity not in ("N", "E", "O") or self.stopbits not in (1, 2):
            raise ConfigurationError(
                f"modbus driver: parity {self.parity!r} (N, E, O) / stopbits {self.stopbits} (1, 2)"
            )
        if self.serial is not None and self.baud not in p.baudrates:
            allowed = ", ".join(map(str, p.baudrates))
            raise ConfigurationError(f"modbus driver: baud {self.baud} not one of {allowed}")
        n_axes = len(self.binding.commissioning.axes)
        if n_axes != len(self.joint_names):
            raise ConfigurationError(
                f"{self.binding.commissioning.path}: axes: {n_axes} axes for "
                f"{len(self.joint_names)} joints {', '.join(self.joint_names)}"
            )
        if self.mode not in modbus_cycle.MODES:
            raise ConfigurationError(f"modbus driver: mode {self.mode!r} (stream, segment)")
        if self.serial is not None:
            self.bus_plan = modbus_cycle.plan(
                self.mode, n_axes, self._line, self._drive_timing, self._broadcast_start
            )

    @property
    def _line(self) -> LineFormat:
        assert self.parity is not None and self.stopbits is not None
        return LineFormat(self.baud, self.parity, self.stopbits)

    @property
    def _drive_timing(self) -> DriveTiming:
        p = self.binding.profile
        return DriveTiming(
            p.t0_min_s_at_38400,
            p.t2_s(self.baud),
            slow_write_s_per_set=p.slow_write_t1_s_per_set,
            slow_write_base_sets=p.slow_write_t1_base_sets,
        )

    @property
    def axes(self) -> tuple[AxisScale, ...]:
        return self.binding.commissioning.axes

    @property
    def _last_feedback_units(self) -> list[int]:
        return [r.feedback_units for r in self._last_readings]

    def endpoint(self) -> TcpEndpoint | SerialEndpoint:
        if self.host is not None:
            return TcpEndpoint(self.host, self.port)
        assert self.serial is not None and self.parity is not None and self.stopbits is not None
        return SerialEndpoint(self.serial, self.baud, self.parity, self.stopbits)

    # ------------------------------------------------------------------ lifecycle hooks

    def _on_configure(self) -> None:
        rtu = self.serial is not None
        t2_s = self.binding.profile.t2_s(self.baud) if rtu else 0.0
        self.link = ModbusLink(self.endpoint(), timeout_s=self.timeout_s, t2_s=t2_s)
        self.stopped_by = None
        try:
            self.link.connect()
            for axis in self.axes:
                sent = ECHO_BASE + axis.station
                got = self.link.echo(axis.station, sent)
                if got != sent:
                    raise LinkLost(
                        f"{axis.name} (station {axis.station}): echo {got:04X}h != {sent:04X}h"
                    )
            t0 = time.perf_counter()
            self._read_all()
            per_read_s = (time.perf_counter() - t0) / (2 * len(self.axes))
            self.measured_cycle_s = per_read_s * self._stream_transactions
        except DriverError:
            self.link.close()
            raise

    def _on_activate(self) -> None:
        if not self.armed:
            raise NotArmed(
                "modbus driver not armed: it only reads (configure + read); nothing was sent — "
                "arm it (--arm) to switch the servos on"
            )
        self.binding.require_motion_ready()
        self.stopped_by = None
        self.servo_off_failure = None
        self._last_command_rad = None
        self._segments = None
        bus_aware = self.serial is not None or self.mode == "segment"  # segment: dated reads
        self._reads = modbus_cycle.ReadSchedule(len(self.axes)) if bus_aware else None
        try:
            self._activate_all()
        except DriverError as exc:
            self._safe_stop(exc)
            if self.servo_off_failure is not None:
                raise ServoOffFailed(f"{exc}; {self.servo_off_failure}") from exc
            raise

    def _on_read(self, time_s: float, period_s: float) -> JointState:
        self._read_started_s = time.monotonic()
        try:
            active = self.state is Lifecycle.ACTIVE
            readings = self._read_cycle() if active and self._reads else self._read_all()
            if active:
                self._supervise(readings)
        except DriverError as exc:
            if self.state is Lifecycle.ACTIVE:
                self._safe_stop(exc)
            raise
        deg = [a.to_deg(r.feedback_units) for a, r in zip(self.axes, readings, strict=True)]
        dev = [a.span_to_deg(r.deviation_units) for a, r in zip(self.axes, readings, strict=True)]
        in_pos = self.binding.signals["in_position"]
        position_rad = np.radians(deg)
        sampled_s = None
        if self._segments is not None and self._sample_s:
            command_rad = np.radians(
                [a.to_deg(r.command_units) for a, r in zip(self.axes, readings, strict=True)]
            )
            position_rad, sampled_s = self._segments.align_rad(
                position_rad, command_rad, self._sample_s
            )
        sampled_s = self._read_started_s if sampled_s is None else sampled_s
        on_profile_s = None
        if self._segments is not None:
            on_profile_s = self._segments.trajectory_time_s(sampled_s)
        return JointState(
            trajectory_time_s=on_profile_s,
            position_rad=position_rad,
            stamp_s=time_s,
            sampled_after_s=sampled_s - self._read_started_s,
            following_error_rad=np.radians(dev),
            in_position=all(in_pos.is_on(r.out_word) for r in readings),
        )

    def _on_write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        self._check_not_stopped()
        q = np.asarray(command.position_rad, dtype=float)
        self._check_speed(q, time_s, period_s)
        imm = self.binding.immediate.position
        targets = [axis.to_units(math.degrees(a)) for axis, a in zip(self.axes, q, strict=True)]
        try:
            if self._segments is not None:
                if command.trajectory_time_s is None:
                    raise CommandRejected("segment mode: a command without its trajectory time")
                elapsed_s = time.monotonic() - self._read_started_s  # since this cycle's read
                now_tau_s = command.trajectory_time_s - period_s + elapsed_s
                self._check_fresh()  # a START would re-energise a drive that dropped out
                commands = [r.command_units for r in self._last_readings]
                self._segments.on_write(now_tau_s, period_s, self._segments.arrived(commands))
            elif self._broadcast_start:
                self._check_fresh()
                self._broadcast_start_coil(False)
                for axis, units in zip(self.axes, targets, strict=True):
                    self._write_item(axis.station, imm, units, signed=True)
                self._check_fresh()
                self._broadcast_start_coil(True)
            else:
                for axis, units in zip(self.axes, targets, strict=True):
                    self._check_fresh()
                    self._write_start_coil(axis.station, False)
                    self._write_item(axis.station, imm, units, signed=True)
                    self._check_fresh()
                    self._write_start_coil(axis.station, True)
        except DriverError as exc:
            self._safe_stop(exc)
            raise
        self._last_command_rad = q
        self._last_command_s = time_s

    def plan_motion(self, trajectory: object) -> None:
        """Segment mode: cut the trajectory into moves and upload the first (stream: nothing)."""
        if self.mode != "segment":
            return
        self._check_not_stopped()
        skew_s = 0.0
        if not self._broadcast_start and self.serial is not None:
            start = modbus_cycle.start_transactions(len(self.axes), broadcast=False)
            skew_s = cycle_s(start[: len(self.axes) - 1], self._line, self._drive_timing)
        runner, self.segment_bound_deg = make_runner(
            trajectory,  # type: ignore[arg-type]
            self.binding,
            self._write_move,
            self._start_all,
            skew_s,
        )
        try:
            runner.preload()
        except DriverError as exc:
            self._safe_stop(exc)
            raise
        self._segments = runner

    def preferred_rate_hz(self) -> float | None:
        return None if self.bus_plan is None else self.bus_plan.rate_hz

    def suggested_mode(self) -> str:
        """Segment on a link slower than ``STREAM_MAX_CYCLE_S`` per streamed cycle (an RTU
        bus by its computed time, TCP by the time measured at ``configure``), else stream."""
        if self.serial is not None:
            line, drive = self._line, self._drive_timing
            writes = modbus_cycle.write_transactions(
                "stream", len(self.axes), self._broadcast_start, line, drive
            )
            reads = modbus_cycle.read_transactions(len(self.axes))
            cycle = cycle_s(reads + writes, line, drive)
        else:
            cycle = self.measured_cycle_s or 0.0
        return "segment" if cycle > modbus_cycle.STREAM_MAX_CYCLE_S else "stream"

    def response_s(self) -> float | None:
        """One streamed cycle's link time (the RTU bus time, or the TCP time measured at
        ``configure``) plus the drive's ramp (the commissioned immediate-value acceleration
        time): how long the arm may trail a set-point after the cycle that wrote it."""
        bus_s = self.bus_plan.bus_s if self.bus_plan is not None else self.measured_cycle_s
        if bus_s is None:
            return None
        return bus_s + self.binding.commissioning.accel_time_ms / 1000.0

    def max_unwatched_s(self) -> float:
        """Half the drives' communication watchdog (PA2_95, commissioned; else
        ``STALE_READING_S``): the drive itself takes a master silent for the whole watchdog
        as lost, and no START is written on a reading older than this."""
        c = self.binding.commissioning
        return STALE_READING_S if c.watchdog_timeout_s is None else c.watchdog_timeout_s / 2

    def link_note(self) -> str | None:
        parts = []
        if self.bus_plan is not None:
            parts.append(self.bus_plan.describe())
        elif self.measured_cycle_s is not None:
            parts.append(
                f"tcp {self.host}:{self.port}: {len(self.axes)} axes, "
                f"{self.measured_cycle_s * 1e3:.1f} ms per streamed cycle (measured)"
            )
        parts.append(f"mode {self.mode}")
        return "; ".join(parts)

    @property
    def _stream_transactions(self) -> int:
        n = len(self.axes)
        return 2 * n + (n + 2 if self._broadcast_start else 3 * n)

    def _write_move(self, move: AxisMove) -> None:
        """One axis's next move into its immediate-value data (one FC10 if contiguous)."""
        imm = self.binding.immediate
        p = self.binding.profile
        addresses = (imm.position, imm.speed, imm.accel_time, imm.decel_time)
        values = (
            (move.target_units, True),
            (move.speed_raw, False),
            (move.ramp_raw, False),
            (move.ramp_raw, False),
        )
        if addresses == tuple(range(addresses[0], addresses[0] + len(addresses))):
            regs = [r for value, signed in values for r in p.encode_item(value, signed)]
            self._link().write_registers(move.station, addresses[0], regs)
            return
        for address, (value, signed) in zip(addresses, values, strict=True):
            self._write_item(move.station, address, value, signed)

    def _start_all(self) -> float:
        """A START edge on every axis through the START coil (broadcast, or station by
        station); START ends OFF. Returns the estimated instant the drives took it: the edge's
        frame complete on the line (its last byte, then the silence that ends it)."""
        if self._broadcast_start:
            self._broadcast_start_coil(True)
            started_s = self._link().last_end_s + (self._line.gap_s if self.serial else 0.0)
            self._broadcast_start_coil(False)
            return started_s
        for axis in self.axes:
            self._write_start_coil(axis.station, True)
        started_s = time.monotonic()
        for axis in self.axes:
            self._write_start_coil(axis.station, False)
        return started_s

    def _read_cycle(self) -> list[AxisReading]:
        """Bus-aware read: every axis's feedback, back to back (the three samples as close in
        time as the bus allows), then the OUT word of the axis whose full reading this cycle
        took (of every axis once segment mode's last move has ended). Keeps the estimated
        instant each axis was sampled in ``_sample_s``."""
        assert self._reads is not None
        k = self._reads.next_status_axis()
        p = self.binding.profile
        first = p.item("feedback_position").address
        # once the last move has ended, every axis's status each cycle: arrival is seen at once
        settling = self._segments is not None and self._segments.finished(time.monotonic())
        full = [i == k or not self._last_readings or settling for i in range(len(self.axes))]
        self._sample_s = []
        registers = []
        for axis, whole in zip(self.axes, full, strict=True):
            regs, sampled_s = self._sampled_read(axis.station, first, 6 if whole else 4)
            registers.append(regs)
            self._sample_s.append(sampled_s)
        readings = []
        for i, (axis, whole, regs) in enumerate(zip(self.axes, full, registers, strict=True)):
            if whole:
                fb, cmd, dev = p.decode_items(regs, signed=True)
                out_regs = self._link().read_registers(axis.station, p.item("comm_out").address, 2)
                (out,) = p.decode_items(out_regs, False)
                readings.append(AxisReading(fb, cmd, dev, out))
            else:
                fb, cmd = p.decode_items(regs, True)
                last = self._last_readings[i]
                readings.append(AxisReading(fb, cmd, last.deviation_units, last.out_word))
        self._last_readings = readings
        self._last_read_s = time.monotonic()
        return readings

    def _sampled_read(self, station: int, address: int, count: int) -> tuple[list[int], float]:
        """FC03, and the instant the drive sampled the data. RTU: when the query's frame was
        complete on the line for the drive (sent, after the link's T2 gap, by the request that was
        answered, a retry's if it took one; its 8 bytes at the line's character time, then the
        3.5 characters of silence that end it). TCP (no line times): the middle of the
        transaction."""
        link = self._link()
        regs = link.read_registers(station, address, count)
        if self.serial is None:
            return regs, 0.5 * (link.last_sent_s + link.last_end_s)
        line = self._line
        return regs, link.last_sent_s + READ_QUERY_BYTES * line.char_s + line.gap_s

    def _on_deactivate(self) -> None:
        """Servo stop, then OFF: a settled arm keeps its target, a moving one holds where it
        is; servo OFF waits (up to ``hold_time_s``, polling every ``POLL_S``) until the motors
        have caught up. Raises ``ServoOffFailed`` if a drive did not confirm servo OFF."""
        if self.stopped_by is None:
            if not self._settled(self._last_readings):
                self._hold_all()
            deadline = time.monotonic() + self.hold_time_s
            while time.monotonic() < deadline:
                try:
                    if self._settled(self._read_all(), SETTLED_DEVIATION_UNITS):
                        break
                except DriverError:
                    break
                time.sleep(POLL_S)
            self._servo_off_all()
        if self.servo_off_failure is not None:
            raise ServoOffFailed(self.servo_off_failure)

    def _settled(self, readings: list[AxisReading], max_deviation_units: int | None = None) -> bool:
        in_pos = self.binding.signals["in_position"]
        return bool(readings) and all(
            in_pos.is_on(r.out_word)
            and (max_deviation_units is None or abs(r.deviation_units) <= max_deviation_units)
            for r in readings
        )

    def _on_cleanup(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None

    # ------------------------------------------------------------------ steps

    @property
    def _cont(self) -> int:
        return self.binding.profile.item("comm_cont").address

    def _link(self) -> ModbusLink:
        if self.link is None:
            raise LinkLost("modbus driver: not connected")
        return self.link

    def _write_item(self, station: int, address: int, value: int, signed: bool) -> None:
        regs = self.binding.profile.encode_item(value, signed)
        self._link().write_registers(station, address, regs)

    @property
    def _start_coil(self) -> int:
        """The START signal's own coil: CONTn is coil 0200h + n − 1 (profile §4.5, confirmed)."""
        return self.binding.profile.cont_coil_base + self.binding.signals["start"].number - 1

    def _write_start_coil(self, station: int, on: bool) -> None:
        self._link().write_coil(station, self._start_coil, on)

    def _broadcast_start_coil(self, on: bool) -> None:
        self._link().broadcast_coil(self.binding.profile.broadcast_station, self._start_coil, on)

    @property
    def _broadcast_start(self) -> bool:
        if self.start_by_broadcast is None:
            return self.binding.commissioning.start_by_broadcast
        return self.start_by_broadcast

    def _read_axis(self, axis: AxisScale) -> AxisReading:
        p = self.binding.profile
        link = self._link()
        first = p.item("feedback_position").address
        fb, cmd, dev = p.decode_items(link.read_registers(axis.station, first, 6), signed=True)
        (out,) = p.decode_items(
            link.read_registers(axis.station, p.item("comm_out").address, 2), False
        )
        return AxisReading(fb, cmd, dev, out)

    def _read_all(self) -> list[AxisReading]:
        readings = [self._read_axis(axis) for axis in self.axes]
        self._last_readings = readings
        self._last_read_s = time.monotonic()
        return readings

    def _check_fresh(self) -> None:
        """Refuse to START on readings older than half the drives' watchdog: the arm went
        unwatched meanwhile (a paused process, a stalled link)."""
        limit_s = self.max_unwatched_s()
        age_s = time.monotonic() - self._last_read_s
        if age_s > limit_s:
            raise ReadingsStale(
                f"last reading {age_s:.2f} s old, over {limit_s:.2f} s (half the drives' "
                "watchdog): not starting a move on an arm that went unwatched"
            )

    def _supervise(self, readings: list[AxisReading]) -> None:
        sig = self.binding.signals
        for axis, r in zip(self.axes, readings, strict=True):
            where = f"{axis.name} (station {axis.station})"
            if sig["alarm"].is_on(r.out_word):
                raise DriveAlarm(f"{where}: drive alarm (OUT{sig['alarm'].number})")
            if not sig["ready"].is_on(r.out_word):
                raise DriveAlarm(
                    f"{where}: drive no longer ready (servo dropped: watchdog or alarm)"
                )
            error_deg = abs(axis.span_to_deg(r.deviation_units))
            if error_deg > self.max_following_error_deg:
                raise FollowingErrorExceeded(
                    f"{where}: following error {error_deg:.3f}° over the limit "
                    f"{self.max_following_error_deg:.3f}°"
                )

    def _check_speed(self, q: np.ndarray, time_s: float, period_s: float) -> None:
        """Refuse a step faster than the joint's speed limit (with slack for timing jitter)."""
        if self._last_command_rad is not None:
            elapsed_s = time_s - self._last_command_s
            dt = elapsed_s if elapsed_s > 0 else period_s
            step = np.abs(q - self._last_command_rad)
            allowed = VELOCITY_SLACK * self.limits.max_velocity_rad_s * dt + 1e-6
            reference = "previous command"
        else:
            measured_deg = [
                a.to_deg(u) for a, u in zip(self.axes, self._last_feedback_units, strict=True)
            ]
            step = np.abs(q - np.radians(measured_deg))
            allowed = np.full(len(q), math.radians(self.max_following_error_deg))
            reference = "measured position"
        if np.any(step > allowed):
            j = int(np.argmax(step - allowed))
            raise CommandRejected(
                f"{self.joint_names[j]}: command jumps {math.degrees(step[j]):.3f}° from the "
                f"{reference}, allowed {math.degrees(allowed[j]):.3f}°"
            )

    def _activate_all(self) -> None:
        """In phases across the stations, so that none waits on the others with its CONT word
        set (its watchdog counts only then): the data of every axis with CONT = 0 (watchdog
        time, immediate value: ABS, hold here, the joint's speed limit with a margin), the
        alarm-reset pulse of each, servo ON of each back to back, then reading every station
        in turn until all are ready."""
        c = self.binding.commissioning
        sig = self.binding.signals
        imm = self.binding.immediate
        readings = self._read_all()
        speeds_deg_s = np.degrees(self.limits.max_velocity_rad_s)
        accel = round(c.accel_time_ms * 10)
        for axis, reading, speed in zip(self.axes, readings, speeds_deg_s, strict=True):
            st = axis.station
            if c.watchdog_timeout_s is not None and c.watchdog_address is not None:
                self._write_item(st, c.watchdog_address, round(c.watchdog_timeout_s * 100), False)
            rpm = min(axis.rpm_for(float(speed)) * SPEED_MARGIN, c.max_motor_speed_rpm)
            values = {
                imm.status_mcode: (IMMEDIATE_STATUS_ABS, False),
                imm.position: (reading.feedback_units, True),
                imm.speed: (round(rpm * 100), False),
                imm.accel_time: (accel, False),
                imm.decel_time: (accel, False),
            }
            for address, (value, signed) in values.items():
                self._write_item(st, address, value, signed)
        for axis in self.axes:
            self._write_item(axis.station, self._cont, sig["alarm_reset"].mask, False)
            self._write_item(axis.station, self._cont, 0, False)
        self._link().reset_gaps(c.watchdog_timeout_s)
        for axis in self.axes:
            self._write_item(axis.station, self._cont, sig["servo_on"].mask, False)
        self._wait_ready()

    def _wait_ready(self) -> None:
        sig = self.binding.signals
        deadline = time.monotonic() + self.ready_timeout_s
        while True:
            readings = self._read_all()
            for axis, r in zip(self.axes, readings, strict=True):
                if sig["alarm"].is_on(r.out_word):
                    raise DriveAlarm(f"{axis.name} (station {axis.station}): alarm at servo ON")
            if all(sig["ready"].is_on(r.out_word) for r in readings):
                return
            if time.monotonic() > deadline:
                raise DriveAlarm(
                    f"drives not ready {self.ready_timeout_s:.2f} s after servo ON"
                    + self._watchdog_cause()
                )
            time.sleep(POLL_S)

    def _watchdog_cause(self) -> str:
        """The first station that went longer without a query than its watchdog allows."""
        link = self._link()
        silence = link.silence_over_limit()
        if silence is None:
            return ""
        station, gap_s = silence
        name = next(a.name for a in self.axes if a.station == station)
        return (
            f": {name} (station {station}) went {gap_s:.2f} s without a query, over its watchdog "
            f"{self.binding.commissioning.watchdog_timeout_s:.2f} s (PA2_95; a reply takes "
            f"{link.mean_reply_s() * 1000:.0f} ms)"
        )

    def _live_stations(self) -> set[int]:
        """Stations that answer now with servo ON in their CONT word, ready and no alarm: the
        only ones a servo stop may write a target and a START to."""
        sig = self.binding.signals
        p = self.binding.profile
        live = set()
        for axis in self.axes:
            try:
                (cont,) = p.decode_items(
                    self._link().read_registers(axis.station, self._cont, 2), False
                )
                reading = self._read_axis(axis)
            except DriverError:
                continue
            if (
                cont & sig["servo_on"].mask
                and sig["ready"].is_on(reading.out_word)
                and not sig["alarm"].is_on(reading.out_word)
            ):
                live.add(axis.station)
        return live

    def _hold_all(self) -> None:
        """Servo stop: each live axis (``_live_stations``) gets its measured position as an
        absolute target (ABS status rewritten, in case another client changed it) and a START
        edge through the START coil (servo ON is not rewritten: a drive that drops meanwhile
        stays off); a dropped or alarmed drive gets nothing here: a stop never turns a drive
        on or starts one."""
        imm = self.binding.immediate
        live = self._live_stations()
        for axis, units in zip(self.axes, self._last_feedback_units, strict=True):
            if axis.station not in live:
                continue
            try:
                self._write_start_coil(axis.station, False)
                self._write_item(axis.station, imm.status_mcode, IMMEDIATE_STATUS_ABS, False)
                self._write_item(axis.station, imm.position, units, True)
                self._write_start_coil(axis.station, True)
            except DriverError:
                continue

    def _servo_off_all(self) -> None:
        """Servo OFF on every axis, retried up to ``SERVO_OFF_TRIES`` times at the bus's pace.

        A write is only sent while the link answers: after a request went unanswered, a read
        probes the station first, and a station that does not answer gets no write (it would
        only wait in the line and act late, after the run; the drive's watchdog stops it).
        What failed is kept in ``servo_off_failure`` (one line) and raised by ``deactivate``."""
        unconfirmed: list[str] = []
        last_error = ""
        for axis in self.axes:
            state = ""
            for attempt in range(SERVO_OFF_TRIES):
                if attempt:
                    time.sleep(POLL_S)
                try:
                    if not self._link().answered:
                        self._read_axis(axis)
                except LinkLost as exc:
                    last_error, state = str(exc), "no answer, nothing sent"
                    break
                except DriverError as exc:
                    last_error = str(exc)
                try:
                    self._write_item(axis.station, self._cont, 0, False)
                    state = ""
                    break
                except DriverError as exc:
                    last_error = str(exc)
                    state = f"refused {attempt + 1} times"
            if state:
                unconfirmed.append(f"{axis.name} (station {axis.station}) {state}")
        if unconfirmed:
            watchdog = self.binding.commissioning.watchdog_timeout_s
            backstop = (
                ""
                if watchdog is None
                else f"; only the drives' watchdog ({watchdog:.2f} s) stops those"
            )
            self.servo_off_failure = (
                "servo OFF not confirmed: "
                + ", ".join(unconfirmed)
                + f" (last: {last_error}){backstop}"
            )

    def _safe_stop(self, cause: DriverError) -> None:
        """Best effort after a failure: hold, then servo OFF; afterwards nothing is sent."""
        if self.stopped_by is not None:
            return
        if self.link is not None:
            self.link.reconnect_attempts = 0  # one try per request now: stop fast
        if not isinstance(cause, LinkLost):
            self._hold_all()
        self._servo_off_all()
        self.stopped_by = cause

    def _check_not_stopped(self) -> None:
        if self.stopped_by is not None:
            cause = self.stopped_by
            raise LifecycleError(f"stopped after {cause.reason}: {cause}; nothing more is sent")
