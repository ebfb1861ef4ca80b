"""Refinement along the route: a graph of clusters of mixed sizes, split only where a route runs.

When the HMDP's corridor closes (an optimistic coarse level went the wrong way round an
obstacle, or a passage is narrower than the coarse blocks), the route is searched again on a
partition of the grid into aligned blocks of different levels (the HMDP's clusters), starting
from the top level's. Blocks are *blocked* (dropped), *free* (every member state and move
certified, ``planner.lazymap``), *mixed*, or single states with the collision map's value.
Edges join blocks that touch (26-neighbourhood at their faces, edges or corners), weighted by the
end effector's chord between their centres (entering a mixed block costs ``entry_factor`` times
that); two single states are joined only by a certified move of the action set. Each round runs
Dijkstra (scipy, in C) from the start's block to the goal's and splits the mixed blocks on the
route into their children; a route that holds no mixed block ends the refinement. The split
follows the route: where an obstacle closes it, the blocks there shrink until the route moves
elsewhere, so the work grows with the passages tried, not with the grid.

Every path of certified grid moves runs through touching blocks of any such partition, so no
route between the start's and the goal's block means there is no path under the certificate;
the route then says what the start's blocks touch (``CellSeparation``: the dropped blocks on
their border, the moves out of them that the certificate refused), for the HMDP's answer.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.collision import edge_ok
from planner.grid import JointGrid, index_box, predecessor_chain
from planner.kinematics import Palletizer
from planner.lazymap import LazyMap
from planner.search import CutCheck, check_cut

KIDS = np.array(list(itertools.product((0, 1), repeat=3)))


@dataclass
class CellSeparation:
    """What the cells say when no route joins the start's cell to the goal's: the centre
    configurations (deg) of the dropped cells (blocked blocks, colliding states) that touch the
    cells the start reaches, and the moves out of those cells that the certificate refused
    (grid states, from inside to outside): the only ways out a denser check could add."""

    border_deg: np.ndarray
    cut_from: np.ndarray
    cut_to: np.ndarray


@dataclass
class CellRoute:
    """The grid states (S, 3) of the route's blocks, how many rounds and blocks it took, and
    the end effector's length through the centres of the last route found (mm; None if none):
    an estimate of the path's length, not a bound."""

    states: np.ndarray | None
    rounds: int
    cells: int
    length_mm: float | None = None
    separation: CellSeparation | None = None  # set when no route is left at all
    refused_cut: CutCheck | None = None  # then: the dense check of its refused moves out


