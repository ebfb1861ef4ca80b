"""The flat MDP M^0 on the joint grid and value iteration (paper §2.1, §2.3 step 3, §4.2–4.4).

Transition model (``problem.transitions``), the same for the flat MDP and every HMDP level:
- ``deterministic``: the commanded move happens.
- ``stochastic``: the commanded move happens with probability ``p_execute``; otherwise one of its
  moving joints, chosen uniformly, lags and stays where it is (the other joints still move). A
  single-joint move that lags leaves the arm in place. Table 2's probabilities are not used as
  transition probabilities: the paper gives no formula for that (they read as move frequencies).

Reward r(s, a, s') (paper eq. 9 plus the step cost):
- the step cost: minus the end effector's chord length from s to s' in mm;
- eq. 9's "+10 when the move brings A closer to the target", paid in proportion to the approach:
  10 · (d(s) − d(s')) / d(start), with d the distance from A to the target. This is a potential
  difference, so it sums to the same +10 on every path from start to goal and cannot change which
  path is best (potential-based shaping): the optimal policy minimises end-effector path length,
  which is this project's "path cost";
- eq. 9's "−20 for hitting the obstacle": a move that would collide (or cross an obstacle, see
  ``planner.collision.edge_ok``) is stopped by the safety check, the arm stays in s, reward −20.

Value iteration: V(goal) = 0 (terminal), every other V starts at UNREACHED (−1e30) and is
updated by V(s) ← max_a Σ_s' p(s'|s,a)[r + V(s')] until the largest change is below ε. Outcomes
that leave the arm in s (a lag or a stopped move) are solved in closed form,
Q = (Σ_{s'≠s} p (r + V(s')) + Σ_{s'=s} p r) / (1 − p_stay), which is the fixed point of
retrying. Values rise monotonically from below, so states that cannot reach the goal keep
UNREACHED and the iteration ends after about as many sweeps as the longest optimal path has moves.
The returned path follows the greedy policy's intended moves from the start.

Two layouts of the same Bellman update: ``solve_dense`` sweeps the whole grid with shifted
array views (the flat MDP baseline), ``solve_sparse`` works on an explicit list of states (the
HMDP's levels and sub-MDPs, which never hold the whole grid).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.collision import CollisionChecker, edge_ok
from planner.grid import GridFields, JointGrid, action_moves, shift_slices
from planner.kernels import shortest_to_goal
from planner.problem import PlanningProblem

CLOSER_REWARD = 10.0
COLLISION_REWARD = -20.0
UNREACHED = -1e30
REACHED_ABOVE = -1e29


@dataclass(frozen=True)
class TransitionModel:
    """Actions (A, 3) and, per action, outcomes: offsets (A, K, 3) with probabilities (A, K)."""

    moves: np.ndarray
    offsets: np.ndarray
    probs: np.ndarray

    @classmethod
    def for_problem(cls, problem: PlanningProblem) -> TransitionModel:
        if problem.transitions not in ("deterministic", "stochastic"):
            raise ValueError(f"unknown transition model {problem.transitions!r}")
        p = 1.0 if problem.transitions == "deterministic" else problem.p_execute
        return cls.from_moves(action_moves(problem.actions, problem.joint2_sense), p)

    @classmethod
    def from_moves(cls, moves: np.ndarray, p_execute: float) -> TransitionModel:
        """The move/lag model (module docstring) on any set of moves (M, 3)."""
        k_max = 1 if p_execute == 1.0 else 4
        offsets = np.zeros((len(moves), k_max, 3), dtype=np.int64)
        probs = np.zeros((len(moves), k_max))
        for a, move in enumerate(moves):
            offsets[a, 0], probs[a, 0] = move, p_execute
            if p_execute < 1.0:
                moving = np.flatnonzero(move)
                for k, joint in enumerate(moving, start=1):
                    lag = move.copy()
                    lag[joint] = 0
                    offsets[a, k], probs[a, k] = lag, (1.0 - p_execute) / len(moving)
        return cls(moves, offsets, probs)

    @cached_property
    def distinct_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """The distinct outcome offsets (U, 3) and each outcome's index among them (A, K)."""
        offsets, index = np.unique(self.offsets.reshape(-1, 3), axis=0, return_inverse=True)
        return offsets, index.reshape(self.probs.shape)


