"""Checks of the paper's claims that follow from its own geometry, computed, not quoted.

Each function returns plain data that the report prints as "what differs from the paper and
why" (see shared/notes/paper-analysis.md for the derivations these re-check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.grid import JointGrid, action_moves
from planner.kinematics import Palletizer
from planner.obstacles import Sphere


@dataclass(frozen=True)
class EndEffectorFact:
    """How close point A ever comes to a sphere over the whole grid (paper's EE-only model)."""

    closest_mm: float
    inflated_radius_mm: float
    colliding_states: int
    states: int


@dataclass(frozen=True)
class UpperArmFact:
    """The upper arm at θ2 = 90° lies on the base axis: its distance to the sphere centre."""

    axis_distance_mm: float
    required_mm: float
    blocked: bool


@dataclass(frozen=True)
class ActionSetFact:
    """Whether the target is reachable with the paper's Table 2 moves under a joint-2 sense."""

    joint2_sense: str
    reachable: bool
    steps: int | None


@dataclass(frozen=True)
class PathLengthFact:
    """End-effector path lengths of two reference motions (mm)."""

    joint_diagonal_mm: float
    straight_line_mm: float


def end_effector_closest(robot: Palletizer, sphere: Sphere, margin_mm: float) -> EndEffectorFact:
    """Point A's closest approach to the sphere over every 1° grid state (vectorised, per θ1)."""
    grid = JointGrid.for_robot(robot, 1.0)
    a1, a2, a3 = (grid.axis_deg(j) for j in range(3))
    q23 = np.stack(np.meshgrid(a2, a3, indexing="ij"), axis=-1).reshape(-1, 2)
    closest = np.inf
    colliding = 0
    inflated = sphere.radius_mm + margin_mm
    center = np.asarray(sphere.center_mm)
    for t1 in a1:
        q = np.column_stack((np.full(len(q23), t1), q23))
        d = np.linalg.norm(robot.forward_deg(q) - center, axis=-1)
        closest = min(closest, float(d.min()))
        colliding += int((d < inflated).sum())
    return EndEffectorFact(closest, inflated, colliding, len(a1) * len(q23))


def upper_arm_on_axis(robot: Palletizer, sphere: Sphere, margin_mm: float) -> UpperArmFact:
    """At θ2 = 90° the upper arm spans z ∈ [l1, l1 + l2] on the z axis, whatever θ1 and θ3.

    θ2 must pass 90° on any continuous motion from 150° to 30°, so if this segment is closer
    to the centre than radius + margin + the arm's radius, no collision-free path exists.
    """
    cx, cy, cz = sphere.center_mm
    z = min(max(cz, robot.l1_mm), robot.l1_mm + robot.l2_mm)
    distance = float(np.linalg.norm([cx, cy, cz - z]))
    required = sphere.radius_mm + margin_mm + robot.upper_arm_radius_mm
    return UpperArmFact(distance, required, distance < required)


def table2_reachability(
    start_deg: np.ndarray, goal_deg: np.ndarray, joint2_sense: str, resolution_deg: float = 1.0
) -> ActionSetFact:
    """Can a sequence of Table 2 moves take the start to the goal (ignoring obstacles)?

    Every Table 2 move turns joint 1 by one step, so exactly n = Δθ1 / step moves are needed;
    the question is whether n of them can sum to the required (Δθ2, Δθ3), answered on the
    set of reachable sums (no wrap-around: |sums| ≤ n fits the array).
    """
    delta = np.rint((np.asarray(goal_deg) - np.asarray(start_deg)) / resolution_deg).astype(int)
    moves = action_moves("table2", joint2_sense)
    n = int(delta[0])
    if n < 0 or abs(delta[1]) > n or abs(delta[2]) > n:
        return ActionSetFact(joint2_sense, False, None)
    # reachable[i, j]: some sequence of k moves sums to (i - n, j - n) in joints 2 and 3
    reachable = np.zeros((2 * n + 1, 2 * n + 1), dtype=bool)
    reachable[n, n] = True
    for _ in range(n):
        step = np.zeros_like(reachable)
        for _, d2, d3 in moves:
            step |= np.roll(np.roll(reachable, int(d2), axis=0), int(d3), axis=1)
        reachable = step
    ok = bool(reachable[n + delta[1], n + delta[2]])
    return ActionSetFact(joint2_sense, ok, n if ok else None)


def reference_path_lengths(
    robot: Palletizer, start_deg, goal_deg, samples: int = 2001
) -> PathLengthFact:
    """Point A's path length for the joint-space diagonal, and the straight Cartesian chord."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    q = np.asarray(start_deg) + s * (np.asarray(goal_deg) - np.asarray(start_deg))
    points = robot.forward_deg(q)
    diagonal = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
    straight = float(np.linalg.norm(points[-1] - points[0]))
    return PathLengthFact(diagonal, straight)
