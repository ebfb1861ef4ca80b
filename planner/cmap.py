"""The collision map of a scene: a clearance per grid state, built once, by octree refinement.

The map holds, per state, a value ``v`` that decides every grid move exactly as the state's
clearance would under the move certificate (``planner.collision.edge_ok``): v < 0 where the
state collides, v = its clearance where that is below the largest grid-move bound ``mb``, and
some v ≥ mb elsewhere (every move between such a state and a clear one is certified either way).

Built top-down over aligned blocks of 2^ℓ states per joint, per (link, obstacle) pair. At a
block's centre the pair's clearance c and the Lipschitz bound r over the block's half-extent
(planner.collision) decide it for the whole block:
- *blocked*: c + r < −TOL, every member collides (v gets a negative value, the block is done);
- *far*: c − r ≥ mb + TOL, the pair cannot matter inside the block (v gets at most c − r);
- otherwise the pair stays *near* and is decided again on the block's eight children.
At ℓ = 0 the near pairs are evaluated exactly. The work follows the obstacles' surfaces in
configuration space, not the grid. TOL (0.1 mm) exceeds the clearance functions' own error
bound, so "blocked" and "far" hold for the values the plain per-state check computes too: the
map decides every move as the plain check does while ``mb`` < ``REFINE_BELOW_MM`` (grids finer
than ~3.3°); on coarser grids it can be the less conservative of two sound lower bounds.

A moves map built while the scene's states map is cached refines only the shell that map leaves
undecided (``build_map``'s ``prior``): its values are < 0 exactly at colliding states and lower
bounds elsewhere, so where they are < 0 or ≥ mb + TOL they are the moves map's values too.

``collision_map(problem)`` caches maps in memory per robot, obstacle set, margin, model and
resolution (``clear_cache()`` empties it, e.g. for cold benchmarks), and on disk when
``PALLETIZER_MAP_CACHE`` enables it (planner.cmap_store). ``add_obstacle(problem, obstacle)``
builds the map of the scene with one more obstacle from the scene's map: only the new
obstacle's pairs are refined, and v is the smaller of the two maps' values (every pair's
contribution is a min, so the result decides every state and move as a full build would).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from planner import cmap_store
from planner.collision import CYLINDER_TOL_MM, CollisionChecker, is_exact
from planner.grid import JointGrid, action_moves, child_blocks, index_box
from planner.obstacles import Obstacle
from planner.problem import PlanningProblem

TOL_MM = 0.1
TOP_LEVEL = 5  # blocks of 32 states per joint: 4³ blocks on the 1° grid
CACHE_SIZE = 8

_CACHE: dict[tuple[object, ...], CollisionMap] = {}


@dataclass
class CollisionMap:
    """Per-state clearance values ``v`` (see the module docstring) and how they were built."""

    grid: JointGrid
    checker: CollisionChecker
    v: np.ndarray  # grid.shape, float64
    move_bound_mm: float
    build_s: float
    exact_states: int  # states where at least one pair was evaluated exactly
    pair_evaluations: int  # (block or state, pair) clearance evaluations in all
    source: str = "built"  # "built", "disk" (build_s is then the load time) or "added"
    _labels: np.ndarray | None = field(default=None, repr=False)

    @property
    def free(self) -> np.ndarray:
        return self.v >= 0

    def labels(self) -> np.ndarray:
        """Connected components of the free states, 26-neighbourhood (0 = not free), cached."""
        if self._labels is None:
            self._labels = ndimage.label(self.free, structure=np.ones((3, 3, 3)))[0]
        return self._labels


def cache_key(problem: PlanningProblem, kind: str) -> tuple[object, ...]:
    """What a map depends on: the problem without its ends and solver settings (so a field
    added later, e.g. a carried payload, keys the cache by itself), and the robot's shapes."""
    scene = replace(
        problem,
        start_deg=(0.0, 0.0, 0.0),
        goal_deg=(0.0, 0.0, 0.0),
        transitions="deterministic",
        p_execute=1.0,
        epsilon=0.0,
        seed=0,
        rrt_time_limit_s=0.0,
        move_check="conservative",
    )
    return (kind, scene, problem.robot.link_shapes())


