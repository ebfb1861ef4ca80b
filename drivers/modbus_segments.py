"""Segment mode of the Modbus driver: each straight joint-space segment as one synchronised move.

The trajectory the loop runs in segment mode stops at every waypoint (a chain of
rest-to-rest synchronised trapezoids, ``planner.trajectory.build`` with every waypoint a stop)
with a short dwell at each corner. Each segment goes to the drives as one move through the
immediate-value data (addresses: the commissioning's, guessed by the profile): per axis the
target, a speed proportional to that axis's displacement (the segment's peak speed) and the
same acceleration and deceleration time (the segment's ramp). Read as the time from
standstill to each axis's own speed (the profile's ``accel_time_reference``, a guess), equal
times give accelerations proportional to the displacements too, so every axis runs the same
normalised trapezoid: all start together, arrive together, and the joint-space path is the
straight segment. The START edge goes to all drives in one broadcast where the commissioning
allows it (else station by station, one transaction apart). The next segment is uploaded, one
axis per cycle, while the current one moves; it starts when the trajectory says it starts and
never before the current move has ended.

Path bound (joint j, per segment, in degrees), what the drives' rounding leaves:

    |q_j(t) - line_j(t)| <= |D_j| * |v_j,sent - v_j| / v_j + n_j * u_j + v_j * skew_s

with D_j the segment's displacement, v_j the exact speed and v_j,sent the speed rounded to the
drive's 0.01 r/min, u_j one drive unit, n_j the arrival tolerance in units (a drive's reported
command position may sit that far off a target it reached, by its own rounding behind the
electronic gear: ``Commissioning.arrival_tolerance_units``, 1 unit at 3600 units and 2^20
pulses per motor revolution; the next START may come that far before the target, so the next
segment starts that far off its line), and ``skew_s`` the time between the
first and the last axis's START (0 with a broadcast). A speed off by a relative ε scales that
axis's whole trapezoid (speed and acceleration, same time) by 1 + ε, so its progress leads or
trails the others by at most ε of the displacement. The common ramp time is rounded to 0.1 ms
for all axes alike and changes the timing, not the path; the same motor lag on every axis
delays the motion along the line. ``Segment.path_bound_deg`` gives the figure; the twin maps it
to millimetres at the end effector.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from drivers.base import ConfigurationError
from drivers.profile import AxisScale, Binding

REST_RAD_S = 1e-9
END_SLACK_S = 0.002  # a move counts as ended this long after its nominal duration
SPEED_RAW_PER_RPM = 100  # immediate-value speed in 0.01 r/min
TIME_RAW_PER_S = 10_000  # accel/decel time in 0.1 ms
DEFAULT_UNIT_RAD = math.radians(0.001)  # one drive unit, where the runner is given none
WINDOW_UNITS = 1.5  # an undated command (within a unit of an end, rounded) is within this
MIN_DATING_SPEED_RAD_S = math.radians(1.0)
MAX_MOTOR_LAG_S = 0.1
LAG_SPEED_FRACTION = 0.5


class TrajectoryLike(Protocol):
    """What segment mode reads from a ``planner.trajectory.Trajectory``."""

    knots_s: np.ndarray
    q0_rad: np.ndarray
    v0_rad_s: np.ndarray
    a_rad_s2: np.ndarray


@dataclass(frozen=True)
class Segment:
    """One rest-to-rest straight move: when it starts, how long it takes, its common ramp
    time, where it ends, and each joint's peak speed (absolute)."""

    start_s: float
    duration_s: float
    ramp_s: float
    start_rad: np.ndarray
    target_rad: np.ndarray
    peak_velocity_rad_s: np.ndarray

    def progress(self, t_s: float) -> float:
        """Fraction of the segment covered ``t_s`` after its START (the common trapezoid)."""
        ramp, total = self.ramp_s, self.duration_s
        if t_s <= 0.0 or total <= 0.0:
            return 0.0
        if t_s >= total:
            return 1.0
        speed = 1.0 / (total - ramp)  # cruise speed of the normalised move
        accel = speed / ramp if ramp > 0 else math.inf
        if t_s < ramp:
            return 0.5 * accel * t_s * t_s
        if t_s <= total - ramp:
            return 0.5 * speed * ramp + speed * (t_s - ramp)
        left = total - t_s
        return 1.0 - 0.5 * accel * left * left

    def lagged_progress(self, t_s: float, lag_s: float) -> float:
        """``progress`` through a first-order lag of time constant ``lag_s`` (a motor trailing
        the drive's command from rest at START): on each piece of the trapezoid, where the
        command is c0 + v0·t + a·t²/2, the lag's output is c − τ·c' + τ²·a plus the decay
        of its start's offset from that, exp(−t/τ)."""
        if lag_s <= 0.0:
            return self.progress(t_s)
        if t_s <= 0.0:
            return 0.0
        ramp, total = self.ramp_s, self.duration_s
        speed = 1.0 / (total - ramp)
        accel = speed / ramp if ramp > 0 else 0.0
        edge = 0.5 * speed * ramp
        pieces = (  # start time, progress, speed and acceleration of the command there
            (0.0, 0.0, 0.0 if ramp > 0 else speed, accel),
            (ramp, edge, speed, 0.0),
            (total - ramp, 1.0 - edge, speed, -accel),
            (total, 1.0, 0.0, 0.0),
        )
        motor = 0.0
        for k, (t0, c0, v0, a) in enumerate(pieces):
            end = pieces[k + 1][0] if k + 1 < len(pieces) else math.inf
            into = min(t_s, end) - t0
            if into < 0.0:
                continue
            command = c0 + v0 * into + 0.5 * a * into * into
            particular = command - lag_s * (v0 + a * into) + lag_s * lag_s * a
            offset = motor - (c0 - lag_s * v0 + lag_s * lag_s * a)
            motor = particular + offset * math.exp(-into / lag_s)
            if t_s <= end:
                break
        return motor

    def position_rad(self, t_s: float) -> np.ndarray:
        return self.start_rad + (self.target_rad - self.start_rad) * self.progress(t_s)

    def velocity_rad_s(self, t_s: float) -> np.ndarray:
        ramp, total = self.ramp_s, self.duration_s
        if not 0.0 < t_s < total:
            return np.zeros_like(self.start_rad)
        speed = 1.0 / (total - ramp)
        rate = speed * min(1.0, t_s / ramp, (total - t_s) / ramp) if ramp > 0 else speed
        return (self.target_rad - self.start_rad) * rate

    def time_at(self, joint: int, command_rad: float, unit_rad: float) -> float | None:
        """When (after START) joint ``joint``'s profile passes ``command_rad`` (a reading in
        whole drive units of ``unit_rad``); None where the command is less than a unit from
        either end (not yet left the start, or arrived: the time is not in the reading) or
        the joint moves no more than a unit. Anywhere else a reading off by half a unit is
        dated off by the time the profile takes for half a unit: the reading moved along the
        profile by that error moves half a unit, whatever the speed."""
        span = float(self.target_rad[joint] - self.start_rad[joint])
        if abs(span) <= unit_rad:
            return None
        s = (command_rad - float(self.start_rad[joint])) / span
        edge = unit_rad / abs(span)
        if not edge <= s <= 1.0 - edge:
            return None
        return self.time_of_progress(s)

    def time_window(self, joint: int, command_rad: float, unit_rad: float) -> tuple[float, float]:
        """Where ``time_at`` dates nothing, when (after START) the command can have read so:
        near the start from START until the profile is ``WINDOW_UNITS`` on, near the target
        from that far before it on (a joint that does not move: any time)."""
        span = float(self.target_rad[joint] - self.start_rad[joint])
        edge = WINDOW_UNITS * unit_rad / abs(span) if span else 1.0
        if edge >= 0.5:
            return 0.0, math.inf
        if (command_rad - float(self.start_rad[joint])) / span < 0.5:
            return 0.0, self.time_of_progress(edge)
        return self.time_of_progress(1.0 - edge), math.inf

    def time_of_progress(self, s: float) -> float:
        """When (after START) the common trapezoid has covered the fraction ``s``."""
        ramp, total = self.ramp_s, self.duration_s
        speed = 1.0 / (total - ramp)
        accel = speed / ramp if ramp > 0 else math.inf
        if s < 0.5 * speed * ramp:
            return math.sqrt(2.0 * s / accel)
        if s <= 1.0 - 0.5 * speed * ramp:
            return ramp + (s - 0.5 * speed * ramp) / speed
        return total - math.sqrt(2.0 * (1.0 - s) / accel)


