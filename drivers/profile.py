"""Drive profiles and commissioning records: the register map and the scale, as plain data.

A *profile* (``drivers/profiles/fuji-alpha5-smart.toml``) describes a drive model: item
addresses, word order, signedness, timing, and the signal bits it *proposes*, each with a
confidence mark. A *commissioning* record describes one installation: which CONT/OUT bit
carries servo ON, START, alarm reset, ready, in-position and alarm, the immediate-value
addresses, and per axis the station and the scale from joint degrees to drive units. Anything
the profile marks unconfirmed must come from the commissioning record before motion
(``Binding.require_motion_ready``). Load errors are one line naming the file and the field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from drivers.base import ConfigurationError

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
POSITION_LIMIT_UNITS = 2_000_000_000

CONT_FIRST = 9
CONT_LAST = 24
OUT_FIRST = 6
OUT_LAST = 21

# the drive's encoder resolution for the arrival tolerance: the profile's "believed 20 bits"
# (fuji-alpha5-smart.md, homing and absolute encoder: not confirmed); commissioning
# [motion] encoder_pulses_per_rev sets it
DRIVE_PULSES_PER_REV_GUESS = 1 << 20
COMMAND_READOUTS = ("nearest", "truncated")
MOTION_ROLES = ("servo_on", "start", "alarm_reset", "ready", "in_position", "alarm")
CONT_ROLES = ("servo_on", "start", "alarm_reset")
IMMEDIATE_FIELDS = ("status_mcode", "position", "speed", "accel_time", "decel_time")


def builtin_profile_path() -> Path:
    """The team's Fuji ALPHA5 Smart profile shipped as package data."""
    return Path(str(resources.files("drivers") / "profiles" / "fuji-alpha5-smart.toml"))


def emulator_commissioning_path() -> Path:
    """The commissioning record that matches the servo emulator."""
    return Path(str(resources.files("drivers") / "profiles" / "emulator-commissioning.toml"))


@dataclass(frozen=True)
class Item:
    """One 32-bit data item (two registers) at an item address."""

    name: str
    address: int
    writable: bool
    signed: bool
    scale: float
    unit: str


@dataclass(frozen=True)
class Signal:
    """A signal role on one communication CONT (input) or OUT (output) bit."""

    role: str
    kind: str  # "cont" or "out"
    number: int
    active_high: bool = True
    confirmed: bool = False

    @property
    def bit(self) -> int:
        """Bit position in the 0000h (CONT9 = bit 0) or 0100h (OUT6 = bit 0) word."""
        return self.number - (CONT_FIRST if self.kind == "cont" else OUT_FIRST)

    @property
    def mask(self) -> int:
        return 1 << self.bit

    def is_on(self, word: int) -> bool:
        """The signal's logical state in a CONT/OUT word, honouring its polarity."""
        return bool(word & self.mask) == self.active_high


@dataclass(frozen=True)
class ImmediateValue:
    """Addresses of the immediate-value data (status+M code, position, speed, accel, decel)."""

    status_mcode: int
    position: int
    speed: int
    accel_time: int
    decel_time: int
    confirmed: bool

    def addresses(self) -> tuple[int, ...]:
        return (self.status_mcode, self.position, self.speed, self.accel_time, self.decel_time)


