"""verify_path: a good path passes, and each rule rejects the path that breaks it."""

from __future__ import annotations

import numpy as np
import pytest

from planner import PlanningProblem, plan
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.verify import verify_path

ROBOT = Palletizer()
START, GOAL = (0.0, 150.0, 210.0), (120.0, 30.0, 330.0)


def diagonal(step_deg: float) -> np.ndarray:
    n = round(120 / step_deg)
    return np.array(START) + np.linspace(0, 1, n + 1)[:, None] * (np.array(GOAL) - START)


def failures(pb: PlanningProblem, path: np.ndarray) -> list[str]:
    return [f.split(":")[0] for f in verify_path(pb, path).failures]


def test_a_planned_path_passes() -> None:
    pb = PlanningProblem(
        ROBOT, (Sphere("s", (901, 631, 750), 200),), 50, START, GOAL, resolution_deg=10
    )
    result = plan(pb, "astar")
    assert result.feasible and verify_path(pb, result.path_deg).ok


@pytest.mark.parametrize(
    "path", [np.zeros((0, 3)), np.zeros((3, 2)), np.array([START, (np.nan, 0, 0), GOAL])]
)
def test_shape(path) -> None:
    pb = PlanningProblem(ROBOT, (), 50, START, GOAL, resolution_deg=10)
    assert failures(pb, path) == ["shape"]


def test_limits_step_start_and_goal() -> None:
    pb = PlanningProblem(ROBOT, (), 50, START, GOAL, resolution_deg=10)
    good = diagonal(10)
    outside = good.copy()
    outside[3, 0] = -5.0
    assert "limits" in failures(pb, outside)
    assert failures(pb, good[::2]) == ["step"]
    assert failures(pb, good[1:]) == ["start"]
    assert failures(pb, good[:-1]) == ["goal"]


def test_state_collision_on_the_paper_sphere() -> None:
    pb = PlanningProblem(ROBOT, (Sphere("sphere", (0, 320, 1300), 400),), 50, START, GOAL)
    assert "state_collision" in failures(pb, diagonal(1))


def test_move_collision_between_two_clear_states() -> None:
    qa = np.array(START)
    qb = qa + np.array([0.0, 0.0, 10.0])
    mid = ROBOT.forward_deg((qa + qb) / 2)
    thin = Sphere("thin", tuple(mid), 10.0)
    pb = PlanningProblem(ROBOT, (thin,), 0.0, START, tuple(qb), collision="ee", resolution_deg=10)
    assert failures(pb, np.array([qa, qb])) == ["move_collision"]
