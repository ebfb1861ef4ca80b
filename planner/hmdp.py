"""The hierarchical MDP (paper §2.2–2.3): clusters of grid states, solved top-down to level 0.

Levels. M^0 is the grid MDP (planner.mdp). The states of M^n (n ≥ 1) are aligned blocks of
2×2×2 states of M^{n−1}, i.e. blocks of 2^n grid nodes per joint; the top level N is the first
with at most ``TOP_BLOCKS`` blocks per joint (8 → 512 clusters on the 1° grid).

Clustering by obstacle space. Each block is classified from one clearance evaluation at its
centre configuration and the Lipschitz bound r over its half-extent (planner.collision):
- *free* if clearance − r ≥ half the largest grid-move bound: every member state and every move
  between members is certified collision-free, so the block is one cluster with no refinement
  needed for safety;
- *blocked* if clearance + r < 0: every member collides; the block is dropped from S^n;
- *mixed* otherwise: the block straddles obstacle space. It stays a state of M^n, but when the
  level below is built the clusters around it are refined too (the children of its neighbours
  join the corridor), so paths can bend around the obstacle at the finer level.

T^n, R^n, A^n. A^n is the set of successor clusters reachable by one M^{n−1} transition: for a
block, the blocks whose offsets are sums of a member's move (for the 26 moves: the 26 neighbour
blocks). Because the transition model is the same at every node (translation-invariant),
averaging p(s_j|s_i, a) over the member transitions that cross into a successor gives the same
move/lag model on blocks, which is what is used. R^n averages the member rewards of the
crossing: the end-effector chord and the shaping potential difference between the blocks' centre
configurations (the mean per-step reward times the steps between the centres). Coarse levels are
optimistic: any block that is not certified blocked may be entered, but entering a mixed one
costs ``MIXED_ENTRY_FACTOR`` times its chord (the risk that the finer level must go round).

Solving (§2.3 steps 3–5). Solve M^N by value iteration towards the block holding the goal; the
greedy policy gives the cluster sequence s → s* → …; then at each level n the union of the
sub-MDPs M^{n−1}_{s,s*} along that sequence is solved. Its states are the children of the chosen
clusters widened by one cluster of level n−1 while that stays within ``CORRIDOR_BUDGET`` states
(room to straighten the coarse path), otherwise the children of the chosen clusters and of the
neighbours of the mixed ones (room to get round obstacles). It is solved by value iteration
towards the goal's child, which is solving the sub-MDPs from the last to the first with the
successor's values as their terminal values: for the deterministic model in label-setting order
on the level's move graph (``planner.mdp.label_setting_path``: Dijkstra from the goal, whose
predecessor tree is the greedy policy), for the stochastic one by Jacobi sweeps of the sparse
MDP (``planner.mdp.solve_sparse``). At level 0 the states are grid
nodes with the collision map's values and certified moves. Only those corridor states are ever
collision-checked, lazily (planner.lazymap: the map's values, evaluated only for the pairs a
state's block leaves open; the coarse levels' classification comes from the same blocks).

Two descents. The first descent prices the entry into a mixed cluster whose centre
configuration collides at ``DEEP_ENTRY_FACTOR`` times its chord (such a cluster is mostly
obstacle, as far as its one clearance evaluation tells), other mixed clusters at
``MIXED_ENTRY_FACTOR``: the coarse route keeps off the obstacles' cores, so its corridors seldom
close. If a corridor has no path (a coarse level went the wrong way round an obstacle, or
through a passage narrower than its clusters), the descent is run once more from the top with
every mixed cluster at ``MIXED_ENTRY_FACTOR`` (the clusters already classified are remembered by
the lazy map): that route may pass close to a core where the first could not. The price of
keeping off the cores is the path's cost where the optimum passes close to one: the route may go
round an obstacle on its longer side, which straightening cannot undo (the route check looks
for the shorter way).

Route check. A straightened path of a descent is the best of its corridor, not of the grid: the
coarse levels may have sent it round an obstacle on the longer side, which no tube can undo
(random-2, -16 and -37 of ``twin bench plan`` came out 1.05-1.11x the grid optimum). So the
route is searched once more on clusters refined along the route (planner.cells, as the reroute
below, but entering mixed blocks at ``CHECK_ENTRY_FACTOR`` times the chord), until the route
holds no mixed cluster, runs along the path (each cluster's centre within its half-extent plus
half a top block of a path state, per joint, ``planner.cells.runs_along``: the same way round),
or is no longer ``CHECK_GAIN`` shorter than the path through the clusters' centres (an
estimate, not a bound), within ``CHECK_WORK``. A finished route is solved at level 0 and
straightened, and kept if it is shorter (those three came out at 1.00x, in 0.15-0.4 s). It is a
search for a better way round, not a proof that there is none. Its first round is the top
level's own solve at the check's prices: most checks end there (18 of the bench's 38) or in 2-3
rounds, a few after 15-30 rounds (50-70 ms) without a shorter route.

Straightening. A found path is re-solved in the tube of states within ``TUBE_STATES`` (1) of it
per joint while a round shortens it by more than ``STRAIGHTEN_GAIN`` (at most
``STRAIGHTEN_ROUNDS`` rounds): a thin tube re-solved more often costs less than a wide one for
the same gain (about 10 states per path node instead of 30 at radius 2). Where a round moved
the path (each node against the nearest node of the path before), the next tube also holds the
tube around one more such step: a path that slides towards the optimum slides up to two states
a round instead of one, for a few more states where it moves. The descent also re-solves its
level-``COARSE_STRAIGHTEN_LEVEL`` route once in the tube around it (blocks of 2×2×2 states,
with the descent's prices, kept if the route through the blocks' centres is shorter): the
level-0 corridor then runs nearer the shorter line and the grid path has less to slide (one
round takes a job's median transfer to 0.85× the time, in alternating processes; rounds until
the 0.4 % gain cost more there than they save).

Warm start. A problem of a growing scene (planner.growing: a palletizing job's transfers, one
pick after another) whose ends lie within ``WARM_SHIFT_DEG`` of a path found before on the scene
(the nearest of those for the same arm and grid, either way round) is first solved at level 0 in
the tube of ``WARM_TUBE`` states around that path moved to the new ends
(planner.known_paths.warped_nodes), then straightened: no descent. Where the moved path runs
into the new box the tube has no path, and the hierarchy runs as usual. On the built-in jobs'
transfers this takes a pick to 0.61-0.85× the time, side by side, at the same costs (≤ 1.02× the
grid optimum); what is left is the collision map's decisions along the tube (about half a
transfer, mostly numpy's cost per call) and the tube's three or four label-setting solves
(about 15 %, compiled).

Proof on clusters. When the first descent fails, every block of the coarse levels with at most
``PROOF_BLOCKS`` blocks (the top level and the one below on the 1° grid) is classified, and the
start's and the goal's blocks are labelled by 26-connected components of the blocks that are
not certified blocked. Every grid path runs through such blocks (a blocked block has no free
member), so different components prove that there is no path, at a cost of a few thousand
cluster evaluations instead of the exact search's full map; the blocked blocks on the start's
component's border name what blocks it (``HierarchyResult.proof``).

Proof on a pocket. If the second descent fails too, the start's and the goal's free states
are flooded in a growing box (planner.pocket, at most ``POCKET_STATES`` of the grid's states
per end, decided top down from the lazy map's level-``POCKET_LEVEL`` blocks): an end whose
26-connected free states close inside the box without the other end has no path to it, under
any move check (the exact search's states proof, on one component: random-26's goal pocket of
4,089 states in 0.09 s, where the states map of the whole grid takes 0.5-0.9 s; an open end
costs at most the box, 10-150 ms on the bench's rerouted cells) (``stats["pocket_states"]``).

Rerouting. Otherwise the route is searched again on clusters of mixed
sizes, split only where the route runs (``reroute``, planner.cells): the work follows the
passages the route tries, not the grid. Its route's states are solved at level 0 and
straightened. When the clusters leave no route, there is no path under the move certificate
(every certified grid path runs through touching clusters): the moves out of the start's
clusters that the certificate refused are checked densely, and the answer is "no path",
proven if none passes, else not proven (no path under the conservative check; under the dense
check the exact search decides) (``_prove_by_cells``, ``stats["cell_proof"]``). Past a budget
(``REROUTE_CELLS`` and ``REROUTE_WORK``, fractions of the grid's states) the planner falls
back to the exact search (planner.search), which finds the path or proves and explains that
there is none (``stats["fallback"]``): the HMDP's answers about feasibility are its proofs' or
the exact search's, and its extra work is bounded. The exact search then starts its cost
bound at the last route's length through the clusters' centres (``stats["route_mm"]``) where
that is above its own start: the rounds below it would rarely end the search.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from planner.cells import CellGraph, CellRoute, runs_along
from planner.collision import CollisionChecker
from planner.grid import (
    JointGrid,
    action_moves,
    child_blocks,
    index_box,
    unique_keys,
    walls_between,
)
from planner.growing import GrowingScene
from planner.known_paths import KnownPaths, warped_nodes
from planner.lazymap import GrowingMaps, LazyMap
from planner.mdp import (
    Shaping,
    TransitionModel,
    build_sparse,
    greedy_sparse,
    label_setting_path,
    solve_sparse,
)
from planner.pocket import closed_pocket
from planner.problem import PlanningProblem
from planner.search import CutCheck, dense_check

TOP_BLOCKS = 8
MIXED_ENTRY_FACTOR = 2.0  # chord multiplier for entering a mixed cluster on a coarse level
DEEP_ENTRY_FACTOR = 6.0  # the first pass's price for a mixed cluster whose centre collides
CORRIDOR_BUDGET = 4000  # states: a corridor is widened by one cluster while it stays below this
TUBE_STATES = 1  # a found path is straightened in the states this close to it
STRAIGHTEN_ROUNDS = 16
STRAIGHTEN_GAIN = 0.004
COARSE_STRAIGHTEN_LEVEL = 1  # the descent re-solves its route on this level once in a tube
REROUTE_CELLS = 0.02  # of the grid's states: past this many clusters the exact search is cheaper
REROUTE_WORK = 1.0  # of the grid's states: clusters searched over all rounds (as the exact search)
ROUTE_ENTRY_FACTOR = 1.5  # chord multiplier for entering a mixed block while rerouting
CHECK_ENTRY_FACTOR = 1.2  # and while checking a descent's path for a shorter route
CHECK_GAIN = 0.03  # the check looks for a route this much shorter than the path
CHECK_WORK = 0.25  # of the grid's states: clusters the check searches over all its rounds
POCKET_STATES = 0.02  # of the grid's states: the box a closed pocket is looked for in
POCKET_LEVEL = 3  # its blocks of this level decide their states where they can
WARM_SHIFT_DEG = 16.0  # a known path starts problems whose ends lie this near its own (per joint)
WARM_TUBE = 1  # states around the moved known path that level 0 is first solved in
TUBE_MASK_FACTOR = 16  # a tube's blocks by a mask over its box while that box is this small
PROOF_BLOCKS = 4096  # levels with at most this many blocks are classified whole for the proof
NEIGHBOURS = np.array([m for m in itertools.product((-1, 0, 1), repeat=3) if any(m)])


@dataclass
class HierarchyResult:
    """Level-0 path (grid indices) or None, plus what the hierarchy looked like."""

    path: np.ndarray | None
    top_clusters: int
    cluster_sequence: list[tuple[tuple[float, ...], tuple[float, ...]]]
    states: int
    levels: int
    sweeps: list[int] = field(default_factory=list)
    refined: int = 0
    top_failed: bool = False
    stats: dict[str, float] = field(default_factory=dict)
    proof: ClusterProof | None = None  # set when the clusters prove there is no path


@dataclass
class ClusterProof:
    """Start and goal in different components of the clusters, on ``clusters`` (what the
    answer says they were: one level's blocks, the blocks refined along the route, or the
    free states of a closed pocket around one end).

    ``border_deg`` holds the centre configurations of the blocked clusters on the border of
    the start's component; ``walls`` the (joint, grid index) of the middle of every slab of
    blocks of one joint's value, between start and goal, in which every block is blocked;
    ``cut``, when set, the dense check of the moves out of the start's component that the
    certificate refused, some of which pass: no path under the certificate, not proven."""

    clusters: str
    border_deg: np.ndarray
    walls: list[tuple[int, int]]
    cut: CutCheck | None = None
    check: str = ""  # which move check the proof holds under, for the answer


class Hierarchy:
    """Block geometry and classification for one problem (see the module docstring)."""

    def __init__(
        self,
        problem: PlanningProblem,
        grid: JointGrid,
        checker: CollisionChecker,
        maps: GrowingMaps | None = None,
    ):
        self.problem = problem
        self.grid = grid
        self.checker = checker
        self.shape = np.array(grid.shape)
        self.top = max(0, math.ceil(math.log2(max(grid.shape) / TOP_BLOCKS)))
        moves = action_moves(problem.actions, problem.joint2_sense)
        self.move_bound_mm = float(checker.displacement_bound_mm(moves * grid.step_deg).max())
        self.level_models = {0: TransitionModel.for_problem(problem)}
        self.shaping = Shaping.for_problem(problem)
        self.lazy = (
            LazyMap(grid, checker, self.move_bound_mm, self.top)
            if maps is None
            else maps.map_for(grid, checker, self.move_bound_mm, self.top)
        )

    def state_clearance(self, states: np.ndarray) -> np.ndarray:
        """The collision map's values (mm) at grid states (S, 3), each evaluated once per
        problem, and only for the pairs their block leaves open (planner.lazymap)."""
        return self.lazy.values(states)

    def extent(self, level: int) -> np.ndarray:
        """Number of blocks per joint at a level."""
        return -(-self.shape // (1 << level))

    def block_range(self, level: int, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inclusive grid-index range (lo, hi) of blocks (B, 3)."""
        size = 1 << level
        lo = blocks * size
        return lo, np.minimum(lo + size, self.shape) - 1

    def model(self, level: int) -> TransitionModel:
        """The level's action set: block offsets reachable by one move of a member state."""
        if level not in self.level_models:
            senses = [{0} if v == 0 else {0, int(v)} for m in self.level_models[0].moves for v in m]
            offsets = set()
            for i in range(0, len(senses), 3):
                offsets.update(itertools.product(*senses[i : i + 3]))
            offsets.discard((0, 0, 0))
            base = self.level_models[0]
            p = float(base.probs[0, 0])
            self.level_models[level] = TransitionModel.from_moves(np.array(sorted(offsets)), p)
        return self.level_models[level]

    def classify(self, level: int, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centre_deg, blocked, mixed) for blocks (B, 3) at a level ≥ 1."""
        lo, hi = self.block_range(level, blocks)
        blocked, free = self.lazy.classify(level, blocks)
        return self.grid.to_deg((lo + hi) / 2.0), blocked, ~blocked & ~free

    def children(self, level: int, blocks: np.ndarray) -> np.ndarray:
        """The level−1 blocks inside distinct blocks (B, 3) of a level that lie in the grid."""
        kids = child_blocks(blocks)
        return kids[np.all(kids < self.extent(level - 1), axis=1)]

    def neighbours(self, level: int, blocks: np.ndarray) -> np.ndarray:
        """Blocks (B, 3) and their 26 neighbours at a level, unique and inside the grid."""
        ext = self.extent(level) + 2  # keys of the grid padded by one block on each side
        strides = np.array([ext[1] * ext[2], ext[2], 1])
        keys = ((blocks + 1) @ strides)[:, None] + np.concatenate([[0], NEIGHBOURS @ strides])
        keys = unique_keys(keys)
        near = np.stack([keys // strides[0], keys // strides[1] % ext[1], keys % ext[2]], -1) - 1
        return near[np.all((near >= 0) & (near < self.extent(level)), axis=1)]


def solve_hmdp(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start: np.ndarray,
    goal: np.ndarray,
    scene: GrowingScene | None = None,
) -> HierarchyResult:
    """Plan from grid node start to grid node goal through the hierarchy (module docstring).

    ``scene`` carries the lazy collision maps and the paths found over from earlier problems
    of a growing scene: a problem whose ends lie within ``WARM_SHIFT_DEG`` of a known path's
    starts from it (``_warm_start``).

    ``result.path`` is None when the clusters prove that there is no path
    (``result.proof`` is set) or when the rerouting finds none; in the second case
    the caller runs the exact search.
    """
    h = Hierarchy(problem, grid, checker, None if scene is None else scene.maps)
    result = HierarchyResult(None, 0, [], 0, h.top + 1)
    if scene is None or not _warm_start(h, scene.paths, start, goal, result):
        _solve(h, start, goal, result)
    return result


def _warm_start(
    h: Hierarchy, known: KnownPaths, start: np.ndarray, goal: np.ndarray, result: HierarchyResult
) -> bool:
    """Whether level 0, solved in the tube of ``WARM_TUBE`` states around the nearest known
    path moved to the new ends (planner.known_paths), holds a path; it is then straightened
    (``stats["warm_start"]``: 1, or 0 when the tube closed and the hierarchy ran)."""
    near = known.nearest(h.problem, WARM_SHIFT_DEG)
    if near is None:
        return False
    line = warped_nodes(h.grid, near, start, goal)
    path, mixed = _solve_level(h, 0, _tube(h, 0, line, WARM_TUBE), start, goal, result)
    result.stats["warm_start"] = float(path is not None)
    if path is None:
        return False
    result.path = _straighten(h, 0, path, mixed, start, goal, result)[0]
    return True


def _solve(h: Hierarchy, start: np.ndarray, goal: np.ndarray, result: HierarchyResult) -> None:
    """The descents, the proofs and the reroute (module docstring), into ``result``."""
    for attempt, deep_factor in enumerate((DEEP_ENTRY_FACTOR, MIXED_ENTRY_FACTOR)):
        path = _descend(h, start, goal, result, deep_factor)
        if path is not None:
            result.stats["descents"] = attempt + 1.0
            level_0 = np.zeros(len(path), dtype=bool)  # no block of level 0 is mixed
            path = _straighten(h, 0, path, level_0, start, goal, result)[0]
            result.path = _check_route(h, start, goal, path, result)
            return
        if attempt == 0 and _prove_separated(h, start, goal, result):
            return
        if result.top_failed:
            return
    if _prove_pocket(h, start, goal, result):
        return
    result.path = reroute(h, start, goal, result)


def _prove_separated(
    h: Hierarchy, start: np.ndarray, goal: np.ndarray, result: HierarchyResult
) -> bool:
    """Whether the start's and the goal's blocks lie in different components of the blocks
    not certified blocked, on a level of at most PROOF_BLOCKS blocks (module docstring)."""
    for level in range(h.top, 0, -1):
        ext = h.extent(level)
        if int(np.prod(ext)) > PROOF_BLOCKS:
            break
        centre, blocked, _ = h.classify(level, index_box(ext))
        blocked = blocked.reshape(tuple(ext))
        labels = ndimage.label(~blocked, structure=np.ones((3, 3, 3)))[0]
        mine = labels[tuple(start >> level)]
        if mine == labels[tuple(goal >> level)]:
            continue
        region = labels == mine
        border = ndimage.binary_dilation(region, structure=np.ones((3, 3, 3))) & blocked
        size = 1 << level
        walls = [  # the middle grid index of each slab of blocked blocks
            (joint, (k * size + min((k + 1) * size, int(h.shape[joint])) - 1) // 2)
            for joint, k in walls_between(~blocked, start >> level, goal >> level)
        ]
        block_deg = float(h.grid.step_deg.max() * size)
        border_deg = centre.reshape(*ext, 3)[border]
        result.proof = ClusterProof(f"{block_deg:g}° clusters", border_deg, walls)
        result.stats["proof_level"] = float(level)
        return True
    return False


def _prove_pocket(
    h: Hierarchy, start: np.ndarray, goal: np.ndarray, result: HierarchyResult
) -> bool:
    """Whether the start's or the goal's free states form a closed pocket without the other
    end, found in a box of at most POCKET_STATES of the grid's states (planner.pocket)."""
    level = min(POCKET_LEVEL, h.top)
    pocket = closed_pocket(
        lambda lo, hi: h.lazy.free_states(lo, hi, level),
        h.grid.shape,
        start,
        goal,
        int(POCKET_STATES * h.grid.size),
    )
    if pocket is None:
        return False
    clusters = f"the {pocket.end}'s closed pocket of {len(pocket.states)} free states"
    result.proof = ClusterProof(clusters, h.grid.to_deg(pocket.border), [])
    result.stats["pocket_states"] = float(len(pocket.states))
    return True