@dataclass(frozen=True)
class Shaping:
    """Eq. 9's approach reward as a potential: Φ(x) = −10·|x − target| / |start − target|."""

    target_mm: np.ndarray
    scale: float

    @classmethod
    def for_problem(cls, problem: PlanningProblem) -> Shaping:
        start = problem.robot.forward_deg(problem.start_deg)
        target = problem.robot.forward_deg(problem.goal_deg)
        span = float(np.linalg.norm(start - target))
        return cls(target, CLOSER_REWARD / span if span > 0 else 0.0)

    def potential(self, ee_mm: np.ndarray) -> np.ndarray:
        return -self.scale * np.linalg.norm(np.asarray(ee_mm) - self.target_mm, axis=-1)


@dataclass
class SparseMDP:
    """An MDP over S explicit states: Q(s, a) = (const + Σ_k pv·V[dst]) / (1 − stay)."""

    const: np.ndarray  # (S, A) Σ_k p_k r_k, or UNREACHED for an unavailable action
    pv: np.ndarray  # (S, A, K) probabilities of outcomes that leave s (0 for the others)
    dst: np.ndarray  # (S, A, K) successor state indices
    stay: np.ndarray  # (S, A) probability of staying in s
    goal: int
    phi: np.ndarray | None = None  # (S,) shaping potential, to recover the step costs

    def q_values(self, v: np.ndarray, rows: slice | int | np.ndarray = slice(None)) -> np.ndarray:
        """Q(s, a) for the states ``rows`` under the value function v."""
        if self.pv.shape[-1] == 1:  # deterministic: unavailable actions carry UNREACHED
            return self.const[rows] + v[self.dst[rows][..., 0]]
        expected = self.const[rows] + np.sum(self.pv[rows] * v[self.dst[rows]], axis=-1)
        stay = self.stay[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            q = expected / (1.0 - stay)
        return np.where(stay < 1.0, q, UNREACHED)


def build_sparse(
    coords: np.ndarray,
    config_deg: np.ndarray,
    free: np.ndarray,
    goal: int,
    model: TransitionModel,
    problem: PlanningProblem,
    shaping: Shaping,
    clearance: np.ndarray | None = None,
    checker: CollisionChecker | None = None,
    entry_factor: np.ndarray | None = None,
) -> SparseMDP:
    """The MDP over states with integer coordinates ``coords`` (S, 3) on one level.

    ``config_deg`` is each state's representative configuration, ``free`` whether it may be
    entered. With ``clearance`` (level 0) moves are certified by ``edge_ok``; without it (coarse
    levels, optimistic) any move between free states is allowed. ``entry_factor`` (S,) multiplies
    the chord cost of moves into each state (the HMDP's price for entering a mixed cluster).
    """
    ee = problem.robot.forward_deg(config_deg)
    phi = shaping.potential(ee)

    moving = np.any(model.offsets != 0, axis=-1)  # (A, K); zero offsets mean "stays"
    offsets, u_index = model.distinct_offsets
    j, ok = _moves(coords, offsets, free, problem, clearance, checker)  # (S, U)
    succ = np.maximum(j, 0)
    chord = _chords(ee, succ)
    if entry_factor is not None:
        chord = chord * entry_factor[succ]
    reward = (phi[succ] - phi[:, None]) - chord
    if model.probs.shape[1] == 1:  # deterministic: one outcome, the intended move
        if not np.array_equal(u_index[:, 0], np.arange(len(offsets))):
            ok, reward, succ = (
                ok[:, u_index[:, 0]],
                reward[:, u_index[:, 0]],
                succ[:, u_index[:, 0]],
            )
        leaves = ok
        const = np.where(leaves, reward, UNREACHED)
        const[~free] = UNREACHED
        dst = np.where(leaves, succ, 0)[..., None]
        pv = leaves[..., None].astype(float)
        return SparseMDP(const, pv, dst, np.zeros(const.shape), goal, phi)
    leaves = ok[:, u_index] & moving  # (S, A, K)
    p = model.probs[None]
    pv = np.where(leaves, p, 0.0)
    dst = np.where(leaves, succ[:, u_index], 0)
    stopped = moving & ~leaves
    const = np.sum(p * np.where(leaves, reward[:, u_index], 0.0), axis=-1)
    const += np.sum(np.where(stopped, p * COLLISION_REWARD, 0.0), axis=-1)
    stay = np.sum(np.where(leaves, 0.0, p), axis=-1)
    const[~leaves[:, :, 0]] = UNREACHED
    const[~free] = UNREACHED
    return SparseMDP(const, pv, dst, stay, goal, phi)


def label_setting_path(
    coords: np.ndarray,
    config_deg: np.ndarray,
    free: np.ndarray,
    start: int,
    goal: int,
    model: TransitionModel,
    problem: PlanningProblem,
    clearance: np.ndarray | None = None,
    checker: CollisionChecker | None = None,
    entry_factor: np.ndarray | None = None,
) -> list[int] | None:
    """The greedy policy's path (state indices) from start to goal of the deterministic MDP
    that ``build_sparse`` makes of the same arguments, or None if the start cannot reach it.

    Value iteration in label-setting order run on the move graph itself: with the shaping
    removed every step costs its chord (times the entry factor) ≥ 0, so V(s) = φ(goal) − φ(s) −
    the cost to go, and backing each state up once in the order its value becomes final is
    Dijkstra from the goal over the reversed moves (``planner.kernels``, compiled), which may
    stop once the start's value is final. Its tree is the greedy policy: each state's
    successor on a least-cost move. Looking the moves into each settled state up as it is
    backed up (the certificate is symmetric) skips the MDP's per-action tables, its second
    sweep and the transpose: the same path cost (ties may pick another path) in less time."""
    if model.probs.shape[1] != 1 or not np.all(model.probs == 1.0):
        raise ValueError("label_setting_path solves the deterministic transition model only")
    keys, strides, key_space = _keys(coords)
    if clearance is not None and checker is not None:
        clear = np.asarray(clearance, dtype=float)
        bound = checker.displacement_bound_mm(model.moves * _step(problem))
    else:
        clear = np.where(free, np.inf, -1.0)
        bound = np.zeros(len(model.moves))
    factor = np.ones(len(keys)) if entry_factor is None else entry_factor
    path = shortest_to_goal(
        keys,
        np.require(model.moves @ strides, np.int64, "CW"),
        _table(key_space),
        *(
            np.require(x, float, "CW")
            for x in (problem.robot.forward_deg(config_deg), clear, bound, factor)
        ),
        start,
        goal,
    )
    return path.tolist() if len(path) else None


def _moves(
    coords: np.ndarray,
    offsets: np.ndarray,
    free: np.ndarray,
    problem: PlanningProblem,
    clearance: np.ndarray | None,
    checker: CollisionChecker | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per state of ``coords`` (S, 3) and offset (U, 3): the index of state + offset among
    the states (−1 if absent) and whether that move may be taken (both ends free; with
    ``clearance``, certified by ``edge_ok``, which passes only moves between clear states:
    ``free`` is then ``clearance ≥ 0`` and not looked at)."""
    key, strides, key_space = _keys(coords)
    j = _lookup(key, offsets @ strides, key_space)
    other = np.maximum(j, 0)
    ok = j >= 0
    if clearance is not None and checker is not None:
        bound = checker.displacement_bound_mm(offsets * _step(problem))
        ok &= edge_ok(clearance[:, None], clearance[other], bound)
    elif not free.all():
        ok &= free[:, None] & free[other]
    return j, ok


def _keys(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """One integer key per state of ``coords`` (S, 3) in the box around them padded by one
    state (a single move off the box never wraps onto a key), its strides and its size."""
    coords = np.asarray(coords, dtype=np.int64)
    lo = coords.min(axis=0) - 1
    dims = coords.max(axis=0) - lo + 2
    strides = np.array([dims[1] * dims[2], dims[2], 1])
    return np.require((coords - lo) @ strides, np.int64, "CW"), strides, int(np.prod(dims))


def _lookup(keys: np.ndarray, offsets: np.ndarray, key_space: int) -> np.ndarray:
    """Index of key + offset among keys (unique integers in [0, key_space)) for every key and
    offset, −1 if absent.

    Through a table over the key space, kept per thread and emptied after each use: a corridor
    or a tube spans a box of up to the whole grid, and filling a table per call, or searching
    the sorted keys (about 12× slower on a tube), would cost more than the lookups."""
    table = _table(key_space)
    try:
        table[keys] = np.arange(len(keys))
        queries = keys[:, None] + offsets
        if keys.min() + offsets.min() >= 0 and keys.max() + offsets.max() < key_space:
            return table[queries]  # a padded box: always
        inside = (queries >= 0) & (queries < key_space)
        found = np.full(queries.shape, -1, dtype=table.dtype)
        found[inside] = table[queries[inside]]
        return found
    finally:
        table[keys] = -1


_TABLES = threading.local()


def _table(size: int) -> np.ndarray:
    """This thread's lookup table (−1 everywhere), at least ``size`` long."""
    table = getattr(_TABLES, "table", None)
    if table is None or len(table) < size:
        table = _TABLES.table = np.full(size, -1, dtype=np.int32)
    return table


def _chords(ee: np.ndarray, succ: np.ndarray) -> np.ndarray:
    """|ee[succ] − ee[s]| for successors (S, U), one coordinate at a time (fast gathers)."""
    total = np.zeros(succ.shape)
    for axis in range(3):
        coord = np.ascontiguousarray(ee[:, axis])
        delta = coord[succ] - coord[:, None]
        total += delta * delta
    return np.sqrt(total)


def _step(problem: PlanningProblem) -> np.ndarray:
    return JointGrid.for_robot(problem.robot, problem.resolution_deg).step_deg


def solve_sparse(
    mdp: SparseMDP, epsilon: float, order: str = "jacobi", max_sweeps: int = 100_000
) -> tuple[np.ndarray, int, np.ndarray]:
    """Value iteration on a SparseMDP; returns (V, sweeps, Q(s, a) under V).

    ``order="jacobi"``: every sweep updates all states from the previous sweep's values, but
    only the states with a successor whose value changed are recomputed (the others would get
    their old value back, so the values after each sweep are exactly the plain iteration's).

    ``order="label"`` (deterministic models): Gauss–Seidel value iteration in label-setting
    order. With the shaping removed (it only adds φ(goal) − φ(s), see the module docstring) every
    step costs ≥ 0, so backing each state up once, in the order in which its value becomes final
    (Dijkstra's order, run by scipy in C), reaches the fixed point in one sweep; a second, Jacobi
    sweep checks that the largest change is below ε (and falls back to "jacobi" if not). The
    HMDP's levels use ``label_setting_path`` instead (the same order on the move graph, without
    the MDP's tables); this one, with its check sweep, is what that path is tested against.
    """
    if order == "label" and mdp.pv.shape[-1] == 1 and mdp.phi is not None:
        v = _label_setting(mdp)
        q = mdp.q_values(v)
        check = np.maximum(q.max(axis=1), UNREACHED)
        check[mdp.goal] = 0.0
        if float(np.max(np.abs(check - v))) < epsilon:
            return v, 2, q
    s_count = len(mdp.const)
    rows_of, leaves = np.nonzero(mdp.pv.reshape(s_count, -1) > 0)
    succ = mdp.dst.reshape(s_count, -1)[rows_of, leaves]
    pred = rows_of[np.argsort(succ, kind="stable")]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(succ, minlength=s_count))])
    v = np.full(s_count, UNREACHED)
    v[mdp.goal] = 0.0
    changed = np.array([mdp.goal])
    mark = np.zeros(s_count, dtype=bool)
    sweeps = 0
    while sweeps < max_sweeps:
        sweeps += 1
        starts, ends = indptr[changed], indptr[changed + 1]
        counts = ends - starts
        flat = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        mark[:] = False
        mark[pred[flat]] = True
        mark[mdp.goal] = False
        rows = np.flatnonzero(mark)
        if len(rows) == 0:
            break
        new = np.maximum(mdp.q_values(v, rows).max(axis=1), UNREACHED)
        diff = new - v[rows]  # values only rise from below
        v[rows] = new
        if float(diff.max()) < epsilon:
            break
        changed = rows[diff > 0]
    return v, sweeps, mdp.q_values(v)