def segments_of(trajectory: TrajectoryLike) -> list[Segment]:
    """The rest-to-rest moves of a stop-and-go trajectory (dwells are skipped)."""
    knots, q0, v0, a = (
        trajectory.knots_s,
        trajectory.q0_rad,
        trajectory.v0_rad_s,
        trajectory.a_rad_s2,
    )
    n = len(q0)

    def at_rest(k: int) -> bool:
        return bool(np.all(np.abs(v0[k]) <= REST_RAD_S))

    def position_at(k: int) -> np.ndarray:
        if k < n:
            return q0[k]
        dt = knots[-1] - knots[-2]
        return q0[-1] + v0[-1] * dt + 0.5 * a[-1] * dt * dt

    segments = []
    k = 0
    while k < n:
        if not (at_rest(k) and np.any(a[k] != 0.0)):
            k += 1
            continue
        ramp = float(knots[k + 1] - knots[k])
        peak = np.abs(v0[k] + a[k] * ramp)
        j = k + 1
        while j < n and not at_rest(j):
            j += 1
        start = float(knots[k])
        segments.append(Segment(start, float(knots[j] - start), ramp, q0[k], position_at(j), peak))
        k = j
    return segments


@dataclass(frozen=True)
class AxisMove:
    """One axis's share of a segment, in the drive's units."""

    station: int
    target_units: int
    speed_raw: int  # 0.01 r/min
    ramp_raw: int  # 0.1 ms, acceleration and deceleration alike
    speed_rpm: float  # exact, before rounding