def _descend(
    h: Hierarchy,
    start: np.ndarray,
    goal: np.ndarray,
    result: HierarchyResult,
    deep_factor: float,
) -> np.ndarray | None:
    """The level-0 path of one top-down pass (§2.3 steps 3–5), None if a corridor closes.

    ``deep_factor`` prices the entry into mixed clusters whose centre collides."""
    level = h.top
    ext = h.extent(level)
    blocks = index_box(ext)
    first = not result.cluster_sequence
    before = result.states
    path, mixed = _solve_level(h, level, blocks, start, goal, result, deep_factor)
    if first:
        result.top_clusters = result.states - before
    if path is None:
        result.top_failed = True
        return None
    if first:
        lo, hi = h.block_range(level, path)
        result.cluster_sequence = [
            (tuple(h.grid.to_deg(a).round(6).tolist()), tuple(h.grid.to_deg(b).round(6).tolist()))
            for a, b in zip(lo, hi, strict=True)
        ]
    while level > 0:
        below = level - 1
        kids = h.neighbours(below, h.children(level, path))
        if len(kids) > CORRIDOR_BUDGET:
            corridor = _unique_rows(np.vstack([path, h.neighbours(level, path[mixed])]))
            kids = h.children(level, corridor)
        path, mixed = _solve_level(h, below, kids, start, goal, result, deep_factor)
        if path is None:
            return None
        if below == COARSE_STRAIGHTEN_LEVEL:  # one round: the level-0 rounds do the rest
            path, mixed = _straighten(h, below, path, mixed, start, goal, result, deep_factor, 1)
        level = below
    return path


