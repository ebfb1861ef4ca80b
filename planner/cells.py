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
elsewhere, so the work grows with the passages tried, not with the grid. Past ``BAND_AFTER``
rounds (the passage is not where the first routes went) a round also splits the mixed blocks
of level ≥ ``BAND_LEVEL`` on routes within ``BAND`` of the route's cost (a second Dijkstra, from
the goal's block on the reversed graph): the near-equal passages are then tried together, in
fewer rounds (random-13 of ``twin bench plan``: 99 rounds instead of 224).

Which live block holds each state is kept in a grid (``owner``): a new block finds the blocks
it touches among the owners of the states one step around it (a large block by comparing
boxes; the first partition's blocks by their block index), and the start's block is one
lookup. Blocks that are split stay in the edge list; each round's graph is built from the edges
between live blocks (``planner.kernels``: the shells' owners and the graph's CSR are compiled
loops), and in the band's rounds its reverse in the same pass, which the band searches.

The HMDP also uses the route search to check a descent's path for a shorter way round
(``route``'s ``cap_mm`` and ``along``: it stops once the route is no shorter than the path, or
runs along it, ``runs_along``).

Every path of certified grid moves runs through touching blocks of any such partition, so no
route between the start's and the goal's block means there is no path under the certificate;
the route then says what the start's blocks touch (``CellSeparation``: the dropped blocks on
their border, the moves out of them that the certificate refused), for the HMDP's answer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planner.collision import edge_ok
from planner.grid import JointGrid, child_blocks, index_box, predecessor_chain, unique_keys
from planner.kernels import cell_neighbours, live_graph
from planner.kinematics import Palletizer
from planner.lazymap import LazyMap
from planner.search import CutCheck, check_cut

BAND = 0.01  # of the route's cost: the mixed blocks on routes this close are split with it,
BAND_LEVEL = 2  # those of this level or coarser,
BAND_AFTER = 50  # past this many rounds
SHELL_LEVELS = 4  # blocks finer than this find what they touch on their shell, coarser by box
ALONG_BLOCKS = 0.5  # of a top block: a route runs along a path while its cells are this near
_AROUND = index_box(np.full(3, 3)) - 1  # a block and its 26 neighbours, as index offsets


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


