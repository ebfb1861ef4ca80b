"""Scenario → planning problem: the one place the twin turns a scenario into planner input.

``check_plan_settings`` holds the planning settings' allowed values, used by
``problem_from_scenario`` and by ``twin.pipeline.PlanOptions`` (so the API and the CLI agree).
"""

from __future__ import annotations

from planner.problem import PlanningProblem
from twin.errors import check_choice, check_range
from twin.model.scenario import COLLISION_MODELS, Scenario

RESOLUTION_RANGE_DEG = (0.5, 30.0)
P_EXECUTE_RANGE = (0.5, 1.0)
ACTION_SETS = ("combined26", "table2")
TRANSITION_MODELS = ("deterministic", "stochastic")


def check_plan_settings(
    *,
    collision: str | None,
    resolution_deg: float,
    actions: str,
    transitions: str,
    p_execute: float,
    owner: str = "PlanOptions",
) -> None:
    """InputError naming the flag and the field of the first setting out of its range."""
    if collision is not None:
        check_choice(collision, COLLISION_MODELS, flag="collision", field=f"{owner}.collision")
    check_range(
        resolution_deg,
        *RESOLUTION_RANGE_DEG,
        flag="resolution",
        field=f"{owner}.resolution_deg",
        unit="deg",
    )
    check_choice(actions, ACTION_SETS, flag="actions", field=f"{owner}.actions")
    check_choice(transitions, TRANSITION_MODELS, flag="transitions", field=f"{owner}.transitions")
    check_range(p_execute, *P_EXECUTE_RANGE, flag="p-execute", field=f"{owner}.p_execute")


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
    check_plan_settings(
        collision=collision,
        resolution_deg=resolution_deg,
        actions=actions,
        transitions=transitions,
        p_execute=p_execute,
        owner="problem_from_scenario",
    )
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
