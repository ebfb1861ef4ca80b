"""The exact baseline: Dijkstra's algorithm on the grid graph, the grid optimum of path cost.

Nodes are the grid states, edges the action set's moves that ``planner.collision.edge_ok``
certifies, weights the end effector's chord (mm). The result is the least end-effector path
length any grid planner with the same moves and collision model can reach: the reference every
path cost is divided by. Runs in C (``scipy.sparse.csgraph.dijkstra``); the graph for the full
1° grid has ~23 M undirected edges.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.grid import GridFields, JointGrid, action_moves
from planner.problem import PlanningProblem


def grid_graph(fields: GridFields, moves: np.ndarray) -> tuple[csr_matrix, bool]:
    """The certified-move graph as CSR, and whether it is undirected (symmetric move set)."""
    grid = fields.grid
    move_set = {tuple(int(v) for v in m) for m in moves}
    symmetric = all(tuple(-v for v in m) in move_set for m in move_set)
    kept = sorted(m for m in move_set if not symmetric or m > (0, 0, 0))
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
    order = [g]
    while order[-1] != s:
        order.append(int(pred[order[-1]]))
    return grid.unravel(np.array(order[::-1])), float(dist[g])


def reachable(problem: PlanningProblem, fields: GridFields, start: np.ndarray) -> np.ndarray:
    """Boolean grid of the states reachable from start by certified moves."""
    grid = fields.grid
    graph, symmetric = grid_graph(fields, action_moves(problem.actions, problem.joint2_sense))
    dist = dijkstra(graph, directed=not symmetric, indices=int(grid.ravel(start)), unweighted=True)
    return np.isfinite(dist).reshape(grid.shape)
