"""The collision map on demand: the same per-state values, only where a planner asks for them.

``planner.cmap`` builds the whole grid's map top-down over blocks of 2^ℓ states per joint, one
(link, obstacle) pair at a time. ``LazyMap`` applies the same rules, but only to the blocks that
hold states someone asked about, and remembers every block it decided: the HMDP's corridors
visit a small part of the grid, and a state is only evaluated exactly for the pairs still
undecided in its 2×2×2 block. At a block's centre the pair's clearance c and the Lipschitz
bound r over the block's half-extent decide it for the whole block:
- *hit*: c + r < −TOL, every member collides (the block is blocked, nothing below is evaluated);
- *far*: c − r ≥ mb + TOL, the pair cannot matter inside the block (it contributes c − r);
- otherwise the pair stays *open* and is decided again on the block's children; at ℓ = 0 the
  open pairs are evaluated exactly.
A state's value is the least contribution of its pairs: negative where it collides, its exact
clearance where that is below the largest grid-move bound mb, and some value ≥ mb elsewhere, so
``planner.collision.edge_ok`` decides every move on it as on the exact clearances. The values
are stored per aligned chunk of ``CHUNK``³ states, allocated when a state of the chunk is first
asked about: a plan pays for the part of the grid it touches, not for a full-grid array.

Blocks double as the HMDP's clusters: ``classify`` says which blocks of a level are *blocked*
(a pair hits) and which are *free* (every pair's lower bound over the block ≥ mb / 2: every
member state and every move between members is certified), and ``centre_hit`` which blocks'
centre configuration collides for a pair evaluated there (the HMDP's second descent keeps off
such mixed blocks).
"""

from __future__ import annotations

import numpy as np

from planner.cmap import TOL_MM
from planner.collision import CollisionChecker
from planner.grid import JointGrid

CHUNK = 8  # the values are stored per aligned chunk of 8³ states, allocated when first asked


