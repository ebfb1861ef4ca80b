"""The vacuum gripper on Modbus: a valve coil and a vacuum-present input of one I/O station.

The gripper is not a drive: the Fuji drives' communication coils are inputs to their own
sequence and their outputs are read-only, so the valve and the vacuum switch sit on a station
of their own on the drives' line (a remote I/O module). The commissioning file's ``[gripper]``
table binds it: the station, the valve coil (FC05, read back by FC01) and the vacuum-present
discrete input (FC02), how long the vacuum may take to build or drop, and whether the
addresses are confirmed on the installed module (``confirmed = false``: a guess, as the
emulator's record says). Nothing is written unless the drives' driver is armed; every valve
write is read back; a vacuum that does not follow within the timeout raises
``GripperFailed``, naming the station.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from drivers.base import CommandRejected, ConfigurationError, DriverError, LinkLost, NotArmed
from drivers.profile import _Fields, _read_toml

if TYPE_CHECKING:
    from drivers.modbus import ModbusDriver
    from drivers.modbus_link import ModbusLink

POLL_S = 0.01  # the vacuum input's polling pace while the drives are kept read


class GripperFailed(DriverError):
    """The vacuum did not follow the valve in time (no box, a leak, a wrong address)."""

    reason = "gripper"


@dataclass(frozen=True)
class GripperBinding:
    """Where the gripper's valve and vacuum switch are, from the commissioning file."""

    path: Path | None
    station: int
    valve_coil: int
    vacuum_input: int
    vacuum_timeout_s: float
    confirmed: bool
    vacuum_delay_s: float = 0.1  # the emulator's delay of the vacuum after the valve


def load_gripper(path: Path | str | None) -> GripperBinding:
    """The ``[gripper]`` table of a commissioning file (ConfigurationError, one line, if not)."""
    if path is None:
        raise ConfigurationError("no commissioning file: the gripper's station is not bound")
    found = find_gripper(path)
    if found is None:
        raise ConfigurationError(
            f"{path}: [gripper] missing (the I/O station, valve_coil and vacuum_input of the "
            "vacuum gripper)"
        )
    return found


def find_gripper(path: Path | str) -> GripperBinding | None:
    """The ``[gripper]`` table of a commissioning file, None if it has none."""
    path = Path(path)
    top = _Fields(path, _read_toml(path, "commissioning"), "")
    if not top.has("gripper"):
        return None
    g = top.sub("gripper")
    return GripperBinding(
        path=path,
        station=g.int("station", 1, 247),
        valve_coil=g.int("valve_coil", 0, 0xFFFF),
        vacuum_input=g.int("vacuum_input", 0, 0xFFFF),
        vacuum_timeout_s=g.float("vacuum_timeout_s", 0.01, 10.0, 1.0),
        confirmed=g.bool("confirmed", False),
        vacuum_delay_s=g.float("vacuum_delay_s", 0.0, 5.0, 0.1),
    )


@dataclass
class ModbusGripper:
    """The gripper of a Modbus driver's line, spoken to on the driver's own link."""

    driver: ModbusDriver
    binding: GripperBinding

    @property
    def note(self) -> str | None:
        """What the user must know before trusting the addresses, or None."""
        if self.binding.confirmed:
            return None
        b = self.binding
        return (
            f"gripper station {b.station}: valve coil {b.valve_coil:04X}h and vacuum input "
            f"{b.vacuum_input:04X}h are guesses ({b.path}: confirmed = false)"
        )

    def set_valve(self, on: bool, keep_alive: Callable[[], object]) -> float:
        """Open (``on``) or close the valve, then wait until the vacuum follows; returns the
        wait in seconds. ``keep_alive`` is called while waiting (it reads the drives, which
        feeds their watchdogs and checks their alarms)."""
        if not self.driver.armed:
            raise NotArmed("modbus driver not armed: the gripper valve was not written")
        link, b = self._link(), self.binding
        link.write_io_coil(b.station, b.valve_coil, on)
        if link.read_io_bits(b.station, b.valve_coil, 1, discrete=False) != [on]:
            raise CommandRejected(
                f"gripper station {b.station}: valve coil {b.valve_coil:04X}h reads back "
                f"{'OFF' if on else 'ON'} after writing {'ON' if on else 'OFF'}"
            )
        t0 = time.monotonic()
        while self.vacuum() != on:
            waited = time.monotonic() - t0
            if waited > b.vacuum_timeout_s:
                state = "not present" if on else "still present"
                raise GripperFailed(
                    f"gripper station {b.station}: vacuum {state} {b.vacuum_timeout_s:g} s "
                    f"after the valve {'opened' if on else 'closed'}"
                )
            keep_alive()
            time.sleep(POLL_S)
        return time.monotonic() - t0

    def grip(self, keep_alive: Callable[[], object]) -> float:
        """Open the valve and wait for the vacuum (the box is held); the wait in seconds."""
        return self.set_valve(True, keep_alive)

    def release(self, keep_alive: Callable[[], object]) -> float:
        """Close the valve and wait until the vacuum is gone (the box is let go)."""
        return self.set_valve(False, keep_alive)

    def holding(self) -> bool:
        """The box is held while the vacuum-present input says so."""
        return self.vacuum()

    def vacuum(self) -> bool:
        """The vacuum-present input."""
        b = self.binding
        return self._link().read_io_bits(b.station, b.vacuum_input, 1, discrete=True) == [True]

    def _link(self) -> ModbusLink:
        if self.driver.link is None:
            raise LinkLost("the gripper's line is not connected (configure the driver first)")
        return self.driver.link
