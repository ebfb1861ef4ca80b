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
``planner.collision.edge_ok`` decides every move on it as on the exact clearances. As in
planner.cmap, a pair whose cheap lower bound (planner.collision's midpoint bound) is at least
mb + TOL (+ r on a block) is far either way and gets that bound, not its exact clearance. The
values are stored per aligned chunk of ``CHUNK``³ states, allocated when a state of the chunk is
first asked about: a plan pays for the part of the grid it touches, not for a full-grid array.

Blocks double as the HMDP's clusters: ``classify`` says which blocks of a level are *blocked*
(a pair hits) and which are *free* (every pair's lower bound over the block ≥ mb / 2: every
member state and every move between members is certified), and ``centre_hit`` which blocks'
centre configuration collides for a pair evaluated there (the HMDP's first descent keeps off
such mixed blocks).

A growing scene (a palletizing job's stack) extends the map instead of rebuilding it
(``extend``): every decision and value is a minimum (or, for *blocked*, an "any") over pairs, so
what is known for the pairs already there stays true when pairs are added. Each block and state
remembers how many of the map's pairs it has been decided for, and the new pairs (the new
obstacle's, for every link) are decided when a planner next asks about it.
"""

from __future__ import annotations

import numpy as np

from planner.cmap import TOL_MM
from planner.collision import CollisionChecker, is_exact
from planner.grid import JointGrid, child_blocks, index_box, unique_keys
from planner.obstacles import Obstacle

CHUNK = 8  # the values are stored per aligned chunk of 8³ states, allocated when first asked
SPARE_PAIRS = 64  # room for this many more pairs per block (16 placed boxes of a job's stack)


class LazyMap:
    """On-demand collision-map values for one grid and checker (module docstring)."""

    def __init__(
        self, grid: JointGrid, checker: CollisionChecker, move_bound_mm: float, top: int
    ) -> None:
        self.grid = grid
        self.checker = checker
        self.move_bound_mm = move_bound_mm
        self._far_mm = move_bound_mm + TOL_MM  # a pair this clear decides nothing
        self.top = top
        self.shape = np.array(grid.shape)
        self._pairs: list[tuple[int, Obstacle]] = []  # the map's pairs: (link, obstacle)
        self._chunks = -(-self.shape // CHUNK)
        self._slot = np.full(int(np.prod(self._chunks)), -1, dtype=np.int64)  # chunk → row
        self._store = np.empty((0, CHUNK**3))  # one row of values per chunk used
        self._upto = np.zeros((0, CHUNK**3), dtype=np.int32)  # pairs each value covers
        self._used = 0
        self._levels = {level: _Level(self._extent(level)) for level in range(1, top + 1)}
        self._take(checker)

    def extend(self, checker: CollisionChecker) -> None:
        """Answer for ``checker`` from now on: the same robot, margin and model, and every
        obstacle the map has seen among its obstacles (``covers``); its new pairs are decided
        when asked about."""
        if not self.covers(checker):
            raise ValueError("the checker drops obstacles this map has decided, or its robot")
        self._take(checker)

    def _take(self, checker: CollisionChecker) -> None:
        self.checker = checker
        known = set(self._pairs)
        links = len(checker.link_names)
        self._pairs += [
            (link, obs)
            for link in range(links)
            for obs in checker.obstacles
            if (link, obs) not in known
        ]
        n_obs = len(checker.obstacles)
        where = {obs: k for k, obs in enumerate(checker.obstacles)}
        self._index = np.array([link * n_obs + where[obs] for link, obs in self._pairs], dtype=int)
        self._lipschitz = checker.pair_lipschitz_mm_per_rad[self._index]
        self._searched = np.array([not is_exact(obs) for _, obs in self._pairs], dtype=bool)
        self.n_pairs = len(self._pairs)
        for lv in self._levels.values():
            lv.grow(self.n_pairs)

    def covers(self, checker: CollisionChecker) -> bool:
        """Whether ``extend(checker)`` keeps every decision true: same robot, margin and
        model, and no obstacle of the map's pairs missing."""
        old = self.checker
        same = (old.robot, old.margin_mm, old.model) == (
            checker.robot,
            checker.margin_mm,
            checker.model,
        )
        return same and {obs for _, obs in self._pairs} <= set(checker.obstacles)

    def _extent(self, level: int) -> np.ndarray:
        return -(-self.shape // (1 << level))

    def values(self, states: np.ndarray) -> np.ndarray:
        """The map's value (mm) at grid states (S, 3), evaluated on first request."""
        states = np.asarray(states, dtype=np.int64)
        row, col = self._cells(states)
        todo = self._upto[row, col] < self.n_pairs
        if todo.any():
            flat = np.ravel_multi_index(tuple(states[todo].T), self.grid.shape)
            flat, first = np.unique(flat, return_index=True)
            at = np.flatnonzero(todo)[first]
            r, c = row[at], col[at]
            self._store[r, c] = self._evaluate_states(flat, self._upto[r, c], self._store[r, c])
            self._upto[r, c] = self.n_pairs
        return self._store[row, col]

    def _cells(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) of states (S, 3) in the chunk store; rows are added for new chunks."""
        chunk = np.ravel_multi_index(tuple((states // CHUNK).T), tuple(self._chunks))
        new = unique_keys(chunk[self._slot[chunk] < 0])
        if len(new):
            used = self._used
            self._slot[new] = used + np.arange(len(new))
            self._used += len(new)
            if self._used > len(self._store):
                rows = max(2 * used, self._used)
                grown = np.full((rows, CHUNK**3), np.inf)
                grown[:used] = self._store[:used]
                upto = np.zeros((rows, CHUNK**3), dtype=np.int32)
                upto[:used] = self._upto[:used]
                self._store, self._upto = grown, upto
        col = np.ravel_multi_index(tuple((states % CHUNK).T), (CHUNK,) * 3)
        return self._slot[chunk], col

    def classify(self, level: int, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(blocked, free) for blocks (B, 3) of a level ≥ 1 (module docstring)."""
        keys = np.ravel_multi_index(tuple(np.asarray(blocks).T), tuple(self._extent(level)))
        self._visit(level, unique_keys(keys))
        lv = self._levels[level]
        blocked = lv.blocked[keys]
        return blocked, ~blocked & (lv.low[keys] >= self.move_bound_mm / 2.0)

    def free_states(self, lo: np.ndarray, hi: np.ndarray, level: int) -> np.ndarray:
        """Whether each grid state lo ≤ s < hi collides not (bool, over the box), decided top
        down from the blocks of ``level``: a blocked block's states collide, a block whose
        lower bound is ≥ 0 has only free states, the others are decided by their children
        (at level 0 by the states' values)."""
        free = np.zeros(tuple(hi - lo), dtype=bool)
        first, last = lo >> level, ((hi - 1) >> level) + 1
        blocks = index_box(last - first) + first
        for at in range(level, 0, -1):
            blocked, _ = self.classify(at, blocks)
            keys = np.ravel_multi_index(tuple(blocks.T), tuple(self._extent(at)))
            clear = ~blocked & (self._levels[at].low[keys] >= 0)
            size = 1 << at
            for b in blocks[clear]:
                a, z = np.maximum(b * size, lo) - lo, np.minimum((b + 1) * size, hi) - lo
                free[a[0] : z[0], a[1] : z[1], a[2] : z[2]] = True
            kids = child_blocks(blocks[~blocked & ~clear])
            inside = np.all((kids + 1) * (size // 2) > lo, axis=1)
            inside &= np.all(kids * (size // 2) < hi, axis=1)
            blocks = kids[inside]
        if len(blocks):
            free[tuple((blocks - lo).T)] = self.values(blocks) >= 0
        return free

    def centre_hit(self, level: int, blocks: np.ndarray) -> np.ndarray:
        """Whether the centre configuration of blocks (B, 3) of a level ≥ 1 collides (after
        ``classify``): a mixed block that is mostly obstacle, as far as one point tells."""
        keys = np.ravel_multi_index(tuple(np.asarray(blocks).T), tuple(self._extent(level)))
        return self._levels[level].centre_hit[keys]

    def _visit(self, level: int, keys: np.ndarray) -> None:
        """Decide the pairs not yet decided of the blocks ``keys`` (unique flat keys) of a
        level: all of them for blocks never seen, the pairs added since for the others."""
        lv = self._levels[level]
        todo = keys[(lv.upto[keys] < self.n_pairs) | ~lv.seen[keys]]
        if len(todo) == 0:
            return
        fresh = todo[~lv.seen[todo]]  # nothing decided yet (the arrays start uninitialised)
        lv.closed[fresh] = lv.low[fresh] = np.inf
        lv.seen[fresh] = True
        if level < self.top:
            parent = self._levels[level + 1]
            self._visit(level + 1, unique_keys(self._parents(level, todo)))
        n, upto = self.n_pairs, lv.upto[todo]
        u = int(upto.min())  # one decision for every block, each for its own new pairs
        new_pair = np.arange(u, n)[None, :] >= upto[:, None]  # (T, n − u)
        inherited: np.ndarray | bool = True
        if level < self.top:
            up = self._parents(level, todo)
            inherited = parent.open[up, u:n] & ~parent.blocked[up, None]
            lv.blocked[todo] |= parent.blocked[up]
            lv.closed[todo] = np.minimum(lv.closed[todo], parent.closed[up])
        lv.open[todo, u:n] = np.where(new_pair, inherited, lv.open[todo, u:n])
        blocks = np.stack(np.unravel_index(todo, tuple(lv.extent)), axis=-1)
        self._decide(level, lv, todo, blocks, u, new_pair)
        lv.upto[todo] = n

    def _parents(self, level: int, keys: np.ndarray) -> np.ndarray:
        blocks = np.stack(np.unravel_index(keys, tuple(self._levels[level].extent)), axis=-1)
        return np.ravel_multi_index(tuple((blocks >> 1).T), tuple(self._levels[level + 1].extent))

    def _decide(
        self,
        level: int,
        lv: _Level,
        new: np.ndarray,
        blocks: np.ndarray,
        u: int,
        new_pair: np.ndarray,
    ) -> None:
        """Decide the open pairs u… of blocks ``new`` that ``new_pair`` (blocks, n − u) marks
        as not decided before (hit / far / open) from their centre clearance."""
        size = 1 << level
        lo = blocks * size
        hi = np.minimum(lo + size, self.shape) - 1
        half_rad = np.radians((hi - lo) / 2.0 * self.grid.step_deg)
        low = np.minimum(lv.low[new], lv.closed[new])
        centre = np.full(len(new), np.inf)
        n = self.n_pairs
        undecided = lv.open[new, u:n] & new_pair
        live = np.flatnonzero(undecided.any(axis=1))
        if len(live):
            at = new[live]
            cores = self.checker.cores(self.grid.to_deg((lo[live] + hi[live]) / 2.0))
            pending = undecided[live]  # (L, P): the pairs still undecided, from u on
            asked = np.flatnonzero(pending.any(axis=0))
            pending = pending[:, asked]
            r = half_rad[live] @ self._lipschitz[u + asked].T
            # a pair whose cheap lower bound is at least far + r is far either way: that bound
            # will do (as planner.cmap); a cylinder's search may stop where it decides the
            # thresholds below on c (hit, far, free, centre hit)
            decisions = None
            if self._searched[u + asked].any():
                edges = (-TOL_MM - r, self._far_mm + r, self.move_bound_mm / 2 + r, 0.0 * r)
                decisions = np.stack(edges, axis=-1)
            c = self.checker.core_clearances(
                cores, self._index[u + asked], pending, self._far_mm + r, decisions
            )
            hit = pending & (c + r < -TOL_MM)
            done = hit | (pending & (c - r >= self._far_mm))
            lv.blocked[at] |= hit.any(axis=1)
            closed_value = np.where(hit, c + r, c - r)
            lv.closed[at] = np.minimum(lv.closed[at], _least(closed_value, done))
            cols = at[:, None], u + asked
            lv.open[cols] = np.where(new_pair[live][:, asked], pending & ~done, lv.open[cols])
            low[live] = np.minimum(low[live], _least(c - r, pending))
            centre[live] = _least(c, pending)
        lv.low[new] = low
        lv.centre_hit[new] |= centre < 0

    def _evaluate_states(self, flat: np.ndarray, upto: np.ndarray, known: np.ndarray) -> np.ndarray:
        """Values at grid states (flat indices) whose pairs before ``upto`` are in ``known``:
        the least contribution of those and of the pairs from ``upto`` on."""
        states = np.stack(np.unravel_index(flat, self.grid.shape), axis=-1)
        value = np.where(upto > 0, known, np.inf)
        open_ = np.ones((len(flat), self.n_pairs), dtype=bool)
        if self.top > 0:
            lv = self._levels[1]
            up = np.ravel_multi_index(tuple((states >> 1).T), tuple(lv.extent))
            self._visit(1, unique_keys(up))
            value = np.minimum(value, lv.closed[up])
            open_ = lv.open[up, : self.n_pairs] & ~lv.blocked[up, None]
        open_ &= np.arange(self.n_pairs)[None, :] >= upto[:, None]
        live = np.flatnonzero(open_.any(axis=1))
        if len(live):
            open_ = open_[live]
            asked = np.flatnonzero(open_.any(axis=0))
            open_ = open_[:, asked]
            cores = self.checker.cores(self.grid.to_deg(states[live]))
            far = np.broadcast_to(self._far_mm, open_.shape)
            c = self.checker.core_clearances(cores, self._index[asked], open_, far)
            value[live] = np.minimum(value[live], _least(c, open_))
        return value


def _least(values: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Row minima of values (N, P) over the entries ``where`` is True (+inf for none)."""
    return np.min(np.where(where, values, np.inf), axis=1, initial=np.inf)


class _Level:
    """What is known about the blocks of one level, flat by block key."""

    def __init__(self, extent: np.ndarray) -> None:
        n = int(np.prod(extent))
        self.extent = extent
        self.upto = np.zeros(n, dtype=np.int32)  # how many of the map's pairs are decided
        self.blocked = np.zeros(n, dtype=bool)
        self.open = np.zeros((n, 0), dtype=bool)  # pairs still undecided (columns to spare)
        # Set to +inf when a block is first seen: allocating without filling lets a plan pay
        # for the blocks it touches, not for whole levels (1.8 MB each at level 1).
        self.seen = np.zeros(n, dtype=bool)
        self.closed = np.empty(n)  # least contribution of the decided pairs
        self.low = np.empty(n)  # least lower bound of all decided pairs over the block
        self.centre_hit = np.zeros(n, dtype=bool)  # an open pair collides at the centre

    def grow(self, n_pairs: int) -> None:
        """Room for n_pairs pairs (new columns undecided), with ``SPARE_PAIRS`` more and
        doubled when short: a job's stack adds pairs at every pick, and copying the columns
        each time would cost more than the pick's own decisions. Spare columns cost nothing
        until a block is visited (the zeros are allocated, not written)."""
        if n_pairs > self.open.shape[1]:
            wider = np.zeros((len(self.upto), 2 * n_pairs + SPARE_PAIRS), dtype=bool)
            wider[:, : self.open.shape[1]] = self.open
            self.open = wider


class GrowingMaps:
    """One LazyMap per grid and robot description, carried from problem to problem of a scene
    that only grows (a job's stack): each problem extends the map with its new obstacles
    instead of building one (``LazyMap.extend``); a problem that drops an obstacle the map has
    decided starts a new one."""

    def __init__(self) -> None:
        self._maps: dict[tuple[object, ...], LazyMap] = {}
        self.extended = 0
        self.built = 0

    def map_for(
        self, grid: JointGrid, checker: CollisionChecker, move_bound_mm: float, top: int
    ) -> LazyMap:
        key = (grid, checker.robot, checker.margin_mm, checker.model, move_bound_mm, top)
        lazy = self._maps.get(key)
        if lazy is not None and lazy.covers(checker):
            lazy.extend(checker)
            self.extended += 1
        else:
            lazy = self._maps[key] = LazyMap(grid, checker, move_bound_mm, top)
            self.built += 1
        return lazy
