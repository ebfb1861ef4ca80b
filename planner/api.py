"""``plan(problem, method)``: run one planner, join the exact start and goal, verify, cost.

Every planner searches between grid nodes. The exact start and goal (e.g. from IK of a mm
target) are joined to a node of the grid cell around them, chosen nearest first, whose straight
joining move is collision-free (``CollisionChecker.move_is_clear``) and within one grid step per
joint. The returned path is verified by ``planner.verify`` before it is returned; a path that
fails verification is never returned (the result is infeasible with the failed rules as reason).
``planning_time_s`` covers everything but that verification (reported in ``stats``).

When there is no path, the reason names the (link, obstacle) pair that blocks it (the pair
colliding at the most states bordering the region the start can reach) and says what was
proven: ``PlanResult.proven`` is False when the planner only found none (RRTConnect's time
limit; a grid path that only the dense move check admits).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace
from typing import NoReturn

import numpy as np
from scipy import ndimage

from planner.cmap import collision_map
from planner.collision import CollisionChecker
from planner.grid import GridFields, JointGrid, path_cost_mm, walls_between
from planner.growing import GrowingScene
from planner.hmdp import solve_hmdp
from planner.mdp import DenseGridMDP
from planner.problem import PlanningProblem, PlanResult
from planner.sampling import densify, rrtconnect
from planner.search import CutCheck, SearchResult, dense_cut_moves, exact_search, shortest_path
from planner.verify import verify_path

METHODS = ("hmdp", "mdp", "mdp-label", "astar", "rrtconnect")


class _NoPath(Exception):
    def __init__(self, reason: str, blocking: tuple[str, str] | None, proven: bool = True) -> None:
        super().__init__(reason)
        self.reason, self.blocking, self.proven = reason, blocking, proven


def plan(
    problem: PlanningProblem, method: str = "hmdp", scene: GrowingScene | None = None
) -> PlanResult:
    """Plan with one method (``METHODS``).

    "mdp" is the flat MDP solved by value-iteration sweeps (the paper's way), "mdp-label" the
    same flat model on its own full-grid map solved by label-setting (Dijkstra in C, as the
    HMDP solves its levels; deterministic transitions only), "astar" the exact search.
    ``scene`` lets the HMDP carry its lazy collision maps and the paths found over from earlier
    problems of a scene that only grows (``planner.growing.GrowingScene``); every verified path
    planned with it, by any method, is remembered there.
    """
    if method not in METHODS:
        raise ValueError(f"unknown planner {method!r} (allowed: {', '.join(METHODS)})")
    if method == "mdp-label" and problem.transitions != "deterministic":
        raise ValueError("mdp-label solves the deterministic transition model only")
    t0 = time.perf_counter()
    grid = JointGrid.for_robot(problem.robot, problem.resolution_deg)
    checker = CollisionChecker(
        problem.robot, problem.obstacles, problem.margin_mm, problem.collision
    )
    stats: dict[str, float] = {}
    info: dict[str, object] = {"states": grid.size, "clusters": grid.size, "sequence": []}
    try:
        start_deg, goal_deg = np.array(problem.start_deg), np.array(problem.goal_deg)
        ends = {"start": start_deg, "goal": goal_deg}
        for label, q in ends.items():
            if not problem.robot.within_limits(q, tol_deg=1e-6):
                raise _NoPath(
                    f"the {label} {q.round(3).tolist()} is outside the joint limits", None
                )
        clearances = dict(
            zip(ends, checker.clearance(np.array([start_deg, goal_deg])), strict=True)
        )
        for label, q in ends.items():
            if clearances[label] < 0:
                pair = checker.closest_pair(q)
                raise _NoPath(f"the {label} is in collision: {pair[0]} hits {pair[1]}", pair)
        if method != "rrtconnect":
            start_node, goal_node = _join(grid, checker, ends, clearances)
        if method == "rrtconnect":
            inner = _rrtconnect(problem, grid, checker, start_deg, goal_deg, stats, info)
        else:
            nodes = _run(method, problem, grid, checker, start_node, goal_node, stats, info, scene)
            inner = grid.to_deg(nodes)
    except _NoPath as no:
        elapsed = time.perf_counter() - t0
        return _infeasible(method, no.reason, no.blocking, info, elapsed, stats, no.proven)
    path = np.vstack([start_deg, inner, goal_deg])
    keep = np.ones(len(path), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(path, axis=0)) > 1e-9, axis=1)
    path = path[keep]
    elapsed = time.perf_counter() - t0
    t_verify = time.perf_counter()
    verdict = verify_path(problem, path, checker)
    stats["verify_s"] = time.perf_counter() - t_verify
    if not verdict.ok:
        reason = "the path failed verification: " + "; ".join(verdict.failures)
        return _infeasible(method, reason, None, info, elapsed, stats, False)
    if scene is not None:
        scene.paths.add(problem, path)
    return PlanResult(
        planner=method,
        feasible=True,
        reason=None,
        blocking=None,
        path_deg=path,
        states=int(info["states"]),
        clusters=int(info["clusters"]),
        cluster_sequence=list(info["sequence"]),  # type: ignore[call-overload]
        planning_time_s=elapsed,
        path_cost_mm=path_cost_mm(problem.robot, path),
        steps=len(path) - 1,
        stats=stats,
    )


def _run(
    method: str,
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start: np.ndarray,
    goal: np.ndarray,
    stats: dict[str, float],
    info: dict[str, object],
    scene: GrowingScene | None = None,
) -> np.ndarray:
    """Grid node path (N, 3) from start to goal with one method, or raise _NoPath."""
    if method == "hmdp":
        result = solve_hmdp(problem, grid, checker, start, goal, scene)
        info.update(states=result.states, clusters=result.top_clusters)
        info["sequence"] = result.cluster_sequence
        stats.update(result.stats)
        stats["levels"] = result.levels
        stats["sweeps"] = float(sum(result.sweeps))
        stats["refined"] = result.refined
        if result.path is not None:
            return result.path
        proof = result.proof
        if proof is not None:
            if proof.cut is not None and proof.cut.passed:
                _raise_conservative(grid, proof.cut, f"the start's {proof.clusters}")
            _explain_wall(problem, grid, checker, start, proof.walls)
            check = f", proven on {proof.clusters}{proof.check}"
            _raise_blocked(problem, grid, checker, proof.border_deg, check)
        stats["fallback"] = 1.0
    if method == "mdp-label":
        nodes, _ = shortest_path(problem, GridFields(grid, problem.robot, checker), start, goal)
        if nodes is not None:
            return nodes
    if method == "mdp":
        mdp = DenseGridMDP(problem, grid, checker)
        v, sweeps = mdp.solve(tuple(goal), problem.epsilon)
        stats["sweeps"] = float(sweeps)
        nodes = mdp.greedy_path(v, tuple(start), tuple(goal))
        if nodes is not None:
            return nodes
    found = exact_search(problem, start, goal, checker, problem.move_check, stats.get("route_mm"))
    stats.update({f"exact_{k}": v for k, v in found.stats.items()})
    if found.path is None:
        _explain(problem, grid, checker, start, goal, found)
    return found.path


def _rrtconnect(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start_deg: np.ndarray,
    goal_deg: np.ndarray,
    stats: dict[str, float],
    info: dict[str, object],
) -> np.ndarray:
    """RRTConnect between the exact start and goal, densified to ≤ one grid step per move."""
    sampled = rrtconnect(problem, checker, start_deg, goal_deg)
    stats.update(rrt_solve_s=sampled.solve_s, rrt_simplify_s=sampled.simplify_s)
    info.update(states=0, clusters=0)
    if sampled.waypoints_deg is None:
        raise _NoPath(
            f"no path found in {problem.rrt_time_limit_s:g} s (RRTConnect's time limit; this"
            " does not prove that there is none)",
            None,
            proven=False,
        )
    return densify(grid, sampled.waypoints_deg)


def _join(
    grid: JointGrid,
    checker: CollisionChecker,
    ends: dict[str, np.ndarray],
    clearances: dict[str, float],
) -> list[np.ndarray]:
    """The grid node each exact configuration is joined to (see the module docstring), in
    the order of ``ends``.

    The caller has checked that each configuration itself is clear (``clearances``, mm), so a
    node needs no joining move. Every end's nearest corner is tried first, in one query (most
    ends join there), then the other corners of the ends not joined yet.
    """
    corners = {label: _corners(grid, q) for label, q in ends.items()}
    nodes = {label: grid.nearest(q) for label, q in ends.items() if not len(corners[label])}
    for take in (slice(0, 1), slice(1, None)):
        todo = [label for label in ends if label not in nodes]
        if not todo:
            break
        owner = np.concatenate([np.full(len(corners[lab][take]), k) for k, lab in enumerate(todo)])
        targets = np.vstack([corners[lab][take] for lab in todo])
        if not len(targets):
            break
        q = np.array([ends[todo[k]] for k in owner]).reshape(-1, 3)
        here = np.array([clearances[todo[k]] for k in owner])
        target_deg = grid.to_deg(targets)
        clear = checker.move_is_clear(
            q, target_deg, ends_clearance=(here, checker.clearance(target_deg))
        )
        for k, label in enumerate(todo):
            joined = np.flatnonzero((owner == k) & clear)
            if len(joined):
                nodes[label] = targets[joined[0]]
    for label, q in ends.items():
        if label not in nodes:
            pair = checker.closest_pair(q)
            raise _NoPath(
                f"the {label} cannot be joined to the grid without a collision", pair, proven=False
            )
    return [nodes[label] for label in ends]


def _corners(grid: JointGrid, q_deg: np.ndarray) -> np.ndarray:
    """The grid nodes of the cell around an exact configuration (C, 3), nearest first; none
    if it is a node itself."""
    if grid.is_node(q_deg):
        return np.zeros((0, 3), dtype=np.int64)
    base = np.floor(grid.to_index(q_deg) + 1e-9).astype(np.int64)
    corners = np.array([base + np.array(c) for c in itertools.product((0, 1), repeat=3)])
    corners = np.unique(np.clip(corners, 0, np.array(grid.shape) - 1), axis=0)
    order = np.argsort(np.linalg.norm(grid.to_deg(corners) - q_deg, axis=1))
    return corners[order]


def _explain(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start: np.ndarray,
    goal: np.ndarray,
    found: SearchResult,
) -> None:
    """Raise _NoPath for a failed exact search: what blocks, and what was proven.

    A states proof (start and goal in different free components) names a *wall* if there is
    one (``_explain_wall``), else the pair colliding at the most states on the border of the
    start's region (``CollisionChecker.blocker``). A moves proof under the conservative check
    first tries the dense move check: if that finds a path, the answer says only that the
    conservative check found none. Only the border states' pairs are evaluated.
    """
    free = collision_map(problem, checker, kind="states").free
    if found.proof == "states":
        _explain_wall(problem, grid, checker, start, walls_between(free, start, goal))
    elif problem.move_check == "conservative" and found.region is not None:
        cut = dense_cut_moves(problem, found.region)
        if cut.passed:
            _raise_conservative(grid, cut)
    region = found.region if found.region is not None else np.zeros(grid.shape, dtype=bool)
    border = ndimage.binary_dilation(region, structure=np.ones((3, 3, 3))) & ~region
    blocked = border & ~free
    cells = np.argwhere(blocked if blocked.any() else border)
    check = "" if found.proof == "states" else f", {problem.move_check} move check"
    _raise_blocked(problem, grid, checker, grid.to_deg(cells), check)


def _raise_conservative(
    grid: JointGrid, cut: CutCheck, region: str = "the start's region"
) -> NoReturn:
    """Raise the unproven _NoPath of a region closed only under the conservative move check
    (``cut``: the dense check of the moves it rejected out of the region)."""
    raise _NoPath(
        f"no path on the {grid.resolution_deg:g}° grid under the conservative move check; a"
        f" dense check passes {cut.passed} of the first {cut.checked} of the {cut.total} moves"
        f" it rejected out of {region} (try --move-check dense)",
        None,
        proven=False,
    )


def _raise_blocked(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    border_deg: np.ndarray,
    check: str,
) -> NoReturn:
    """Raise the proven _NoPath naming the pair that blocks the most of the configurations on
    the border of the start's region (``check``: how the proof was made, for the reason)."""
    res = f"{grid.resolution_deg:g}°"
    pair = checker.blocker(border_deg)
    if pair is None:
        raise _NoPath(f"no path on the {res} grid: the start cannot reach the goal{check}", None)
    raise _NoPath(
        f"no collision-free path on the {res} grid: every route from start to goal is blocked"
        f" by the {pair[0]} hitting {pair[1]} ({problem.collision} model, margin"
        f" {problem.margin_mm:g} mm{check})",
        pair,
    )