@dataclass(frozen=True)
class DriveProfile:
    """A drive model's Modbus facts, as loaded from a profile TOML."""

    path: Path
    family: str
    stations: range
    broadcast_station: int
    baudrates: tuple[int, ...]
    baudrate: int
    parity: str
    stopbits: int
    high_word_first: bool
    max_items_read: int
    max_items_write: int
    max_items_write_params: int
    max_coils: int
    items: dict[str, Item]
    immediate: ImmediateValue
    signals: dict[str, Signal]
    cont_coil_base: int
    out_coil_base: int
    parameter_bases: dict[str, int]
    positioning_base: int
    positioning_stride: int
    positioning_sets: int
    positioning_batch_base: int
    positioning_batch_registers: int
    max_sets_positioning: int
    data_select: tuple[int, ...]
    free_read_range: tuple[int, int]
    free_write_range: tuple[int, int]
    timeout_s: float
    t2_s_by_baud: dict[int, float]
    t0_min_s_at_38400: float
    slow_write_t1_s_per_set: float
    slow_write_t1_base_sets: int

    def item(self, name: str) -> Item:
        try:
            return self.items[name]
        except KeyError:
            raise ConfigurationError(f"{self.path}: [items.{name}] missing") from None

    def t2_s(self, baud: int) -> float:
        """Inter-frame gap the master must leave after a reply (the closest listed baud rate)."""
        nearest = min(self.t2_s_by_baud, key=lambda b: abs(b - baud))
        return self.t2_s_by_baud[nearest]

    def encode_item(self, value: int, signed: bool) -> list[int]:
        """One 32-bit item to two registers, in the profile's word order."""
        lo, hi = (INT32_MIN, INT32_MAX) if signed else (0, 2**32 - 1)
        if not lo <= value <= hi:
            raise ValueError(f"{value} does not fit a {'signed' if signed else 'unsigned'} item")
        raw = value & 0xFFFFFFFF
        words = [raw >> 16, raw & 0xFFFF]
        return words if self.high_word_first else words[::-1]

    def decode_items(self, registers: list[int], signed: bool) -> list[int]:
        """Pairs of registers to 32-bit items, in the profile's word order."""
        if len(registers) % 2:
            raise ValueError(f"odd register count {len(registers)}")
        out = []
        for k in range(0, len(registers), 2):
            hi, lo = registers[k], registers[k + 1]
            if not self.high_word_first:
                hi, lo = lo, hi
            raw = (hi << 16) | lo
            out.append(raw - 2**32 if signed and raw & 0x80000000 else raw)
        return out


@dataclass(frozen=True)
class AxisScale:
    """One axis: its station and the scale joint degrees <-> drive units."""

    name: str
    station: int
    gear_ratio: float
    units_per_motor_rev: int
    sign: int
    zero_units: int

    @property
    def units_per_deg(self) -> float:
        return self.gear_ratio * self.units_per_motor_rev / 360.0

    def to_units(self, angle_deg: float) -> int:
        units = self.zero_units + self.sign * round(angle_deg * self.units_per_deg)
        if abs(units) > POSITION_LIMIT_UNITS:
            raise ValueError(f"{self.name}: {angle_deg:.3f}° is {units} units, beyond ±2e9")
        return units

    def to_deg(self, units: float) -> float:
        return self.sign * (units - self.zero_units) / self.units_per_deg

    def span_to_deg(self, units: int) -> float:
        """A position difference (e.g. the deviation item) in degrees, sign included."""
        return self.sign * units / self.units_per_deg

    def rpm_for(self, speed_deg_s: float) -> float:
        """Motor speed in r/min that moves the joint at ``speed_deg_s``."""
        return abs(speed_deg_s) / 360.0 * self.gear_ratio * 60.0


@dataclass(frozen=True)
class ServoModelParams:
    """The emulator's per-axis servo model (not facts about the real motor)."""

    max_speed_rpm: float = 3000.0
    max_accel_rpm_s: float = 60000.0
    lag_time_constant_s: float = 0.01
    encoder_pulses_per_rev: int = 1 << 20
    in_position_width_units: int = 20
    # how the emulated drive reports its command position: "nearest" (the target's units
    # exactly), or "truncated" (the target held in whole encoder pulses, reported in units
    # truncated toward zero: a drive that rounds otherwise, off its target by a unit)
    command_readout: str = "nearest"