def _label_setting(mdp: SparseMDP) -> np.ndarray:
    """V of a deterministic SparseMDP by Dijkstra on the step costs chord = Δφ − r ≥ 0."""
    s_count = len(mdp.const)
    available = mdp.const > REACHED_ABOVE
    src, act = np.nonzero(available)  # row-major: sorted by src, so CSR rows come for free
    dst = mdp.dst[src, act, 0]
    phi = mdp.phi
    step_cost = np.maximum(phi[dst] - phi[src] - mdp.const[src, act], 0.0) + 1e-12
    indptr = np.concatenate([[0], np.cumsum(available.sum(axis=1))])
    forward = csr_matrix((step_cost, dst, indptr), shape=(s_count, s_count))
    # Costs to the goal are distances from it in the reversed graph.
    cost_to_go = dijkstra(forward.T.tocsr(), directed=True, indices=mdp.goal)
    v = np.where(np.isfinite(cost_to_go), phi[mdp.goal] - phi - cost_to_go, UNREACHED)
    v[mdp.goal] = 0.0
    return v


def greedy_sparse(mdp: SparseMDP, q: np.ndarray, start: int, max_steps: int) -> list[int] | None:
    """The greedy policy's path (state indices, intended outcomes) under Q, or None if it stalls."""
    best = np.argmax(q, axis=1)
    usable = q[np.arange(len(q)), best] > REACHED_ABOVE
    successor = mdp.dst[np.arange(len(q)), best, 0]
    path = [start]
    s = start
    while s != mdp.goal:
        if not usable[s] or len(path) > max_steps:
            return None
        s = int(successor[s])
        path.append(s)
    return path


