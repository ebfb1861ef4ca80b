"""The URDF: generated from the D-H model, valid for independent tools, same frames as D-H."""

from __future__ import annotations

import math
import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import strategies
from hypothesis import given, settings

from planner.kinematics import Palletizer
from twin.model.urdf import generate, urdf_path
from twin.model.world import World

ROBOT = Palletizer()
joint_configs = strategies.joint_configs(ROBOT)


def test_committed_urdf_is_what_the_generator_writes() -> None:
    assert urdf_path().read_text() == generate(ROBOT), "run `twin urdf` and commit the result"


def test_generator_follows_the_description() -> None:
    longer = Palletizer(l3_mm=2500.0)
    root = ET.fromstring(generate(longer))
    tool = root.find("joint[@name='tool_joint']/origin")
    assert tool is not None and float(tool.get("xyz").split()[0]) == pytest.approx(2.5)


def test_joint_limits_read_exactly_as_the_paper() -> None:
    root = ET.parse(urdf_path()).getroot()
    for j, name in enumerate(ROBOT.joint_names):
        limit = root.find(f"joint[@name='{name}']/limit")
        assert limit is not None
        assert math.degrees(float(limit.get("lower"))) == pytest.approx(
            ROBOT.lower_deg[j], abs=1e-9
        )
        assert math.degrees(float(limit.get("upper"))) == pytest.approx(
            ROBOT.upper_deg[j], abs=1e-9
        )
        assert float(limit.get("velocity")) > 0 and float(limit.get("effort")) > 0


def test_every_link_has_plausible_inertia() -> None:
    root = ET.parse(urdf_path()).getroot()
    for link in root.findall("link"):
        inertia = link.find("inertial/inertia")
        mass = link.find("inertial/mass")
        assert inertia is not None and mass is not None, link.get("name")
        ixx, iyy, izz = (float(inertia.get(k)) for k in ("ixx", "iyy", "izz"))
        assert float(mass.get("value")) > 0
        # triangle inequality of principal moments: a physical rigid body
        assert ixx + iyy >= izz and iyy + izz >= ixx and ixx + izz >= iyy


@pytest.mark.skipif(shutil.which("check_urdf") is None, reason="liburdfdom-tools not installed")
def test_check_urdf_accepts_it() -> None:
    proc = subprocess.run(["check_urdf", str(urdf_path())], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "root Link: base_link" in proc.stdout


def test_yourdfpy_loads_it_and_agrees_on_forward_kinematics() -> None:
    yourdfpy = pytest.importorskip("yourdfpy")
    model = yourdfpy.URDF.load(
        str(urdf_path()), load_meshes=False, build_collision_scene_graph=False
    )
    assert model.validate()
    rng = np.random.default_rng(3)
    for q_deg in rng.uniform(ROBOT.lower_deg, ROBOT.upper_deg, size=(50, 3)):
        model.update_cfg(dict(zip(ROBOT.joint_names, np.radians(q_deg), strict=True)))
        ee_m = model.get_transform("tool0", "base_link")[:3, 3]
        np.testing.assert_allclose(ee_m * 1000.0, ROBOT.forward_deg(q_deg), atol=1e-6)


@pytest.fixture(scope="module")
def world():
    with World(ROBOT) as w:
        yield w


@settings(max_examples=1000, deadline=None)
@given(q_deg=joint_configs)
def test_pybullet_link_frames_match_dh_within_0_01_mm(world: World, q_deg: np.ndarray) -> None:
    world.set_joint_positions_deg(q_deg)
    points = ROBOT.link_points(np.radians(q_deg))
    for k, link in enumerate(("link2", "link3", "tool0")):
        position, _ = world.link_pose(link)
        assert np.linalg.norm(position - points[k]) < 0.01, (link, q_deg)
    _, quat = world.link_pose("tool0")
    x, y, z, w = quat
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(rotation, ROBOT.transform(np.radians(q_deg))[:3, :3], atol=1e-6)
