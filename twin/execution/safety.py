"""Both sides of the run's safety: what is sent (``CommandGuard``) and what the arm does
(``MotionMonitor``).

Every position command goes through ``CommandGuard.send``: it refuses to write at all unless
the run was armed, then checks the command against the joint limits, the speed limits (the
step from the previous command over the time between them) and the collision model, and only
then hands it to the driver. Every measurement goes through ``MotionMonitor.observe``: the
measured joints against the limits, the speed and the cycle time, a swept collision check of
the motion since the previous sample, the following error against the trajectory's profile and
the distance from the checked path, whatever the drive reports about itself. A refusal or a
breach raises ``SafetyStop``, which the run loop turns into a servo stop. ``SafetyStop.reason``
is a short tag for events; its message is one line.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Driver, JointCommand
from planner.kinematics import Palletizer
from planner.trajectory import Trajectory
from twin.model.world import Clearance, CollisionModel, World

# None if the configuration (radians) keeps its clearance, else a one-line description.
Violation = Callable[[np.ndarray], str | None]

SWEEP_SLACK_MM = 1.0  # beyond the travel bound before a sweep is skipped: the queries' rounding


class SafetyStop(Exception):
    """A run must stop now; ``reason`` is the short tag, ``str(exc)`` the one-line message."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class ClearanceCheck:
    """Collision questions on a World used only for checking (never the twin's mirror).

    A configuration passes if every link keeps at least ``buffer_mm`` beyond the world's
    margin under ``model``.
    """

    world: World
    model: CollisionModel = "body"
    buffer_mm: float = 0.0

    def violation(self, q_rad: np.ndarray) -> str | None:
        self.world.set_joint_positions(q_rad)
        closest = self.world.min_clearance(self.model)
        if closest is None or closest.clearance_mm >= self.buffer_mm:
            return None
        return (
            f"{closest.link} {closest.clearance_mm:.1f} mm from the margin of {closest.obstacle} "
            f"at {np.round(np.degrees(q_rad), 2).tolist()}°"
        )

    def config_free(self, q_rad: np.ndarray) -> bool:
        return self.violation(q_rad) is None

    def segment_free(self, q_deg: np.ndarray) -> bool:
        """Every row of a (M, 3) degree array passes; stops at the first that does not."""
        return all(self.config_free(q) for q in np.radians(np.atleast_2d(q_deg)))


@dataclass
class CommandGuard:
    """Checks each command before it is written; remembers the last one for the speed check."""

    joint_names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    max_velocity_rad_s: np.ndarray
    collision: Violation | None
    armed: bool
    speed_tolerance: float = 1.05
    limit_tolerance_rad: float = 1e-9
    writes: int = field(default=0, init=False)
    _last_rad: np.ndarray | None = field(default=None, init=False)
    _last_t_s: float = field(default=0.0, init=False)

    @classmethod
    def for_robot(
        cls, robot: Palletizer, collision: Violation | None, *, armed: bool
    ) -> CommandGuard:
        """A guard with the robot description's joint and speed limits."""
        return cls(
            robot.joint_names,
            robot.lower_rad,
            robot.upper_rad,
            np.radians(robot.max_velocity_deg_s),
            collision,
            armed,
        )

    def start_from(self, q_rad: np.ndarray, t_s: float) -> None:
        """Take the measured position at activation as the previous command."""
        self._last_rad = np.asarray(q_rad, dtype=float).copy()
        self._last_t_s = float(t_s)

    def check(self, q_rad: np.ndarray, t_s: float) -> None:
        """Raise SafetyStop if the command breaks a joint limit, a speed limit or the clearance.

        ``t_s`` is the time the command is meant for (the cycle's time plus one period).
        """
        q = np.asarray(q_rad, dtype=float)
        if q.shape != self.lower_rad.shape or not np.all(np.isfinite(q)):
            raise SafetyStop(
                "command_invalid", f"command {q!r} is not {len(self.lower_rad)} angles"
            )
        tol = self.limit_tolerance_rad
        outside = (q < self.lower_rad - tol) | (q > self.upper_rad + tol)
        if np.any(outside):
            j = int(np.argmax(outside))
            raise SafetyStop(
                "command_joint_limit",
                f"{self.joint_names[j]} command {np.degrees(q[j]):.3f}° outside "
                f"[{np.degrees(self.lower_rad[j]):.3f}, {np.degrees(self.upper_rad[j]):.3f}]°",
            )
        if self._last_rad is not None:
            dt = float(t_s) - self._last_t_s
            if dt <= 0.0:
                raise SafetyStop(
                    "command_time",
                    f"command for t = {t_s:.6f} s is not after the previous one "
                    f"(t = {self._last_t_s:.6f} s); refusing a step of undefined speed",
                )
            speed = np.abs(q - self._last_rad) / dt
            too_fast = speed > self.max_velocity_rad_s * self.speed_tolerance
            if np.any(too_fast):
                j = int(np.argmax(too_fast))
                raise SafetyStop(
                    "command_speed",
                    f"{self.joint_names[j]} command step {np.degrees(speed[j]):.1f}°/s over "
                    f"its limit {np.degrees(self.max_velocity_rad_s[j]):.1f}°/s",
                )
        problem = None if self.collision is None else self.collision(q)
        if problem is not None:
            raise SafetyStop("command_collision", f"command refused: {problem}")

    def send(self, driver: Driver, command: JointCommand, t_s: float, period_s: float) -> None:
        """Check, then write: the only way a run loop sends a command to a driver.

        The command written at cycle time ``t_s`` is the set-point for ``t_s + period_s``.
        """
        if not self.armed:
            raise SafetyStop("not_armed", "not armed: refusing to write a command (give --arm)")
        self.check(command.position_rad, t_s + period_s)
        driver.write(command, t_s, period_s)
        self.writes += 1
        self._last_rad = np.asarray(command.position_rad, dtype=float).copy()
        self._last_t_s = float(t_s + period_s)


