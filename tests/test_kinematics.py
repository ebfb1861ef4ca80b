"""The D-H model: the paper's printed positions, FK consistency and closed-form IK."""

from __future__ import annotations

import numpy as np
import strategies
from hypothesis import given, settings

from planner.kinematics import Palletizer, dh_transform

ROBOT = Palletizer()
joint_configs = strategies.joint_configs(ROBOT)


def test_paper_start_and_target_within_5_mm() -> None:
    start = ROBOT.forward_deg([0, 150, 210])
    target = ROBOT.forward_deg([120, 30, 330])
    assert np.linalg.norm(start - (1100, 0, 750)) < 5.0
    assert np.linalg.norm(target - (-1850, 3200, 750)) < 5.0


def test_link_lengths_derived_from_the_paper() -> None:
    assert abs(ROBOT.l3_mm - ROBOT.l2_mm * np.cos(np.radians(30)) - 1100) < 1e-9
    assert abs(ROBOT.l3_mm + ROBOT.l2_mm * np.cos(np.radians(30)) - 3700) < 1e-9


def test_dh_transform_matches_eq_4() -> None:
    t = dh_transform(ROBOT.dh_table()[0], np.radians(30.0))
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    expected = np.array([[c, 0, s, 0], [s, 0, -c, 0], [0, 1, 0, ROBOT.l1_mm], [0, 0, 0, 1]])
    np.testing.assert_allclose(t, expected, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(joint_configs)
def test_full_transform_agrees_with_eq_8(q_deg: np.ndarray) -> None:
    q = np.radians(q_deg)
    frames = ROBOT.frames(q)
    points = ROBOT.link_points(q)
    np.testing.assert_allclose(frames[..., :3, 3], points, atol=1e-9)
    np.testing.assert_allclose(ROBOT.transform(q)[:3, 3], ROBOT.forward(q), atol=1e-9)
    rotation = ROBOT.transform(q)[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)


def test_forward_is_vectorised() -> None:
    rng = np.random.default_rng(7)
    q = np.radians(rng.uniform(ROBOT.lower_deg, ROBOT.upper_deg, size=(50, 4, 3)))
    batch = ROBOT.forward(q)
    assert batch.shape == (50, 4, 3)
    np.testing.assert_allclose(batch[13, 2], ROBOT.forward(q[13, 2]), atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(joint_configs)
def test_inverse_returns_the_configuration(q_deg: np.ndarray) -> None:
    target = ROBOT.forward_deg(q_deg)
    solutions = ROBOT.inverse(target)
    assert solutions, f"no IK solution for {q_deg}"
    assert any(np.allclose(s, q_deg, atol=1e-6) for s in solutions)
    for s in solutions:
        assert ROBOT.within_limits(s)
        np.testing.assert_allclose(ROBOT.forward_deg(s), target, atol=1e-6)


def test_inverse_rejects_unreachable_points() -> None:
    assert ROBOT.inverse([10000.0, 0.0, 0.0]) == []
    assert ROBOT.inverse([0.0, 0.0, 0.0]) == []  # inside the minimum reach


def test_within_limits_is_inclusive() -> None:
    assert ROBOT.within_limits([0, 150, 210]) and ROBOT.within_limits([120, 30, 330])
    assert not ROBOT.within_limits([120.01, 30, 330])
