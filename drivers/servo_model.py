"""One emulated servo axis: a position profile generator, a lagging motor, a quantising encoder.

The drive's internal *command position* moves toward the latched target with the drive's own
trapezoidal profile: it accelerates at the move's acceleration up to the move's speed and
brakes in time at its deceleration to stop on the target (time-optimal within those limits,
a triangle when the move is too short to reach the speed). Acceleration and deceleration come
from the move's accel/decel times, read as the time from standstill to the move's speed
(a guess about the drive: see the profile's ``accel_time_reference``). Scaled copies stay
scaled: two axes whose distance, speed and accelerations share one ratio follow one normalised
profile step for step, so a synchronised move stays on its straight joint-space line. The
motor follows the command position with a first-order lag (the same on every axis, so it
delays a synchronised move along its line), and the encoder reports the motor position
quantised to whole encoder pulses and then to whole user units. ``advance(t_s)`` integrates
in fixed steps up to a time, so the axis moves in real time when called with the wall clock
and deterministically in tests. Positions are in drive units (floats inside, integers on the bus).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.profile import ServoModelParams

STEP_S = 0.001


@dataclass
class ServoAxis:
    """State of one axis. ``stalled`` freezes the motor (fault injection: following error)."""

    params: ServoModelParams
    units_per_motor_rev: int
    time_s: float = 0.0
    target_units: float = 0.0
    command_units: float = 0.0
    velocity_units_s: float = 0.0
    motor_units: float = 0.0
    servo_on: bool = False
    stalled: bool = False
    speed_units_s: float = 0.0
    accel_units_s2: float = 0.0
    decel_units_s2: float = 0.0

    def __post_init__(self) -> None:
        self.speed_units_s = self.max_speed_units_s
        self.accel_units_s2 = self.decel_units_s2 = self.max_accel_units_s2

    @property
    def max_speed_units_s(self) -> float:
        return self.params.max_speed_rpm / 60.0 * self.units_per_motor_rev

    @property
    def max_accel_units_s2(self) -> float:
        return self.params.max_accel_rpm_s / 60.0 * self.units_per_motor_rev

    def place(self, units: float) -> None:
        """Put the axis at rest at ``units`` (where the emulated arm is at power-up)."""
        self.motor_units = self.command_units = self.target_units = float(units)
        self.velocity_units_s = 0.0

    def set_profile(
        self, speed_rpm: float, accel_time_s: float, decel_time_s: float | None = None
    ) -> None:
        """Speed, acceleration and deceleration of the next moves (bounded by the motor's
        limits); the times run from standstill to ``speed_rpm``."""
        speed = min(max(speed_rpm, 0.0) / 60.0 * self.units_per_motor_rev, self.max_speed_units_s)
        self.speed_units_s = speed if speed > 0 else self.max_speed_units_s

        def rate(time_s: float) -> float:
            wanted = self.speed_units_s / time_s if time_s > 0 else math.inf
            return min(wanted, self.max_accel_units_s2)

        self.accel_units_s2 = rate(accel_time_s)
        self.decel_units_s2 = rate(accel_time_s if decel_time_s is None else decel_time_s)

    def start(self, target_units: float) -> None:
        """A START edge: move to a new absolute target (ignored while the servo is off)."""
        if self.servo_on:
            self.target_units = float(target_units)

    def set_servo(self, on: bool) -> None:
        """Servo OFF holds the motor where it is (brake); the command follows the motor."""
        self.servo_on = on
        if not on:
            self.command_units = self.target_units = self.motor_units
            self.velocity_units_s = 0.0

    def advance(self, t_s: float) -> None:
        """Integrate the axis up to time ``t_s`` in fixed steps."""
        while self.time_s + STEP_S <= t_s:
            self._step(STEP_S)
            self.time_s += STEP_S

    def _step(self, dt: float) -> None:
        if not self.servo_on:
            return
        a, d = self.accel_units_s2, self.decel_units_s2
        error = self.target_units - self.command_units
        if abs(error) <= 0.5 * d * dt * dt and abs(self.velocity_units_s) <= d * dt:
            self.command_units, self.velocity_units_s = self.target_units, 0.0
        else:
            # the fastest speed from which steps of d·dt still stop on the target (the
            # discrete braking curve: no overshoot, and linear in the move's scale)
            braking = d * dt * (math.sqrt(0.25 + 2.0 * abs(error) / (d * dt * dt)) - 0.5)
            wanted = math.copysign(min(self.speed_units_s, braking), error)
            v = self.velocity_units_s
            speeding_up = abs(wanted) > abs(v) and wanted * v >= 0.0
            step = (a if speeding_up else d) * dt
            self.velocity_units_s += max(-step, min(step, wanted - v))
            self.command_units += self.velocity_units_s * dt
        if not self.stalled:
            alpha = 1.0 - math.exp(-dt / self.params.lag_time_constant_s)
            self.motor_units += (self.command_units - self.motor_units) * alpha

    @property
    def feedback_units(self) -> int:
        """The encoder reading: whole pulses, then whole user units."""
        units_per_pulse = self.units_per_motor_rev / self.params.encoder_pulses_per_rev
        pulses = math.floor(self.motor_units / units_per_pulse + 0.5)
        return round(pulses * units_per_pulse)

    @property
    def command_position_units(self) -> int:
        """The command position as the drive reports it (``params.command_readout``)."""
        if self.params.command_readout == "nearest":
            return round(self.command_units)
        units_per_pulse = self.units_per_motor_rev / self.params.encoder_pulses_per_rev
        pulses = round(self.command_units / units_per_pulse)
        return math.trunc(pulses * units_per_pulse)

    @property
    def deviation_units(self) -> int:
        return self.command_position_units - self.feedback_units

    @property
    def in_position(self) -> bool:
        width = self.params.in_position_width_units
        settled = self.command_units == self.target_units
        return settled and abs(self.target_units - self.feedback_units) <= width