def collision_map(
    problem: PlanningProblem, checker: CollisionChecker | None = None, kind: str = "moves"
) -> CollisionMap:
    """The scene's collision map: from the in-memory cache, from disk (if enabled) or built now.

    ``kind="moves"`` is exact for every move certificate; ``kind="states"`` only for which
    states are free (pairs are dropped once they are certainly clear, threshold 0 instead of the
    largest move bound): cheaper, enough for the connectivity proofs of "no path".
    """
    key = cache_key(problem, kind)
    if key in _CACHE:
        return _CACHE[key]
    grid = JointGrid.for_robot(problem.robot, problem.resolution_deg)
    checker = checker or CollisionChecker(
        problem.robot, problem.obstacles, problem.margin_mm, problem.collision
    )
    bound = _move_bound_mm(problem, grid, checker)
    t0 = time.perf_counter()
    stored = cmap_store.load(key, grid.shape)
    if stored is not None:
        v, figures = stored
        cmap = CollisionMap(
            grid,
            checker,
            v,
            bound,
            time.perf_counter() - t0,
            int(figures["exact_states"]),
            int(figures["pair_evaluations"]),
            "disk",
        )
    else:
        states = _CACHE.get(cache_key(problem, "states")) if kind == "moves" else None
        prior = None if states is None else states.v
        cmap = build_map(grid, checker, bound, bound if kind == "moves" else 0.0, prior)
        cmap_store.save(key, cmap.v, _figures(cmap))
    _remember(key, cmap)
    return cmap


def add_obstacle(problem: PlanningProblem, obstacle: Obstacle, kind: str = "moves") -> CollisionMap:
    """The map of ``problem`` with ``obstacle`` added (last), from ``problem``'s own map (cached
    or built now) and the new obstacle's pairs alone; cached under the extended problem, so
    planning ``replace(problem, obstacles=(*problem.obstacles, obstacle))`` finds it."""
    base = collision_map(problem, kind=kind)
    grown = replace(problem, obstacles=(*problem.obstacles, obstacle))
    key = cache_key(grown, kind)
    if key in _CACHE:
        return _CACHE[key]
    checker = CollisionChecker(grown.robot, grown.obstacles, grown.margin_mm, grown.collision)
    alone = replace(checker, obstacles=(obstacle,))
    bound = base.move_bound_mm
    part = build_map(base.grid, alone, bound, bound if kind == "moves" else 0.0)
    cmap = CollisionMap(
        base.grid,
        checker,
        np.minimum(base.v, part.v),
        bound,
        part.build_s,
        part.exact_states,
        part.pair_evaluations,
        "added",
    )
    cmap_store.save(key, cmap.v, _figures(cmap))
    _remember(key, cmap)
    return cmap


def _move_bound_mm(problem: PlanningProblem, grid: JointGrid, checker: CollisionChecker) -> float:
    """The largest grid move's travel bound ``mb`` (module docstring)."""
    moves = action_moves(problem.actions, problem.joint2_sense)
    return float(checker.displacement_bound_mm(moves * grid.step_deg).max())


def _figures(cmap: CollisionMap) -> dict[str, float]:
    return {
        "build_s": cmap.build_s,
        "exact_states": cmap.exact_states,
        "pair_evaluations": cmap.pair_evaluations,
    }


def _remember(key: tuple[object, ...], cmap: CollisionMap) -> None:
    if len(_CACHE) >= CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = cmap


def clear_cache() -> None:
    """Forget every cached map (benchmarks measure cold planning with it)."""
    _CACHE.clear()