class CellGraph:
    """The partition, its touching pairs and the route search (module docstring)."""

    def __init__(
        self,
        grid: JointGrid,
        robot: Palletizer,
        lazy: LazyMap,
        moves: np.ndarray,
        entry_factor: float,
    ) -> None:
        self.grid = grid
        self.robot = robot
        self.lazy = lazy
        self.shape = np.array(grid.shape)
        # travel bound per offset + 1 (3, 3, 3): +inf where neither direction is a move
        self.bounds = np.full((3, 3, 3), np.inf)
        for m in np.asarray(moves):
            bound = float(lazy.checker.displacement_bound_mm(m * grid.step_deg))
            self.bounds[tuple(m + 1)] = self.bounds[tuple(1 - m)] = bound
        self.entry_factor = entry_factor
        self.level = np.zeros(0, dtype=np.int64)
        self.lo = np.zeros((0, 3), dtype=np.int64)
        self.hi = np.zeros((0, 3), dtype=np.int64)
        self.mixed = np.zeros(0, dtype=bool)
        self.value = np.zeros(0)  # the map's value for single states, +inf for blocks
        self.ee = np.zeros((0, 3))
        self.alive = np.zeros(0, dtype=bool)
        self.edges = np.zeros((0, 2), dtype=np.int64)
        self.weights = np.zeros((0, 2))  # per edge: cost into its second cell, into its first
        self.refused = np.zeros((0, 2), dtype=np.int64)  # single states: moves not certified
        self._dropped: list[tuple[np.ndarray, np.ndarray]] = []  # (lo, hi) of dropped cells
        self._reached = np.zeros(0, dtype=bool)  # the cells the last search reached
        self._found: dict[tuple[int, ...], int] = {}  # the cell _locate found per state
        top = lazy.top
        ext = -(-self.shape // (1 << top))
        first = self._add(top, index_box(ext))
        self._join(first, first)

    def route(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        max_cells: int,
        max_work: int,
        dense: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    ) -> CellRoute:
        """Refine until the route holds no mixed block; None without a route or past the
        budgets: ``max_cells`` blocks at once, ``max_work`` blocks searched over all rounds
        (each round's Dijkstra and split cost about as much as the blocks it holds).

        When no route is left, ``separation`` says why, and ``dense`` (grid states a, b
        (M, 3) → whether each move a → b passes a dense check), if given, checks the moves
        out of the start's cells that the certificate refused (``refused_cut``, in batches
        until one passes: ``planner.search.check_cut``)."""
        work, rounds, length = 0, 0, None
        while work <= max_work:
            rounds += 1
            cells = int(self.alive.sum())
            work += cells
            path = self._shortest(start, goal)
            if path is None:
                separation = self._separation(start)
                cut = None
                if dense is not None and len(separation.cut_from):
                    cut = check_cut(dense, separation.cut_from, separation.cut_to)
                return CellRoute(None, rounds, cells, length, separation, cut)
            length = float(np.linalg.norm(np.diff(self.ee[path], axis=0), axis=1).sum())
            if cells > max_cells:
                return CellRoute(None, rounds, cells, length)
            split = path[self.mixed[path]]
            if len(split) == 0:
                return CellRoute(self._states(path), rounds, cells, length)
            self._split(split)
        return CellRoute(None, rounds, int(self.alive.sum()), length)

    def _add(self, level: int, blocks: np.ndarray) -> np.ndarray:
        """Add the non-blocked blocks (B, 3) of a level; returns their cell ids."""
        size = 1 << level
        lo = blocks * size
        inside = np.all(lo < self.shape, axis=1)
        blocks, lo = blocks[inside], lo[inside]
        hi = np.minimum(lo + size, self.shape) - 1
        if level == 0:
            value = self.lazy.values(blocks)
            keep = value >= 0
            mixed = np.zeros(len(blocks), dtype=bool)
        else:
            blocked, free = self.lazy.classify(level, blocks)
            keep, mixed, value = ~blocked, ~free, np.full(len(blocks), np.inf)
        self._dropped.append((lo[~keep], hi[~keep]))
        lo, hi, mixed, value = lo[keep], hi[keep], mixed[keep], value[keep]
        ids = np.arange(len(self.level), len(self.level) + len(lo))
        self.level = np.concatenate([self.level, np.full(len(lo), level)])
        self.lo = np.vstack([self.lo, lo])
        self.hi = np.vstack([self.hi, hi])
        self.mixed = np.concatenate([self.mixed, mixed])
        self.value = np.concatenate([self.value, value])
        self.ee = np.vstack([self.ee, self.robot.forward_deg(self.grid.to_deg((lo + hi) / 2.0))])
        self.alive = np.concatenate([self.alive, np.ones(len(lo), dtype=bool)])
        return ids

    def _join(self, new: np.ndarray, candidates: np.ndarray) -> None:
        """Add the edges between new cells and candidate cells that touch (each pair once)."""
        if len(new) == 0 or len(candidates) == 0:
            return
        a, b = new[:, None], candidates[None, :]
        touch = np.all((self.lo[a] <= self.hi[b] + 1) & (self.lo[b] <= self.hi[a] + 1), axis=-1) & (
            a != b
        )
        i, j = np.nonzero(touch)
        src, dst = new[i], candidates[j]
        both_new = np.isin(dst, new)
        keep = ~both_new | (src < dst)
        src, dst = src[keep], dst[keep]
        single = (self.level[src] == 0) & (self.level[dst] == 0)
        if single.any():
            ok = np.ones(len(src), dtype=bool)
            rows = np.flatnonzero(single)
            offsets = self.lo[dst[rows]] - self.lo[src[rows]] + 1
            bounds = self.bounds[tuple(offsets.T)]
            ok[rows] = edge_ok(self.value[src[rows]], self.value[dst[rows]], bounds)
            refused = rows[~ok[rows] & np.isfinite(bounds)]  # moves the certificate refused
            self.refused = np.vstack([self.refused, np.stack([src[refused], dst[refused]], -1)])
            src, dst = src[ok], dst[ok]
        chord = np.linalg.norm(self.ee[src] - self.ee[dst], axis=1) + 1e-9
        factor = np.where(self.mixed, self.entry_factor, 1.0)
        weights = np.stack([chord * factor[dst], chord * factor[src]], axis=-1)
        self.edges = np.vstack([self.edges, np.stack([src, dst], axis=-1)])
        self.weights = np.vstack([self.weights, weights])

    def _split(self, cells: np.ndarray) -> None:
        """Replace mixed blocks by their non-blocked children and join those in."""
        hit = np.zeros(len(self.level), dtype=bool)
        hit[cells] = True
        ends = hit[self.edges]
        around = np.unique(self.edges[ends[:, ::-1] & ~ends])  # the other end of touching edges
        self.alive[cells] = False
        keep = ~ends.any(axis=1)
        self.edges, self.weights = self.edges[keep], self.weights[keep]
        kids = []
        for level in np.unique(self.level[cells]):
            parents = cells[self.level[cells] == level]
            blocks = self.lo[parents] // (1 << int(level))
            children = (blocks[:, None, :] * 2 + KIDS).reshape(-1, 3)
            kids.append(self._add(int(level) - 1, children))
        new = np.concatenate(kids)
        self._join(new, np.concatenate([around, new]))

    def _locate(self, state: np.ndarray) -> int | None:
        """The live cell holding a grid state (the one found before, while it is not split)."""
        key = tuple(int(v) for v in state)
        known = self._found.get(key)
        if known is not None and self.alive[known]:
            return known
        inside = np.all((self.lo <= state) & (state <= self.hi), axis=1) & self.alive
        hit = np.flatnonzero(inside)
        if not len(hit):
            return None
        self._found[key] = int(hit[0])
        return int(hit[0])

    def _shortest(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        s, g = self._locate(start), self._locate(goal)
        if s is None or g is None:
            return None
        n = len(self.level)
        rows = np.concatenate([self.edges[:, 0], self.edges[:, 1]])
        cols = np.concatenate([self.edges[:, 1], self.edges[:, 0]])
        weight = np.concatenate([self.weights[:, 0], self.weights[:, 1]])
        graph = csr_matrix((weight, (rows, cols)), shape=(n, n))
        dist, pred = dijkstra(graph, indices=s, return_predecessors=True)
        self._reached = np.isfinite(dist)
        if not self._reached[g]:
            return None
        return predecessor_chain(pred, g, s)[::-1]

    def _separation(self, start: np.ndarray) -> CellSeparation:
        """The border and the refused moves of the cells the last search reached from the
        start's cell (``CellSeparation``); the caller found that they hold no goal."""
        reached = self._reached & self.alive
        if self._locate(start) is None:  # the start's cell itself was dropped
            reached[:] = False
        lo = np.vstack([d[0] for d in self._dropped])
        hi = np.vstack([d[1] for d in self._dropped])
        region = self._mask(np.flatnonzero(reached))
        wide_lo, wide_hi = np.maximum(lo - 1, 0), hi + 2  # a dropped cell, one state wider
        touching = np.array(
            [
                region[a[0] : b[0], a[1] : b[1], a[2] : b[2]].any()
                for a, b in zip(wide_lo, wide_hi, strict=True)
            ],
            dtype=bool,
        )
        border_deg = self.grid.to_deg((lo[touching] + hi[touching]) / 2.0)
        a, b = self.refused.T
        inside = reached[a] & ~reached[b]
        outside = reached[b] & ~reached[a]
        cut = np.vstack([self.refused[inside], self.refused[outside][:, ::-1]])
        return CellSeparation(border_deg, self.lo[cut[:, 0]], self.lo[cut[:, 1]])

    def _states(self, path: np.ndarray) -> np.ndarray:
        """Every grid state inside the route's cells (S, 3)."""
        return np.argwhere(self._mask(path))

    def _mask(self, cells: np.ndarray) -> np.ndarray:
        """The grid states inside cells (ids), as a bool grid."""
        mask = np.zeros(self.grid.shape, dtype=bool)
        for c in cells:
            lo, hi = self.lo[c], self.hi[c] + 1
            mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
        return mask