def runs_along(lo: np.ndarray, hi: np.ndarray, near: cKDTree, top: int) -> bool:
    """Whether the centre of every box (lo, hi inclusive grid indices (B, 3)) lies within its
    half-extent plus ``ALONG_BLOCKS`` blocks of level ``top`` (per joint; 8 states on the 1°
    grid) of a point of the tree ``near``: a route of those boxes runs along the path of those
    points, the same way round."""
    centre = (lo + hi) / 2.0
    reach = (hi - lo).max(axis=1) / 2.0 + ALONG_BLOCKS * (1 << top)
    d = near.query(centre, p=np.inf, distance_upper_bound=reach.max() + 1)[0]
    return bool(np.all(d <= reach))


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
        self._dist = np.zeros(0)  # the last search's cost to each cell from the start's
        self._live_edges = 0  # how many edges join two live cells (at the last search)
        self._forward = csr_matrix((0, 0))  # the last search's graph
        self._backward = csr_matrix((0, 0))  # and its reverse (the band searches it)
        top = lazy.top
        ext = -(-self.shape // (1 << top))
        # the live cell per state (-1: dropped), on the grid padded to whole top blocks: every
        # entry is written by the first partition's _add (a top block each, -1 if blocked)
        self.owner = np.empty(tuple(ext << top), dtype=np.int32)
        self._join(self._add(top, index_box(ext)))

    def route(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        max_cells: int,
        max_work: int,
        dense: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        cap_mm: float = np.inf,
        along: cKDTree | None = None,
    ) -> CellRoute:
        """Refine until the route holds no mixed block; None without a route, past the
        budgets (``max_cells`` blocks at once, ``max_work`` blocks searched over all rounds:
        each round's Dijkstra and split cost about as much as the blocks it holds) or once the
        route through the centres is ``cap_mm`` long or longer (a route that long is of no
        use to the caller; the length is an estimate, so this is no bound on the path), or
        once the route runs along the path whose grid states the tree ``along`` holds
        (``runs_along``).

        When no route is left, ``separation`` says why, and ``dense`` (grid states a, b
        (M, 3) → whether each move a → b passes a dense check), if given, checks the moves
        out of the start's cells that the certificate refused (``refused_cut``, in batches
        until one passes: ``planner.search.check_cut``)."""
        work, rounds, length = 0, 0, None
        while work <= max_work:
            rounds += 1
            cells = int(self.alive.sum())
            work += cells
            band = rounds > BAND_AFTER  # this round also splits the near routes' clusters
            path = self._shortest(start, goal, band)
            if path is None:
                separation = self._separation(start)
                cut = None
                if dense is not None and len(separation.cut_from):
                    cut = check_cut(dense, separation.cut_from, separation.cut_to)
                return CellRoute(None, rounds, cells, length, separation, cut)
            length = float(np.linalg.norm(np.diff(self.ee[path], axis=0), axis=1).sum())
            if (
                cells > max_cells
                or length >= cap_mm
                or (
                    along is not None
                    and runs_along(self.lo[path], self.hi[path], along, self.lazy.top)
                )
            ):
                return CellRoute(None, rounds, cells, length)
            split = path[self.mixed[path]]
            if len(split) == 0:
                return CellRoute(self._states(path), rounds, cells, length)
            if band:
                split = np.union1d(split, self._band(goal))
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
        view = self.owner.reshape(
            self.owner.shape[0] // size, size, self.owner.shape[1] // size, size, -1, size
        )
        mine = np.full(len(blocks), -1, dtype=np.int32)
        mine[keep] = ids
        # the first partition (every block of the padded grid) in one broadcast, the children
        # of split blocks block by block
        whole = np.array(view.shape[::2])
        if len(blocks) == np.prod(whole) and np.array_equal(blocks, index_box(whole)):
            view[...] = mine.reshape(tuple(whole))[:, None, :, None, :, None]
        else:
            view[blocks[:, 0], :, blocks[:, 1], :, blocks[:, 2], :] = mine[:, None, None, None]
        return ids

    def _join(self, new: np.ndarray) -> None:
        """Add the edges between new cells and the live cells they touch (each pair once):
        for small cells the owners of the states one step around them, for large ones (whose
        shells hold more states than there are cells) the live cells whose boxes touch."""
        if len(new) == 0:
            return
        n = np.int64(len(self.level))
        pairs = []
        live = np.flatnonzero(self.alive)
        small = new[self.level[new] < SHELL_LEVELS]
        if len(small):
            shape = np.asarray(self.shape, dtype=np.int64)
            pairs.append(cell_neighbours(small, self.lo, self.level, self.owner, shape, n))
        large = new[self.level[new] >= SHELL_LEVELS]
        if len(large):
            pairs.append(self._touching(large, live, n))
        key = pairs[0] if len(pairs) == 1 else unique_keys(np.concatenate(pairs))
        src, dst = key // n, key % n
        fresh = np.zeros(len(self.level), dtype=bool)
        fresh[new] = True
        keep = (src != dst) & (~fresh[dst] | (src < dst))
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

    def _touching(self, large: np.ndarray, live: np.ndarray, n: np.int64) -> np.ndarray:
        """Keys (a·n + b) of the large new cells a and the live cells b they touch: while every
        live cell is a block of the new cells' level (the first partition), the blocks at most
        one index away; else by comparing boxes."""
        level = int(self.level[large[0]])
        if np.all(self.level[live] == level) and np.all(self.level[large] == level):
            blocks = self.lo[live] >> level
            index = np.full(tuple(blocks.max(axis=0) + 3), -1, dtype=np.int64)
            index[tuple((blocks + 1).T)] = live
            near = (self.lo[large] >> level)[:, None, :] + 1 + _AROUND
            touched = index[near[..., 0], near[..., 1], near[..., 2]]
            i, j = np.nonzero(touched >= 0)
            return large[i] * n + touched[i, j]
        a, b = large[:, None], live[None, :]
        touch = (self.lo[a] <= self.hi[b] + 1) & (self.lo[b] <= self.hi[a] + 1)
        i, j = np.nonzero(touch.all(axis=-1))
        return large[i] * n + live[j]

    def _split(self, cells: np.ndarray) -> None:
        """Replace mixed blocks by their non-blocked children and join those in (the edges of
        dead cells are left out of the graph, and dropped once they are most of the list)."""
        self.alive[cells] = False
        if len(self.edges) > 2 * self._live_edges:
            keep = self.alive[self.edges[:, 0]] & self.alive[self.edges[:, 1]]
            self.edges, self.weights = self.edges[keep], self.weights[keep]
        kids = []
        for level in np.unique(self.level[cells]):
            parents = cells[self.level[cells] == level]
            blocks = self.lo[parents] // (1 << int(level))
            kids.append(self._add(int(level) - 1, child_blocks(blocks)))
        self._join(np.concatenate(kids))

    def _locate(self, state: np.ndarray) -> int | None:
        """The live cell holding a grid state."""
        cell = int(self.owner[tuple(state)])
        return None if cell < 0 else cell

    def _shortest(
        self, start: np.ndarray, goal: np.ndarray, reverse: bool = False
    ) -> np.ndarray | None:
        """The route's cells (ids) from the start's cell to the goal's, or None; with
        ``reverse`` the reversed graph is kept for the band."""
        s, g = self._locate(start), self._locate(goal)
        if s is None or g is None:
            return None
        self._forward, self._backward = self._graphs(reverse)
        dist, pred = dijkstra(self._forward, indices=s, return_predecessors=True)
        self._dist = dist
        self._reached = np.isfinite(dist)
        if not self._reached[g]:
            return None
        return predecessor_chain(pred, g, s)[::-1]

    def _graphs(self, reverse: bool) -> tuple[csr_matrix, csr_matrix]:
        """The directed cell graph of the live cells (an edge's weight is the cost of entering
        its head) and, with ``reverse``, the reversed graph (else an empty one), in one
        compiled pass: transposing took longer than a search on the reverse."""
        n = len(self.level)
        graph = live_graph(n, self.edges, self.weights, self.alive, reverse)
        indptr, indices, data, reversed_data = graph
        self._live_edges = len(indices) // 2
        forward = csr_matrix((data, indices, indptr), shape=(n, n))
        if not reverse:
            return forward, csr_matrix((0, 0))
        return forward, csr_matrix((reversed_data, indices, indptr), shape=(n, n))

    def _band(self, goal: np.ndarray) -> np.ndarray:
        """The mixed cells of level ≥ BAND_LEVEL on routes within BAND of the route's cost:
        split with the route's own, they are the passages the next rounds would try (after a
        ``_shortest`` that kept the reversed graph)."""
        g = self._locate(goal)
        limit = (1.0 + BAND) * self._dist[g]  # no cell past it is near
        back = dijkstra(self._backward, indices=g, limit=limit)
        near = self._dist + back <= limit
        return np.flatnonzero(near & self.mixed & self.alive & (self.level >= BAND_LEVEL))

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
        if len(cells) == 0:
            return mask
        chosen = np.zeros(len(self.level) + 1, dtype=bool)
        chosen[cells] = True
        lo, hi = self.lo[cells].min(axis=0), self.hi[cells].max(axis=0) + 1
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        mask[box] = chosen[self.owner[box]]
        return mask