def build_map(
    grid: JointGrid,
    checker: CollisionChecker,
    move_bound_mm: float,
    far_mm: float,
    prior: np.ndarray | None = None,
) -> CollisionMap:
    """Build the map by octree refinement per pair, dropping pairs ≥ far_mm (module docstring).

    ``prior``: the values of a map of the same scene built for a lower far_mm (the states map):
    each is < 0 exactly where the state collides and else a lower bound of its clearance, so
    states where it is < 0 or ≥ far_mm + TOL are decided by it, and blocks of such states are
    not refined at all (only the shell 0 ≤ prior < far_mm + TOL is).
    """
    t0 = time.perf_counter()
    shape = np.array(grid.shape)
    n_pairs = len(checker.pairs)
    v = np.full(grid.shape, np.inf)
    if n_pairs == 0:
        return CollisionMap(grid, checker, v, move_bound_mm, time.perf_counter() - t0, 0, 0)
    top = min(TOP_LEVEL, max(0, math.ceil(math.log2(max(grid.shape)))))
    ext = -(-shape // (1 << top))
    blocks = index_box(ext)
    near = np.ones((len(blocks), n_pairs), dtype=bool)
    n_obs = len(checker.obstacles)
    searched = [not is_exact(checker.obstacles[p % n_obs]) for p in range(n_pairs)]
    decided = None if prior is None else (prior < 0) | (prior >= far_mm + TOL_MM)
    evaluations = 0
    exact_states = 0
    for level in range(top, -1, -1):
        size = 1 << level
        if decided is not None:
            undecided = ~_all_per_block(decided, size)[tuple(blocks.T)]
            blocks, near = blocks[undecided], near[undecided]
            if len(blocks) == 0:
                break
        lo = blocks * size
        hi = np.minimum(lo + size, shape) - 1
        centre = grid.to_deg((lo + hi) / 2.0)
        half_rad = np.radians((hi - lo) / 2.0 * grid.step_deg)
        reach = half_rad @ checker.pair_lipschitz_mm_per_rad.T  # (blocks, pairs)
        value = np.full(len(blocks), np.inf)  # what v gets on the whole block at this level
        blocked = np.zeros(len(blocks), dtype=bool)
        cores = checker.cores(centre)
        for p in range(n_pairs):
            rows = np.flatnonzero(near[:, p])
            if len(rows) == 0:
                continue
            evaluations += len(rows)
            if level == 0:
                c = checker.core_clearance(cores, p, rows, refine_below_mm=far_mm + TOL_MM)
                value[rows] = np.minimum(value[rows], c)
                continue
            r = reach[rows, p]
            # Coarse blocks need bounds, not exact values: a searched distance (cylinders) is
            # computed to a tenth of the least reach, a lower bound c within `slack` of the
            # true clearance; closed forms are exact.
            tolerance = max(0.1 * float(np.min(r)), CYLINDER_TOL_MM)
            c = checker.core_clearance(cores, p, rows, tolerance, far_mm + TOL_MM + r)
            slack = tolerance if searched[p] else 0.0
            hit = c + slack + r < -TOL_MM
            far = c - r >= far_mm + TOL_MM
            blocked[rows[hit]] = True
            value[rows[hit]] = np.minimum(value[rows[hit]], c[hit] + r[hit])
            value[rows[far]] = np.minimum(value[rows[far]], c[far] - r[far])
            near[rows[far | hit], p] = False
        if level == 0:
            exact_states = len(blocks)
        _write_blocks(v, blocks, size, value)
        if level == 0:
            break
        go_on = ~blocked & near.any(axis=1)
        child = child_blocks(blocks[go_on])
        child_near = np.repeat(near[go_on], 8, axis=0)
        inside = np.all(child * (size // 2) < shape, axis=1)
        blocks, near = child[inside], child_near[inside]
    if decided is not None:
        v = np.where(decided, prior, v)
    return CollisionMap(
        grid, checker, v, move_bound_mm, time.perf_counter() - t0, exact_states, evaluations
    )


def _all_per_block(mask: np.ndarray, size: int) -> np.ndarray:
    """Per aligned block of ``size`` states per axis: whether ``mask`` holds on all its states."""
    ext = -(-np.array(mask.shape) // size)
    pad = [(0, int(e * size - n)) for e, n in zip(ext, mask.shape, strict=True)]
    full = np.pad(mask, pad, constant_values=True)
    return full.reshape(ext[0], size, ext[1], size, ext[2], size).all(axis=(1, 3, 5))


def _write_blocks(v: np.ndarray, blocks: np.ndarray, size: int, value: np.ndarray) -> None:
    """v ← min(v, value) over every state of each block (blocks of ``size`` states per joint)."""
    finite = np.isfinite(value)
    if not finite.any():
        return
    if size == 1:
        idx = tuple(blocks[finite].T)
        v[idx] = np.minimum(v[idx], value[finite])
        return
    ext = -(-np.array(v.shape) // size)
    coarse = np.full(tuple(ext), np.inf)
    coarse[tuple(blocks[finite].T)] = value[finite]
    fine = coarse.repeat(size, 0).repeat(size, 1).repeat(size, 2)
    fine = fine[: v.shape[0], : v.shape[1], : v.shape[2]]
    np.minimum(v, fine, out=v)
