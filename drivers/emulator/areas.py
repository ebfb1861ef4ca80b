"""The drive's move data: the immediate-value area and the 15 positioning data sets.

Immediate value (addresses are the profile's GUESS, 5100h..5104h): status + M code,
position, speed, acceleration time, deceleration time; the status byte is HH (bit0: 1 = INC).
Positioning data set n (confirmed, fact sheet §4.3) in split form at 5200h + (n-1)·10h, six
items (status + M code with the status in LH, stop timer, position, speed, accel, decel), and
in batch form at D000h + (n-1), 20 bytes a set: status, M code, stop timer (2 bytes), then
position, speed, accel and decel at 4 bytes each. Both forms are views of one store.
Units: position in user units, speed in 0.01 r/min, times in 0.1 ms.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.profile import ImmediateValue

IMMEDIATE_STATUS_DEFAULT = 0x01FF0000  # status HH = 01h (INC), M code HL = FFh
POSITIONING_STATUS_DEFAULT = 0x000001FF  # status LH = 01h (INC), M code LL = FFh
SET_FIELDS = 6
BATCH_SET = struct.Struct(">BBHiIII")  # 20 bytes
POSITION_LIMIT_UNITS = 2_000_000_000
TIME_LIMIT = 999_999  # 99999.9 ms in 0.1 ms


@dataclass(frozen=True)
class Move:
    """One move as the drive latches it at START."""

    incremental: bool
    position_units: int
    speed_rpm: float
    accel_time_s: float
    decel_time_s: float


def signed32(raw: int) -> int:
    return raw - 2**32 if raw & 0x80000000 else raw


def _move(status: int, raw: list[int]) -> Move:
    position, speed, accel, decel = raw
    return Move(
        incremental=bool(status & 1),
        position_units=signed32(position),
        speed_rpm=speed / 100.0,
        accel_time_s=accel / 10_000.0,
        decel_time_s=decel / 10_000.0,
    )


def immediate_move(stored: dict[int, int], imm: ImmediateValue) -> Move:
    status = stored.get(imm.status_mcode, IMMEDIATE_STATUS_DEFAULT) >> 24 & 0xFF
    fields = (imm.position, imm.speed, imm.accel_time, imm.decel_time)
    return _move(status, [stored.get(a, 0) for a in fields])


def positioning_move(stored: dict[int, int], set_base: int) -> Move:
    status = stored.get(set_base, POSITIONING_STATUS_DEFAULT) >> 8 & 0xFF
    return _move(status, [stored.get(set_base + k, 0) for k in range(2, SET_FIELDS)])


def set_to_batch(items: list[int]) -> bytes:
    """Six split-form items of one set to its 20-byte batch record."""
    status_mcode, timer, position, speed, accel, decel = items
    return BATCH_SET.pack(
        status_mcode >> 8 & 0xFF,
        status_mcode & 0xFF,
        timer & 0xFFFF,
        signed32(position),
        speed,
        accel,
        decel,
    )


def batch_to_set(record: bytes) -> list[int]:
    """A 20-byte batch record to the six split-form items (raw 32-bit values)."""
    status, mcode, timer, position, speed, accel, decel = BATCH_SET.unpack(record)
    return [status << 8 | mcode, timer, position & 0xFFFFFFFF, speed, accel, decel]


def valid_set_item(offset: int, raw: int) -> bool:
    """The range check of a positioning-data field (offset in the set)."""
    if offset == 0:
        return raw <= 0xFFFF
    if offset == 1:
        return raw <= 0xFFFF
    if offset == 2:
        return abs(signed32(raw)) <= POSITION_LIMIT_UNITS
    if offset == 3:
        return raw >= 1  # 0.01 r/min at least
    return raw <= TIME_LIMIT
