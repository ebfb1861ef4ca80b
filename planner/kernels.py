"""The planner's compiled inner loops (numba): each the only implementation of what it computes.

They run on small batches, thousands of times a plan, where numpy's cost per call would exceed
the work itself. Compiled at import (explicit signatures) and cached on disk beside this file,
so a plan's timing never includes a compilation.

- ``shortest_to_goal``: label-setting on a level's move graph, the HMDP's solve
  (planner.mdp.label_setting_path): Dijkstra from the goal over the moves into each settled
  state, on a set of grid states given by integer keys (``planner.mdp._keys``). The moves are
  found by looking the keys up in a table, each one certified as it is relaxed, and cost the
  end effector's chord times the entry factor of the state moved into; the search stops when
  the start is settled. (The whole solve on a job's tube of about 1,300 states: 0.6 ms,
  against 1.6 ms for a move table in numpy handed to scipy.)
- ``box_entries``: the signed distance of segments, points and boxes from axis-aligned boxes,
  entry by entry: every box obstacle's pairs (planner.collision.box_entries_distance, whose
  docstring gives the method).
- ``cylinder_entries``: the certified lower bound of segments' signed distance from vertical
  cylinders, segment by segment (planner.collision.segment_cylinder_distance gives the
  method). (20 segments: 14 µs, against 880 µs for the same search vectorised in numpy.)
- ``cell_neighbours`` and ``live_graph``: the HMDP's reroute (planner.cells): the cells that
  touch new cells, found on the grid of owners one step around them, and the CSR graph of the
  edges between live cells, rebuilt every round without filtering out the dead cells' edges,
  with the reversed graph's weights on the same rows when the band needs them. (random-13 of
  ``twin bench plan``, 99 rounds: its reroute 0.75x, then 0.83x for the reversed graph, the
  same routes.)
"""

from __future__ import annotations

import heapq
import warnings
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np
from numba import njit


def _compiled(signature: str) -> Callable[[Callable[..., Any]], Any]:
    """Compile a function for ``signature`` at import, cached on disk where numba can write
    (beside this file, else its user-wide cache directory); where it can write nowhere (a
    read-only install without a writable home), compiled in memory at every import instead
    of failing, with one warning that says how to keep the cache."""

    def compile_one(function: Callable[..., Any]) -> Any:
        options = {"nogil": True, "error_model": "numpy"}
        try:
            return njit(signature, cache=True, **options)(function)
        except RuntimeError:  # numba found no writable cache location
            _warn_uncached()
            return njit(signature, **options)(function)

    return compile_one


@cache
def _warn_uncached() -> None:
    warnings.warn(
        "planner.kernels: numba can write its cache neither beside this module nor in its"
        " user-wide cache directory, so the kernels are compiled at every import (seconds):"
        " set NUMBA_CACHE_DIR to a writable directory to keep them",
        RuntimeWarning,
        stacklevel=4,
    )


_SIGNATURE = (
    "int64[::1](int64[::1], int64[::1], int32[::1], float64[:, ::1], float64[::1],"
    " float64[::1], float64[::1], int64, int64)"
)


@_compiled(_SIGNATURE)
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
        if not ct >= 0.0:  # no certified move into a blocked (or NaN) state
            continue
        for a in range(len(move_keys)):
            q = keys[t] - move_keys[a]
            if q < 0 or q >= size:
                continue
            s = np.int64(table[q])
            if s < 0 or settled[s]:
                continue
            cs = clearance_mm[s]
            if not (cs >= 0.0 and cs + ct >= bound_mm[a]):  # edge_ok's form: NaN fails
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


@_compiled("float64(float64[::1], float64[::1], float64[::1])")
def _penetration(a: np.ndarray, b: np.ndarray, half: np.ndarray) -> float:
    """min over t in [0, 1] of max_j |a_j + b_j·t| − h_j (≤ 0 for a segment touching the
    box): the largest of the nine minima of max(rise_i, fall_j), each at the pair's crossing
    clipped into [0, 1] (planner.collision.box_entries_distance's argument)."""
    deepest = -np.inf
    for i in range(3):
        sign_i = 1.0 if b[i] >= 0.0 else -1.0
        rise = sign_i * a[i] - half[i]
        for j in range(3):
            sign_j = 1.0 if b[j] >= 0.0 else -1.0
            fall = -sign_j * a[j] - half[j]
            den = abs(b[i]) + abs(b[j])
            t = min(max((fall - rise) / den, 0.0), 1.0) if den > 0.0 else 0.0
            deepest = max(deepest, max(rise + abs(b[i]) * t, fall - abs(b[j]) * t))
    return deepest


