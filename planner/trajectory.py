"""Time-parameterise a planner's grid path: a joint trajectory within velocity/acceleration limits.

A grid path moves one grid step per move, so it has a corner almost everywhere. Following it
literally would mean stopping at every corner. Instead the path is first reduced to its corners
(exact: collinear steps are merged), then, if a collision check is given, shortcut greedily:
from each kept waypoint jump to the farthest later waypoint whose straight joint-space segment is
free. Every segment of the result is re-checked with the same callable, so the trajectory never
leaves the collision model's free space. Each segment is a straight joint-space line run with a
synchronised trapezoidal profile (all joints start and stop together, the slowest joint at its
limit), stopping at each waypoint: velocity is continuous, acceleration bounded.

Angles: the path comes in degrees (grid convention), the trajectory is in radians. Pure numpy:
the collision check is a callable, so this module never imports pybullet or the twin.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# True if every configuration in a (M, 3) array of joint angles in degrees is collision-free.
SegmentFree = Callable[[np.ndarray], bool]
# The length (any unit, e.g. end-effector mm) of the polyline through a (M, 3) degree array.
PathLength = Callable[[np.ndarray], float]


class TrajectoryError(ValueError):
    """The path cannot be turned into a trajectory (bad input, or a segment collides)."""


@dataclass(frozen=True)
class Trajectory:
    """Straight joint-space segments between waypoints, each with a trapezoidal speed profile.

    ``times_s[k]`` is the arrival time at ``waypoints_rad[k]``; on segment k (from waypoint k
    to k+1) the path parameter s goes 0 → 1 with acceleration ``accel_s2[k]`` (1/s²) for
    ``ramp_s[k]`` seconds, cruises at ``peak_s[k]`` (1/s), and decelerates symmetrically.
    """

    waypoints_rad: np.ndarray
    times_s: np.ndarray
    ramp_s: np.ndarray
    peak_s: np.ndarray
    accel_s2: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def start_rad(self) -> np.ndarray:
        return self.waypoints_rad[0].copy()

    @property
    def goal_rad(self) -> np.ndarray:
        return self.waypoints_rad[-1].copy()

    def sample(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint positions (rad) at time t, clamped to the ends; shape (3,) or (len(t), 3)."""
        seg, s, _, _ = self._phase(t_s)
        return self._out(self.waypoints_rad[seg] + s[:, None] * self._deltas()[seg], t_s)

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint velocities (rad/s) at time t (zero outside the trajectory)."""
        seg, _, ds, _ = self._phase(t_s)
        return self._out(ds[:, None] * self._deltas()[seg], t_s)

    def acceleration(self, t_s: float | np.ndarray) -> np.ndarray:
        """Joint accelerations (rad/s²) at time t (the profile's piecewise-constant value)."""
        seg, _, _, dds = self._phase(t_s)
        return self._out(dds[:, None] * self._deltas()[seg], t_s)

    @staticmethod
    def _out(values: np.ndarray, t_s: float | np.ndarray) -> np.ndarray:
        return values[0] if np.ndim(t_s) == 0 else values

    def _deltas(self) -> np.ndarray:
        """Per-segment joint displacement; one zero row when there is no segment."""
        d = np.diff(self.waypoints_rad, axis=0)
        return d if len(d) else np.zeros_like(self.waypoints_rad)

    def _phase(
        self, t_s: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Segment index, path parameter s ∈ [0, 1], ds/dt and d²s/dt² for each t."""
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        n_seg = len(self.times_s) - 1
        if n_seg == 0:
            zeros = np.zeros_like(t)
            return np.zeros(t.shape, dtype=int), zeros, zeros, zeros
        seg = np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, n_seg - 1)
        tau = t - self.times_s[seg]
        rest = np.maximum(self.times_s[seg + 1] - t, 0.0)
        ramp, peak, acc = self.ramp_s[seg], self.peak_s[seg], self.accel_s2[seg]
        rising, falling = tau < ramp, rest < ramp
        s = np.where(
            rising,
            0.5 * acc * tau**2,
            np.where(falling, 1.0 - 0.5 * acc * rest**2, 0.5 * acc * ramp**2 + peak * (tau - ramp)),
        )
        ds = np.where(rising, acc * tau, np.where(falling, acc * rest, peak))
        dds = np.where(rising, acc, np.where(falling, -acc, 0.0))
        ended = rest <= 0.0
        return seg, np.clip(s, 0.0, 1.0), np.where(ended, 0.0, ds), np.where(ended, 0.0, dds)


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


def shortcut(
    waypoints_deg: np.ndarray,
    segment_free: SegmentFree,
    step_deg: float,
    path_length: PathLength | None = None,
    max_lengthening: float = 0.01,
) -> np.ndarray:
    """Greedy shortcut: from each kept waypoint jump to the farthest one reachable in a line.

    With ``path_length`` (e.g. the end-effector path length, the planner's cost) a shortcut is
    taken only if it is at most ``max_lengthening`` (relative) longer than the part of the path
    it replaces, so the executed path keeps the plan's character. Falls back to the next
    waypoint when nothing farther qualifies; raises TrajectoryError if even that segment
    collides (the input path itself is not free in this collision model).
    """
    pieces = [segment_samples(a, b, step_deg) for a, b in itertools.pairwise(waypoints_deg)]
    lengths = [0.0] if path_length is None else [path_length(p) for p in pieces]
    cumulative = np.concatenate(([0.0], np.cumsum(lengths)))
    kept = [0]
    i, last = 0, len(waypoints_deg) - 1
    while i < last:
        for j in range(last, i, -1):
            line = segment_samples(waypoints_deg[i], waypoints_deg[j], step_deg)
            if j > i + 1 and path_length is not None:
                budget = (1.0 + max_lengthening) * (cumulative[j] - cumulative[i]) + 1e-9
                if path_length(line) > budget:
                    continue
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


def _segment_profile(
    delta_rad: np.ndarray, max_velocity_rad_s: np.ndarray, max_acceleration_rad_s2: np.ndarray
) -> tuple[float, float, float, float]:
    """Duration, ramp time, peak ds/dt and d²s/dt² of a synchronised trapezoid along one segment."""
    span = np.abs(delta_rad)
    moving = span > 0.0
    v_s = float(np.min(max_velocity_rad_s[moving] / span[moving]))
    a_s = float(np.min(max_acceleration_rad_s2[moving] / span[moving]))
    if v_s * v_s / a_s >= 1.0:
        ramp = float(np.sqrt(1.0 / a_s))
        return 2.0 * ramp, ramp, a_s * ramp, a_s
    ramp = v_s / a_s
    return 2.0 * ramp + (1.0 - v_s * ramp) / v_s, ramp, v_s, a_s


def retime(
    path_deg: np.ndarray,
    max_velocity_rad_s: np.ndarray,
    max_acceleration_rad_s2: np.ndarray,
    segment_free: SegmentFree | None = None,
    check_step_deg: float = 0.25,
    path_length: PathLength | None = None,
    max_lengthening: float = 0.01,
) -> Trajectory:
    """Build the trajectory for a grid path (degrees) within per-joint velocity/acceleration limits.

    Without ``segment_free`` the path's own geometry is kept (only collinear steps merged);
    with it the path is shortcut (no longer than ``max_lengthening`` over the replaced part
    by ``path_length``, if given) and every resulting segment is verified free.
    """
    v_max = np.asarray(max_velocity_rad_s, dtype=float)
    a_max = np.asarray(max_acceleration_rad_s2, dtype=float)
    way = corners(path_deg)
    for name, lim in (("velocity", v_max), ("acceleration", a_max)):
        if lim.shape != (way.shape[1],) or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
            raise TrajectoryError(
                f"max {name} must be {way.shape[1]} positive numbers, got {lim!r}"
            )
    if check_step_deg <= 0:
        raise TrajectoryError(f"check_step_deg must be > 0, got {check_step_deg}")
    if segment_free is not None:
        way = shortcut(way, segment_free, check_step_deg, path_length, max_lengthening)
    way_rad = np.radians(way)
    times, ramps, peaks, accels = [0.0], [], [], []
    for a, b in itertools.pairwise(way_rad):
        dur, ramp, peak, acc = _segment_profile(b - a, v_max, a_max)
        times.append(times[-1] + dur)
        ramps.append(ramp)
        peaks.append(peak)
        accels.append(acc)
    return Trajectory(
        waypoints_rad=way_rad,
        times_s=np.asarray(times),
        ramp_s=np.asarray(ramps),
        peak_s=np.asarray(peaks),
        accel_s2=np.asarray(accels),
    )
