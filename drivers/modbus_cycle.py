"""What the Modbus driver puts on an RTU bus per control cycle, and the rate that holds.

Every cycle reads each axis's feedback and command position (FC03 1006h, two items: the command
position, a point on the drive's own profile, dates the sample in segment mode), the three back
to back; one axis per cycle, in turn, is read in full instead (with the deviation:
1006h..1008h) and its OUT word after the three (ready, in-position, alarm at 0100h), so each
axis's status and alarm word is read every ``axes`` cycles: that is the worst-case delay before
a drive alarm or a dropped ready is seen (the drive's own reaction to an alarm does not wait
for it). In segment mode, once the last move has ended, every axis is read in full each cycle
(arrival seen at once); segment mode reads this way over TCP too, for the command positions
that date the samples. Then the writes:

- stream: per axis the immediate-value position, and START as two broadcasts of its coil
  (FC05; or, without broadcast, per axis START coil, position, START coil): servo ON, in the
  CONT word, is written only at activation;
- segment: at most one of: one axis's next move (position, speed, accel and decel times, one
  FC10 of 4 items), or the START of a move (two broadcasts, or two START coil writes per
  axis).

The cycle plan is the bus time of the worst cycle (``drivers.bus_timing``) and the loop rate
that holds it with a margin.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.bus_timing import (
    CyclePlan,
    DriveTiming,
    LineFormat,
    Transaction,
    cycle_s,
    plan_cycle,
    read_items,
    write_items,
)

MODES = ("stream", "segment")
STREAM_MAX_CYCLE_S = 0.010  # a link slower than this per cycle runs segments by default
MOVE_ITEMS = 4  # position, speed, accel time, decel time


def read_transactions(axes: int) -> list[Transaction]:
    """Feedback and command position of every axis, the full reading and OUT word of one."""
    return [read_items(2, "FC03 1006h..1007h")] * (axes - 1) + [
        read_items(3, "FC03 1006h..1008h"),
        read_items(1, "FC03 0100h OUT word"),
    ]


def write_items_cont() -> Transaction:
    return write_items(1, "FC10 0000h CONT")


def start_coil(broadcast: bool) -> Transaction:
    """FC05 on the START coil: query 8 bytes, reply the echo (8), none for a broadcast."""
    label = "FC05 START coil"
    return Transaction(label + " broadcast", 8, None) if broadcast else Transaction(label, 8, 8)


def start_transactions(axes: int, broadcast: bool) -> list[Transaction]:
    if broadcast:
        return [start_coil(True)] * 2
    return [start_coil(False)] * (2 * axes)


def write_transactions(
    mode: str, axes: int, broadcast: bool, line: LineFormat, drive: DriveTiming
) -> list[Transaction]:
    """The writes of a cycle; in segment mode the longer (by bus time) of an upload and a
    START."""
    if mode == "segment":
        upload = [write_items(MOVE_ITEMS, "FC10 immediate move")]
        start = start_transactions(axes, broadcast)
        return max(upload, start, key=lambda txs: cycle_s(txs, line, drive))
    position = write_items(1, "FC10 immediate position")
    if broadcast:
        return [position] * axes + start_transactions(axes, True)
    return [start_coil(False), position, start_coil(False)] * axes


def plan(mode: str, axes: int, line: LineFormat, drive: DriveTiming, broadcast: bool) -> CyclePlan:
    """The worst cycle of ``mode`` on this line and the loop rate it allows."""
    txs = read_transactions(axes) + write_transactions(mode, axes, broadcast, line, drive)
    return plan_cycle(txs, line, drive, axes, status_every=axes)


@dataclass
class ReadSchedule:
    """Which axis gets its full reading and status this cycle (round robin)."""

    axes: int
    cycle: int = 0

    def next_status_axis(self) -> int:
        k = self.cycle % self.axes
        self.cycle += 1
        return k
