"""The joint grid M^0 lives on: inclusive limits, a resolution, and the action sets.

Joint j has ``n_j = ceil(span_j / resolution) + 1`` nodes spaced ``span_j / (n_j - 1)`` apart,
so both limits are nodes (the paper's start and target lie on them) and no step exceeds the
requested resolution. At 1° on the paper's limits this is 121³ = 1,771,561 states.

Action sets (one grid step per joint per move):
- ``combined26``: every combination of −1, 0, +1 per joint except the null move (paper §4.2).
- ``table2``: the seven moves of the paper's Table 2. Joint 1 always turns counterclockwise
  (+θ1). "Counterclockwise" for joints 2 and 3 is +θ under ``joint2_sense="direct"``; under
  ``"mirrored"`` (the default) joint 2's sense is mirrored (counterclockwise = −θ2), which makes
  move 1 the joint-space diagonal (+1, −1, +1) and the paper's target reachable at all
  (see shared notes: with "direct" no sequence of Table 2 moves reaches it).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.collision import CollisionChecker, edge_ok
from planner.kinematics import Palletizer

# Table 2 of the paper in its own senses: +1 counterclockwise, -1 clockwise, 0 no move.
TABLE2_SENSES: tuple[tuple[int, int, int], ...] = (
    (1, 1, 1),
    (1, 1, 0),
    (1, 0, 1),
    (1, 0, 0),
    (1, -1, -1),
    (1, -1, 0),
    (1, 0, -1),
)


def action_moves(actions: str = "combined26", joint2_sense: str = "mirrored") -> np.ndarray:
    """The move offsets (M, 3) in grid steps for an action set (see the module docstring)."""
    if actions == "combined26":
        moves = [m for m in itertools.product((-1, 0, 1), repeat=3) if any(m)]
        return np.array(moves, dtype=np.int64)
    if actions == "table2":
        sign2 = -1 if joint2_sense == "mirrored" else 1
        return np.array([(a, sign2 * b, c) for a, b, c in TABLE2_SENSES], dtype=np.int64)
    raise ValueError(f"unknown action set {actions!r} (allowed: combined26, table2)")


@dataclass(frozen=True)
class JointGrid:
    """Grid nodes per joint over inclusive limits; index arrays are (..., 3) integers."""

    lower_deg: tuple[float, float, float]
    upper_deg: tuple[float, float, float]
    resolution_deg: float

    @classmethod
    def for_robot(cls, robot: Palletizer, resolution_deg: float) -> JointGrid:
        return cls(tuple(robot.lower_deg), tuple(robot.upper_deg), float(resolution_deg))

    @cached_property
    def shape(self) -> tuple[int, int, int]:
        return tuple(  # type: ignore[return-value]
            max(1, math.ceil((hi - lo) / self.resolution_deg - 1e-9) + 1)
            for lo, hi in zip(self.lower_deg, self.upper_deg, strict=True)
        )

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @cached_property
    def step_deg(self) -> np.ndarray:
        """Actual node spacing per joint (≤ resolution_deg)."""
        n = np.array(self.shape)
        span = np.subtract(self.upper_deg, self.lower_deg)
        return np.where(n > 1, span / np.maximum(n - 1, 1), self.resolution_deg)

    def axis_deg(self, joint: int) -> np.ndarray:
        return self.lower_deg[joint] + self.step_deg[joint] * np.arange(self.shape[joint])

    def to_deg(self, index: np.ndarray) -> np.ndarray:
        """Joint angles (degrees) of (possibly fractional) grid indices, shape (..., 3)."""
        return np.asarray(self.lower_deg) + np.asarray(index, dtype=float) * self.step_deg

    def to_index(self, q_deg: np.ndarray) -> np.ndarray:
        """Fractional grid coordinates of joint angles (degrees)."""
        return (np.asarray(q_deg, dtype=float) - np.asarray(self.lower_deg)) / self.step_deg

    def nearest(self, q_deg: np.ndarray) -> np.ndarray:
        """The nearest node's integer index, clipped into the grid."""
        idx = np.rint(self.to_index(q_deg)).astype(np.int64)
        return np.clip(idx, 0, np.array(self.shape) - 1)

    def ravel(self, index: np.ndarray) -> np.ndarray:
        idx = np.asarray(index, dtype=np.int64)
        return np.ravel_multi_index(tuple(np.moveaxis(idx, -1, 0)), self.shape)

    def unravel(self, flat: np.ndarray) -> np.ndarray:
        return np.stack(np.unravel_index(np.asarray(flat, dtype=np.int64), self.shape), axis=-1)

    def is_node(self, q_deg: np.ndarray, tol_deg: float = 1e-9) -> bool:
        frac = self.to_index(q_deg)
        return bool(np.all(np.abs(frac - np.rint(frac)) * self.step_deg <= tol_deg))