def reroute(
    h: Hierarchy, start: np.ndarray, goal: np.ndarray, result: HierarchyResult
) -> np.ndarray | None:
    """A path through blocks refined along the route (planner.cells), or None past the budget."""
    graph = _cell_graph(h, ROUTE_ENTRY_FACTOR)
    size = h.grid.size
    dense = dense_check(h.checker, h.grid)
    route = graph.route(start, goal, int(REROUTE_CELLS * size), int(REROUTE_WORK * size), dense)
    result.refined = route.rounds
    result.stats.update(reroute_rounds=route.rounds, reroute_cells=route.cells)
    if route.length_mm is not None:
        result.stats["route_mm"] = route.length_mm
    _prove_by_cells(h, route, result)
    if route.states is None:
        return None
    path, mixed = _solve_level(h, 0, route.states, start, goal, result)
    return None if path is None else _straighten(h, 0, path, mixed, start, goal, result)[0]


def _check_route(
    h: Hierarchy, start: np.ndarray, goal: np.ndarray, path: np.ndarray, result: HierarchyResult
) -> np.ndarray:
    """The descent's path, or a shorter way round that clusters refined along the route find
    (planner.cells, entering mixed blocks at ``CHECK_ENTRY_FACTOR`` times the chord), stopped
    once the route runs along the path or is not ``CHECK_GAIN`` shorter than it (module
    docstring). The first round is the top level's solve at those prices, which needs no cell
    graph where it already runs along the path. Sets ``stats["check_rounds"]`` and
    ``stats["check_kept"]`` (1 when the shorter path replaced the descent's)."""
    near = cKDTree(path)
    top = index_box(h.extent(h.top))
    first, _ = _solve_level(
        h, h.top, top, start, goal, result, CHECK_ENTRY_FACTOR, CHECK_ENTRY_FACTOR
    )
    if first is not None and runs_along(*h.block_range(h.top, first), near, h.top):
        result.stats.update(check_rounds=1, check_kept=0.0)  # round 1 on the top level alone
        return path
    cost = _level_cost(h, 0, path)
    size = h.grid.size
    route = _cell_graph(h, CHECK_ENTRY_FACTOR).route(
        start,
        goal,
        int(REROUTE_CELLS * size),
        int(CHECK_WORK * size),
        cap_mm=cost / (1 + CHECK_GAIN),
        along=near,
    )
    result.stats["check_rounds"] = route.rounds
    kept = 0.0
    if route.states is not None:
        better, mixed = _solve_level(h, 0, route.states, start, goal, result)
        if better is not None:
            better = _straighten(h, 0, better, mixed, start, goal, result)[0]
            if _level_cost(h, 0, better) < cost:
                path, kept = better, 1.0
    result.stats["check_kept"] = kept
    return path


