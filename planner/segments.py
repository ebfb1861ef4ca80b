"""Segment shortcutting: a grid path as the fewest-stop chain of certified straight segments.

Drives that run whole moves stop at every waypoint (segment mode), so the time a path takes
there is the sum of its rest-to-rest segments. This merges the path's corners into the chain
of straight joint-space segments that takes the least stop-and-go time, using only merged
segments the collision model certifies (``move_clear``: e.g. the planner's
``CollisionChecker.move_is_clear``, a continuous certificate with the problem's margin) and,
once a chain is chosen, that a second check confirms (``confirm``: e.g. the twin's whole-arm
model at the collision model's resolution with a clearance buffer); a merged segment that
fails the confirmation is dropped and the chain chosen again. The path's own moves between
consecutive corners are always allowed: they are the path that was planned and verified. With
``path_length`` (the planner's cost, the end-effector path length) a merged segment is allowed
only if it is at most ``max_lengthening`` longer than the part of the path it replaces, the
rule of the blended trajectory's shortcuts (``planner.trajectory.LengthBudget``): both modes run
the plan's path, not a quicker but longer one.

The chain is the cheapest path through the corners in index order (a DAG: each corner may
jump to any later one), each segment costing its rest-to-rest duration plus ``dwell_s``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from planner.trajectory import LengthBudget, PathLength, corners, stop_segment_duration_s

# For (M, 3) degree arrays of segment starts and ends: which straight moves are certified.
MoveClear = Callable[[np.ndarray, np.ndarray], np.ndarray]
# For one segment (start and end in degrees): does the second check confirm it?
Confirm = Callable[[np.ndarray, np.ndarray], bool]


def fewest_stops(
    path_deg: np.ndarray,
    max_velocity_rad_s: np.ndarray,
    max_acceleration_rad_s2: np.ndarray,
    move_clear: MoveClear,
    confirm: Confirm | None = None,
    dwell_s: float = 0.0,
    path_length: PathLength | None = None,
    max_lengthening: float = 0.01,
    step_deg: float = 0.25,
) -> np.ndarray:
    """The waypoints (degrees) of the quickest stop-and-go chain of certified segments, each
    merge at most ``max_lengthening`` longer by ``path_length`` (sampled at ``step_deg``)."""
    points = corners(np.asarray(path_deg, dtype=float))
    n = len(points)
    if n <= 2:
        return points
    i, j = np.triu_indices(n, k=1)
    allowed = np.zeros((n, n), dtype=bool)
    allowed[i, j] = np.asarray(move_clear(points[i], points[j]), dtype=bool)
    if path_length is not None and np.isfinite(max_lengthening):
        budget = LengthBudget(points, path_length, max_lengthening, step_deg)
        for a, b in zip(*np.nonzero(allowed), strict=True):
            allowed[a, b] = budget.allows(int(a), int(b))
    allowed[np.arange(n - 1), np.arange(1, n)] = True
    v_max = np.asarray(max_velocity_rad_s, dtype=float)
    a_max = np.asarray(max_acceleration_rad_s2, dtype=float)
    cost = np.full((n, n), np.inf)
    for a, b in zip(i, j, strict=True):
        if allowed[a, b]:
            delta = np.radians(points[b] - points[a])
            cost[a, b] = stop_segment_duration_s(delta, v_max, a_max) + dwell_s
    while True:
        chain = _cheapest_chain(cost)
        refused = [
            (a, b)
            for a, b in itertools.pairwise(chain)
            if b > a + 1 and confirm is not None and not confirm(points[a], points[b])
        ]
        if not refused:
            return points[chain]
        for a, b in refused:
            cost[a, b] = np.inf


def _cheapest_chain(cost: np.ndarray) -> list[int]:
    """Indices 0 … n−1 of the cheapest path through the upper-triangular cost matrix."""
    n = len(cost)
    best = np.full(n, np.inf)
    best[0] = 0.0
    previous = np.zeros(n, dtype=int)
    for b in range(1, n):
        totals = best[:b] + cost[:b, b]
        previous[b] = int(np.argmin(totals))
        best[b] = totals[previous[b]]
    chain = [n - 1]
    while chain[-1] != 0:
        chain.append(int(previous[chain[-1]]))
    return chain[::-1]
