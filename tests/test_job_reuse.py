"""Clearances reused across a growing stack: the same answers as computing them afresh."""

from __future__ import annotations

import numpy as np

import planner
from planner.collision import CollisionChecker
from twin.job.cycle import CyclePlanner, carrier
from twin.job.layout import placements, stack_before
from twin.job.load import load_job
from twin.job.reuse import Reuse


def test_reused_clearances_equal_fresh_ones_as_the_stack_grows() -> None:
    job = load_job("eur-4x3")
    plan = placements(job)
    reuse = Reuse(job.margin_mm)
    rng = np.random.default_rng(0)
    q = np.round(rng.uniform([0, 30, 210], [120, 150, 330], size=(500, 3)) * 2) / 2
    q = np.vstack([q, q[:50] + 0.0001])  # off the cache's lattice: computed, never stored
    for number in (1, 2, 3, 12, 13, 14):  # 13: layer 1 becomes one block
        obstacles = stack_before(job, plan, number)
        for robot in (job.robot, carrier(job)):
            fresh = CollisionChecker(robot, obstacles, job.margin_mm).pair_clearances(q)
            reused = reuse.checker(robot, obstacles).pair_clearances(q)
            np.testing.assert_array_equal(reused, fresh)
    assert reuse.hit_rate is not None and reuse.hit_rate > 0.3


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
