"""The trajectory of segment mode: the same waypoints, at rest at each, with a dwell at corners.

Segment mode gives the drives whole moves (``drivers.modbus_segments``): one synchronised
rest-to-rest trapezoid per straight joint-space segment, the segments the collision check
covered. The loop samples this trajectory, so what it commands, checks and records is what the
drives do. The dwell (one loop period by default) at each interior waypoint absorbs the START's
timing: a START comes up to one cycle after its time, and the next one must not come before
the drives have arrived.
"""

from __future__ import annotations

import numpy as np

from planner.trajectory import Trajectory, build

REST_RAD_S = 1e-9


def segment_trajectory(
    trajectory: Trajectory, v_max_rad_s: np.ndarray, a_max_rad_s2: np.ndarray, dwell_s: float
) -> Trajectory:
    """Stop at every waypoint of ``trajectory`` and rest ``dwell_s`` at each interior one."""
    waypoints = trajectory.waypoints_rad
    stops = np.ones(len(waypoints), dtype=bool)
    return with_dwells(build(waypoints, stops, v_max_rad_s, a_max_rad_s2), dwell_s)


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
