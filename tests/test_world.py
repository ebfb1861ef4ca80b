"""The PyBullet world: clearances against hand-computed geometry, both collision models."""

from __future__ import annotations

import numpy as np
import pytest

from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Sphere
from twin.model.world import World

ROBOT = Palletizer()
PAPER_SPHERE = Sphere("sphere", (0.0, 320.0, 1300.0), 400.0)


def test_upper_arm_on_the_base_axis_hits_the_paper_sphere() -> None:
    """θ2 = 90° puts the upper arm on the z axis, 320 mm from the centre (paper-analysis.md)."""
    with World(ROBOT, [PAPER_SPHERE], margin_mm=50.0) as world:
        world.set_joint_positions_deg([0, 90, 270])
        by_link = {c.link: c.clearance_mm for c in world.clearances()}
        expected = 320.0 - 400.0 - ROBOT.upper_arm_radius_mm - 50.0
        assert by_link["upper_arm"] == pytest.approx(expected, abs=0.01)
        assert world.in_collision("body")
        assert not world.in_collision("ee")


def test_end_effector_model_is_the_distance_of_point_a() -> None:
    with World(ROBOT, [PAPER_SPHERE], margin_mm=50.0) as world:
        q = [40.0, 100.0, 280.0]
        world.set_joint_positions_deg(q)
        (c,) = world.clearances("ee")
        a = ROBOT.forward_deg(q)
        expected = np.linalg.norm(a - PAPER_SPHERE.center_mm) - 400.0 - 50.0
        assert c.link == "end_effector" and c.clearance_mm == pytest.approx(expected, abs=0.01)


def test_box_and_cylinder_clearances_are_exact() -> None:
    box = Box("box", (1100.0, 0.0, 1200.0), (400.0, 400.0, 200.0))  # bottom face at z = 1100
    post = Cylinder("post", (1100.0, 600.0, 750.0), 50.0, 1000.0)  # side 550 mm from the x axis
    with World(ROBOT, [box, post], margin_mm=10.0) as world:
        world.set_joint_positions_deg([0, 150, 210])  # A at (1100, 0, 750.6), forearm level
        by_pair = {(c.link, c.obstacle): c.clearance_mm for c in world.clearances()}
        z_a = ROBOT.forward_deg([0, 150, 210])[2]
        assert by_pair[("end_effector", "box")] == pytest.approx(1100 - z_a - 120 - 10, abs=0.01)
        assert by_pair[("forearm", "box")] == pytest.approx(1100 - z_a - 80 - 10, abs=0.01)
        assert by_pair[("end_effector", "post")] == pytest.approx(550 - 120 - 10, abs=0.01)


def test_worlds_are_independent() -> None:
    with World(ROBOT, [PAPER_SPHERE], 50.0) as a, World(ROBOT) as b:
        assert a.client._client != b.client._client
        a.set_joint_positions_deg([10, 40, 300])
        b.set_joint_positions_deg([100, 140, 220])
        np.testing.assert_allclose(np.degrees(a.joint_positions()), [10, 40, 300], atol=1e-9)
        np.testing.assert_allclose(
            b.ee_position_mm(), ROBOT.forward_deg([100, 140, 220]), atol=1e-3
        )
        assert b.clearances() == [] and b.min_clearance() is None and not b.in_collision()


def test_closed_world_refuses_queries() -> None:
    world = World(ROBOT)
    world.close()
    world.close()  # idempotent
    with pytest.raises(Exception, match=r"[Nn]ot connected"):
        world.set_joint_positions_deg([0, 90, 270])
