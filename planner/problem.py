"""The planning problem and its result as plain data (the contract in docs/CONTRACTS.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Obstacle

CollisionModel = Literal["body", "ee"]
ActionSet = Literal["combined26", "table2"]
Joint2Sense = Literal["mirrored", "direct"]
TransitionModel = Literal["deterministic", "stochastic"]
MoveCheck = Literal["conservative", "dense"]


@dataclass(frozen=True)
class PlanningProblem:
    """Everything a planner needs: robot, obstacles, start and goal in degrees, and settings.

    ``collision`` selects the whole-arm model ("body": the URDF's capsules) or the paper's
    end-effector point model ("ee"). ``resolution_deg`` is the grid step; the defaults give the
    paper's 121³ grid. ``actions``/``joint2_sense`` choose the 26 combined moves or the paper's
    Table 2 set; ``transitions``/``p_execute`` choose the transition model (see planner.mdp).
    ``move_check`` decides grid moves by the conservative certificate (``edge_ok``) or, with
    "dense", also by bisecting the moves it rejects (``CollisionChecker.move_is_clear``).
    """

    robot: Palletizer
    obstacles: tuple[Obstacle, ...]
    margin_mm: float
    start_deg: tuple[float, float, float]
    goal_deg: tuple[float, float, float]
    collision: CollisionModel = "body"
    resolution_deg: float = 1.0
    actions: ActionSet = "combined26"
    joint2_sense: Joint2Sense = "mirrored"
    transitions: TransitionModel = "deterministic"
    p_execute: float = 0.9
    epsilon: float = 1e-3
    seed: int = 0
    rrt_time_limit_s: float = 2.0
    move_check: MoveCheck = "conservative"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_deg", tuple(float(v) for v in self.start_deg))
        object.__setattr__(self, "goal_deg", tuple(float(v) for v in self.goal_deg))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if self.collision not in ("body", "ee"):
            raise ValueError(f"collision must be 'body' or 'ee', got {self.collision!r}")
        if not 0.0 < self.resolution_deg <= 60.0:
            raise ValueError(f"resolution_deg must be in (0, 60], got {self.resolution_deg}")
        if self.move_check not in ("conservative", "dense"):
            raise ValueError(f"move_check must be conservative or dense, not {self.move_check!r}")
        if not 0.0 < self.p_execute <= 1.0:
            raise ValueError(f"p_execute must be in (0, 1], got {self.p_execute}")


@dataclass(frozen=True)
class PlanResult:
    """A planner's answer. ``path_deg`` is (N, 3) degrees, start to goal, or empty if infeasible.

    ``path_cost_mm`` is the end-effector path length (the sum of the chords between
    consecutive states); ``optimum_cost_mm`` is the grid optimum when it was computed.
    ``states`` counts the states the planner built MDPs over (for the HMDP: all levels),
    ``clusters`` the top-level states and ``cluster_sequence`` the top-level clusters on the
    path as joint ranges in degrees (the paper's "combination states").
    ``blocking`` names the (link, obstacle) that closes every path when there is none.
    ``proven`` (infeasible results only) says whether "no path" was proven on the grid under
    the move check (True) or the planner only found none (False: a sampling planner's time
    limit, or a grid path that only the dense move check admits); None for a path.
    """

    planner: str
    feasible: bool
    reason: str | None
    blocking: tuple[str, str] | None
    path_deg: np.ndarray
    states: int
    clusters: int
    cluster_sequence: list[tuple[tuple[float, ...], tuple[float, ...]]]  # (lo°, hi°) per cluster
    planning_time_s: float
    path_cost_mm: float | None
    optimum_cost_mm: float | None = None
    steps: int = 0
    stats: dict[str, float] = field(default_factory=dict)
    proven: bool | None = None

    def summary(self) -> dict[str, object]:
        """The JSON object of ``twin plan --json`` (without the path itself)."""
        ratio = None
        if self.path_cost_mm is not None and self.optimum_cost_mm:
            ratio = self.path_cost_mm / self.optimum_cost_mm
        return {
            "planner": self.planner,
            "feasible": self.feasible,
            "reason": self.reason,
            "proven": self.proven,
            "blocking": list(self.blocking) if self.blocking else None,
            "states": self.states,
            "clusters": self.clusters,
            "cluster_sequence": [[list(lo), list(hi)] for lo, hi in self.cluster_sequence],
            "planning_time_s": self.planning_time_s,
            "path_cost_mm": self.path_cost_mm,
            "optimum_cost_mm": self.optimum_cost_mm,
            "ratio_to_optimum": ratio,
            "steps": self.steps,
            "stats": dict(self.stats),
        }
