"""Scenario → planning problem: the one place the twin turns a scenario into planner input."""

from __future__ import annotations

from planner.problem import PlanningProblem
from twin.errors import InputError
from twin.model.scenario import Scenario

RESOLUTION_RANGE_DEG = (0.5, 30.0)
P_EXECUTE_RANGE = (0.5, 1.0)


def problem_from_scenario(
    scenario: Scenario,
    *,
    collision: str | None = None,
    resolution_deg: float = 1.0,
    actions: str = "combined26",
    transitions: str = "deterministic",
    p_execute: float = 0.9,
    seed: int = 0,
) -> PlanningProblem:
    """The PlanningProblem for a scenario; InputError naming the option if out of range."""
    lo, hi = RESOLUTION_RANGE_DEG
    if not lo <= resolution_deg <= hi:
        raise InputError(f"--resolution: {resolution_deg:g} is outside [{lo:g}, {hi:g}] degrees")
    lo, hi = P_EXECUTE_RANGE
    if not lo <= p_execute <= hi:
        raise InputError(f"--p-execute: {p_execute:g} is outside [{lo:g}, {hi:g}]")
    return PlanningProblem(
        robot=scenario.robot,
        obstacles=tuple(scenario.obstacles),
        margin_mm=float(scenario.margin_mm),
        start_deg=tuple(float(v) for v in scenario.start_deg),
        goal_deg=tuple(float(v) for v in scenario.goal_deg),
        collision=collision or scenario.collision,  # type: ignore[arg-type]
        resolution_deg=float(resolution_deg),
        actions=actions,  # type: ignore[arg-type]
        transitions=transitions,  # type: ignore[arg-type]
        p_execute=float(p_execute),
        seed=int(seed),
    )