def index_box(extent: np.ndarray) -> np.ndarray:
    """Every integer index (N, 3) of a box of ``extent`` per axis, in row-major order."""
    return np.stack(np.meshgrid(*(np.arange(n) for n in extent), indexing="ij"), -1).reshape(-1, 3)


def unique_keys(keys: np.ndarray) -> np.ndarray:
    """The distinct integer keys of an array, ascending and flat (np.unique's answer): by a
    sort and one comparison, 2-3x faster than np.unique's hash table on the planner's arrays of
    a few hundred to tens of thousands of keys."""
    k = np.sort(np.ravel(keys))
    return k[np.concatenate(([True], k[1:] != k[:-1]))] if len(k) else k


_CHILD_OFFSETS = index_box(np.full(3, 2))


def child_blocks(blocks: np.ndarray) -> np.ndarray:
    """The 8 aligned blocks one level finer inside each block (B, 3): (8B, 3), block by block
    (some may lie past the grid's end)."""
    return (np.asarray(blocks)[:, None, :] * 2 + _CHILD_OFFSETS).reshape(-1, 3)


def walls_between(free: np.ndarray, start: np.ndarray, goal: np.ndarray) -> list[tuple[int, int]]:
    """(joint, index) of every index strictly between start and goal along a joint where the
    3-D mask ``free`` has no True entry at all: a value every path from start to goal crosses."""
    walls = []
    for joint in range(3):
        others = tuple(a for a in range(3) if a != joint)
        lo, hi = sorted((int(start[joint]), int(goal[joint])))
        empty = np.flatnonzero(~np.any(free, axis=others))
        walls += [(joint, int(k)) for k in empty if lo < k < hi]
    return walls


def move_cost_mm(robot: Palletizer, q_from_deg: np.ndarray, q_to_deg: np.ndarray) -> np.ndarray:
    """The step cost: the end effector's chord length between two configurations, in mm."""
    return np.linalg.norm(robot.forward_deg(q_to_deg) - robot.forward_deg(q_from_deg), axis=-1)


def predecessor_chain(pred: np.ndarray, first: int, last: int) -> np.ndarray:
    """Node indices from ``first`` to ``last`` following ``pred`` (scipy's Dijkstra
    predecessors, last reachable from first along them): from a target back to the source of
    a search, or from a state to the goal along a shortest-path tree grown from the goal."""
    chain = [first]
    while chain[-1] != last:
        chain.append(int(pred[chain[-1]]))
    return np.array(chain)


def path_cost_mm(robot: Palletizer, path_deg: np.ndarray) -> float:
    """End-effector path length of a joint path, the sum of its chords: the "path cost"."""
    path = np.asarray(path_deg, dtype=float)
    if len(path) < 2:
        return 0.0
    return float(np.sum(move_cost_mm(robot, path[:-1], path[1:])))


class GridFields:
    """Whole-grid arrays shared by the full-grid planners: clearance, A's position, and per move
    offset whether the move is certified free (``planner.collision.edge_ok``) and its chord (mm).
    """

    def __init__(self, grid: JointGrid, robot: Palletizer, checker: CollisionChecker) -> None:
        self.grid = grid
        self.checker = checker
        idx = np.stack(np.meshgrid(*(np.arange(n) for n in grid.shape), indexing="ij"), axis=-1)
        self.q_deg = grid.to_deg(idx)
        self.clearance = checker.clearance(self.q_deg)
        self.ee_mm = robot.forward_deg(self.q_deg)
        self._c_pad = np.pad(self.clearance, 1, mode="constant", constant_values=-np.inf)
        self._ee_pad = np.pad(self.ee_mm, [(1, 1)] * 3 + [(0, 0)], mode="edge")

    def move(self, off: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(ok, chord_mm) grids for the move s → s + off at every state s."""
        view = shift_slices(off, self.grid.shape)
        bound = self.checker.displacement_bound_mm(np.asarray(off) * self.grid.step_deg)
        ok = edge_ok(self.clearance, self._c_pad[view], bound)
        chord = np.linalg.norm(self._ee_pad[view] - self.ee_mm, axis=-1)
        return ok, chord


def shift_slices(off: tuple[int, ...], shape: tuple[int, ...]) -> tuple[slice, ...]:
    """Slices of a 1-padded array that, at each interior cell s, give the value at s + off."""
    return tuple(slice(1 + o, 1 + o + n) for o, n in zip(off, shape, strict=True))