@dataclass(frozen=True)
class Commissioning:
    """One installation's bindings and scale, as loaded from a commissioning TOML."""

    path: Path | None
    axes: tuple[AxisScale, ...]
    signals: dict[str, Signal]
    immediate: ImmediateValue | None
    max_motor_speed_rpm: float
    accel_time_ms: float
    deviation_in_units: bool
    start_by_broadcast: bool
    watchdog_timeout_s: float | None
    watchdog_address: int | None
    servo_model: ServoModelParams
    data_select: tuple[int, ...] | None = None
    encoder_pulses_per_rev: int = DRIVE_PULSES_PER_REV_GUESS  # the drive's (a guess)

    def arrival_tolerance_units(self, axis: AxisScale) -> int:
        """How far a drive's reported command position may sit from a target it has reached,
        in units: the drive holds its command in whole encoder pulses behind the electronic
        gear and reports it in units, so a rounding rule other than the driver's (truncation
        instead of rounding, at either conversion) leaves it off by the pulses one unit spans
        (whole ones) plus one unit."""
        return 1 + axis.units_per_motor_rev // self.encoder_pulses_per_rev


@dataclass(frozen=True)
class Binding:
    """The profile with the commissioning record applied: what the driver actually uses."""

    profile: DriveProfile
    commissioning: Commissioning
    signals: dict[str, Signal]
    immediate: ImmediateValue

    @property
    def data_select(self) -> tuple[int, ...]:
        """CONT numbers of AD0.. (positioning data set select; all OFF = immediate value)."""
        chosen = self.commissioning.data_select
        return self.profile.data_select if chosen is None else chosen

    def unbound(self) -> list[str]:
        """Roles and data that are still unconfirmed guesses from the profile."""
        missing = [role for role in MOTION_ROLES if not self.signals[role].confirmed]
        if not self.immediate.confirmed:
            missing.append("immediate_value addresses")
        return missing

    def require_motion_ready(self) -> None:
        """Refuse motion while any signal or address is only the profile's guess."""
        missing = self.unbound()
        if missing:
            where = self.commissioning.path or "no commissioning file given"
            raise ConfigurationError(
                f"refusing motion: unconfirmed in profile {self.profile.path.name} and not bound "
                f"by commissioning ({where}): {', '.join(missing)}"
            )


class _Fields:
    """Typed access to a TOML table with one-line errors naming the file and the field."""

    def __init__(self, path: Path | None, table: dict[str, Any], prefix: str) -> None:
        self.path, self.table, self.prefix = path, table, prefix

    def _fail(self, key: str, what: str) -> ConfigurationError:
        return ConfigurationError(f"{self.path}: {self.prefix}{key}: {what}")

    def sub(self, key: str, required: bool = True) -> _Fields:
        value = self.table.get(key, None if required else {})
        if not isinstance(value, dict):
            raise self._fail(key, "missing table" if value is None else "must be a table")
        return _Fields(self.path, value, f"{self.prefix}{key}.")

    def has(self, key: str) -> bool:
        return key in self.table

    def int(self, key: str, lo: int, hi: int, default: int | None = None) -> int:
        value = self.table.get(key, default)
        if value is None:
            raise self._fail(key, f"missing (an integer in [{lo}, {hi}])")
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self._fail(key, f"{value!r} is not an integer in [{lo}, {hi}]")
        return value

    def float(self, key: str, lo: float, hi: float, default: float | None = None) -> float:
        value = self.table.get(key, default)
        if value is None:
            raise self._fail(key, f"missing (a number in [{lo}, {hi}])")
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok or not math.isfinite(value) or not lo <= value <= hi:
            raise self._fail(key, f"{value!r} is not a number in [{lo}, {hi}]")
        return float(value)

    def str(self, key: str, allowed: tuple[str, ...], default: str | None = None) -> str:
        value = self.table.get(key, default)
        if value not in allowed:
            raise self._fail(key, f"{value!r} is not one of {', '.join(allowed)}")
        return str(value)

    def bool(self, key: str, default: bool) -> bool:
        value = self.table.get(key, default)
        if not isinstance(value, bool):
            raise self._fail(key, f"{value!r} is not true or false")
        return value


def _read_toml(path: Path, what: str) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigurationError(f"{what} file not found: {path}") from None
    except OSError as exc:  # a folder, no permission...
        raise ConfigurationError(f"{what} file {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: not valid TOML: {exc}") from None


