"""The trajectory of segment mode: the fewest-stop certified segments, at rest at each waypoint.

Segment mode gives the drives whole moves (``drivers.modbus_segments``): one synchronised
rest-to-rest trapezoid per straight joint-space segment, the segments the collision check
covered. The drives cannot blend one move into the next (what the positioning data's
"continuation" does between sets is not confirmed), so the arm stops at every waypoint; to
keep stops rare the planner's grid path is merged into the quickest chain of straight
segments (``planner.segments.fewest_stops``) that the planner's continuous certificate clears
with the problem's margin and that the twin's whole-arm model confirms at the swept check's
resolution (0.25°) with the shortcut buffer kept, each merge at most ``max_lengthening`` (1 %
by default) longer at the end effector than the part of the path it replaces (the blended
trajectory's rule; inf: the quickest certified chain, whatever its length). The loop
samples this trajectory, so what it commands, checks and records is what the drives do. The
dwell (one loop period by default) at each interior waypoint absorbs the START's timing: a
START comes up to one cycle after its time, and the next one must not come before the drives
have arrived.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.collision import CollisionChecker
from planner.segments import fewest_stops
from planner.trajectory import PathLength, Trajectory, build, segment_samples
from twin.execution.safety import ClearanceCheck

REST_RAD_S = 1e-9
CHECK_STEP_DEG = 0.25  # the swept check's resolution (``MotionMonitor``)


@dataclass(frozen=True)
class SegmentChecks:
    """What certifies a merged segment: the planner's continuous certificate (the problem's
    margin) and the twin's whole-arm model at ``CHECK_STEP_DEG`` (its buffer beyond it); and
    what keeps it the plan's path: ``path_length``, the planner's cost (mm of a polyline), at
    most ``max_lengthening`` longer than the part of the path a merge replaces."""

    planner: CollisionChecker
    twin: ClearanceCheck
    path_length: PathLength
    max_lengthening: float

    def move_clear(self, a_deg: np.ndarray, b_deg: np.ndarray) -> np.ndarray:
        return self.planner.move_is_clear(a_deg, b_deg)

    def confirm(self, a_deg: np.ndarray, b_deg: np.ndarray) -> bool:
        return self.twin.segment_free(segment_samples(a_deg, b_deg, CHECK_STEP_DEG))


def segment_trajectory(
    trajectory: Trajectory,
    path_deg: np.ndarray,
    v_max_rad_s: np.ndarray,
    a_max_rad_s2: np.ndarray,
    dwell_s: float,
    checks: SegmentChecks | None = None,
) -> Trajectory:
    """From ``trajectory``'s start along the grid path ``path_deg``, merged into the fewest
    stops ``checks`` certify (without checks: ``trajectory``'s own waypoints), at rest at
    every waypoint and ``dwell_s`` at each interior one."""
    waypoints_deg = np.degrees(trajectory.waypoints_rad)
    if checks is not None:
        path = np.asarray(path_deg, dtype=float)
        if not np.allclose(path[0], waypoints_deg[0]):
            path = np.vstack((waypoints_deg[:1], path))  # the approach from the measured pose
        waypoints_deg = fewest_stops(
            path,
            v_max_rad_s,
            a_max_rad_s2,
            checks.move_clear,
            checks.confirm,
            dwell_s,
            checks.path_length,
            checks.max_lengthening,
            CHECK_STEP_DEG,
        )
    stops = np.ones(len(waypoints_deg), dtype=bool)
    moves = build(np.radians(waypoints_deg), stops, v_max_rad_s, a_max_rad_s2)
    return with_dwells(moves, dwell_s)


def with_dwells(trajectory: Trajectory, dwell_s: float) -> Trajectory:
    """Insert a rest of ``dwell_s`` wherever the trajectory comes to rest before its end."""
    t = trajectory
    knots, q0, v0, a = [0.0], [], [], []
    n = len(t.q0_rad)
    for k in range(n):
        dt = float(t.knots_s[k + 1] - t.knots_s[k])
        q0.append(t.q0_rad[k])
        v0.append(t.v0_rad_s[k])
        a.append(t.a_rad_s2[k])
        knots.append(knots[-1] + dt)
        v_end = t.v0_rad_s[k] + t.a_rad_s2[k] * dt
        moving = np.any(t.a_rad_s2[k] != 0.0) or np.any(np.abs(t.v0_rad_s[k]) > REST_RAD_S)
        if dwell_s > 0 and k < n - 1 and moving and np.all(np.abs(v_end) <= REST_RAD_S):
            q_end = t.q0_rad[k] + t.v0_rad_s[k] * dt + 0.5 * t.a_rad_s2[k] * dt * dt
            q0.append(q_end)
            v0.append(np.zeros_like(v_end))
            a.append(np.zeros_like(v_end))
            knots.append(knots[-1] + dwell_s)
    return Trajectory(
        t.waypoints_rad,
        t.stops.copy(),
        np.asarray(knots),
        np.asarray(q0),
        np.asarray(v0),
        np.asarray(a),
    )