_BOX_SIGNATURE = (
    "float64[::1](float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1],"
    " float64[:, ::1], float64[::1], float64)"
)


@_compiled(_BOX_SIGNATURE)
def box_entries(
    p0: np.ndarray,
    seg: np.ndarray,
    centres: np.ndarray,
    halves: np.ndarray,
    grown: np.ndarray,
    refine: np.ndarray,
    flat_mm: float,
) -> np.ndarray:
    """Signed distance (N,) of each segment p0 + t·seg, t in [0, 1] (a point where seg is
    zero), from its axis-aligned box (centre, half extents, grown by ``grown`` per axis: the
    gap to a box of those half extents centred at p0), all (N, 3): the distance at the
    midpoint less half the length, replaced by the exact distance where it is below
    ``refine`` (N,). An axis along which the segment moves less than ``flat_mm`` keeps a
    constant excess in the exact distance (at most ``flat_mm`` low)."""
    n = p0.shape[0]
    out = np.empty(n)
    a = np.empty(3)
    b = np.empty(3)
    half = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    beta = np.empty(3)
    still = np.empty(3)
    knots = np.empty(8)
    for i in range(n):
        outside, deepest, length = 0.0, -np.inf, 0.0
        for j in range(3):
            q = abs(p0[i, j] + 0.5 * seg[i, j] - centres[i, j]) - grown[i, j] - halves[i, j]
            outside += max(q, 0.0) * max(q, 0.0)
            deepest = max(deepest, q)
            length += seg[i, j] * seg[i, j]
        out[i] = np.sqrt(outside) + min(deepest, 0.0) - 0.5 * np.sqrt(length)
        if not out[i] < refine[i]:
            continue
        for j in range(3):
            a[j], b[j], half[j] = p0[i, j] - centres[i, j], seg[i, j], halves[i, j] + grown[i, j]
            if abs(b[j]) < flat_mm:
                beta[j], lo[j], hi[j] = 0.0, 0.0, 1.0
                still[j] = max(abs(a[j]) - half[j] - flat_mm, 0.0)
            else:
                enter, leave = (-half[j] - a[j]) / b[j], (half[j] - a[j]) / b[j]
                beta[j], lo[j], hi[j], still[j] = (
                    b[j] * b[j],
                    min(enter, leave),
                    max(enter, leave),
                    0.0,
                )
            knots[j] = min(max(lo[j], 0.0), 1.0)
            knots[3 + j] = min(max(hi[j], 0.0), 1.0)
        knots[6], knots[7] = 0.0, 1.0
        # D²'s derivative at the knots (times 1/2): its last fall and first rise bracket the root
        t_lo, s_lo, t_hi, s_hi = 0.0, -np.inf, 1.0, np.inf
        for k in range(8):
            slope = 0.0
            for j in range(3):
                slope += beta[j] * (max(knots[k] - hi[j], 0.0) - max(lo[j] - knots[k], 0.0))
            if slope <= 0.0:
                t_lo, s_lo = max(t_lo, knots[k]), max(s_lo, slope)
            else:
                t_hi, s_hi = min(t_hi, knots[k]), min(s_hi, slope)
        t = t_lo - s_lo * (t_hi - t_lo) / (s_hi - s_lo) if np.isfinite(s_lo) else 0.0
        squared = 0.0
        for j in range(3):
            gap = max(t - hi[j], 0.0) + max(lo[j] - t, 0.0)
            squared += beta[j] * gap * gap + still[j] * still[j]
        out[i] = np.sqrt(squared)
        if out[i] == 0.0:
            out[i] = _penetration(a, b, half)
    return out