def axis_moves(segment: Segment, axes: tuple[AxisScale, ...], max_rpm: float) -> list[AxisMove]:
    """Per axis: the target, the speed (proportional to the displacement), the common ramp."""
    moves = []
    ramp_raw = round(segment.ramp_s * TIME_RAW_PER_S)
    for axis, target, peak in zip(
        axes, segment.target_rad, segment.peak_velocity_rad_s, strict=True
    ):
        rpm = axis.rpm_for(math.degrees(float(peak)))
        if rpm > max_rpm:
            raise ConfigurationError(
                f"{axis.name}: segment speed {rpm:.1f} r/min over the commissioned "
                f"{max_rpm:.1f} r/min"
            )
        raw = max(1, round(rpm * SPEED_RAW_PER_RPM))
        moves.append(
            AxisMove(axis.station, axis.to_units(math.degrees(target)), raw, ramp_raw, rpm)
        )
    return moves


def path_bound_deg(
    segment: Segment,
    axes: tuple[AxisScale, ...],
    moves: list[AxisMove],
    skew_s: float,
    tolerance_units: tuple[int, ...] | None = None,
) -> np.ndarray:
    """Per joint, the bound of the module docstring for this segment (``tolerance_units``:
    the arrival tolerance per axis, one unit each by default)."""
    bound = []
    for axis, move, a, b, peak, tolerance in zip(
        axes,
        moves,
        segment.start_rad,
        segment.target_rad,
        segment.peak_velocity_rad_s,
        tolerance_units or (1,) * len(axes),
        strict=True,
    ):
        displacement_deg = abs(math.degrees(float(b - a)))
        sent_rpm = move.speed_raw / SPEED_RAW_PER_RPM
        relative = abs(sent_rpm - move.speed_rpm) / move.speed_rpm if move.speed_rpm > 0 else 0.0
        unit_deg = tolerance / axis.units_per_deg
        bound.append(displacement_deg * relative + unit_deg + math.degrees(float(peak)) * skew_s)
    return np.asarray(bound)


