"""Re-planning as the stack grows: clearances computed once per (configuration, obstacle).

From one pick to the next the scene only gains a box (or a finished layer's boxes become one
block), so the clearance of a configuration to every obstacle already there is still valid.
``ClearanceCache`` keeps, per configuration on a 0.001° lattice (grid nodes and block centres,
which the HMDP evaluates again at every pick), the pair clearances to each obstacle it has seen;
``ReusingChecker`` is a ``CollisionChecker`` that answers from it and computes only the pairs
it lacks: the new box, and configurations never seen. Its answers are the plain checker's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from planner.collision import CollisionChecker
from planner.kinematics import Palletizer
from planner.obstacles import Obstacle

LATTICE = 1000.0  # keys: configurations that are whole multiples of 0.001°
MAX_BATCH = 20_000  # larger batches (a full-grid fallback) are computed, not cached
MAX_ROWS = 300_000  # configurations kept per robot (≈ 300k × obstacles × links floats)


@dataclass
class ClearanceCache:
    """Pair clearances per (configuration key, obstacle, link) for one robot and margin.

    Keys are kept sorted (``sorted_keys`` → ``sorted_rows``) so a batch is looked up at once.
    """

    links: int
    slots: dict[Obstacle, int] = field(default_factory=dict)
    values: np.ndarray = field(init=False)
    sorted_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    sorted_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    hits: int = 0
    computed: int = 0

    def __post_init__(self) -> None:
        self.values = np.zeros((0, 0, self.links))

    def slot(self, obstacle: Obstacle) -> int:
        if obstacle not in self.slots:
            self.slots[obstacle] = len(self.slots)
        return self.slots[obstacle]

    def rows_of(self, keys: np.ndarray, on: np.ndarray) -> np.ndarray:
        """Row per key (−1 off the lattice); unseen keys get new rows while there is room."""
        rows = np.full(len(keys), -1, dtype=np.int64)
        if not on.any():
            return rows
        at = np.searchsorted(self.sorted_keys, keys)
        inside = at < len(self.sorted_keys)
        found = on & inside
        found[found] = self.sorted_keys[at[found]] == keys[found]
        rows[found] = self.sorted_rows[at[found]]
        new_keys = np.unique(keys[on & ~found])
        n = len(self.sorted_keys)
        if len(new_keys) and n + len(new_keys) <= MAX_ROWS:
            new_rows = n + np.arange(len(new_keys))
            merged = np.concatenate([self.sorted_keys, new_keys])
            order = np.argsort(merged, kind="stable")
            self.sorted_keys = merged[order]
            self.sorted_rows = np.concatenate([self.sorted_rows, new_rows])[order]
            sel = on & ~found
            rows[sel] = new_rows[np.searchsorted(new_keys, keys[sel])]
        return rows

    def ensure(self, n_rows: int, n_slots: int) -> None:
        r, s, _ = self.values.shape
        if n_rows > r or n_slots > s:
            rows = max(n_rows, 2 * r) if n_rows > r else r
            slots = n_slots + 8 if n_slots > s else s
            grown = np.full((rows, slots, self.links), np.nan)
            grown[:r, :s] = self.values
            self.values = grown


def keys_of(q_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer keys of configurations on the lattice, and which rows are on it."""
    scaled = np.asarray(q_deg, dtype=float) * LATTICE
    whole = np.rint(scaled)
    on = np.all(np.abs(scaled - whole) < 1e-6, axis=1) & np.all(whole >= 0, axis=1)
    k = whole.astype(np.int64)
    return (k[:, 0] * 1_000_000 + k[:, 1]) * 1_000_000 + k[:, 2], on


@dataclass(frozen=True)
class ReusingChecker(CollisionChecker):
    """A CollisionChecker whose pair clearances come from (and fill) a shared cache."""

    cache: ClearanceCache | None = None

    def _pairs_chunk(self, q_deg: np.ndarray, chosen: np.ndarray) -> np.ndarray:
        cache, obstacles = self.cache, self.obstacles
        if cache is None or not obstacles or len(q_deg) > MAX_BATCH:
            return super()._pairs_chunk(q_deg, chosen)
        keys, on = keys_of(q_deg)
        slots = np.array([cache.slot(o) for o in obstacles])
        rows = cache.rows_of(keys, on)
        cache.ensure(len(cache.sorted_keys), len(cache.slots))
        links = cache.links
        out = np.empty((len(q_deg), len(obstacles), links))
        cached = rows >= 0
        out[cached] = cache.values[rows[cached]][:, slots]
        out[~cached] = np.nan
        missing = np.isnan(out[:, :, 0])
        whole = missing.all(axis=1)  # never seen: every obstacle at once
        if whole.any():
            out[whole] = self._fresh(q_deg[whole], obstacles)
        for k in np.flatnonzero(missing[~whole].any(axis=0)):
            sel = missing[:, k] & ~whole
            out[sel, k] = self._fresh(q_deg[sel], (obstacles[k],))[:, 0]
        cache.computed += int(missing.sum())
        cache.hits += int(missing.size - missing.sum())
        keep = cached
        cache.values[rows[keep][:, None], slots[None, :]] = out[keep]
        return out.transpose(0, 2, 1).reshape(len(q_deg), links * len(obstacles))[:, chosen]

    def _fresh(self, q_deg: np.ndarray, obstacles: tuple[Obstacle, ...]) -> np.ndarray:
        """(N, len(obstacles), links) computed by the plain checker."""
        plain = CollisionChecker(self.robot, obstacles, self.margin_mm, self.model)
        pairs = plain.pair_clearances(q_deg)
        return pairs.reshape(len(q_deg), -1, len(obstacles)).transpose(0, 2, 1)


@dataclass
class Reuse:
    """One cache per robot description (bare arm, arm carrying the box) for a whole job."""

    margin_mm: float
    caches: dict[Palletizer, ClearanceCache] = field(default_factory=dict)

    def checker(self, robot: Palletizer, obstacles: tuple[Obstacle, ...]) -> ReusingChecker:
        checker = ReusingChecker(robot, obstacles, self.margin_mm, "body")
        cache = self.caches.setdefault(robot, ClearanceCache(len(checker.link_names)))
        return replace(checker, cache=cache)

    @property
    def hit_rate(self) -> float | None:
        hits = sum(c.hits for c in self.caches.values())
        total = hits + sum(c.computed for c in self.caches.values())
        return hits / total if total else None
