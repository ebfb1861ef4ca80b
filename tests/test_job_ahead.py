"""Cycles planned ahead in a worker process (the sim) are the ones planned all first (the
drives), and a job that stops early ends its worker."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from tests.test_job_run import small_job
from twin.job.ahead import PlannedAhead
from twin.job.cycle import BoxCycle, CyclePlanner
from twin.job.layout import refuse_unbuildable


def test_the_worker_plans_the_cycles_that_planning_first_makes(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    plan = refuse_unbuildable(job).placements
    start = np.array([10.0, 120.0, 240.0])  # not above the pick: box 1 starts with a transfer
    first = CyclePlanner(job, plan).job_cycles(plan, start)
    with PlannedAhead(CyclePlanner(job, plan), plan, start, worker=True) as ahead:
        assert ahead._process is not None  # boxes 2 and 3 come from the worker
        ahead_cycles = list(ahead)
    assert ahead._process.returncode is not None  # ended with the job
    assert [c.placement.number for c in ahead_cycles] == [1, 2, 3]
    assert ahead_cycles[0].segments[0].name == "to_pick"
    assert ahead.worker_lost_at is None
    assert_same_cycles(first, ahead_cycles)


def assert_same_cycles(first: list[BoxCycle], got: list[BoxCycle]) -> None:
    for mine, theirs in zip(first, got, strict=True):
        assert [s.name for s in mine.segments] == [s.name for s in theirs.segments]
        assert (mine.grip_after, mine.release_after) == (theirs.grip_after, theirs.release_after)
        for a, b in zip(mine.segments, theirs.segments, strict=True):
            np.testing.assert_array_equal(a.path_deg, b.path_deg)
            np.testing.assert_array_equal(a.trajectory.knots_s, b.trajectory.knots_s)
            np.testing.assert_array_equal(a.trajectory.waypoints_rad, b.trajectory.waypoints_rad)
            assert (a.carrying, a.rest_on, a.speed_scale) == (b.carrying, b.rest_on, b.speed_scale)
    for before, after in itertools.pairwise(got):  # each starts where one ends
        end, start_next = before.segments[-1].path_deg[-1], after.segments[0].path_deg[0]
        np.testing.assert_array_equal(end, start_next)


def test_a_killed_worker_costs_only_time_the_job_plans_the_rest_itself(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    plan = refuse_unbuildable(job).placements
    cycles = CyclePlanner(job, plan)  # a planner of its own: it starts from the paths it knows
    first = CyclePlanner(job, plan).job_cycles(plan, cycles.above_pick_deg)
    with PlannedAhead(cycles, plan, cycles.above_pick_deg, worker=True) as ahead:
        assert ahead._process is not None
        ahead._process.kill()  # as a hostile user or the OOM killer would
        ahead._process.wait()
        got = list(ahead)
    assert ahead.worker_lost_at in (2, 3)  # box 2's cycle may have left before it died
    assert_same_cycles(first, got)


def test_a_job_that_stops_after_its_first_box_ends_the_worker(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    plan = refuse_unbuildable(job).placements
    cycles = CyclePlanner(job, plan)
    with PlannedAhead(cycles, plan, cycles.above_pick_deg, worker=True) as ahead:
        taken = next(iter(ahead))
        process = ahead._process
        assert process is not None and process.poll() is None  # still planning box 2
    assert taken.placement.number == 1
    assert process.returncode is not None


def test_planned_first_needs_no_worker(tmp_path: Path) -> None:
    job = small_job(tmp_path)
    plan = refuse_unbuildable(job).placements
    cycles = CyclePlanner(job, plan)
    with PlannedAhead(cycles, plan, cycles.above_pick_deg, worker=False) as ahead:
        assert ahead._process is None and len(ahead._ready) == 3  # every cycle, before any
        assert [c.placement.number for c in ahead] == [1, 2, 3]
    assert ahead.waited_s == 0.0
