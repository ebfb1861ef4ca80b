"""Label-setting on a level's move graph, compiled: the HMDP's inner loop.

``shortest_to_goal`` is Dijkstra from the goal over the moves into each settled state, on a
set of grid states given by integer keys (``planner.mdp._keys``): the moves are found by
looking the keys up in a table, each one certified as it is relaxed, and its cost is the end
effector's chord times the entry factor of the state moved into. It stops when the start is
settled. Compiled by numba (at import, cached on disk beside this file) because a level's
solve is a few thousand states, where building the move table in numpy and handing it to
scipy costs more than the search itself (about 1.6 against 0.3 ms on a job's tube).
"""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit

_SIGNATURE = (
    "int64[::1](int64[::1], int64[::1], int32[::1], float64[:, ::1], float64[::1],"
    " float64[::1], float64[::1], int64, int64)"
)


@njit(_SIGNATURE, cache=True, nogil=True)
def shortest_to_goal(
    keys: np.ndarray,
    move_keys: np.ndarray,
    table: np.ndarray,
    ee_mm: np.ndarray,
    clearance_mm: np.ndarray,
    bound_mm: np.ndarray,
    factor: np.ndarray,
    start: int,
    goal: int,
) -> np.ndarray:
    """A least-cost path (state indices) from ``start`` to ``goal``, empty if there is none.

    ``keys`` (S,): each state's key, unique, with every key ± ``move_keys`` (A,) that lands on
    a state's key meaning that move; ``table``: −1 over the key space, returned so. A move
    s → t is taken when both clearances are ≥ 0 and their sum ≥ ``bound_mm`` of the move
    (``planner.collision.edge_ok``; free states without clearances: +inf, blocked: −1) and
    costs ‖ee[t] − ee[s]‖ · factor[t]."""
    n = len(keys)
    size = len(table)
    for i in range(n):
        table[keys[i]] = i
    dist = np.full(n, np.inf)
    toward = np.full(n, -1, dtype=np.int64)  # each reached state's next state to the goal
    settled = np.zeros(n, dtype=np.bool_)
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while len(heap) > 0:
        d, t = heapq.heappop(heap)
        if settled[t]:
            continue
        settled[t] = True
        if t == start:
            break
        ct = clearance_mm[t]
        for a in range(len(move_keys)):
            q = keys[t] - move_keys[a]
            if q < 0 or q >= size:
                continue
            s = np.int64(table[q])
            if s < 0 or settled[s]:
                continue
            cs = clearance_mm[s]
            if cs < 0.0 or ct < 0.0 or cs + ct < bound_mm[a]:
                continue
            dx = ee_mm[t, 0] - ee_mm[s, 0]
            dy = ee_mm[t, 1] - ee_mm[s, 1]
            dz = ee_mm[t, 2] - ee_mm[s, 2]
            through = d + np.sqrt(dx * dx + dy * dy + dz * dz) * factor[t]
            if through < dist[s]:
                dist[s] = through
                toward[s] = t
                heapq.heappush(heap, (through, s))
    for i in range(n):
        table[keys[i]] = -1
    if not settled[start]:
        return np.empty(0, dtype=np.int64)
    steps = 1
    at = start
    while at != goal:
        at = toward[at]
        steps += 1
    path = np.empty(steps, dtype=np.int64)
    at = start
    for k in range(steps):
        path[k] = at
        at = toward[at]
    return path