def _signal(fields: _Fields, role: str, confirmed: bool) -> Signal:
    spec = fields.sub(role)
    kinds = [k for k in ("cont", "out") if spec.has(k)]
    if len(kinds) != 1:
        raise ConfigurationError(
            f"{fields.path}: {fields.prefix}{role}: give exactly one of cont, out"
        )
    kind = kinds[0]
    expected = "cont" if role in CONT_ROLES else "out"
    if kind != expected:
        raise ConfigurationError(
            f"{fields.path}: {fields.prefix}{role}: must be a {expected.upper()} signal, not {kind}"
        )
    lo, hi = (CONT_FIRST, CONT_LAST) if kind == "cont" else (OUT_FIRST, OUT_LAST)
    number = spec.int(kind, lo, hi)
    active = spec.str("active", ("high", "low"), "high")
    return Signal(role, kind, number, active_high=active == "high", confirmed=confirmed)


def _immediate(fields: _Fields, confirmed: bool) -> ImmediateValue:
    addr = {name: fields.int(name, 0, 0xFFFF) for name in IMMEDIATE_FIELDS}
    return ImmediateValue(**addr, confirmed=confirmed)


def load_profile(path: Path | None = None) -> DriveProfile:
    """Load and validate a drive profile TOML (the built-in Fuji profile by default)."""
    path = Path(path) if path is not None else builtin_profile_path()
    top = _Fields(path, _read_toml(path, "profile"), "")
    meta, bus, serial = top.sub("meta"), top.sub("bus"), top.sub("serial")
    addressing, timing, coils = top.sub("addressing"), top.sub("timing"), top.sub("coils")
    if (
        addressing.str("unit", ("item",)) != "item"
        or addressing.int("registers_per_item", 2, 2) != 2
    ):
        raise ConfigurationError(f"{path}: addressing: only item addressing is supported")
    station_min = bus.int("station_min", 1, 247)
    station_max = bus.int("station_max", station_min, 247)
    baudrates = tuple(serial.table.get("baudrates_supported", []))
    if not baudrates or not all(isinstance(b, int) and b > 0 for b in baudrates):
        raise ConfigurationError(f"{path}: serial.baudrates_supported: a list of positive integers")

    items = {}
    for name, table in top.sub("items").table.items():
        f = _Fields(path, table, f"items.{name}.")
        items[name] = Item(
            name=name,
            address=f.int("address", 0, 0xFFFF),
            writable=f.str("access", ("r", "rw")) == "rw",
            signed=f.bool("signed", False),
            scale=f.float("scale", -1e9, 1e9, 1.0),
            unit=str(table.get("unit", "")),
        )
    for required in ("comm_cont", "comm_out", "feedback_position", "position_deviation"):
        if required not in items:
            raise ConfigurationError(f"{path}: items.{required}: missing")

    sig = top.sub("signals")
    sig_confirmed = sig.bool("confirmed", False)
    signals = {role: _signal(sig, role, sig_confirmed) for role in MOTION_ROLES}
    imm = top.sub("immediate_value")
    params = top.sub("parameters")
    pos = top.sub("positioning_data")
    free = top.sub("free_data")
    t2 = timing.sub("t2_ms")
    try:
        t2_s_by_baud = {int(b): t2.float(b, 0.0, 1000.0) / 1000.0 for b in t2.table}
    except ValueError:
        raise ConfigurationError(f"{path}: timing.t2_ms: keys must be baud rates") from None

    def pair(f: _Fields, key: str) -> tuple[int, int]:
        value = f.table.get(key)
        if not (
            isinstance(value, list) and len(value) == 2 and all(isinstance(v, int) for v in value)
        ):
            raise ConfigurationError(f"{path}: {f.prefix}{key}: must be [first, last] addresses")
        return value[0], value[1]

    return DriveProfile(
        path=path,
        family=str(meta.table.get("family", "")),
        stations=range(station_min, station_max + 1),
        broadcast_station=bus.int("broadcast_station", 0, 0, 0),
        baudrates=baudrates,
        baudrate=serial.int("baudrate", 1200, 1_000_000),
        parity=serial.str("parity", ("N", "E", "O")),
        stopbits=serial.int("stopbits", 1, 2),
        high_word_first=addressing.str("word_order", ("high_first", "low_first")) == "high_first",
        max_items_read=addressing.int("max_items_read", 1, 62),
        max_items_write=addressing.int("max_items_write", 1, 61),
        max_items_write_params=addressing.int("max_items_write_params", 1, 61),
        max_coils=top.sub("function_codes").int("max_coils_per_request", 1, 2000),
        items=items,
        immediate=_immediate(imm, imm.bool("confirmed", False)),
        signals=signals,
        cont_coil_base=coils.int("cont_base", 0, 0xFFFF),
        out_coil_base=coils.int("out_base", 0, 0xFFFF),
        parameter_bases={
            "PA1": params.int("pa1_base", 0, 0xFFFF),
            "PA2": params.int("pa2_base", 0, 0xFFFF),
            "PA3": params.int("pa3_base", 0, 0xFFFF),
        },
        positioning_base=pos.int("divided_base", 0, 0xFFFF),
        positioning_stride=pos.int("divided_stride", 1, 0x100),
        positioning_sets=pos.int("sets", 1, 255),
        positioning_batch_base=pos.int("batch_base", 0, 0xFFFF),
        positioning_batch_registers=pos.int("batch_registers_per_set", 2, 60),
        max_sets_positioning=addressing.int("max_sets_positioning", 1, 15),
        data_select=_cont_list(sig, "data_select"),
        free_read_range=pair(free, "read_range"),
        free_write_range=pair(free, "write_range"),
        timeout_s=timing.float("timeout_ms", 1.0, 10_000.0) / 1000.0,
        t2_s_by_baud=t2_s_by_baud,
        t0_min_s_at_38400=timing.float("t0_min_ms_at_38400", 0.0, 1000.0) / 1000.0,
        slow_write_t1_s_per_set=timing.float("param_write_t1_ms_per_set", 0.0, 1000.0) / 1000.0,
        slow_write_t1_base_sets=timing.int("param_write_t1_ms_base_sets", 0, 100),
    )