@dataclass
class SegmentRunner:
    """Uploads and starts the segments on the drives as the loop's trajectory time advances.

    ``write_move`` writes one axis's immediate-value move; ``start`` gives every axis its
    START edge (broadcast or station by station) and returns when (on ``clock``) the drives
    took it. ``on_write`` is called once a cycle with the
    trajectory time the cycle's command is for; it does at most one bus action.
    ``tolerance_units``: per axis, how far a reported command position may sit from a target
    it reached (``Commissioning.arrival_tolerance_units``)."""

    segments: list[Segment]
    moves: list[list[AxisMove]]
    write_move: Callable[[AxisMove], None]
    start: Callable[[], float]
    clock: Callable[[], float] = time.monotonic
    tolerance_units: tuple[int, ...] = ()
    unit_rad: tuple[float, ...] = ()  # one drive unit per axis, in joint radians
    started: int = field(default=-1, init=False)
    started_at_s: float = field(default=-math.inf, init=False)
    _pending: list[AxisMove] = field(default_factory=list, init=False)
    _uploaded: int = field(default=-1, init=False)
    _lag_s: dict[int, float] = field(default_factory=dict, init=False)

    def preload(self) -> None:
        """Upload the first segment before the loop begins."""
        if self.moves:
            for move in self.moves[0]:
                self.write_move(move)
            self._uploaded = 0

    @property
    def done(self) -> bool:
        return self.started == len(self.segments) - 1

    def arrived(self, command_units: list[int]) -> bool:
        """Do the drives' own command positions (the last reading) say that the running move
        has ended on its targets, each within its ``tolerance_units`` (none given: exactly)?
        True before the first START."""
        if self.started < 0:
            return True
        moves = self.moves[self.started]
        tolerance = self.tolerance_units or (0,) * len(moves)
        return all(
            abs(c - m.target_units) <= n
            for c, m, n in zip(command_units, moves, tolerance, strict=True)
        )

    def on_write(self, now_tau_s: float, period_s: float, arrived: bool) -> None:
        """START the next segment when it is due (half a period early at most), and never
        before the current move has ended: by the clock and by the drives' own command
        positions (``arrived``, from this cycle's reading: a drive that took the last START
        late is still on its way); otherwise upload one axis of the one after.
        ``now_tau_s`` is the trajectory time now, at this write."""
        nxt = self.started + 1
        ready = nxt < len(self.segments) and self._uploaded == nxt and not self._pending
        if ready and arrived and now_tau_s >= self.segments[nxt].start_s - 0.5 * period_s:
            now = self.clock()
            if self.started < 0 or now >= self.started_at_s + self._duration_s() + END_SLACK_S:
                self.started, self.started_at_s = nxt, self.start()
                if nxt + 1 < len(self.segments):
                    self._pending = list(self.moves[nxt + 1])
                    self._uploaded = nxt + 1
                return
        if self._pending:
            self.write_move(self._pending.pop(0))

    def _duration_s(self) -> float:
        return self.segments[self.started].duration_s

    def trajectory_time_s(self, now_s: float) -> float | None:
        """The trajectory time the drives' motion is at ``now_s``: the running segment's
        start plus the time since its START, held at its end until the next one starts."""
        if self.started < 0:
            return None
        segment = self.segments[self.started]
        into = min(max(now_s - self.started_at_s, 0.0), segment.duration_s)
        return segment.start_s + into

    def finished(self, now_s: float) -> bool:
        """The last move was started and has ended by ``now_s`` (on ``clock``)."""
        return self.done and now_s >= self.started_at_s + self._duration_s()

    def _motor_lag_s(self, joint: int, segment: Segment, t_s: float, lag_rad: float) -> float:
        """Joint ``joint``'s motor lag as a first-order time constant: its deviation over the
        profile's speed, measured while the axis runs at cruise speed or near it (at least
        ``LAG_SPEED_FRACTION`` of its peak: there a first-order lag trails by exactly its time
        constant) and kept for the ramps and the arrival, where the ratio does not hold."""
        velocity = float(segment.velocity_rad_s(t_s)[joint])
        peak = float(segment.peak_velocity_rad_s[joint])
        if peak > MIN_DATING_SPEED_RAD_S and abs(velocity) >= LAG_SPEED_FRACTION * peak:
            self._lag_s[joint] = min(max(lag_rad / velocity, 0.0), MAX_MOTOR_LAG_S)
        return self._lag_s.get(joint, 0.0)

    def align_rad(
        self, q_rad: np.ndarray, command_rad: np.ndarray, sample_s: list[float]
    ) -> tuple[np.ndarray, float | None]:
        """Readings taken one axis after the other, moved to one instant along the running
        move's own profile: the pose of the arm at one time, not three axes at three times;
        and that instant (on ``clock``), or None before the first START (nothing moved).

        Each axis's sample is dated by its command position, a point on the drive's profile
        (``Segment.time_at``), wherever the command is a unit or more from both ends of its
        move: the bus's dating (over TCP only the middle of a transaction, on a loaded
        machine tens of milliseconds wide) is not used for a moving axis. An axis that cannot
        be dated so (its command at an end) is dated from one that can (the one with the
        longest move) plus the time between their samples on the bus (``sample_s``, on
        ``clock``), kept inside the times its command can have read so
        (``Segment.time_window``): the samples of one cycle are dated on one clock, so that
        none is moved along the profile by the other clock's error. With no axis dated by its
        command, all are dated by ``sample_s`` (inside their windows). The instant is the
        middle sample's (no reading is moved farther than one gap between samples, where a
        model of the motion may be wrong); the
        motor trails the command through a first-order lag (``_motor_lag_s``), so each other
        reading is moved along the lagged profile (``Segment.lagged_progress``) to it."""
        q = np.asarray(q_rad, dtype=float)
        if self.started < 0:
            return q, None
        segment = self.segments[self.started]
        command = np.asarray(command_rad, dtype=float)
        units = self.unit_rad or (DEFAULT_UNIT_RAD,) * len(command)
        dated = [segment.time_at(j, float(command[j]), units[j]) for j in range(len(command))]
        starts = [t - self.started_at_s for t in sample_s]
        span = segment.target_rad - segment.start_rad
        reference = max(
            (j for j, d in enumerate(dated) if d is not None),
            key=lambda j: abs(span[j]),
            default=None,
        )
        offset_s = 0.0 if reference is None else dated[reference] - starts[reference]
        times = [
            float(np.clip(s + offset_s, *segment.time_window(j, float(command[j]), units[j])))
            if d is None
            else d
            for j, (s, d) in enumerate(zip(starts, dated, strict=True))
        ]
        at = sorted(times)[len(times) // 2]
        out = q.copy()
        for j, t in enumerate(times):
            lag = self._motor_lag_s(j, segment, t, float(command[j] - q[j]))
            out[j] += span[j] * (segment.lagged_progress(at, lag) - segment.lagged_progress(t, lag))
        return out, self.started_at_s + at


def make_runner(
    trajectory: TrajectoryLike,
    binding: Binding,
    write_move: Callable[[AxisMove], None],
    start: Callable[[], float],
    skew_s: float,
) -> tuple[SegmentRunner, np.ndarray]:
    """The runner for a trajectory and the worst per-joint path bound (degrees) over it;
    ``skew_s`` is the time between the first and the last axis's START."""
    c = binding.commissioning
    axes = c.axes
    tolerance = tuple(c.arrival_tolerance_units(axis) for axis in axes)
    segments = segments_of(trajectory)
    moves = [axis_moves(s, axes, c.max_motor_speed_rpm) for s in segments]
    bounds = [
        path_bound_deg(s, axes, m, skew_s, tolerance) for s, m in zip(segments, moves, strict=True)
    ]
    worst = np.max(bounds, axis=0) if bounds else np.zeros(len(axes))
    unit_rad = tuple(math.radians(1.0 / axis.units_per_deg) for axis in axes)
    runner = SegmentRunner(
        segments, moves, write_move, start, tolerance_units=tolerance, unit_rad=unit_rad
    )
    return runner, worst