def _cell_graph(h: Hierarchy, entry_factor: float) -> CellGraph:
    """The top level's blocks as the cells of a route search (planner.cells)."""
    moves = action_moves(h.problem.actions, h.problem.joint2_sense)
    return CellGraph(h.grid, h.problem.robot, h.lazy, moves, entry_factor)


def _prove_by_cells(h: Hierarchy, route: CellRoute, result: HierarchyResult) -> None:
    """Set ``result.proof`` when the reroute left no route (planner.cells).

    Every grid path of certified moves runs through touching cells, so no route proves that
    there is no path under the certificate; with no move out of the start's cells that a
    dense check passes, under either check. If a dense check passes some, a problem that
    checks moves conservatively is answered that there is no path under that check, not
    proven (as the exact search would); under the dense check only the exact search can tell.
    """
    separation, cut = route.separation, route.refused_cut
    if separation is None or (cut is not None and cut.passed and h.problem.move_check == "dense"):
        return
    clusters = "clusters refined along the route"
    if cut is not None and cut.passed:
        result.proof = ClusterProof(clusters, separation.border_deg, [], cut)
    else:
        check = "" if cut is None else f", {h.problem.move_check} move check"
        result.proof = ClusterProof(clusters, separation.border_deg, [], check=check)
    result.stats["cell_proof"] = 1.0


