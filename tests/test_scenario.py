"""Scenario files: the built-ins load, user files work, broken files get one clear line each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.errors import InputError, exit_code
from twin.model.scenario import builtin_names, load_scenario

VALID = """
name = "mine"
description = "a user's scenario"
margin_mm = 25

[start]
joints_deg = [0, 150, 210]

[goal]
position_mm = [-1850, 3204.29, 750.56]

[[obstacles]]
type = "box"
name = "crate"
center_mm = [0, -2500, -1000]
size_mm = [500, 500, 500]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_builtins_load_and_are_collision_free() -> None:
    assert set(builtin_names()) >= {"paper-free", "paper-sphere", "detour-sphere", "pallet"}
    for name in builtin_names():
        scenario = load_scenario(name)
        assert scenario.description and scenario.robot.within_limits(scenario.goal_deg)


def test_user_file_with_a_goal_in_mm(tmp_path: Path) -> None:
    scenario = load_scenario(str(write(tmp_path, VALID)))
    assert scenario.name == "mine" and scenario.margin_mm == 25
    np.testing.assert_allclose(scenario.goal_deg, [120, 30, 330], atol=1e-3)
    assert any("inverse kinematics" in note for note in scenario.ik_notes)


BROKEN = {
    "unknown top-level key": ("margin_mm = 25", "margin_mm = 25\nspeed = 3", "speed: unknown key"),
    "wrong type": (
        "margin_mm = 25",
        'margin_mm = "wide"',
        "margin_mm: must be a number in [0, 1000]",
    ),
    "margin out of range": (
        "margin_mm = 25",
        "margin_mm = -5",
        "margin_mm: -5 is outside the allowed range [0, 1000]",
    ),
    "joint out of range": (
        "[0, 150, 210]",
        "[0, 170, 210]",
        "start.joints_deg[1]: 170° is outside joint 2's range [30, 150]°",
    ),
    "unreachable goal": (
        "[-1850, 3204.29, 750.56]",
        "[9000, 0, 0]",
        "goal.position_mm: [9000.0, 0.0, 0.0] mm is out of reach",
    ),
    "both pose kinds": (
        "joints_deg = [0, 150, 210]",
        "joints_deg = [0, 150, 210]\nposition_mm = [1, 2, 3]",
        "start: give exactly one of",
    ),
    "unknown obstacle type": (
        'type = "box"',
        'type = "cone"',
        "obstacles[0].type: must be one of sphere, box, cylinder",
    ),
    "unknown obstacle key": (
        'name = "crate"',
        'name = "crate"\ncolour = "red"',
        "obstacles[0].colour: unknown key",
    ),
    "negative size": (
        "[500, 500, 500]",
        "[500, -1, 500]",
        "obstacles[0].size_mm[1]: -1 is outside the allowed range",
    ),
    "missing field": ("size_mm = [500, 500, 500]", "", "obstacles[0].size_mm: missing"),
    "start in collision": (
        "center_mm = [0, -2500, -1000]",
        "center_mm = [1100, 0, 750]",
        "start: in collision under the body model: end_effector is",
    ),
    "not TOML": ("[start]", "[start", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_file_names_file_field_and_range(tmp_path: Path, case: str) -> None:
    old, new, expected = BROKEN[case]
    assert old in VALID
    path = write(tmp_path, VALID.replace(old, new, 1))
    with pytest.raises(InputError) as info:
        load_scenario(str(path))
    message = str(info.value)
    assert str(path) in message and expected in message, message
    assert exit_code(info.value) == 2


def test_every_problem_is_reported_on_its_own_line(tmp_path: Path) -> None:
    text = VALID.replace("margin_mm = 25", "margin_mm = 5000\nspeed = 1").replace(
        "[0, 150, 210]", "[0, 150]"
    )
    with pytest.raises(InputError) as info:
        load_scenario(str(write(tmp_path, text)))
    lines = str(info.value).splitlines()
    assert len(lines) == 3 and all(line.startswith(str(tmp_path)) for line in lines)


def test_unknown_name_lists_the_builtins() -> None:
    with pytest.raises(InputError, match=r"not a built-in scenario.*paper-free"):
        load_scenario("no-such-scenario")