class DenseGridMDP:
    """The flat MDP over the whole grid, swept with shifted views of a padded value array.

    Per offset o (every one-step move, as actions or as lag outcomes) it stores, in float32,
    the reward of s → s+o and whether that move is certified free; per action a the constant
    part of Q and the staying probability. Memory is about 26 × 11 bytes per state.
    """

    def __init__(
        self, problem: PlanningProblem, grid: JointGrid, checker: CollisionChecker
    ) -> None:
        self.grid = grid
        self.model = TransitionModel.for_problem(problem)
        shape = grid.shape
        fields = GridFields(grid, problem.robot, checker)
        self.clearance = fields.clearance
        phi = Shaping.for_problem(problem).potential(fields.ee_mm)
        phi_pad = np.pad(phi, 1, mode="edge")
        self.ok: dict[tuple[int, int, int], np.ndarray] = {}
        self.reward: dict[tuple[int, int, int], np.ndarray] = {}
        for off in {tuple(int(v) for v in o) for o in self.model.offsets.reshape(-1, 3)}:
            if not any(off):
                continue
            self.ok[off], chord = fields.move(off)
            self.reward[off] = (phi_pad[shift_slices(off, shape)] - phi - chord).astype(np.float32)
        self.const: list[np.ndarray] = []
        self.inv_leave: list[np.ndarray] = []
        for a in range(len(self.model.moves)):
            const = np.zeros(shape, dtype=np.float32)
            stay = np.zeros(shape, dtype=np.float32)
            for off, p in self._outcomes(a):
                if off is None:
                    stay += p
                    continue
                ok = self.ok[off]
                const += np.where(ok, p * self.reward[off], p * COLLISION_REWARD)
                stay += np.where(ok, 0.0, p).astype(np.float32)
            intended = self.ok[tuple(int(v) for v in self.model.moves[a])]
            usable = intended & (stay < 1.0)
            const[~usable] = UNREACHED
            self.const.append(const)
            self.inv_leave.append(np.where(usable, 1.0 / np.maximum(1.0 - stay, 1e-6), 1.0))
        self.stochastic = self.model.probs.shape[1] > 1

    def _outcomes(self, a: int) -> list[tuple[tuple[int, int, int] | None, float]]:
        out = []
        for off, p in zip(self.model.offsets[a], self.model.probs[a], strict=True):
            if p > 0:
                t = tuple(int(v) for v in off)
                out.append((t if any(t) else None, float(p)))
        return out

    def solve(self, goal: tuple[int, int, int], epsilon: float) -> tuple[np.ndarray, int]:
        """Value iteration over the whole grid; returns (V, sweeps)."""
        shape = self.grid.shape
        v_pad = np.full(tuple(n + 2 for n in shape), UNREACHED, dtype=np.float32)
        v = v_pad[1:-1, 1:-1, 1:-1]
        v[goal] = 0.0
        best = np.empty(shape, dtype=np.float32)
        tmp = np.empty(shape, dtype=np.float32)
        views = {off: v_pad[shift_slices(off, shape)] for off in self.ok}
        sweeps = 0
        while True:
            sweeps += 1
            best.fill(UNREACHED)
            for a in range(len(self.model.moves)):
                if self.stochastic:
                    q = self.const[a].copy()
                    for off, p in self._outcomes(a):
                        if off is not None:
                            q += np.where(self.ok[off], p * views[off], 0.0).astype(np.float32)
                    np.multiply(q, self.inv_leave[a], out=tmp)
                else:
                    off = tuple(int(x) for x in self.model.moves[a])
                    np.add(self.const[a], views[off], out=tmp)
                np.maximum(best, tmp, out=best)
            np.maximum(best, UNREACHED, out=best)
            best[goal] = 0.0
            delta = float(np.max(best - v))
            v[...] = best
            if delta < epsilon:
                return v.copy(), sweeps

    def q_at(self, v: np.ndarray, s: tuple[int, int, int]) -> np.ndarray:
        """Q(s, a) for every action at one state."""
        q = np.full(len(self.model.moves), UNREACHED)
        for a in range(len(q)):
            if self.const[a][s] <= REACHED_ABOVE:
                continue
            total = float(self.const[a][s])
            for off, p in self._outcomes(a):
                if off is not None and self.ok[off][s]:
                    total += p * float(v[tuple(np.add(s, off))])
            q[a] = total * float(self.inv_leave[a][s])
        return q

    def greedy_path(
        self, v: np.ndarray, start: tuple[int, int, int], goal: tuple[int, int, int]
    ) -> np.ndarray | None:
        """Grid indices (N, 3) of the greedy policy's intended moves from start, or None."""
        if v[start] <= REACHED_ABOVE:
            return None
        path = [start]
        s = start
        for _ in range(self.grid.size):
            if s == goal:
                return np.array(path)
            q = self.q_at(v, s)
            a = int(np.argmax(q))
            if q[a] <= REACHED_ABOVE:
                return None
            s = tuple(int(x) for x in np.add(s, self.model.moves[a]))
            path.append(s)
        return None
