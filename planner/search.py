"""Exact search on the grid graph: the grid optimum of path cost, and proofs of "no path".

Nodes are the grid states, edges the action set's moves that ``planner.collision.edge_ok``
certifies, weights the end effector's chord (mm). The optimum is the least end-effector path
length any grid planner with the same moves and collision model can reach: the reference every
path cost is divided by.

``exact_search`` (the "astar" planner and every planner's fallback) works on the scene's cached
collision maps (planner.cmap), in this order:
1. *States proof*: on the free-state map, start and goal in different 26-connected components
   of free states means no path (every certified move joins two 26-neighbours that are free).
2. *Moves proof* (conservative check, symmetric move set): on the moves map, start and goal in
   different components of the certified-move graph (``certified_components``: the free states
   with v ≥ mb/2 certify every move among themselves and are labelled in C; only the moves of
   the thin layer between them and the obstacles are checked) means no path: no search at all.
3. *Ellipse-bounded Dijkstra* (A* with the end effector's straight-line distance as heuristic,
   in C): a path of cost ≤ C only visits states s with |A(s) − A(start)| + |A(s) − A(goal)| ≤ C,
   so the certified-move graph is built on those states of the start's component only, and
   scipy's Dijkstra runs with ``limit=C``. A goal reached within C is the grid optimum; else C
   grows ×1.2 (after step 2 the goal is known reachable: the rounds end with the optimum).
   C starts at 1.2× the straight-line distance, or at a caller's estimate of the optimum when
   that is larger (``estimate_mm``: the HMDP's last route through its clusters); any start is
   sound, a start near the optimum only skips the rounds below it.
   Under the dense check or a directed move set, the rounds end too when the ellipsoid holds
   the whole component (exhaustive: "no path" is proven under the move check), or when the
   states the start reaches inside it (breadth-first, in C) have no move out of them (a pocket
   behind a wall that the move check closes).
``move_check="dense"`` adds the moves the certificate rejects between free states when
``CollisionChecker.move_is_clear`` (bisection of the move until every piece is certified, the
collision model's own resolution) passes them.

``dense_cut_moves`` tells a conservative "no path" from a proven one: it checks densely only the
moves out of the region the start reaches, in batches, until one passes.

``shortest_path``/``reachable`` are the plain reference: the full-grid state-checked map
(``GridFields``) and one Dijkstra over the whole graph (``twin bench plan`` times both).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, dijkstra

from planner.cmap import CollisionMap, collision_map
from planner.collision import CollisionChecker, edge_ok
from planner.grid import GridFields, JointGrid, action_moves, predecessor_chain
from planner.kinematics import Palletizer
from planner.problem import PlanningProblem

FIRST_BUDGET = 1.2  # first cost bound C as a multiple of the straight-line distance
BUDGET_GROWTH = 1.2
MOVE_CHECKS = ("conservative", "dense")
DENSE_BATCH = 2048  # moves per dense check of a cut (dense_cut_moves)


@dataclass
class SearchResult:
    """A path (grid indices, start to goal) and its cost, or None with what proved it.

    ``proof`` is "states" (start and goal in different free components), "moves" (exhaustive
    search under the move check) or None when a path was found. ``region`` holds the states
    reached from the start when the proof is "moves" (the start's side of the cut).
    """

    path: np.ndarray | None
    cost_mm: float
    proof: str | None
    region: np.ndarray | None = None
    stats: dict[str, float] = field(default_factory=dict)


def exact_search(
    problem: PlanningProblem,
    start: np.ndarray,
    goal: np.ndarray,
    checker: CollisionChecker | None = None,
    move_check: str = "conservative",
    estimate_mm: float | None = None,
) -> SearchResult:
    """The grid optimum from node start to node goal, or a proof that there is none
    (``estimate_mm``: where to start the cost bound, see the module docstring)."""
    if move_check not in MOVE_CHECKS:
        raise ValueError(f"move_check must be one of {MOVE_CHECKS}, got {move_check!r}")
    t0 = time.perf_counter()
    states = collision_map(problem, checker, kind="states")
    stats = {"states_map_s": states.build_s}
    labels = states.labels()
    s_t, g_t = tuple(int(v) for v in start), tuple(int(v) for v in goal)
    stats["components_s"] = time.perf_counter() - t0
    if labels[s_t] == 0 or labels[s_t] != labels[g_t]:
        return SearchResult(None, float("inf"), "states", labels == labels[s_t], stats)
    component = labels == labels[s_t]
    cmap = collision_map(problem, checker, kind="moves")
    stats["moves_map_s"] = cmap.build_s
    moves = action_moves(problem.actions, problem.joint2_sense)
    symmetric, _ = kept_moves(moves)
    connected = symmetric and move_check == "conservative"
    if connected:
        t1 = time.perf_counter()
        certified = certified_components(cmap, moves)
        stats["move_components_s"] = time.perf_counter() - t1
        component = certified == certified[s_t]
        if certified[g_t] != certified[s_t]:
            stats.update(rounds=0.0, search_s=time.perf_counter() - t0)
            return SearchResult(None, float("inf"), "moves", component, stats)
    grid = cmap.grid
    ee = grid_ee_mm(problem.robot, grid)
    d_start = _distance_to(ee, ee[s_t])
    through = d_start + _distance_to(ee, ee[g_t])
    widest = float(through[component].max())
    budget = max(FIRST_BUDGET * float(d_start[g_t]), estimate_mm or 0.0, 1.0)
    rounds = 0
    while True:
        rounds += 1
        exhaustive = budget >= widest
        region = component if exhaustive else component & (through <= budget)
        graph, ids, symmetric = move_graph(cmap, region, moves, ee, move_check)
        s, g = int(ids[s_t]), int(ids[g_t])
        dist, pred = dijkstra(
            graph,
            directed=not symmetric,
            indices=s,
            return_predecessors=True,
            limit=np.inf if exhaustive else budget,
        )
        stats.update(rounds=rounds, graph_states=float(region.sum()), search_s=0.0)
        if np.isfinite(dist[g]):
            nodes = np.flatnonzero(region.ravel())[predecessor_chain(pred, g, s)[::-1]]
            stats["search_s"] = time.perf_counter() - t0
            return SearchResult(grid.unravel(nodes), float(dist[g]), None, None, stats)
        if exhaustive:
            reached = np.zeros(grid.shape, dtype=bool)
            reached.ravel()[np.flatnonzero(region.ravel())[np.isfinite(dist)]] = True
            stats["search_s"] = time.perf_counter() - t0
            return SearchResult(None, float("inf"), "moves", reached, stats)
        if not connected:
            pocket = _reached(graph, s, symmetric, region)
            if not _escapes(cmap, pocket, moves, move_check):
                stats["search_s"] = time.perf_counter() - t0
                return SearchResult(None, float("inf"), "moves", pocket, stats)
        budget *= BUDGET_GROWTH


def kept_moves(moves: np.ndarray) -> tuple[bool, list[tuple[int, ...]]]:
    """Whether a move set is symmetric (every move's reverse is in it), and the moves a graph
    stores: the positive half of a symmetric set (each undirected edge once), else all."""
    move_set = {tuple(int(v) for v in m) for m in moves}
    symmetric = all(tuple(-v for v in m) in move_set for m in move_set)
    return symmetric, sorted(m for m in move_set if not symmetric or m > (0, 0, 0))


def _move_slices(
    off: np.ndarray, shape: tuple[int, ...]
) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
    """Slices (from, to) of grid arrays that pair every state s with s + off, both on the grid."""
    src = tuple(slice(max(0, -int(o)), n - max(0, int(o))) for o, n in zip(off, shape, strict=True))
    dst = tuple(slice(a.start + int(o), a.stop + int(o)) for a, o in zip(src, off, strict=True))
    return src, dst


def _certified(
    cmap: CollisionMap, off: np.ndarray
) -> tuple[tuple[slice, ...], tuple[slice, ...], np.ndarray]:
    """The move s → s + off at every state that has it: (from, to) slices and, over them,
    whether ``edge_ok`` certifies it."""
    src, dst = _move_slices(off, cmap.grid.shape)
    bound = cmap.checker.displacement_bound_mm(off * cmap.grid.step_deg)
    return src, dst, edge_ok(cmap.v[src], cmap.v[dst], bound)


def _coords(mask: np.ndarray, src: tuple[slice, ...]) -> np.ndarray:
    """Grid indices (N, 3) of the True cells of ``mask``, a bool array over the slices ``src``."""
    return np.argwhere(mask) + np.array([s.start for s in src])


def certified_components(cmap: CollisionMap, moves: np.ndarray) -> np.ndarray:
    """Per state, its connected component of the certified-move graph (−1: not free).

    Needs a symmetric move set (the graph is then undirected). Two free states with v ≥ mb/2
    (``move_bound_mm``) certify every move between them, so those states are labelled by
    components first (``ndimage.label``, in C, with the move set as neighbourhood); only the
    moves that touch one of the other free states (a thin layer along the obstacles) are
    checked one by one, on a graph whose nodes are those labels and states.
    """
    symmetric, kept = kept_moves(moves)
    if not symmetric:
        raise ValueError("certified_components needs a symmetric move set")
    free = cmap.free
    core = cmap.v >= cmap.move_bound_mm / 2.0
    structure = np.zeros((3, 3, 3), dtype=bool)
    structure[1, 1, 1] = True
    structure[tuple((np.asarray(moves) + 1).T)] = True
    labels, n_core = ndimage.label(core, structure=structure)
    thin = free & ~core
    n_thin = int(thin.sum())
    node = labels.astype(np.int64) - 1
    node[thin] = n_core + np.arange(n_thin)
    rows, cols = [], []
    for off in kept:
        src, dst, ok = _certified(cmap, np.asarray(off))
        ok &= thin[src] | thin[dst]
        rows.append(node[src][ok])
        cols.append(node[dst][ok])
    n = n_core + n_thin
    a, b = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)).tocsr()
    _, component = connected_components(graph, directed=False)
    return np.where(free, component[np.maximum(node, 0)], -1)


def _reached(graph: csr_matrix, s: int, symmetric: bool, region: np.ndarray) -> np.ndarray:
    """The states of ``region`` (bool grid) that the region's move graph reaches from node s."""
    order = breadth_first_order(graph, s, directed=not symmetric, return_predecessors=False)
    reached = np.zeros(region.shape, dtype=bool)
    reached.ravel()[np.flatnonzero(region.ravel())[order]] = True
    return reached


def _escapes(cmap: CollisionMap, pocket: np.ndarray, moves: np.ndarray, move_check: str) -> bool:
    """Whether any move the search would take (certified, or dense-passed under the dense
    check) leads from a state of ``pocket`` to a state outside it. None: the pocket holds every
    state the start can reach, so a pocket without the goal proves "no path"."""
    free = cmap.free
    for off in moves:
        src, dst, ok = _certified(cmap, np.asarray(off))
        leaving = pocket[src] & ~pocket[dst]
        if (leaving & ok).any():
            return True
        if move_check == "dense":
            maybe = leaving & ~ok & free[src] & free[dst]
            if _dense_pass(cmap, _coords(maybe, src), np.asarray(off)).any():
                return True
    return False


def move_graph(
    cmap: CollisionMap,
    region: np.ndarray,
    moves: np.ndarray,
    ee_mm: np.ndarray,
    move_check: str = "conservative",
) -> tuple[csr_matrix, np.ndarray, bool]:
    """The move graph on the states of ``region`` (bool grid), CSR over their region ids.

    Returns (graph, ids, symmetric): ``ids`` maps grid states to graph nodes (−1 outside the
    region); a symmetric move set gives an undirected graph (each edge stored once). Each move
    is decided over the whole grid at once (array slices), then kept where both ends are in
    the region.
    """
    grid = cmap.grid
    shape = grid.shape
    symmetric, kept = kept_moves(moves)
    flat = np.flatnonzero(region.ravel())
    n = len(flat)
    ids = np.full(grid.size, -1, dtype=np.int64)
    ids[flat] = np.arange(n)
    ids = ids.reshape(shape)
    free = cmap.free
    ee = ee_mm.reshape(-1, 3)
    cols = np.full((n, len(kept)), -1, dtype=np.int32)
    data = np.zeros((n, len(kept)))
    for k, off in enumerate(kept):
        o = np.asarray(off)
        src, dst, ok = _certified(cmap, o)
        both = region[src] & region[dst]
        ok &= both
        if move_check == "dense":
            maybe = both & ~ok & free[src] & free[dst]
            ok[maybe] = _dense_pass(cmap, _coords(maybe, src), o)
        chord = _chord_table(ee, np.array(shape), o).reshape(shape[1], shape[2])
        a = ids[src][ok]
        cols[a, k] = ids[dst][ok]
        data[a, k] = np.broadcast_to(chord, shape)[src][ok]
    valid = cols >= 0
    indptr = np.concatenate([[0], np.cumsum(valid.sum(axis=1))])
    graph = csr_matrix((data[valid], cols[valid], indptr), shape=(n, n))
    return graph, ids, symmetric


def _chord_table(ee: np.ndarray, shape: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Per (θ2, θ3) plane index: A's chord (mm) for the move ``off``, whatever θ1 is.

    θ1 turns the whole arm about the base axis, so the chord of s → s + off depends on θ1 only
    through the step: it is measured between θ1 nodes 0 and 1. Moves leaving the grid get 0.
    """
    n2, n3 = int(shape[1]), int(shape[2])
    if off[0] != 0 and shape[0] < 2:
        return np.zeros(n2 * n3)
    here = ee[: n2 * n3].reshape(n2, n3, 3)
    there = here if off[0] == 0 else ee[n2 * n3 : 2 * n2 * n3].reshape(n2, n3, 3)
    if off[0] < 0:  # (−1, d2, d3) from θ1 node 1 is the chord from node 1 to node 0
        here, there = there, here
    moved = np.pad(there, [(1, 1), (1, 1), (0, 0)], mode="edge")
    moved = moved[1 + off[1] : 1 + off[1] + n2, 1 + off[2] : 1 + off[2] + n3]
    return np.linalg.norm(moved - here, axis=-1).ravel()


@dataclass(frozen=True)
class CutCheck:
    """The dense check of the free moves out of a region: ``passed`` of the ``checked`` ones
    pass (checking stops after the batch that finds the first), of ``total`` in all."""

    passed: int
    checked: int
    total: int


def dense_cut_moves(problem: PlanningProblem, region: np.ndarray) -> CutCheck:
    """The moves out of ``region`` (bool grid, closed under the certified moves) into a free
    state, checked by ``CollisionChecker.move_is_clear`` in batches of ``DENSE_BATCH`` until
    one passes: none passed of all means the region is closed under the dense move check too
    (every path out must take one of these moves).
    """
    cmap = collision_map(problem, kind="moves")
    free = cmap.free
    starts, offsets = [], []
    for off in action_moves(problem.actions, problem.joint2_sense):
        src, dst = _move_slices(off, cmap.grid.shape)
        out = _coords(region[src] & free[dst] & ~region[dst], src)
        starts.append(out)
        offsets.append(np.broadcast_to(off, out.shape))
    a, off = np.concatenate(starts), np.concatenate(offsets)
    return check_cut(dense_check(cmap.checker, cmap.grid), a, a + off)


def dense_check(
    checker: CollisionChecker, grid: JointGrid
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Whether each grid move a → b (grid states (M, 3)) passes ``move_is_clear``."""

    def passes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return checker.move_is_clear(grid.to_deg(a), grid.to_deg(b))

    return passes


def check_cut(
    passes: Callable[[np.ndarray, np.ndarray], np.ndarray], a: np.ndarray, b: np.ndarray
) -> CutCheck:
    """The moves a → b (M, 3, grid states) that the certificate rejected out of a region,
    checked by ``passes`` (whether each move passes a dense check) in batches of
    ``DENSE_BATCH`` until a batch has one that passes."""
    passed = checked = 0
    while checked < len(a) and not passed:
        batch = slice(checked, checked + DENSE_BATCH)
        passed += int(np.sum(passes(a[batch], b[batch])))
        checked = min(len(a), checked + DENSE_BATCH)
    return CutCheck(passed, checked, len(a))


def _dense_pass(cmap: CollisionMap, a: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Whether the moves a → a + off (grid indices) pass ``move_is_clear``."""
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    return dense_check(cmap.checker, cmap.grid)(a, a + off)


_EE_CACHE: dict[tuple[object, ...], np.ndarray] = {}


def grid_ee_mm(robot: Palletizer, grid: JointGrid) -> np.ndarray:
    """Point A's position (mm) at every grid state, shape grid.shape + (3,), cached per grid.

    Computed on the θ1 = 0 plane and turned about the base axis (joint 1) for each θ1 node.
    """
    key = (robot, grid)
    if key not in _EE_CACHE:
        n1, n2, n3 = grid.shape
        plane = np.stack(np.meshgrid(np.arange(n2), np.arange(n3), indexing="ij"), -1)
        q = np.concatenate([np.zeros((n2, n3, 1)), plane], axis=-1)
        q_deg = grid.to_deg(q)
        q_deg[..., 0] = 0.0
        ee0 = robot.forward_deg(q_deg)  # (n2, n3, 3), in the x-z plane
        t1 = np.radians(grid.axis_deg(0))[:, None, None]
        ee = np.empty((n1, n2, n3, 3))
        ee[..., 0] = np.cos(t1) * ee0[..., 0] - np.sin(t1) * ee0[..., 1]
        ee[..., 1] = np.sin(t1) * ee0[..., 0] + np.cos(t1) * ee0[..., 1]
        ee[..., 2] = ee0[..., 2]
        _EE_CACHE.clear()
        _EE_CACHE[key] = ee
    return _EE_CACHE[key]


def _distance_to(points: np.ndarray, p: np.ndarray) -> np.ndarray:
    d = points - p
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def grid_graph(fields: GridFields, moves: np.ndarray) -> tuple[csr_matrix, bool]:
    """The certified-move graph as CSR, and whether it is undirected (symmetric move set)."""
    grid = fields.grid
    symmetric, kept = kept_moves(moves)
    flat = np.arange(grid.size).reshape(grid.shape)
    cols = np.full((grid.size, len(kept)), -1, dtype=np.int64)
    data = np.zeros((grid.size, len(kept)))
    for k, off in enumerate(kept):
        ok, chord = fields.move(off)
        target = np.roll(flat, shift=[-o for o in off], axis=(0, 1, 2))
        cols[:, k] = np.where(ok, target, -1).ravel()
        data[:, k] = chord.ravel()
    valid = cols >= 0
    indptr = np.concatenate([[0], np.cumsum(valid.sum(axis=1))])
    graph = csr_matrix((data[valid], cols[valid], indptr), shape=(grid.size, grid.size))
    return graph, symmetric


def shortest_path(
    problem: PlanningProblem, fields: GridFields, start: np.ndarray, goal: np.ndarray
) -> tuple[np.ndarray | None, float]:
    """Grid indices (N, 3) of a least-cost path and its cost, or (None, inf)."""
    grid: JointGrid = fields.grid
    graph, symmetric = grid_graph(fields, action_moves(problem.actions, problem.joint2_sense))
    s, g = int(grid.ravel(start)), int(grid.ravel(goal))
    dist, pred = dijkstra(graph, directed=not symmetric, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None, float("inf")
    return grid.unravel(predecessor_chain(pred, g, s)[::-1]), float(dist[g])


def reachable(problem: PlanningProblem, fields: GridFields, start: np.ndarray) -> np.ndarray:
    """Boolean grid of the states reachable from start by certified moves."""
    grid = fields.grid
    graph, symmetric = grid_graph(fields, action_moves(problem.actions, problem.joint2_sense))
    dist = dijkstra(graph, directed=not symmetric, indices=int(grid.ravel(start)), unweighted=True)
    return np.isfinite(dist).reshape(grid.shape)
