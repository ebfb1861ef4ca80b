"""The growing stack as the obstacle of the transfers (the lazy map carried over a growing
scene is tested in test_lazymap.py)."""

from __future__ import annotations

import numpy as np

import planner
from planner.collision import CollisionChecker
from twin.job.cycle import CyclePlanner
from twin.job.layout import placements
from twin.job.load import load_job


def test_fence_detour_transfers_must_climb_over_the_finished_stack() -> None:
    job = load_job("fence-detour")
    plan = placements(job)
    (_, carry), _ = CyclePlanner(job, plan).transfers(plan[0])
    checker = CollisionChecker(carry.robot, carry.obstacles, carry.margin_mm)
    straight = np.linspace(carry.start_deg, carry.goal_deg, 200)
    assert checker.clearance(straight).min() < 0
    assert checker.closest_pair(straight[np.argmin(checker.clearance(straight))])[1] == (
        "finished_stack"
    )
    result = planner.plan(carry, "hmdp")
    assert result.feasible and checker.clearance(result.path_deg).min() >= 0
