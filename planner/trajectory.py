"""Time-parameterise a planner's grid path: a joint trajectory within velocity/acceleration limits.

A grid path moves one grid step per move, so it has a corner almost everywhere. Following it
literally would mean stopping at every corner. Instead the path is first reduced to its corners
(exact: collinear steps are merged), then, if a collision check is given, shortcut greedily:
from each kept waypoint jump to the farthest later waypoint whose straight joint-space segment
is free (and, with a path-length callable, that is no longer than the part it replaces).

Timing. Without a collision check every segment is a straight joint-space line run with a
synchronised trapezoid (all joints start and stop together, the slowest at its limit), halting
at each waypoint, so the path's geometry is kept exactly. With a check, the waypoints become
via points passed without stopping: linear segments with parabolic blends (LSPB, each joint
at its acceleration limit in the blends, all joints sharing the segment times). Blends cut
corners, so the blended trajectory is sampled and re-checked; wherever it collides the nearest
via point becomes a stop again, until the whole trajectory is free. Either way velocity is
continuous and velocity and acceleration stay within the per-joint limits.

Representation: piecewise-quadratic joint motion, q(t) = q0 + v0·τ + ½·a·τ² on each interval
between knots. Angles: the path comes in degrees (grid convention), the trajectory is in
radians. Pure numpy: the collision check is a callable, so this never imports pybullet or twin.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# True if every configuration in a (M, 3) array of joint angles in degrees is collision-free.
SegmentFree = Callable[[np.ndarray], bool]
# The length (any unit, e.g. end-effector mm) of the polyline through a (M, 3) degree array.
PathLength = Callable[[np.ndarray], float]

MAX_TIMING_ROUNDS = 2000
STRETCH = 1.02


class TrajectoryError(ValueError):
    """The path cannot be turned into a trajectory (bad input, or a segment collides)."""


@dataclass(frozen=True)
class Trajectory:
    """Piecewise-quadratic joint motion through ``waypoints_rad``.

    On interval k, from ``knots_s[k]`` to ``knots_s[k+1]``, joint j moves as
    ``q0[k, j] + v0[k, j]·τ + ½·a[k, j]·τ²`` (τ = time into the interval). ``stops`` marks the
    waypoints where the arm comes to rest (always the first and the last).
    """

    waypoints_rad: np.ndarray
    stops: np.ndarray
    knots_s: np.ndarray
    q0_rad: np.ndarray
    v0_rad_s: np.ndarray
    a_rad_s2: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.knots_s[-1])

    @property
    def goal_rad(self) -> np.ndarray:
        return self.waypoints_rad[-1].copy()

    def sample(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint positions (rad) at time t, clamped to the ends; shape (J,) or (len(t), J)."""
        one = isinstance(t_s, float | int)  # one time (the control loop's, twice a cycle)
        k, tau = self._locate_one(t_s) if one else self._locate(t_s)
        q = self.q0_rad[k] + self.v0_rad_s[k] * tau + 0.5 * self.a_rad_s2[k] * (tau * tau)
        return q if one else self._out(q, t_s)

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint velocities (rad/s) at time t (zero outside the trajectory)."""
        one = isinstance(t_s, float | int)
        k, tau = self._locate_one(t_s) if one else self._locate(t_s)
        v = self.v0_rad_s[k] + self.a_rad_s2[k] * tau
        if one:
            return np.zeros_like(v) if t_s < 0.0 or t_s >= self.duration_s else v
        return self._out(np.where(self._outside(t_s), 0.0, v), t_s)

    def acceleration(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint accelerations (rad/s²) at time t (piecewise constant; zero outside)."""
        k, _ = self._locate(t_s)
        return self._out(np.where(self._outside(t_s), 0.0, self.a_rad_s2[k]), t_s)

    def _locate(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        k = np.clip(np.searchsorted(self.knots_s, t, side="right") - 1, 0, len(self.q0_rad) - 1)
        return k, (t - self.knots_s[k])[:, None]

    def _locate_one(self, t_s: float) -> tuple[int, float]:
        """``_locate`` for one time, in plain floats: the loop's samples build no arrays."""
        t = min(max(float(t_s), 0.0), self.duration_s)
        k = int(np.searchsorted(self.knots_s, t, side="right")) - 1
        k = min(max(k, 0), len(self.q0_rad) - 1)
        return k, t - float(self.knots_s[k])

    def _outside(self, t_s: float | np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        return ((t < 0.0) | (t >= self.duration_s))[:, None]

    @staticmethod
    def _out(values: np.ndarray, t_s: float | np.ndarray) -> np.ndarray:
        return values[0] if np.ndim(t_s) == 0 else values


def corners(path_deg: np.ndarray, tol_deg: float = 1e-9) -> np.ndarray:
    """The path's ends and corners: collinear steps merged, repeated points dropped."""
    p = np.asarray(path_deg, dtype=float)
    if p.ndim != 2 or p.shape[0] == 0 or not np.all(np.isfinite(p)):
        raise TrajectoryError(
            f"path must be a non-empty (N, joints) array of finite angles, got {p.shape}"
        )
    keep = np.concatenate(([True], np.any(np.abs(np.diff(p, axis=0)) > tol_deg, axis=1)))
    p = p[keep]
    if len(p) <= 2:
        return p
    d = np.diff(p, axis=0)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    turn = np.linalg.norm(unit[1:] - unit[:-1], axis=1) > 1e-9
    return p[np.concatenate(([True], turn, [True]))]


def segment_samples(a_deg: np.ndarray, b_deg: np.ndarray, step_deg: float) -> np.ndarray:
    """Points on the straight segment a→b, no joint moving more than step_deg between samples."""
    n = max(1, int(np.ceil(np.max(np.abs(b_deg - a_deg)) / step_deg)))
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return a_deg + s * (b_deg - a_deg)


class LengthBudget:
    """The shortcutting rule both execution modes follow: a straight jump from waypoint i to
    waypoint j may be at most ``max_lengthening`` (relative) longer by ``path_length`` than the
    part of the path it replaces (each measured on samples ``step_deg`` apart), so the executed
    path keeps the plan's character. An infinite ``max_lengthening`` allows every jump."""

    def __init__(
        self,
        waypoints_deg: np.ndarray,
        path_length: PathLength,
        max_lengthening: float,
        step_deg: float,
    ) -> None:
        self.waypoints_deg = waypoints_deg
        self.path_length = path_length
        self.factor = 1.0 + max_lengthening
        self.step_deg = step_deg
        pieces = [segment_samples(a, b, step_deg) for a, b in itertools.pairwise(waypoints_deg)]
        lengths = [path_length(p) for p in pieces] if math.isfinite(max_lengthening) else []
        self.along = np.concatenate(([0.0], np.cumsum(lengths)))

    def allows(self, i: int, j: int) -> bool:
        """Whether the straight jump from waypoint i to waypoint j keeps within the budget."""
        if not math.isfinite(self.factor) or j <= i + 1:
            return True
        line = segment_samples(self.waypoints_deg[i], self.waypoints_deg[j], self.step_deg)
        return self.path_length(line) <= self.factor * (self.along[j] - self.along[i]) + 1e-9


def shortcut(
    waypoints_deg: np.ndarray,
    segment_free: SegmentFree,
    step_deg: float,
    path_length: PathLength | None = None,
    max_lengthening: float = 0.01,
) -> np.ndarray:
    """Greedy shortcut: from each kept waypoint jump to the farthest one reachable in a line.

    With ``path_length`` (e.g. the end-effector path length, the planner's cost) a shortcut is
    taken only within its ``LengthBudget``. Falls back to the next waypoint when nothing
    farther qualifies; raises TrajectoryError if even that segment collides (the input path
    itself is not free in this collision model).
    """
    budget = (
        None
        if path_length is None
        else LengthBudget(waypoints_deg, path_length, max_lengthening, step_deg)
    )
    kept = [0]
    i, last = 0, len(waypoints_deg) - 1
    while i < last:
        for j in range(last, i, -1):
            if budget is not None and not budget.allows(i, j):
                continue
            line = segment_samples(waypoints_deg[i], waypoints_deg[j], step_deg)
            if segment_free(line):
                break
        else:
            raise TrajectoryError(
                f"path segment {np.round(waypoints_deg[i], 3).tolist()}° → "
                f"{np.round(waypoints_deg[i + 1], 3).tolist()}° collides in the collision model"
            )
        kept.append(j)
        i = j
    return waypoints_deg[kept]


def _phases_to_trajectory(
    waypoints_rad: np.ndarray, stops: np.ndarray, phases: list[list[tuple[float, float]]]
) -> Trajectory:
    """Integrate per-joint (end time, acceleration) phase lists into one Trajectory.

    All joints start at rest at the first waypoint; the knots are the union of every joint's
    phase boundaries, so each joint has one constant acceleration per interval.
    """
    ends = sorted({0.0, *(end for joint in phases for end, _ in joint)})
    knots = np.asarray(ends)
    if len(knots) == 1:
        knots = np.array([0.0, 0.0])
    n_int, n_j = len(knots) - 1, waypoints_rad.shape[1]
    accel = np.zeros((n_int, n_j))
    mids = 0.5 * (knots[:-1] + knots[1:])
    for j, joint in enumerate(phases):
        if not joint:
            continue
        boundaries = np.asarray([end for end, _ in joint])
        values = np.asarray([a for _, a in joint])
        idx = np.clip(np.searchsorted(boundaries, mids, side="left"), 0, len(joint) - 1)
        accel[:, j] = values[idx]
    q0 = np.zeros((n_int, n_j))
    v0 = np.zeros((n_int, n_j))
    q, v = waypoints_rad[0].astype(float).copy(), np.zeros(n_j)
    for k in range(n_int):
        dt = knots[k + 1] - knots[k]
        q0[k], v0[k] = q, v
        q = q + v * dt + 0.5 * accel[k] * dt * dt
        v = v + accel[k] * dt
    return Trajectory(waypoints_rad, stops, knots, q0, v0, accel)


def _stop_segment_timing(
    delta_rad: np.ndarray, v_max: np.ndarray, a_max: np.ndarray
) -> tuple[float, float, float]:
    """The synchronised rest-to-rest trapezoid of a straight segment: its normalised
    acceleration (of the fraction covered, 1/s²), ramp time and duration."""
    span = np.abs(delta_rad)
    moving = span > 0.0
    if not np.any(moving):
        return 0.0, 0.0, 0.0
    v_s = float(np.min(v_max[moving] / span[moving]))
    a_s = float(np.min(a_max[moving] / span[moving]))
    if v_s * v_s / a_s >= 1.0:
        ramp = math.sqrt(1.0 / a_s)
        return a_s, ramp, 2.0 * ramp
    ramp = v_s / a_s
    return a_s, ramp, 2.0 * ramp + (1.0 - v_s * ramp) / v_s


def stop_segment_duration_s(delta_rad: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> float:
    """How long the straight segment ``delta_rad`` takes from rest to rest within the limits."""
    return _stop_segment_timing(delta_rad, v_max, a_max)[2]


def _stop_segment_phases(
    delta_rad: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, t0_s: float
) -> tuple[float, list[list[tuple[float, float]]]]:
    """A straight segment from rest to rest: the synchronised trapezoid, as per-joint phases."""
    a_s, ramp, duration = _stop_segment_timing(delta_rad, v_max, a_max)
    if duration == 0.0:
        return 0.0, [[] for _ in delta_rad]
    phases = []
    for d in delta_rad:
        acc = a_s * d
        phases.append([(t0_s + ramp, acc), (t0_s + duration - ramp, 0.0), (t0_s + duration, -acc)])
    return duration, phases


@dataclass(frozen=True)
class _Lspb:
    """One joint's linear-segment-parabolic-blend timing through a chunk of n ≥ 2 segments."""

    velocities: np.ndarray  # (n,) velocity on each linear part
    blends: np.ndarray  # (n + 1,) blend durations at each via (first and last from/to rest)
    accels: np.ndarray  # (n + 1,) blend accelerations
    linear: np.ndarray  # (n,) durations of the linear parts


def _lspb_joint(q: np.ndarray, durations: np.ndarray, a_max: float) -> tuple[_Lspb, np.ndarray]:
    """Craig's LSPB through via points q (n+1 values) with segment times ``durations`` (n).

    Returns the timing and a mask of the segments whose time is too short for the limit.
    """
    n = len(durations)
    dq = np.diff(q)
    v = dq / durations
    blends = np.zeros(n + 1)
    accels = np.zeros(n + 1)
    short = np.zeros(n, dtype=bool)
    for end, seg, sign in ((0, 0, 1.0), (n, n - 1, -1.0)):
        if dq[seg] == 0.0:
            continue
        root = durations[seg] ** 2 - 2.0 * abs(dq[seg]) / a_max
        if root < 0.0:
            short[seg] = True
            continue
        blends[end] = durations[seg] - math.sqrt(root)
        v[seg] = dq[seg] / (durations[seg] - 0.5 * blends[end])
        accels[end] = sign * math.copysign(a_max, dq[seg])
    dv = np.diff(v)
    blends[1:n] = np.abs(dv) / a_max
    accels[1:n] = np.sign(dv) * a_max
    linear = durations - 0.5 * (blends[:-1] + blends[1:])
    linear[0] -= 0.5 * blends[0]
    linear[-1] -= 0.5 * blends[-1]
    short |= linear < 0.0
    return _Lspb(v, blends, accels, linear), short


def _lspb_chunk_phases(
    vias: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, t0_s: float
) -> tuple[float, list[list[tuple[float, float]]]]:
    """Pass through the chunk's interior vias without stopping; rest at its two ends.

    Segment times start at what the speed limits allow and are stretched where a joint's
    blends do not fit or its linear velocity would exceed its limit.
    """
    deltas = np.abs(np.diff(vias, axis=0))
    durations = np.max(deltas / v_max, axis=1) + 1e-9
    for _ in range(MAX_TIMING_ROUNDS):
        timed = [_lspb_joint(vias[:, j], durations, a_max[j]) for j in range(vias.shape[1])]
        bad = np.zeros(len(durations), dtype=bool)
        for j, (plan, short) in enumerate(timed):
            bad |= short | (np.abs(plan.velocities) > v_max[j] * (1 + 1e-9))
        if not np.any(bad):
            break
        durations = np.where(bad, durations * STRETCH, durations)
    else:
        raise TrajectoryError("could not time the blended segments within the limits")
    n = len(durations)
    via_times = t0_s + np.concatenate(([0.0], np.cumsum(durations)))
    phases = []
    for plan, _ in timed:
        joint: list[tuple[float, float]] = [(t0_s + plan.blends[0], plan.accels[0])]
        for k in range(n):
            last = k == n - 1
            end_linear = via_times[k + 1] - (plan.blends[n] if last else 0.5 * plan.blends[k + 1])
            joint.append((end_linear, 0.0))
            if not last:
                joint.append((via_times[k + 1] + 0.5 * plan.blends[k + 1], plan.accels[k + 1]))
        joint.append((via_times[-1], plan.accels[-1]))
        phases.append(joint)
    return float(via_times[-1] - t0_s), phases


def build(
    waypoints_rad: np.ndarray, stops: np.ndarray, v_max: np.ndarray, a_max: np.ndarray
) -> Trajectory:
    """The trajectory through the waypoints: at rest where ``stops`` is set, blended elsewhere."""
    stop_idx = np.flatnonzero(stops)
    t = 0.0
    phases: list[list[tuple[float, float]]] = [[] for _ in range(waypoints_rad.shape[1])]
    for a, b in itertools.pairwise(stop_idx):
        if b == a + 1:
            duration, chunk = _stop_segment_phases(
                waypoints_rad[b] - waypoints_rad[a], v_max, a_max, t
            )
        else:
            duration, chunk = _lspb_chunk_phases(waypoints_rad[a : b + 1], v_max, a_max, t)
        for joint, extra in zip(phases, chunk, strict=True):
            joint.extend(extra)
        t += duration
    return _phases_to_trajectory(waypoints_rad, stops, phases)


def _first_collision_s(
    traj: Trajectory, segment_free: SegmentFree, step_deg: float, v_max: np.ndarray
) -> float | None:
    """Time of the first sampled configuration that is not free (no joint moves more than
    ``step_deg`` between samples), or None."""
    dt = math.radians(step_deg) / float(np.max(v_max))
    times = np.append(np.arange(0.0, traj.duration_s, dt), traj.duration_s)
    q_deg = np.degrees(traj.sample(times))
    if segment_free(q_deg):  # one call for the whole trajectory: the usual case
        return None
    lo, hi = 0, len(q_deg)  # the first sample that is not free lies in [lo, hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if segment_free(q_deg[lo:mid]):
            lo = mid
        else:
            hi = mid
    return float(times[lo])


def blend_checked(
    waypoints_rad: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    segment_free: SegmentFree,
    step_deg: float,
    rests: np.ndarray,
) -> Trajectory:
    """Blend through every via not in ``rests``, then turn vias back into stops until the
    trajectory is free."""
    stops = np.asarray(rests, dtype=bool).copy()
    stops[[0, -1]] = True
    while True:
        traj = build(waypoints_rad, stops, v_max, a_max)
        hit = _first_collision_s(traj, segment_free, step_deg, v_max)
        if hit is None:
            return traj
        arrival = _via_times(traj)
        candidates = np.flatnonzero(~stops)
        if len(candidates) == 0:
            raise TrajectoryError("the stop-and-go trajectory collides; the path is not free")
        stops[candidates[np.argmin(np.abs(arrival[candidates] - hit))]] = True


def _via_times(traj: Trajectory) -> np.ndarray:
    """When the trajectory passes closest to each waypoint (joint-space distance)."""
    times = np.linspace(0.0, traj.duration_s, 4000)
    q = traj.sample(times)
    d = np.linalg.norm(q[None, :, :] - traj.waypoints_rad[:, None, :], axis=2)
    return times[np.argmin(d, axis=1)]


def retime(
    path_deg: np.ndarray,
    max_velocity_rad_s: np.ndarray,
    max_acceleration_rad_s2: np.ndarray,
    segment_free: SegmentFree | None = None,
    check_step_deg: float = 0.25,
    path_length: PathLength | None = None,
    max_lengthening: float = 0.01,
    rest_at: tuple[int, ...] = (),
) -> Trajectory:
    """Build the trajectory for a grid path (degrees) within per-joint velocity/acceleration limits.

    Without ``segment_free`` the path's own geometry is kept (only collinear steps merged) and
    the arm stops at every corner. With it the path is shortcut (no longer than
    ``max_lengthening`` over the replaced part by ``path_length``, if given) and blended through
    its waypoints, and the final trajectory is verified free. The path points with indices in
    ``rest_at`` are kept and passed at rest: shortcuts never jump over them.
    """
    p = np.asarray(path_deg, dtype=float)
    if p.ndim != 2 or p.shape[0] == 0 or not np.all(np.isfinite(p)):
        raise TrajectoryError(
            f"path must be a non-empty (N, joints) array of finite angles, got {p.shape}"
        )
    v_max = np.asarray(max_velocity_rad_s, dtype=float)
    a_max = np.asarray(max_acceleration_rad_s2, dtype=float)
    for name, lim in (("velocity", v_max), ("acceleration", a_max)):
        if lim.shape != (p.shape[1],) or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
            raise TrajectoryError(f"max {name} must be {p.shape[1]} positive numbers, got {lim!r}")
    if check_step_deg <= 0:
        raise TrajectoryError(f"check_step_deg must be > 0, got {check_step_deg}")
    if any(not 0 <= i < len(p) for i in rest_at):
        raise TrajectoryError(f"rest_at indices {rest_at} outside the path's {len(p)} points")
    cuts = sorted({0, len(p) - 1, *rest_at})
    way, rests = [p[0]], [True]
    for a, b in itertools.pairwise(cuts):
        section = corners(p[a : b + 1])
        if segment_free is not None:
            section = shortcut(section, segment_free, check_step_deg, path_length, max_lengthening)
        way.extend(section[1:])
        rests.extend([False] * (len(section) - 2) + [True] * (len(section) > 1))
    way_rad, stops = np.radians(np.asarray(way)), np.asarray(rests)
    if segment_free is None:
        return build(way_rad, np.ones(len(way_rad), dtype=bool), v_max, a_max)
    return blend_checked(way_rad, v_max, a_max, segment_free, check_step_deg, stops)
