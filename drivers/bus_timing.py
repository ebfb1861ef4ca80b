"""Bus time of a Modbus RTU cycle on an RS-485 line, from frame sizes and the drive's timing.

Pure functions, no I/O. A character is 1 start + 8 data + parity + stop bits (11 bits for 8E1
or 8N2, 10 for 8N1). One transaction to a station is: the query's bytes, the drive's reply
delay T1, the reply's bytes, then the gap T2 the master leaves before its next query (the
drive ignores a query sooner than that; T2 is never shorter than the 3.5 characters of
silence that end a frame). T1 = max(PA2_94, T0), T0 = 3 characters + processing; the
processing time is what remains of the manual's shortest T0 (2.5 ms at 38400, 11-bit
characters) once its 3 characters are taken away. FC10 writes of n parameters or positioning
data sets may take up to (n + 2) × 10 ms. A broadcast has no reply: its query, then T3 (taken
as T2, the reading of the manual's ambiguous cell). Profile §6.

Frame sizes (bytes, station and CRC included): FC03 of n items: query 8, reply 5 + 4n;
FC10 of n items: query 9 + 4n, reply 8.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

REFERENCE_BAUD = 38400
REFERENCE_BITS = 11
GAP_CHARACTERS = 3.5


@dataclass(frozen=True)
class LineFormat:
    """Baud rate and character format of the serial line."""

    baud: int
    parity: str = "E"
    stopbits: int = 1

    @property
    def bits_per_char(self) -> int:
        return 1 + 8 + (self.parity != "N") + self.stopbits

    @property
    def char_s(self) -> float:
        return self.bits_per_char / self.baud

    @property
    def gap_s(self) -> float:
        """The silence that ends a frame."""
        return GAP_CHARACTERS * self.char_s

    def describe(self) -> str:
        return f"{self.baud} 8{self.parity}{self.stopbits}"


@dataclass(frozen=True)
class DriveTiming:
    """The drive's side of the timing (profile §6)."""

    t0_min_s_at_38400: float
    t2_s: float
    response_time_s: float = 0.0  # PA2_94
    slow_write_s_per_set: float = 0.010
    slow_write_base_sets: int = 2

    def t1_s(self, line: LineFormat, slow_sets: int = 0) -> float:
        """Reply delay: max(PA2_94, T0), or the FC10 parameter/positioning worst case."""
        processing_s = self.t0_min_s_at_38400 - 3 * REFERENCE_BITS / REFERENCE_BAUD
        t0_s = 3 * line.char_s + max(processing_s, 0.0)
        slow_s = (slow_sets + self.slow_write_base_sets) * self.slow_write_s_per_set
        return max(self.response_time_s, t0_s, slow_s if slow_sets else 0.0)


@dataclass(frozen=True)
class Transaction:
    """One request on the bus; ``reply_bytes`` None for a broadcast (no reply)."""

    label: str
    query_bytes: int
    reply_bytes: int | None
    slow_sets: int = 0


def read_items(n: int, label: str = "FC03") -> Transaction:
    return Transaction(label, 8, 5 + 4 * n)


def write_items(n: int, label: str = "FC10") -> Transaction:
    return Transaction(label, 9 + 4 * n, 8)


def broadcast_items(n: int, label: str = "FC10 broadcast") -> Transaction:
    return Transaction(label, 9 + 4 * n, None)


def write_positioning_sets(n: int, label: str = "FC10 D000h") -> Transaction:
    """A batch write of n positioning data sets (20 bytes each)."""
    return Transaction(label, 9 + 20 * n, 8, slow_sets=n)


def transaction_s(tx: Transaction, line: LineFormat, drive: DriveTiming) -> float:
    """Bus time of one transaction, up to the moment the next query may start."""
    gap_s = max(drive.t2_s, line.gap_s)
    query_s = tx.query_bytes * line.char_s
    if tx.reply_bytes is None:
        return query_s + gap_s
    return query_s + drive.t1_s(line, tx.slow_sets) + tx.reply_bytes * line.char_s + gap_s


def cycle_s(transactions: Sequence[Transaction], line: LineFormat, drive: DriveTiming) -> float:
    return sum(transaction_s(tx, line, drive) for tx in transactions)


def loop_rate_hz(bus_s: float, margin: float = 1.1, step_hz: float = 5.0) -> float:
    """The loop rate the bus holds with ``margin``: 1 / (bus time × margin), rounded down to
    a multiple of ``step_hz`` from 4 steps up, to a whole Hz below (the limit itself below
    1 Hz)."""
    if not bus_s > 0 or not margin >= 1.0:
        raise ValueError(f"bus time {bus_s} s must be > 0 and margin {margin} >= 1")
    limit = 1.0 / (bus_s * margin)
    if limit >= 4 * step_hz:
        return math.floor(limit / step_hz) * step_hz
    return float(math.floor(limit)) if limit >= 1.0 else limit


@dataclass(frozen=True)
class CyclePlan:
    """What one control cycle puts on the bus, and what that costs."""

    line: LineFormat
    axes: int
    transactions: tuple[Transaction, ...]
    bus_s: float
    rate_hz: float
    status_every: int  # each axis's status and alarm word is read every this many cycles

    @property
    def status_delay_s(self) -> float:
        """Worst-case delay before an alarm or a dropped ready is seen."""
        return self.status_every / self.rate_hz

    def describe(self) -> str:
        return (
            f"rtu {self.line.describe()}: {self.axes} axes, {self.bus_s * 1e3:.1f} ms per cycle, "
            f"loop at {self.rate_hz:g} Hz; status and alarm words every {self.status_every} "
            f"cycles (seen within {self.status_delay_s * 1e3:.0f} ms)"
        )


def plan_cycle(
    transactions: Sequence[Transaction],
    line: LineFormat,
    drive: DriveTiming,
    axes: int,
    status_every: int,
    margin: float = 1.1,
) -> CyclePlan:
    bus = cycle_s(transactions, line, drive)
    rate = loop_rate_hz(bus, margin)
    return CyclePlan(line, axes, tuple(transactions), bus, rate, status_every)
