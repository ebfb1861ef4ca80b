"""The job's PyBullet world: its closest pair (every cycle's check) is the closest of all pairs."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.job.layout import placements, stack_before
from twin.job.load import load_job
from twin.job.world import JobWorld

JOB = load_job("eur-4x3")
STACK = stack_before(JOB, placements(JOB), 14)  # a finished layer as one block, and a box on it


@pytest.fixture(scope="module")
def world() -> Iterator[JobWorld]:
    with JobWorld(JOB.robot, STACK, JOB.margin_mm) as w:
        yield w


@settings(max_examples=60, deadline=None)
@given(
    q_deg=st.tuples(st.floats(-170, 170), st.floats(0, 170), st.floats(20, 340)),
    carrying=st.booleans(),
    rest=st.sampled_from([(), ("conveyor",), tuple(o.name for o in STACK[:2])]),
)
def test_the_closest_pair_is_the_minimum_of_every_pair(
    world: JobWorld, q_deg: tuple[float, float, float], carrying: bool, rest: tuple[str, ...]
) -> None:
    robot = JOB.robot
    q = np.clip(np.asarray(q_deg), robot.lower_deg, robot.upper_deg)
    if carrying:
        world.grip(JOB.payload, rest)
    else:
        world.release()
    world.set_joint_positions(np.radians(q))
    pairs = world.clearances("body")
    closest = world.min_clearance("body")
    assert closest is not None
    least = min(c.clearance_mm for c in pairs)
    assert closest.clearance_mm == pytest.approx(least, abs=1e-9)
    named = [
        c.clearance_mm for c in pairs if (c.link, c.obstacle) == (closest.link, closest.obstacle)
    ]
    assert named and named[0] == pytest.approx(closest.clearance_mm, abs=1e-9)
    if not carrying or rest:
        assert all(c.link != "payload" or c.obstacle not in rest for c in pairs)


@pytest.fixture(scope="module")
def grown() -> Iterator[JobWorld]:
    """The same stack, reached by adding boxes one by one and syncing away a stray one."""
    with JobWorld(JOB.robot, STACK[:1], JOB.margin_mm) as w:
        w.add_obstacle(STACK[-1])
        w.min_clearance("body")  # merged once before the stack is complete
        w.sync(STACK[:-2])
        w.min_clearance("body")
        for o in STACK[-2:]:
            w.add_obstacle(o)
        yield w


@settings(max_examples=30, deadline=None)
@given(q_deg=st.tuples(st.floats(-170, 170), st.floats(0, 170), st.floats(20, 340)))
def test_a_grown_world_answers_as_one_built_at_once(
    world: JobWorld, grown: JobWorld, q_deg: tuple[float, float, float]
) -> None:
    q = np.radians(np.clip(np.asarray(q_deg), JOB.robot.lower_deg, JOB.robot.upper_deg))
    answers = []
    for w in (world, grown):
        w.release()
        w.set_joint_positions(q)
        answers.append(w.min_clearance("body"))
    assert {o.name for o in grown.obstacles} == {o.name for o in world.obstacles}
    assert answers[0].clearance_mm == pytest.approx(answers[1].clearance_mm, abs=1e-9)


@settings(max_examples=15, deadline=None)
@given(
    a=st.tuples(st.floats(-170, 170), st.floats(0, 170), st.floats(20, 340)),
    b=st.tuples(st.floats(-170, 170), st.floats(0, 170), st.floats(20, 340)),
    carrying=st.booleans(),
)
def test_walking_in_small_steps_the_closest_pair_stays_exact(
    world: JobWorld,
    a: tuple[float, float, float],
    b: tuple[float, float, float],
    carrying: bool,
) -> None:
    """Consecutive close poses: the first, short-range query answers (or falls back)."""
    lo, hi = JOB.robot.lower_deg, JOB.robot.upper_deg
    qa, qb = np.clip(np.asarray(a), lo, hi), np.clip(np.asarray(b), lo, hi)
    if carrying:
        world.grip(JOB.payload, ("conveyor",))
    else:
        world.release()
    for s in np.linspace(0.0, 1.0, 25):
        world.set_joint_positions(np.radians(qa + s * (qb - qa)))
        closest = world.min_clearance("body")
        assert closest is not None
        least = min(c.clearance_mm for c in world.clearances("body"))
        assert closest.clearance_mm == pytest.approx(least, abs=1e-9)