def _explain_wall(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start: np.ndarray,
    walls: list[tuple[int, int]],
) -> None:
    """Raise _NoPath if a joint must pass a value (one of ``walls``: joint, grid index) where
    one pair collides at every grid configuration.

    Of all such walls, the one where a single pair collides everywhere with the link nearest
    the base is named (ties: the wall nearest the start).
    """
    best: tuple[int, int, int, int] | None = None  # (pair index, distance, joint, wall index)
    for joint, k in walls:
        axes = [np.arange(n) for n in grid.shape]
        axes[joint] = np.array([k])
        slab = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        pairs = checker.pair_clearances(grid.to_deg(slab))
        everywhere = np.flatnonzero(np.all(pairs < 0, axis=0))
        if len(everywhere):
            key = (int(everywhere[0]), abs(k - int(start[joint])), joint, k)
            best = key if best is None or key < best else best
    if best is None:
        return
    pair = checker.pairs[best[0]]
    angle = grid.axis_deg(best[2])[best[3]]
    raise _NoPath(
        f"no collision-free path on the {grid.resolution_deg:g}° grid: joint{best[2] + 1} must"
        f" pass {angle:g}° and there the {pair[0]} hits {pair[1]} whatever the other joints do"
        f" ({problem.collision} model, margin {problem.margin_mm:g} mm)",
        pair,
    )


def _infeasible(
    method: str,
    reason: str,
    blocking: tuple[str, str] | None,
    info: dict[str, object],
    elapsed: float,
    stats: dict[str, float],
    proven: bool,
) -> PlanResult:
    return PlanResult(
        planner=method,
        feasible=False,
        reason=reason,
        blocking=blocking,
        path_deg=np.zeros((0, 3)),
        states=int(info["states"]),  # type: ignore[call-overload]
        clusters=int(info["clusters"]),  # type: ignore[call-overload]
        cluster_sequence=list(info["sequence"]),  # type: ignore[call-overload]
        planning_time_s=elapsed,
        path_cost_mm=None,
        stats=stats,
        proven=proven,
    )


def with_optimum(result: PlanResult, optimum: PlanResult) -> PlanResult:
    """The result with ``optimum_cost_mm`` taken from a Dijkstra ("astar") result."""
    return replace(result, optimum_cost_mm=optimum.path_cost_mm if optimum.feasible else None)
