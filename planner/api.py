"""``plan(problem, method)``: run one planner, join the exact start and goal, verify, cost.

Every planner searches between grid nodes. The exact start and goal (e.g. from IK of a mm
target) are joined to a node of the grid cell around them, chosen nearest first, whose straight
joining move is collision-free (``CollisionChecker.move_is_clear``) and within one grid step per
joint. The returned path is verified by ``planner.verify`` before it is returned; a path that
fails verification is never returned (the result is infeasible with the failed rules as reason).
``planning_time_s`` covers everything but that verification (reported in ``stats``).

When there is no path, the reason names the (link, obstacle) pair that blocks it: the pair most
often closest at the colliding states bordering the region the start can reach.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np
from scipy import ndimage

from planner.collision import CollisionChecker
from planner.grid import GridFields, JointGrid, path_cost_mm
from planner.hmdp import solve_hmdp
from planner.mdp import DenseGridMDP
from planner.problem import PlanningProblem, PlanResult
from planner.sampling import densify, rrtconnect
from planner.search import reachable, shortest_path
from planner.verify import verify_path

METHODS = ("hmdp", "mdp", "astar", "rrtconnect")


class _NoPath(Exception):
    def __init__(self, reason: str, blocking: tuple[str, str] | None) -> None:
        super().__init__(reason)
        self.reason, self.blocking = reason, blocking


def plan(
    problem: PlanningProblem, method: str = "hmdp", checker: CollisionChecker | None = None
) -> PlanResult:
    """Plan with one method ("hmdp", "mdp", "astar" = Dijkstra, "rrtconnect").

    ``checker`` replaces the problem's own collision checker (same robot, obstacles, margin and
    model), e.g. one that reuses clearances from earlier problems of a growing scene.
    """
    if method not in METHODS:
        raise ValueError(f"unknown planner {method!r} (allowed: {', '.join(METHODS)})")
    t0 = time.perf_counter()
    grid = JointGrid.for_robot(problem.robot, problem.resolution_deg)
    checker = checker or CollisionChecker(
        problem.robot, problem.obstacles, problem.margin_mm, problem.collision
    )
    stats: dict[str, float] = {}
    info: dict[str, object] = {"states": grid.size, "clusters": grid.size, "sequence": []}
    try:
        start_deg, goal_deg = np.array(problem.start_deg), np.array(problem.goal_deg)
        for label, q in (("start", start_deg), ("goal", goal_deg)):
            if not problem.robot.within_limits(q, tol_deg=1e-6):
                raise _NoPath(
                    f"the {label} {q.round(3).tolist()} is outside the joint limits", None
                )
            if checker.clearance(q) < 0:
                pair = checker.closest_pair(q)
                raise _NoPath(f"the {label} is in collision: {pair[0]} hits {pair[1]}", pair)
        if method != "rrtconnect":
            start_node = _join(grid, checker, start_deg, "start")
            goal_node = _join(grid, checker, goal_deg, "goal")
        if method == "rrtconnect":
            inner = _rrtconnect(problem, grid, checker, start_deg, goal_deg, stats, info)
        else:
            nodes = _run(method, problem, grid, checker, start_node, goal_node, stats, info)
            inner = grid.to_deg(nodes)
    except _NoPath as no:
        elapsed = time.perf_counter() - t0
        return _infeasible(method, no.reason, no.blocking, info, elapsed, stats)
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
        return _infeasible(method, reason, None, info, elapsed, stats)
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
) -> np.ndarray:
    """Grid node path (N, 3) from start to goal with one method, or raise _NoPath."""
    if method == "hmdp":
        result = solve_hmdp(problem, grid, checker, start, goal)
        info.update(states=result.states, clusters=result.top_clusters)
        info["sequence"] = result.cluster_sequence
        stats["levels"] = result.levels
        stats["sweeps"] = float(sum(result.sweeps))
        stats["widened"] = result.widened
        if result.path is not None:
            return result.path
        stats["fallback"] = 1.0
        fields = GridFields(grid, problem.robot, checker)
        labels = _label(fields.clearance >= 0)
        if result.top_failed or labels[tuple(start)] != labels[tuple(goal)]:
            _explain(problem, grid, checker, start, fields)
        nodes, _ = shortest_path(problem, fields, start, goal)
        if nodes is None:
            _explain(problem, grid, checker, start, fields)
        return nodes
    fields = GridFields(grid, problem.robot, checker)
    if method == "mdp":
        mdp = DenseGridMDP(problem, grid, checker)
        v, sweeps = mdp.solve(tuple(goal), problem.epsilon)
        stats["sweeps"] = float(sweeps)
        nodes = mdp.greedy_path(v, tuple(start), tuple(goal))
    else:
        nodes, _ = shortest_path(problem, fields, start, goal)
    if nodes is None:
        _explain(problem, grid, checker, start, fields)
    return nodes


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
        reason = f"RRTConnect found no path in {problem.rrt_time_limit_s:g} s"
        _explain(problem, grid, checker, grid.nearest(start_deg), None, fallback_reason=reason)
    return densify(grid, sampled.waypoints_deg)


def _join(grid: JointGrid, checker: CollisionChecker, q_deg: np.ndarray, label: str) -> np.ndarray:
    """The grid node an exact configuration is joined to (see the module docstring).

    The caller has checked that q_deg itself is clear, so a node needs no joining move.
    """
    if grid.is_node(q_deg):
        return grid.nearest(q_deg)
    base = np.floor(grid.to_index(q_deg) + 1e-9).astype(np.int64)
    corners = np.array([base + np.array(c) for c in itertools.product((0, 1), repeat=3)])
    corners = np.unique(np.clip(corners, 0, np.array(grid.shape) - 1), axis=0)
    order = np.argsort(np.linalg.norm(grid.to_deg(corners) - q_deg, axis=1))
    corners = corners[order]
    ends = grid.to_deg(corners)
    clear = checker.move_is_clear(np.repeat(q_deg[None], len(ends), axis=0), ends)
    if not clear.any():
        pair = checker.closest_pair(q_deg)
        raise _NoPath(f"the {label} cannot be joined to the grid without a collision", pair)
    return corners[int(np.argmax(clear))]


def _explain(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    start: np.ndarray,
    fields: GridFields | None,
    fallback_reason: str | None = None,
) -> None:
    """Raise _NoPath naming the (link, obstacle) pair that closes every path.

    With state connectivity (26-neighbour, clearance ≥ 0; optimistic, so a split proves there
    is no path): first a *wall* (``_explain_wall``); else the pair whose removal alone
    reconnects start and goal, the one colliding at the most states if several do; failing
    that, ``CollisionChecker.blocker`` over the colliding border of the start's region. If the
    states connect but the certified moves do not, the border of the exactly reachable region
    is used.
    """
    fields = fields or GridFields(grid, problem.robot, checker)
    goal = grid.nearest(problem.goal_deg)
    pairs = checker.pair_clearances(fields.q_deg)
    free = fields.clearance >= 0
    labels = _label(free)
    if labels[tuple(start)] == labels[tuple(goal)]:
        if fallback_reason is not None:
            raise _NoPath(fallback_reason, None)
        region = reachable(problem, fields, start)
    else:
        _explain_wall(problem, grid, checker, fields, free, start, goal)
        region = labels == labels[tuple(start)]
        reconnecting = []
        for p in range(pairs.shape[-1]):
            others = np.delete(pairs, p, axis=-1)
            without = others.min(axis=-1) >= 0 if others.shape[-1] else np.ones_like(free)
            lab = _label(without)
            if lab[tuple(start)] == lab[tuple(goal)]:
                reconnecting.append((int(np.sum(pairs[..., p] < 0)), p))
        if reconnecting:
            _no_path(problem, checker.pairs[max(reconnecting)[1]])
    border = ndimage.binary_dilation(region, structure=np.ones((3, 3, 3))) & ~region
    blocked = border & ~free
    pair = checker.blocker(fields.q_deg[blocked if blocked.any() else border])
    if pair is None:
        raise _NoPath("no path: the start cannot reach the goal with these moves", None)
    _no_path(problem, pair)


def _explain_wall(
    problem: PlanningProblem,
    grid: JointGrid,
    checker: CollisionChecker,
    fields: GridFields,
    free: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
) -> None:
    """Raise _NoPath if a joint must pass a value where every configuration collides.

    Of all such walls, the one where a single pair collides everywhere with the link nearest
    the base is named (ties: the wall nearest the start).
    """
    best: tuple[int, int, int, int] | None = None  # (pair index, distance, joint, wall index)
    for joint in range(3):
        others = tuple(a for a in range(3) if a != joint)
        walls = np.flatnonzero(~np.any(free, axis=others))
        lo, hi = sorted((int(start[joint]), int(goal[joint])))
        for k in walls[(walls > lo) & (walls < hi)]:
            slab = np.take(fields.q_deg, int(k), axis=joint).reshape(-1, 3)
            everywhere = np.flatnonzero(np.all(checker.pair_clearances(slab) < 0, axis=0))
            if len(everywhere):
                key = (int(everywhere[0]), abs(int(k) - int(start[joint])), joint, int(k))
                best = key if best is None or key < best else best
    if best is None:
        return
    pair = checker.pairs[best[0]]
    angle = grid.axis_deg(best[2])[best[3]]
    raise _NoPath(
        f"no collision-free path: joint{best[2] + 1} must pass {angle:g}° and there the"
        f" {pair[0]} hits {pair[1]} whatever the other joints do"
        f" ({problem.collision} model, margin {problem.margin_mm:g} mm)",
        pair,
    )


def _label(free: np.ndarray) -> np.ndarray:
    """Connected components of free states under the 26-neighbourhood (0 = not free)."""
    return ndimage.label(free, structure=np.ones((3, 3, 3)))[0]


def _no_path(problem: PlanningProblem, pair: tuple[str, str]) -> None:
    raise _NoPath(
        f"no collision-free path: every route from start to goal is blocked by the {pair[0]}"
        f" hitting {pair[1]} ({problem.collision} model, margin {problem.margin_mm:g} mm)",
        pair,
    )


def _infeasible(
    method: str,
    reason: str,
    blocking: tuple[str, str] | None,
    info: dict[str, object],
    elapsed: float,
    stats: dict[str, float],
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
    )


def with_optimum(result: PlanResult, optimum: PlanResult) -> PlanResult:
    """The result with ``optimum_cost_mm`` taken from a Dijkstra ("astar") result."""
    return replace(result, optimum_cost_mm=optimum.path_cost_mm if optimum.feasible else None)