def _straighten(
    h: Hierarchy,
    level: int,
    path: np.ndarray,
    mixed: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    result: HierarchyResult,
    deep_factor: float = MIXED_ENTRY_FACTOR,
    max_rounds: int = STRAIGHTEN_ROUNDS,
) -> tuple[np.ndarray, np.ndarray]:
    """Shorten a level's path (blocks, and whether each is mixed) by re-solving in the tube of
    blocks within TUBE_STATES of it (per joint), and one step further where the last round
    moved it, while a round shortens it (``_level_cost``) by more than STRAIGHTEN_GAIN (at most
    ``max_rounds`` rounds): close to a local optimum of the level. On a coarse level the tube
    is solved with the descent's prices, and a round is kept only if the route it gives is
    shorter."""
    cost = _level_cost(h, level, path)
    ahead = path[:0]  # one step further where the last round moved the path
    rounds = 0
    while rounds < max_rounds:
        rounds += 1
        tube = _tube(h, level, np.vstack([path, ahead]), TUBE_STATES)
        better, better_mixed = _solve_level(h, level, tube, start, goal, result, deep_factor)
        if better is None:
            break
        better_cost = _level_cost(h, level, better)
        if better_cost >= cost:
            break
        step = np.clip(better - path[cKDTree(path).query(better)[1]], -1, 1)
        ahead = (better + step)[np.any(step != 0, axis=1)]
        path, mixed, gain, cost = better, better_mixed, 1.0 - better_cost / cost, better_cost
        if gain < STRAIGHTEN_GAIN:
            break
    key = "straighten_rounds" if level == 0 else f"straighten_rounds_level{level}"
    result.stats[key] = result.stats.get(key, 0.0) + rounds
    return path, mixed


