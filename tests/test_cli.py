"""The foundation's command line, run as a user runs it (subprocess, real files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twin.model.urdf import generate

PAPER_START_MM = (1100.0, 0.0, 750.0)
PAPER_GOAL_MM = (-1850.0, 3200.0, 750.0)


@pytest.mark.parametrize("scenario", ["paper-free", "paper-sphere"])
def test_check_json_gives_the_papers_positions(twin_cli, scenario: str) -> None:
    result = twin_cli("check", scenario, "--json")
    assert result.returncode == 0, result.stderr
    report = result.json()
    assert np.linalg.norm(np.subtract(report["start_mm"], PAPER_START_MM)) < 5.0
    assert np.linalg.norm(np.subtract(report["goal_mm"], PAPER_GOAL_MM)) < 5.0
    assert report["start_deg"] == [0.0, 150.0, 210.0] and report["goal_deg"] == [120.0, 30.0, 330.0]
    assert report["collision"] == {"start": False, "goal": False}


def test_check_text_shows_robot_and_clearances(twin_cli) -> None:
    result = twin_cli("check", "paper-sphere", "--collision", "ee")
    assert result.returncode == 0, result.stderr
    assert "l2 = 1501.11 mm" in result.stdout and "θ2 ∈ [30, 150]°" in result.stdout
    assert "end_effector" in result.stdout and "model      ee" in result.stdout


def test_check_of_a_scenario_in_collision_exits_non_zero(twin_cli, tmp_path: Path) -> None:
    path = tmp_path / "blocked.toml"
    path.write_text(
        "[start]\njoints_deg = [0, 150, 210]\n[goal]\njoints_deg = [120, 30, 330]\n"
        '[[obstacles]]\ntype = "sphere"\nname = "ball"\n'
        "center_mm = [1100, 0, 750]\nradius_mm = 50\n"
    )
    result = twin_cli("check", str(path), "--json")
    assert result.returncode == 1
    assert result.json()["collision"]["start"] is True


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("check", "nowhere"), "nowhere: no such scenario file, and not a built-in scenario"),
        (("check", "{bad}"), "not valid TOML"),
    ],
)
def test_user_mistakes_give_one_line_and_exit_2(twin_cli, tmp_path: Path, args, expected) -> None:
    if args[1] == "{bad}":
        bad = tmp_path / "bad.toml"
        bad.write_text("[start\n")
        args = (args[0], str(bad))
    result = twin_cli(*args)
    assert result.returncode == 2
    assert expected in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_scenarios_lists_the_builtins(twin_cli) -> None:
    result = twin_cli("scenarios", "--json")
    assert result.returncode == 0
    names = {row["name"] for row in result.json()}
    assert {"paper-free", "paper-sphere", "detour-sphere", "pallet"} <= names


def test_urdf_command_writes_the_generated_file(twin_cli, tmp_path: Path) -> None:
    out = tmp_path / "robot.urdf"
    result = twin_cli("urdf", "--out", str(out))
    assert result.returncode == 0 and out.read_text() == generate()


def test_every_command_has_help(twin_cli) -> None:
    from twin.cli.app import COMMANDS

    top = twin_cli("--help")
    assert top.returncode == 0
    for name in COMMANDS:
        assert name in top.stdout
        assert twin_cli(name, "--help").returncode == 0