# ---------------------------------------------------------------------- the measured arm


@dataclass(frozen=True)
class MonitorLimits:
    """What the run loop allows the *measured* arm, every cycle (formulas in ``MotionMonitor``).

    Three bounds are derived, not set, unless given here (None):

    - ``response_s``, how long the arm may trail a set-point after the cycle that wrote it:
      the driver's ``response_s()`` (Modbus: one streamed cycle's measured link time plus
      the drive's commissioned ramp time), one control period if the driver states none;
    - ``max_gap_s``, the longest time between two samples: the driver's
      ``max_unwatched_s()`` (Modbus: half the drives' communication watchdog PA2_95, the
      time the drive itself allows a master to be silent, halved), none for an arm that
      moves only inside the loop's calls (the simulated arm);
    - ``path_deviation_limit_mm``, the end effector's distance from the checked path: the
      world's collision margin (the path was checked with it: an arm within it of the path
      does not reach an obstacle; the swept check measures the real clearance), or without
      a margin the most one control period at the speed limits moves the end effector.

    ``catch_up`` is the drive's speed margin over the joint's limit (the Modbus driver sets
    the drives' speed to 1.2 × the limit): how fast a lag left by a late cycle is made up;
    ``resolution_deg`` is the collision model's resolution (the trajectory is checked at the
    same step), the step of the swept check between two measurements; a step over
    ``sweep_cap_deg`` (a runaway, stopped anyway) is checked at the measured pose only.
    """

    limit_tolerance_deg: float = 0.1
    following_static_deg: float = 1.0
    response_s: float | None = None
    catch_up: float = 0.2
    max_gap_s: float | None = None
    speed_slack: float = 1.5
    step_tolerance_deg: float = 0.1
    path_deviation_limit_mm: float | None = None
    resolution_deg: float = 0.25
    sweep_cap_deg: float = 30.0


@dataclass(frozen=True)
class MonitorBounds:
    """The derived bounds of one run (``MonitorLimits``' None resolved), and where each
    came from (for the stop's message)."""

    response_s: float
    max_gap_s: float
    max_gap_source: str
    path_deviation_mm: float
    path_deviation_source: str


@dataclass(frozen=True)
class CycleFigures:
    """One cycle's figures for the measured arm: the swept clearance (None without obstacles),
    the following error per joint (deg), the path deviation (deg: the joint-space offset beyond
    the read's skew; mm at the end effector) and the time lag (mm at the end effector)."""

    clearance_mm: float | None
    following_deg: np.ndarray
    path_deviation_deg: float
    path_deviation_mm: float
    time_lag_mm: float
    ee_position_mm: np.ndarray