def _cont_list(fields: _Fields, key: str) -> tuple[int, ...]:
    """A ``{ cont = [n, ...] }`` entry (the data-select bits AD0..AD3), or () if absent."""
    if not fields.has(key):
        return ()
    value = fields.sub(key).table.get("cont")
    ok = isinstance(value, list) and all(
        isinstance(n, int) and not isinstance(n, bool) and CONT_FIRST <= n <= CONT_LAST
        for n in value
    )
    if not ok or not value:
        raise ConfigurationError(
            f"{fields.path}: {fields.prefix}{key}.cont: a list of CONT numbers in "
            f"[{CONT_FIRST}, {CONT_LAST}]"
        )
    return tuple(value)


def load_commissioning(path: Path | str | None, profile: DriveProfile) -> Commissioning:
    """Load a commissioning TOML (or ``"emulator"``, the built-in one for the servo emulator);
    ``None`` gives the profile's first three stations with no bindings (read-only use)."""
    if str(path) == "emulator" and not Path("emulator").exists():
        path = emulator_commissioning_path()
    if path is None:
        return Commissioning(
            path=None,
            axes=tuple(AxisScale(f"J{s}", s, 1.0, 10000, 1, 0) for s in list(profile.stations)[:3]),
            signals={},
            immediate=None,
            max_motor_speed_rpm=3000.0,
            accel_time_ms=100.0,
            deviation_in_units=True,
            start_by_broadcast=False,
            watchdog_timeout_s=None,
            watchdog_address=None,
            servo_model=ServoModelParams(),
        )
    path = Path(path)
    top = _Fields(path, _read_toml(path, "commissioning"), "")
    sig = top.sub("signals", required=False)
    signals = {role: _signal(sig, role, True) for role in MOTION_ROLES if sig.has(role)}
    extra = set(sig.table) - set(MOTION_ROLES) - {"data_select"}
    if extra:
        raise ConfigurationError(
            f"{path}: signals.{sorted(extra)[0]}: unknown role; allowed: {', '.join(MOTION_ROLES)}"
        )
    imm = top.sub("immediate_value", required=False)
    immediate = _immediate(imm, True) if imm.table else None
    motion = top.sub("motion", required=False)
    watchdog = top.sub("watchdog", required=False)
    model = top.sub("servo_model", required=False)
    defaults = ServoModelParams()

    axes_raw = top.table.get("axes")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigurationError(f"{path}: axes: missing (one [[axes]] table per joint)")
    axes = []
    for k, table in enumerate(axes_raw):
        f = _Fields(path, table, f"axes[{k}].")
        sign = f.int("sign", -1, 1, 1)
        if sign == 0:
            raise ConfigurationError(f"{path}: axes[{k}].sign: must be 1 or -1")
        axes.append(
            AxisScale(
                name=str(table.get("name", f"J{k + 1}")),
                station=f.int("station", profile.stations.start, profile.stations.stop - 1),
                gear_ratio=f.float("gear_ratio", 1e-6, 1e6),
                units_per_motor_rev=f.int("units_per_motor_rev", 1, 100_000_000),
                sign=sign,
                zero_units=f.int("zero_units", -POSITION_LIMIT_UNITS, POSITION_LIMIT_UNITS, 0),
            )
        )
    stations = [a.station for a in axes]
    if len(set(stations)) != len(stations):
        raise ConfigurationError(f"{path}: axes: each axis needs its own station, got {stations}")

    return Commissioning(
        path=path,
        axes=tuple(axes),
        signals=signals,
        immediate=immediate,
        max_motor_speed_rpm=motion.float("max_motor_speed_rpm", 1.0, 100_000.0, 3000.0),
        accel_time_ms=motion.float("accel_time_ms", 0.0, 99_999.9, 100.0),
        deviation_in_units=motion.str("deviation_unit", ("unit", "pulse"), "unit") == "unit",
        start_by_broadcast=motion.bool("start_by_broadcast", False),
        watchdog_timeout_s=(
            watchdog.float("timeout_s", 0.01, 9.99) if watchdog.has("timeout_s") else None
        ),
        watchdog_address=(watchdog.int("address", 0, 0xFFFF) if watchdog.has("address") else None),
        data_select=_cont_list(sig, "data_select") or None,
        servo_model=ServoModelParams(
            max_speed_rpm=model.float("max_speed_rpm", 1.0, 100_000.0, defaults.max_speed_rpm),
            max_accel_rpm_s=model.float("max_accel_rpm_s", 1.0, 1e8, defaults.max_accel_rpm_s),
            lag_time_constant_s=model.float(
                "lag_time_constant_s", 1e-4, 10.0, defaults.lag_time_constant_s
            ),
            encoder_pulses_per_rev=model.int(
                "encoder_pulses_per_rev", 1, 1 << 30, defaults.encoder_pulses_per_rev
            ),
            in_position_width_units=model.int(
                "in_position_width_units", 0, 1_000_000, defaults.in_position_width_units
            ),
            command_readout=model.str(
                "command_readout", COMMAND_READOUTS, defaults.command_readout
            ),
        ),
        encoder_pulses_per_rev=motion.int(
            "encoder_pulses_per_rev", 1, 1 << 30, DRIVE_PULSES_PER_REV_GUESS
        ),
    )


def bind(profile: DriveProfile, commissioning: Commissioning) -> Binding:
    """Apply a commissioning record to a profile: user bindings win over the profile's guesses."""
    signals = {
        role: commissioning.signals.get(role, profile.signals[role]) for role in MOTION_ROLES
    }
    used: dict[tuple[str, int], str] = {}
    for role, s in signals.items():
        other = used.setdefault((s.kind, s.number), role)
        if other != role:
            raise ConfigurationError(
                f"{commissioning.path}: signals.{role}: {s.kind.upper()}{s.number} is already "
                f"bound to {other}"
            )
    return Binding(profile, commissioning, signals, commissioning.immediate or profile.immediate)


def load_binding(profile_path: Path | None, commissioning_path: Path | str | None) -> Binding:
    """Load a profile and a commissioning record and apply one to the other."""
    profile = load_profile(profile_path)
    return bind(profile, load_commissioning(commissioning_path, profile))