def _tube(h: Hierarchy, level: int, centres: np.ndarray, radius: int) -> np.ndarray:
    """The blocks of a level within ``radius`` of any of ``centres`` (B, 3), per joint, in
    key order: one integer key per block of the centres' bounding box padded by ``radius``,
    collected in a mask over that box while it holds at most ``TUBE_MASK_FACTOR`` keys per
    candidate (half the time of sorting them on a job's tube), else sorted."""
    ball = index_box(np.full(3, 2 * radius + 1))  # offsets + radius, in [0, 2 radius]
    lo = centres.min(axis=0) - radius
    dims = centres.max(axis=0) + radius - lo + 1
    strides = np.array([dims[1] * dims[2], dims[2], 1])
    near = (((centres - lo - radius) @ strides)[:, None] + ball @ strides).ravel()
    size = int(np.prod(dims))
    if size <= TUBE_MASK_FACTOR * len(near):  # a mask over the box, or a sort
        inside = np.zeros(size, dtype=bool)
        inside[near] = True
        keys = np.flatnonzero(inside)
    else:
        keys = unique_keys(near)
    tube = np.stack([keys // strides[0], keys // strides[1] % dims[1], keys % dims[2]], -1) + lo
    return tube[np.all((tube >= 0) & (tube < h.extent(level)), axis=1)]


def _level_cost(h: Hierarchy, level: int, path: np.ndarray) -> float:
    """A level's path length: the end effector's chords between its blocks' centre
    configurations (at level 0 the grid path's cost)."""
    lo, hi = h.block_range(level, path)
    ee = h.problem.robot.forward_deg(h.grid.to_deg((lo + hi) / 2.0))
    return float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())


def _solve_level(
    h: Hierarchy,
    level: int,
    blocks: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    result: HierarchyResult,
    deep_factor: float = MIXED_ENTRY_FACTOR,
    mixed_factor: float = MIXED_ENTRY_FACTOR,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Value iteration over the given blocks of one level (blocked ones dropped): in
    label-setting order on the move graph for the deterministic model
    (``planner.mdp.label_setting_path``), by sweeps of the sparse MDP for the stochastic one.
    On a coarse level, entering a mixed block costs ``deep_factor`` times its chord where its
    centre collides, ``mixed_factor`` times elsewhere.

    Returns the greedy block path from the start's block to the goal's (or None) and, per
    path block, whether it is mixed.
    """
    lo, hi = h.block_range(level, blocks)
    centre = h.grid.to_deg((lo + hi) / 2.0)
    model = h.model(level)
    clearance, factor = None, None
    if level == 0:
        clearance = h.state_clearance(blocks)
        free, mixed = clearance >= 0, np.zeros(len(blocks), dtype=bool)
    else:
        _, blocked, mixed = h.classify(level, blocks)
        keep = ~blocked
        blocks, centre, mixed = blocks[keep], centre[keep], mixed[keep]
        free = np.ones(len(blocks), dtype=bool)
        deep = h.lazy.centre_hit(level, blocks)
        factor = np.where(mixed, np.where(deep, deep_factor, mixed_factor), 1.0)
    s = _index_of(blocks, start >> level)
    g = _index_of(blocks, goal >> level)
    result.states += len(blocks)
    if s is None or g is None or not free[s] or not free[g]:
        return None, mixed[:0]
    checker = h.checker if clearance is not None else None
    if h.problem.transitions == "deterministic":
        order = label_setting_path(
            blocks, centre, free, s, g, model, h.problem, clearance, checker, factor
        )
        result.sweeps.append(1)  # label-setting: each state backed up once
    else:
        mdp = build_sparse(
            blocks, centre, free, g, model, h.problem, h.shaping, clearance, checker, factor
        )
        _, sweeps, q = solve_sparse(mdp, h.problem.epsilon)
        result.sweeps.append(sweeps)
        order = greedy_sparse(mdp, q, s, max_steps=len(blocks))
    if order is None:
        return None, mixed[:0]
    order_arr = np.array(order)
    return blocks[order_arr], mixed[order_arr]


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    """Unique integer rows (N, 3), via one integer key per row (faster than axis=0)."""
    if len(rows) == 0:
        return rows
    lo = rows.min(axis=0)
    dims = rows.max(axis=0) - lo + 1
    keys = unique_keys(np.ravel_multi_index(tuple((rows - lo).T), dims))
    return np.stack(np.unravel_index(keys, dims), axis=-1) + lo


def _index_of(blocks: np.ndarray, block: np.ndarray) -> int | None:
    hit = np.flatnonzero(
        (blocks[:, 0] == block[0]) & (blocks[:, 1] == block[1]) & (blocks[:, 2] == block[2])
    )
    return int(hit[0]) if len(hit) else None