@dataclass
class _Sample:
    q_rad: np.ndarray
    t_s: float


class MotionMonitor:
    """Checks what the arm does, from the measured joints, whatever the drive says of itself.

    Each cycle ``observe(q, t, tau)`` (``q`` measured at run time ``t``, ``tau`` into the
    trajectory), after the previous measurement ``q_prev`` at ``t_prev`` (dt = t − t_prev), with
    the control period T, per joint j (v_j its speed limit):

    - joint limits: lower_j − tol ≤ q_j ≤ upper_j + tol (tol = ``limit_tolerance_deg``);
    - measured step: |q_j − q_prev_j| ≤ slack · v_j · min(dt + r, G) + step_tol (G the
      longest gap, r the read's duration: two readings of a joint are at most dt + r apart;
      slack covers the drive's own speed margin, 1.2 on the Fuji profile): a larger step is
      faster than the joint may move, or more than the mirror can have checked between two
      samples;
    - cycle time: dt ≤ G (``MonitorBounds.max_gap_s``: a longer gap leaves the arm
      unwatched longer than the drive itself allows its master to be silent);
    - swept collision: poses interpolated from q_prev to q at ``resolution_deg`` (whole-arm
      model, the world's margin), unless the clearances at q_prev and q exceed, together, how
      far any point can move between them (``World.travel_bound_mm``: no pose between can then
      be inside the margin); the cycle's clearance is the minimum over the poses checked;
    - following error against the trajectory's profile at the measurement time,
      |q_j − q_plan_j(tau)| ≤ v_j · (D + T + t_r) + e_static: a set-point is sent one period
      ahead, the drive may trail it by its response time t_r, and the plan moved on for
      D = max(dt + r, D_prev − c · dt) since the arm was last commanded in time (a late
      cycle's lag is made up at the drive's margin c only); t_r is
      ``MonitorBounds.response_s`` (60°/s at 60 Hz, r = 0, t_r = 23 ms: 4.4°);
    - path deviation: the distance of q from the checked path (the trajectory sampled at
      ``resolution_deg``, as a joint-space polyline): the offset from the nearest point, less
      v_j · r per joint (the skew of a sequential read) and ``axis_lead_rad`` (the drives take
      the last set-point step axis by axis, not along the chord), mapped to the end effector
      (and never
      more than the time lag: the planned pose is on the path too), ≤
      ``MonitorBounds.path_deviation_mm``. The time lag (end effector from q_plan(tau)) is
      reported.

    Any breach raises ``SafetyStop`` with one line naming the joint, the value and the bound;
    ``observe`` computes the cycle's figures first and hands them to ``report`` so that the
    breaching cycle is recorded too.
    """

    def __init__(
        self,
        world: World,
        trajectory: Trajectory,
        period_s: float,
        limits: MonitorLimits | None = None,
        *,
        response_s: float | None = None,
        max_unwatched_s: float | None = None,
    ) -> None:
        """``response_s`` and ``max_unwatched_s``: what the driver states
        (``Driver.response_s``, ``Driver.max_unwatched_s``), used where ``limits`` gives
        None."""
        self.world = world
        self.robot = world.robot
        self.trajectory = trajectory
        self.period_s = float(period_s)
        self.limits = limits or MonitorLimits()
        self.v_max_rad_s = np.radians(self.robot.max_velocity_deg_s)
        self._path_rad = checked_path(trajectory, self.limits.resolution_deg, self.v_max_rad_s)
        self._path_ee_mm = self.robot.forward(self._path_rad)
        ab = np.diff(self._path_rad, axis=0)  # the polyline's segments: start, step, |step|²
        length2 = np.einsum("ij,ij->i", ab, ab)
        self._path_segments = (self._path_rad[:-1], ab, np.where(length2 > 0, length2, 1.0))
        self.bounds = self._derive_bounds(response_s, max_unwatched_s)
        self._previous: _Sample | None = None
        self._checked_end: tuple[np.ndarray, float, int] | None = None  # pose, clearance, revision
        self._last_command_rad: np.ndarray | None = None
        self._command_step_rad = np.zeros(len(self.v_max_rad_s))
        self._debt_s = 0.0

    def _derive_bounds(
        self, response_s: float | None, max_unwatched_s: float | None
    ) -> MonitorBounds:
        lim = self.limits
        if lim.max_gap_s is not None:
            gap_s, gap_source = lim.max_gap_s, "the monitor's limit"
        elif max_unwatched_s is not None:
            gap_s, gap_source = max_unwatched_s, "half the drives' watchdog"
        else:
            gap_s, gap_source = math.inf, "none: the arm moves only inside the loop's calls"
        if lim.path_deviation_limit_mm is not None:
            path_mm, path_source = lim.path_deviation_limit_mm, "the monitor's limit"
        elif self.world.margin_mm > 0:
            path_mm, path_source = self.world.margin_mm, "the collision margin"
        else:
            path_mm, path_source = self.period_reach_mm(), "one period at the speed limits"
        response = lim.response_s if lim.response_s is not None else response_s
        return MonitorBounds(
            response_s=self.period_s if response is None else float(response),
            max_gap_s=float(gap_s),
            max_gap_source=gap_source,
            path_deviation_mm=float(path_mm),
            path_deviation_source=path_source,
        )

    def period_reach_mm(self) -> float:
        """The farthest the end effector moves from any pose of the checked path when every
        joint moves v_j · T, in the worst of the sign combinations."""
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=len(self.v_max_rad_s))))
        steps = signs * self.v_max_rad_s * self.period_s
        moved = self.robot.forward(self._path_rad[:, None, :] + steps[None, :, :])
        return float(np.max(np.linalg.norm(moved - self._path_ee_mm[:, None, :], axis=-1)))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    def start(self, q_rad: np.ndarray, t_s: float) -> None:
        """The measurement before the first cycle (at activation)."""
        self._previous = _Sample(np.asarray(q_rad, dtype=float).copy(), float(t_s))
        self._last_command_rad = self._previous.q_rad.copy()
        self._command_step_rad = np.zeros_like(self._last_command_rad)

    def commanded(self, q_rad: np.ndarray) -> None:
        """A set-point was written (the next samples show the drives on their way to it)."""
        q = np.asarray(q_rad, dtype=float)
        if self._last_command_rad is not None:
            self._command_step_rad = np.abs(q - self._last_command_rad)
        self._last_command_rad = q.copy()

    def axis_lead_rad(self) -> np.ndarray:
        """How far each joint may lead the chord of the last set-point step s: the drives
        take a step axis by axis, each at its own speed u_j = (1 + c) · v_j, so joint j is
        done after t_j = |s_j| / u_j while the slowest takes t_max: |s_j| · (1 − t_j / t_max)."""
        step = self._command_step_rad
        t_axis = step / (self.v_max_rad_s * (1.0 + self.limits.catch_up))
        t_max = float(np.max(t_axis))
        return np.zeros_like(step) if t_max <= 0.0 else step * (1.0 - t_axis / t_max)

    def observe(
        self,
        q_rad: np.ndarray,
        t_s: float,
        tau_s: float,
        report: Callable[[CycleFigures], None] | None = None,
        read_s: float = 0.0,
        *,
        plan_rad: np.ndarray | None = None,
    ) -> CycleFigures:
        """Check one measurement taken over ``read_s`` from ``t_s`` (axes are read one after
        the other); ``report`` gets the figures before any breach is raised. ``plan_rad``: the
        trajectory at ``tau_s`` if the caller has sampled it already."""
        q = np.asarray(q_rad, dtype=float)
        if q.shape != self.robot.lower_rad.shape or not np.all(np.isfinite(q)):
            raise SafetyStop("measurement_invalid", f"measured joints {q!r} are not 3 angles")
        previous = self._previous or _Sample(q.copy(), float(t_s))
        dt = max(float(t_s) - previous.t_s, 0.0)
        read_s = max(read_s, 0.0)
        step_limit = self._step_limit_rad(dt + read_s)
        step = np.abs(q - previous.q_rad)
        swept = previous.q_rad if np.max(step) <= math.radians(self.limits.sweep_cap_deg) else q
        clearance, closest = self._swept_clearance(swept, q)
        plan = self.trajectory.sample(tau_s) if plan_rad is None else plan_rad
        following = np.abs(q - plan)
        skew_rad = self.v_max_rad_s * read_s + self.axis_lead_rad()
        nearest, deviation_rad = self._path_deviation(q, skew_rad)
        ee, plan_ee, nearest_ee, off_ee = self.robot.forward(
            np.stack((q, plan, nearest, nearest + deviation_rad))
        )
        time_lag_mm = float(np.linalg.norm(ee - plan_ee))
        off_path_mm = float(np.linalg.norm(off_ee - nearest_ee))
        figures = CycleFigures(
            clearance_mm=clearance,
            following_deg=np.degrees(following),
            path_deviation_deg=math.degrees(float(np.linalg.norm(deviation_rad))),
            path_deviation_mm=min(off_path_mm, time_lag_mm),  # the planned pose is on the path
            time_lag_mm=time_lag_mm,
            ee_position_mm=ee,
        )
        self._previous = _Sample(q.copy(), float(t_s))
        if report is not None:
            report(figures)
        self._check_limits(q)
        self._check_cycle(dt)
        self._check_step(step, step_limit, dt + read_s)
        if closest is not None and closest.clearance_mm < 0.0:
            raise SafetyStop(
                "collision",
                f"twin sees {closest.link} {-closest.clearance_mm:.1f} mm inside the margin of "
                f"{closest.obstacle} (swept from the previous sample)",
            )
        self._debt_s = max(dt + read_s, self._debt_s - self.limits.catch_up * dt)
        self._check_following(following, self._debt_s)
        self._check_path(figures, deviation_rad)
        return figures

    def following_bound_rad(self, debt_s: float) -> np.ndarray:
        """v_j · (D + T + t_r) + e_static, per joint."""
        static = math.radians(self.limits.following_static_deg)
        window_s = debt_s + self.period_s + self.bounds.response_s
        return self.v_max_rad_s * window_s + static

    def _step_limit_rad(self, dt_s: float) -> np.ndarray:
        window = min(dt_s, self.bounds.max_gap_s)
        tol = math.radians(self.limits.step_tolerance_deg)
        return self.limits.speed_slack * self.v_max_rad_s * window + tol

    def _swept_clearance(
        self, q_from: np.ndarray, q_to: np.ndarray
    ) -> tuple[float | None, Clearance | None]:
        """The closest (link, obstacle) over the poses checked from ``q_from`` to ``q_to``: the
        end, and the poses between at ``resolution_deg`` unless the ends' clearances cover the
        motion. Every point moves at most b = ``World.travel_bound_mm(q_to − q_from)`` along it,
        so a pose between keeps at least (c_from + c_to − b) / 2 of clearance: with c_from +
        c_to > b (c_from measured at this very pose, on the same world, the cycle before)
        none of them can be inside the margin, and only the end is asked."""
        if not self.world.obstacles:
            return None, None
        self.world.set_joint_positions(q_to)
        end = self.world.min_clearance("body")
        closest = end
        resolution = math.radians(self.limits.resolution_deg)
        n = max(1, math.ceil(float(np.max(np.abs(q_to - q_from))) / resolution))
        if n > 1 and not self._covered(q_from, q_to, end):
            for s in np.linspace(0.0, 1.0, n + 1)[1:-1]:  # the start was checked the cycle before
                self.world.set_joint_positions(q_from + (q_to - q_from) * s)
                c = self.world.min_clearance("body")
                if c is not None and (closest is None or c.clearance_mm < closest.clearance_mm):
                    closest = c
            self.world.set_joint_positions(q_to)
        if end is not None:
            self._checked_end = (q_to.copy(), end.clearance_mm, self.world.revision)
        return (None if closest is None else closest.clearance_mm), closest

    def _covered(self, q_from: np.ndarray, q_to: np.ndarray, end: Clearance | None) -> bool:
        """Whether the clearances at both ends exceed, together, the travel bound of the move
        (``_swept_clearance``)."""
        known = self._checked_end
        if end is None or known is None or known[2] != self.world.revision:
            return False
        if not np.array_equal(known[0], q_from):
            return False
        bound = self.world.travel_bound_mm(q_to - q_from) + SWEEP_SLACK_MM
        return known[1] + end.clearance_mm > bound

    def _path_deviation(self, q: np.ndarray, skew_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest point of the checked polyline, and q's offset from it (rad) beyond what
        the read's skew and the drives' axis-by-axis motion explain (``skew_rad`` per joint)."""
        a, ab, length2 = self._path_segments
        along = np.einsum("ij,ij->i", q - a, ab) / length2
        s = np.minimum(np.maximum(along, 0.0), 1.0)  # np.clip's result, at a fraction of its cost
        points = a + ab * s[:, None]
        k = int(np.argmin(np.linalg.norm(q - points, axis=1)))
        offset = q - points[k]
        return points[k], np.sign(offset) * np.maximum(np.abs(offset) - skew_rad, 0.0)

    def _check_limits(self, q: np.ndarray) -> None:
        tol = math.radians(self.limits.limit_tolerance_deg)
        lower, upper = self.robot.lower_rad, self.robot.upper_rad
        excess = np.maximum(lower - tol - q, q - upper - tol)
        if np.any(excess > 0):
            j = int(np.argmax(excess))
            raise SafetyStop(
                "joint_limit",
                f"{self.joint_names[j]} measured {math.degrees(q[j]):.3f}° outside "
                f"[{math.degrees(lower[j]):.3f}, {math.degrees(upper[j]):.3f}]° "
                f"± {self.limits.limit_tolerance_deg:g}°",
            )

    def _check_step(self, step: np.ndarray, limit: np.ndarray, dt_s: float) -> None:
        if np.any(step > limit):
            j = int(np.argmax(step - limit))
            raise SafetyStop(
                "measured_step",
                f"{self.joint_names[j]} moved {math.degrees(step[j]):.3f}° in {dt_s * 1000:.1f} ms "
                f"between two samples, over the bound {math.degrees(limit[j]):.3f}° "
                f"({self.limits.speed_slack:g} × {math.degrees(self.v_max_rad_s[j]):.0f}°/s)",
            )

    def _check_cycle(self, dt_s: float) -> None:
        bound = self.bounds.max_gap_s
        if dt_s > bound:
            raise SafetyStop(
                "cycle_overrun",
                f"cycle took {dt_s * 1000:.1f} ms, over the bound {bound * 1000:.1f} ms "
                f"({self.bounds.max_gap_source}; the period is {self.period_s * 1000:.1f} ms)",
            )

    def _check_following(self, error: np.ndarray, debt_s: float) -> None:
        bound = self.following_bound_rad(debt_s)
        if np.any(error > bound):
            j = int(np.argmax(error - bound))
            raise SafetyStop(
                "following_error",
                f"{self.joint_names[j]} following error {math.degrees(error[j]):.2f}° from the "
                f"profile over the bound {math.degrees(bound[j]):.2f}°",
            )

    def _check_path(self, figures: CycleFigures, deviation_rad: np.ndarray) -> None:
        bound = self.bounds.path_deviation_mm
        if figures.path_deviation_mm > bound:
            j = int(np.argmax(np.abs(deviation_rad)))
            raise SafetyStop(
                "path_deviation",
                f"end effector {figures.path_deviation_mm:.1f} mm from the checked path, over "
                f"the bound {bound:.1f} mm ({self.bounds.path_deviation_source}; "
                f"{self.joint_names[j]} {math.degrees(deviation_rad[j]):+.2f}° off it)",
            )


def checked_path(
    trajectory: Trajectory, resolution_deg: float, v_max_rad_s: np.ndarray
) -> np.ndarray:
    """The trajectory sampled so that no joint moves more than ``resolution_deg`` between
    samples (as the collision check samples it): the checked path, (N ≥ 2, 3) rad."""
    dt = math.radians(resolution_deg) / float(np.max(v_max_rad_s))
    times = np.append(np.arange(0.0, trajectory.duration_s, dt), trajectory.duration_s)
    q = np.atleast_2d(trajectory.sample(times))
    return q if len(q) > 1 else np.vstack((q, q))