@_compiled("UniTuple(float64, 2)(float64, float64, float64, float64[::1], float64, float64)")
def _cylinder_at(
    x: float, y: float, z: float, seg: np.ndarray, radius: float, half_height: float
) -> tuple[float, float]:
    """A vertical cylinder's signed distance at the point (x, y, z) relative to its centre,
    and its slope along ``seg``: the gradient's projection where it is smooth, one active
    piece's at a kink (a subgradient: the tangent never rises above the convex distance)."""
    r = np.sqrt(x * x + y * y)
    qr, qz = r - radius, abs(z) - half_height
    slope_r = (x * seg[0] + y * seg[1]) / r if r > 0.0 else 0.0
    slope_z = (1.0 if z > 0.0 else -1.0 if z < 0.0 else 0.0) * seg[2]
    if qr > 0.0 or qz > 0.0:
        mr, mz = max(qr, 0.0), max(qz, 0.0)
        f = np.sqrt(mr * mr + mz * mz)
        return f, (mr * slope_r + mz * slope_z) / f
    if qr >= qz:
        return qr, slope_r
    return qz, slope_z


_CYLINDER_SIGNATURE = (
    "float64[::1](float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1],"
    " float64[::1], float64[:, ::1], float64, float64, int64, int64)"
)


@_compiled(_CYLINDER_SIGNATURE)
def cylinder_entries(
    p0: np.ndarray,
    seg: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    half_heights: np.ndarray,
    decisions: np.ndarray,
    tolerance_mm: float,
    flat_mm: float,
    steps: int,
    bisect_every: int,
) -> np.ndarray:
    """A certified lower bound (N,) of the signed distance of each segment p0 + t·seg, t in
    [0, 1] (N, 3), from its vertical cylinder (centre (N, 3), radius, half height (N,)):
    within ``tolerance_mm`` of the true minimum or, where its row of ``decisions`` (N, T) has
    columns, on the same side of each of them as the true value. The bracketing search on the
    slope of planner.collision.segment_cylinder_distance, whose docstring gives the method: the
    knots, then regula falsi (Illinois) with a step at the tangents' crossing and a bisection
    every ``bisect_every`` steps, at most ``steps`` steps; a segment moving less than
    ``flat_mm`` in z has no cap crossings."""
    n = p0.shape[0]
    out = np.empty(n)
    knots = np.empty(5)
    fk = np.empty(5)
    gk = np.empty(5)
    d = np.empty(3)
    for i in range(n):
        s = seg[i]
        for j in range(3):
            d[j] = p0[i, j] - centres[i, j]
        flat = s[0] * s[0] + s[1] * s[1]
        knots[0], knots[1] = 0.0, 1.0
        knots[2] = -(d[0] * s[0] + d[1] * s[1]) / flat if flat > 0.0 else 0.0
        level = abs(s[2]) < flat_mm
        knots[3] = 0.0 if level else (-half_heights[i] - d[2]) / s[2]
        knots[4] = 0.0 if level else (half_heights[i] - d[2]) / s[2]
        for k in range(5):
            knots[k] = min(max(knots[k], 0.0), 1.0)
        knots.sort()
        first, upper = -1, np.inf
        for k in range(5):
            t = knots[k]
            fk[k], gk[k] = _cylinder_at(
                d[0] + t * s[0], d[1] + t * s[1], d[2] + t * s[2], s, radii[i], half_heights[i]
            )
            upper = min(upper, fk[k])
            if first < 0 and gk[k] > 0.0:
                first = k
        if first <= 0:  # the minimum is at an end: f rises from 0, or falls to 1
            out[i] = fk[0] if first == 0 else fk[4]
            continue
        a, fa, ga = knots[first - 1], fk[first - 1], gk[first - 1]
        b, fb, gb = knots[first], fk[first], gk[first]
        wa, wb, kept_a, found = ga, gb, False, False
        for step in range(steps):
            cross = (fb - fa + ga * a - gb * b) / (ga - gb)  # where the two tangents cross
            lower = fa + ga * (cross - a)
            found = upper - lower <= tolerance_mm
            if not found and decisions.shape[1] > 0:  # no threshold in (lower, upper]
                found = True
                for at in decisions[i]:
                    if lower < at <= upper:
                        found = False
            if found:
                out[i] = lower
                break
            if step % bisect_every == bisect_every - 1:
                t = 0.5 * (a + b)
            elif step % bisect_every == bisect_every - 2:  # a kink's place at once
                t = cross
            else:  # the root of the slope's secant (regula falsi, Illinois against stagnation)
                t = (a * wb - b * wa) / (wb - wa)
            fm, gm = _cylinder_at(
                d[0] + t * s[0], d[1] + t * s[1], d[2] + t * s[2], s, radii[i], half_heights[i]
            )
            upper = min(upper, fm)
            if gm > 0.0:
                wa = 0.5 * wa if kept_a else wa
                b, fb, gb, wb = t, fm, gm, gm
            else:
                wb = 0.5 * wb if not kept_a else wb
                a, fa, ga, wa = t, fm, gm, gm
            kept_a = gm > 0.0
        if not found:  # only for segments longer than 2^40 × tolerance_mm: still a lower bound
            out[i] = min(fa, fb) - np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]) * (b - a)
    return out


