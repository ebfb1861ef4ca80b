"""Paths found on a scene that only grows, to start the next similar problem from.

A palletizing job plans the same two transfers again and again: from above the pick to above a
place next to the last one, and back, around a stack that has grown by one box. The path of
the nearest problem solved before, with the same arm and grid, runs close to the new optimum
once its ends are moved to the new ones: ``warped_nodes`` shifts each node by the ends'
shifts, blended along the path, and steps it out into single grid moves. A path counts either
way round and with or without the carried box: a transfer's path, reversed, starts its return
(the same ends, the empty arm). The HMDP solves level 0 in the tube around that line instead
of descending its hierarchy (planner.hmdp); where the line runs into the new box the tube
closes, and the hierarchy runs as usual. Nothing here is trusted: the tube's moves are
certified like any other, and the path is verified before it is returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from planner.grid import JointGrid
from planner.problem import PlanningProblem


@dataclass(frozen=True)
class KnownPath:
    """A feasible path (N, 3) in degrees from its start to its goal."""

    path_deg: np.ndarray


@dataclass
class _Kind:
    """The known paths of one kind of problem, and their ends (n, 6: start, goal) in degrees."""

    paths: list[KnownPath] = field(default_factory=list)
    ends_deg: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


@dataclass
class KnownPaths:
    """The feasible paths planned on one growing scene, kept per arm (the robot description
    without its carried box), grid resolution, margin and collision model: the problems whose
    paths can stand in for each other's (the obstacles only grow, and a path that does not
    hold for the box it carries now only closes its tube)."""

    _kinds: dict[tuple[object, ...], _Kind] = field(default_factory=dict)

    @staticmethod
    def _key(problem: PlanningProblem) -> tuple[object, ...]:
        arm = replace(problem.robot, payload=None)
        return (arm, problem.resolution_deg, problem.margin_mm, problem.collision)

    def add(self, problem: PlanningProblem, path_deg: np.ndarray) -> None:
        """Remember a path planned (and verified) for ``problem``."""
        known = KnownPath(np.array(path_deg, dtype=float))
        kind = self._kinds.setdefault(self._key(problem), _Kind())
        kind.paths.append(known)
        ends = np.concatenate([known.path_deg[0], known.path_deg[-1]])
        kind.ends_deg = np.vstack([kind.ends_deg, ends])

    def nearest(self, problem: PlanningProblem, within_deg: float) -> KnownPath | None:
        """The remembered path of the problem's kind whose ends are nearest the problem's
        (the largest joint shift of either end, degrees), run backwards if its goal and start
        are nearer the problem's start and goal, if no farther than ``within_deg``; the first
        of equals, forwards before backwards."""
        kind = self._kinds.get(self._key(problem))
        if kind is None:
            return None
        asked = np.concatenate([problem.start_deg, problem.goal_deg])
        backwards = np.concatenate([problem.goal_deg, problem.start_deg])
        shifts = np.abs(kind.ends_deg - asked).max(axis=1)
        back = np.abs(kind.ends_deg - backwards).max(axis=1)
        k, j = int(np.argmin(shifts)), int(np.argmin(back))
        if back[j] < shifts[k]:
            return KnownPath(kind.paths[j].path_deg[::-1]) if back[j] <= within_deg else None
        return kind.paths[k] if shifts[k] <= within_deg else None

    def __len__(self) -> int:
        return sum(len(kind.paths) for kind in self._kinds.values())


def warped_nodes(
    grid: JointGrid, known: KnownPath, start: np.ndarray, goal: np.ndarray
) -> np.ndarray:
    """The known path's nodes moved to new end nodes (N', 3): node k of n shifted by the
    start's shift times (1 − k/n) plus the goal's times k/n, rounded, clipped into the grid,
    and stepped out so that consecutive nodes differ by at most one step per joint."""
    nodes = grid.to_index(known.path_deg)
    t = np.linspace(0.0, 1.0, len(nodes))[:, None]
    moved = nodes + (1.0 - t) * (start - nodes[0]) + t * (goal - nodes[-1])
    moved = np.clip(np.floor(moved + 0.5), 0, np.array(grid.shape) - 1).astype(np.int64)
    delta = np.diff(moved, axis=0)
    steps = np.abs(delta).max(axis=1)
    keep = steps > 0
    first, delta, steps = moved[:-1][keep], delta[keep], steps[keep]
    # segment i is stepped out in steps[i] single moves: fractions j / steps[i], j = 1 … steps[i]
    seg = np.repeat(np.arange(len(steps)), steps)
    j = np.arange(len(seg)) - np.repeat(np.cumsum(steps) - steps, steps) + 1
    inner = first[seg] + np.floor(delta[seg] * (j / steps[seg])[:, None] + 0.5).astype(np.int64)
    return np.vstack([moved[:1], inner])