class LazyMap:
    """On-demand collision-map values for one grid and checker (module docstring)."""

    def __init__(
        self, grid: JointGrid, checker: CollisionChecker, move_bound_mm: float, top: int
    ) -> None:
        self.grid = grid
        self.checker = checker
        self.move_bound_mm = move_bound_mm
        self.top = top
        self.shape = np.array(grid.shape)
        self.n_pairs = len(checker.pairs)
        self.exact_states = 0
        self.evaluations = 0
        self._lipschitz = checker.pair_lipschitz_mm_per_rad
        self._chunks = -(-self.shape // CHUNK)
        self._slot = np.full(int(np.prod(self._chunks)), -1, dtype=np.int64)  # chunk → row
        self._store = np.empty((0, CHUNK**3))  # one row of values per chunk used, NaN: unknown
        self._used = 0
        self._levels = {
            level: _Level(self._extent(level), self.n_pairs) for level in range(1, top + 1)
        }

    def _extent(self, level: int) -> np.ndarray:
        return -(-self.shape // (1 << level))

    def values(self, states: np.ndarray) -> np.ndarray:
        """The map's value (mm) at grid states (S, 3), evaluated on first request."""
        states = np.asarray(states, dtype=np.int64)
        row, col = self._cells(states)
        v = self._store[row, col]
        todo = np.isnan(v)
        if todo.any():
            flat = np.ravel_multi_index(tuple(states[todo].T), self.grid.shape)
            flat, first = np.unique(flat, return_index=True)
            at = np.flatnonzero(todo)[first]
            self._store[row[at], col[at]] = self._evaluate_states(flat)
            v = self._store[row, col]
        return v

    def _cells(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of states (S, 3) in the chunk store; rows are added for new chunks."""
        chunk = np.ravel_multi_index(tuple((states // CHUNK).T), tuple(self._chunks))
        new = np.unique(chunk[self._slot[chunk] < 0])
        if len(new):
            used = self._used
            self._slot[new] = used + np.arange(len(new))
            self._used += len(new)
            if self._used > len(self._store):
                grown = np.full((max(2 * used, self._used), CHUNK**3), np.nan)
                grown[:used] = self._store[:used]
                self._store = grown
        col = np.ravel_multi_index(tuple((states % CHUNK).T), (CHUNK,) * 3)
        return self._slot[chunk], col

    def classify(self, level: int, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(blocked, free) for blocks (B, 3) of a level ≥ 1 (module docstring)."""
        keys = np.ravel_multi_index(tuple(np.asarray(blocks).T), tuple(self._extent(level)))
        self._visit(level, np.unique(keys))
        lv = self._levels[level]
        blocked = lv.blocked[keys]
        return blocked, ~blocked & (lv.low[keys] >= self.move_bound_mm / 2.0)

    def centre_hit(self, level: int, blocks: np.ndarray) -> np.ndarray:
        """Whether the centre configuration of blocks (B, 3) of a level ≥ 1 collides (after
        ``classify``): a mixed block that is mostly obstacle, as far as one point tells."""
        keys = np.ravel_multi_index(tuple(np.asarray(blocks).T), tuple(self._extent(level)))
        return self._levels[level].centre_hit[keys]

    def _visit(self, level: int, keys: np.ndarray) -> None:
        """Decide the pairs of the not yet seen blocks ``keys`` (unique flat keys) of a level."""
        lv = self._levels[level]
        new = keys[~lv.seen[keys]]
        if len(new) == 0:
            return
        blocks = np.stack(np.unravel_index(new, tuple(lv.extent)), axis=-1)
        if level < self.top:
            parent = self._levels[level + 1]
            up = np.ravel_multi_index(tuple((blocks >> 1).T), tuple(parent.extent))
            self._visit(level + 1, np.unique(up))
            lv.open[new] = parent.open[up] & ~parent.blocked[up, None]
            lv.closed[new] = parent.closed[up]
            lv.blocked[new] = parent.blocked[up]
        else:
            lv.open[new] = True
            lv.closed[new] = np.inf
        size = 1 << level
        lo = blocks * size
        hi = np.minimum(lo + size, self.shape) - 1
        half_rad = np.radians((hi - lo) / 2.0 * self.grid.step_deg)
        low = lv.closed[new].copy()
        centre = np.full(len(new), np.inf)
        live = np.flatnonzero(lv.open[new].any(axis=1))
        if len(live):
            cores = self.checker.cores(self.grid.to_deg((lo[live] + hi[live]) / 2.0))
            reach = half_rad[live] @ self._lipschitz.T
            rows_open = lv.open[new[live]]
            for p in range(self.n_pairs):
                rows = np.flatnonzero(rows_open[:, p])
                if len(rows) == 0:
                    continue
                self.evaluations += len(rows)
                c = self.checker.core_clearance(cores, p, rows)
                r = reach[rows, p]
                hit = c + r < -TOL_MM
                far = c - r >= self.move_bound_mm + TOL_MM
                at = new[live[rows]]
                lv.blocked[at[hit]] = True
                done = hit | far
                closed_value = np.where(hit, c + r, c - r)
                lv.closed[at[done]] = np.minimum(lv.closed[at[done]], closed_value[done])
                lv.open[at[done], p] = False
                low[live[rows]] = np.minimum(low[live[rows]], c - r)
                centre[live[rows]] = np.minimum(centre[live[rows]], c)
        lv.low[new] = low
        lv.centre_hit[new] = centre < 0
        lv.seen[new] = True

    def _evaluate_states(self, flat: np.ndarray) -> np.ndarray:
        states = np.stack(np.unravel_index(flat, self.grid.shape), axis=-1)
        if self.top == 0:
            value = np.full(len(flat), np.inf)
            open_ = np.ones((len(flat), self.n_pairs), dtype=bool)
        else:
            lv = self._levels[1]
            up = np.ravel_multi_index(tuple((states >> 1).T), tuple(lv.extent))
            self._visit(1, np.unique(up))
            value = lv.closed[up].copy()
            open_ = lv.open[up] & ~lv.blocked[up, None]
        live = np.flatnonzero(open_.any(axis=1))
        if len(live):
            self.exact_states += len(live)
            cores = self.checker.cores(self.grid.to_deg(states[live]))
            for p in range(self.n_pairs):
                rows = np.flatnonzero(open_[live, p])
                if len(rows):
                    self.evaluations += len(rows)
                    c = self.checker.core_clearance(cores, p, rows)
                    value[live[rows]] = np.minimum(value[live[rows]], c)
        return value


class _Level:
    """What is known about the blocks of one level, flat by block key."""

    def __init__(self, extent: np.ndarray, n_pairs: int) -> None:
        n = int(np.prod(extent))
        self.extent = extent
        self.seen = np.zeros(n, dtype=bool)
        self.blocked = np.zeros(n, dtype=bool)
        self.open = np.zeros((n, n_pairs), dtype=bool)  # pairs still undecided, once seen
        self.closed = np.empty(n)  # least contribution of the decided pairs, once seen
        self.low = np.empty(n)  # least lower bound of all pairs over the block, once seen
        self.centre_hit = np.zeros(n, dtype=bool)  # an open pair collides at the centre