@_compiled("int64[::1](int64[::1], int64[:, ::1], int64[::1], int32[:, :, ::1], int64[::1], int64)")
def cell_neighbours(
    cells: np.ndarray,
    lo: np.ndarray,
    level: np.ndarray,
    owner: np.ndarray,
    shape: np.ndarray,
    n_cells: int,
) -> np.ndarray:
    """The live cells touching each of ``cells`` (ascending ids), as keys cell · n_cells +
    other, ascending: the owners (``owner``: the live cell per grid state, −1 where none) of
    the grid states (inside ``shape``) one step around each cell, the cube of 2^level states
    from ``lo``."""
    room = 0
    for c in cells:
        size = np.int64(1) << level[c]
        room += (size + 2) ** 3 - size**3
    keys = np.empty(room, dtype=np.int64)
    seen = np.full(n_cells, -1, dtype=np.int64)  # the last cell each other was found for
    found = np.empty(n_cells, dtype=np.int64)
    used = 0
    for c in cells:
        size = np.int64(1) << level[c]
        count = 0
        for i in range(lo[c, 0] - 1, lo[c, 0] + size + 1):
            if i < 0 or i >= shape[0]:
                continue
            edge_i = i < lo[c, 0] or i >= lo[c, 0] + size
            for j in range(lo[c, 1] - 1, lo[c, 1] + size + 1):
                if j < 0 or j >= shape[1]:
                    continue
                edge_j = edge_i or j < lo[c, 1] or j >= lo[c, 1] + size
                for k in range(lo[c, 2] - 1, lo[c, 2] + size + 1):
                    if k < 0 or k >= shape[2]:
                        continue
                    if not (edge_j or k < lo[c, 2] or k >= lo[c, 2] + size):
                        continue  # inside the cell
                    other = np.int64(owner[i, j, k])
                    if other >= 0 and seen[other] != c:
                        seen[other] = c
                        found[count] = other
                        count += 1
        mine = np.sort(found[:count])
        for m in range(count):
            keys[used + m] = c * n_cells + mine[m]
        used += count
    return keys[:used]


@_compiled(
    "Tuple((int32[::1], int32[::1], float64[::1], float64[::1]))(int64, int64[:, ::1],"
    " float64[:, ::1], boolean[::1], boolean)"
)
def live_graph(
    n: int, edges: np.ndarray, weights: np.ndarray, alive: np.ndarray, reverse: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The directed graph over ``n`` cells in CSR form (indptr, indices, data) of the edges
    (E, 2) whose cells are both alive, each both ways: a → b weighted weights[:, 0], then
    b → a weighted weights[:, 1], each row in the order of the edges (as scipy's COO to CSR
    of those entries); with ``reverse``, the reversed graph's data on the same indptr and
    indices (every edge is in both rows, so only the weights swap: a → b weighted
    weights[:, 1]), else an empty array."""
    indptr = np.zeros(n + 1, dtype=np.int32)
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        if alive[a] and alive[b]:
            indptr[a + 1] += 1
            indptr[b + 1] += 1
    for v in range(n):
        indptr[v + 1] += indptr[v]
    nnz = indptr[n]
    indices = np.empty(nnz, dtype=np.int32)
    data = np.empty(nnz)
    reversed_data = np.empty(nnz if reverse else 0)
    fill = indptr[:n].copy()
    for side in range(2):
        for e in range(edges.shape[0]):
            a, b = edges[e, side], edges[e, 1 - side]
            if alive[a] and alive[b]:
                indices[fill[a]] = b
                data[fill[a]] = weights[e, side]
                if reverse:
                    reversed_data[fill[a]] = weights[e, 1 - side]
                fill[a] += 1
    return indptr, indices, data, reversed_data
