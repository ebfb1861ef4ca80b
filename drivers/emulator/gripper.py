"""The gripper's I/O station: a valve coil and a vacuum-present input that follows it.

A small remote I/O module on the drives' line, as the commissioning file's ``[gripper]`` table
places it (``drivers.modbus_gripper``): FC05 writes the valve coil (0000h / FF00h), FC01 reads
it back, FC02 reads the vacuum-present input, which takes the valve's state ``vacuum_delay_s``
after the valve last changed (the vacuum builds, or drops, in that time); FC08 echoes. Any
other function code is exception 01h, any other address 02h. ``vacuum_fails`` makes the
vacuum never build (no box under the pad, a leak), for the gripper's timeout.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.base import ConfigurationError
from drivers.modbus_gripper import GripperBinding, find_gripper
from drivers.profile import Commissioning

FC_READ_COILS = 0x01
FC_READ_INPUTS = 0x02
FC_WRITE_COIL = 0x05
FC_ECHO = 0x08
ILLEGAL_FUNCTION = 0x01
ILLEGAL_ADDRESS = 0x02
ILLEGAL_VALUE = 0x03


@dataclass
class GripperStation:
    """The I/O module's state: the valve and when it last changed (emulator time)."""

    binding: GripperBinding
    vacuum_fails: bool = False
    valve: bool = False
    changed_s: float = float("-inf")

    def vacuum(self, now_s: float) -> bool:
        if self.vacuum_fails:
            return False
        settled = now_s - self.changed_s >= self.binding.vacuum_delay_s
        return self.valve if settled else not self.valve

    def state(self, now_s: float) -> dict[str, object]:
        return {"station": self.binding.station, "valve": self.valve, "vacuum": self.vacuum(now_s)}

    def handle(self, pdu: bytes, now_s: float) -> bytes:
        """The reply PDU to one request."""
        fc = pdu[0] if pdu else 0
        if fc == FC_ECHO:
            return pdu if len(pdu) == 5 else _exception(fc, ILLEGAL_VALUE)
        if fc not in (FC_READ_COILS, FC_READ_INPUTS, FC_WRITE_COIL) or len(pdu) != 5:
            return _exception(fc, ILLEGAL_FUNCTION if len(pdu) == 5 else ILLEGAL_VALUE)
        address, value = struct.unpack(">HH", pdu[1:5])
        b = self.binding
        if fc == FC_WRITE_COIL:
            if address != b.valve_coil:
                return _exception(fc, ILLEGAL_ADDRESS)
            if value not in (0x0000, 0xFF00):
                return _exception(fc, ILLEGAL_VALUE)
            if bool(value) != self.valve:
                self.valve, self.changed_s = bool(value), now_s
            return pdu
        if value != 1:  # one bit at a time: a module of one output and one input
            return _exception(fc, ILLEGAL_VALUE)
        wanted = b.valve_coil if fc == FC_READ_COILS else b.vacuum_input
        if address != wanted:
            return _exception(fc, ILLEGAL_ADDRESS)
        bit = self.valve if fc == FC_READ_COILS else self.vacuum(now_s)
        return bytes([fc, 1, int(bit)])


def gripper_station(commissioning: Commissioning) -> GripperStation | None:
    """The I/O station the commissioning record's ``[gripper]`` places, if it has one."""
    if commissioning.path is None:
        return None
    binding = find_gripper(commissioning.path)
    if binding is None:
        return None
    if binding.station in {a.station for a in commissioning.axes}:
        raise ConfigurationError(
            f"{commissioning.path}: gripper.station {binding.station} is a drive's station"
        )
    return GripperStation(binding)


def _exception(fc: int, code: int) -> bytes:
    return bytes([(fc | 0x80) & 0xFF, code])
