"""The newcomer's first hour (issue 9): each friction point found by following the README,
checked as a user meets it."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twin import paths
from twin.errors import ScenarioError
from twin.model.scenario import IK_SNAP_TOL_MM, builtin_names, from_dict, load_scenario

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()


def test_the_readme_says_how_to_get_twin_on_the_path() -> None:
    assert "source .venv/bin/activate" in README and ".venv/bin/twin" in README
    assert (Path(sys.executable).parent / "twin").is_file()  # what bootstrap.sh installs


def test_the_docs_point_inside_the_clone_only() -> None:
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        assert "../shared" not in doc.read_text(), doc
    assert "docs/paper.md" in README


def test_docs_paper_derives_the_link_lengths_the_model_uses() -> None:
    text = (REPO / "docs" / "paper.md").read_text()
    robot = load_scenario("paper-free").robot
    assert f"l2 = 1300 / cos 30° = {robot.l2_mm:.1f} mm" in text
    assert f"l3 = {robot.l3_mm:g} mm" in text and robot.l1_mm == 0 and "l1 = 0" in text
    start, goal = (load_scenario("paper-free").start_mm, load_scenario("paper-free").goal_mm)
    for point in (start, goal):
        assert "(" + ", ".join(f"{v:.1f}" for v in point) + ") mm" in text


def test_the_builtin_descriptions_quote_reachable_points() -> None:
    scenario = load_scenario("paper-free")
    quoted = re.findall(r"\(([-\d.]+), ([-\d.]+), ([-\d.]+)\) mm", scenario.description)
    points = [np.array([float(v) for v in q]) for q in quoted]
    assert len(points) == 2
    for point, exact in zip(points, (scenario.start_mm, scenario.goal_mm), strict=True):
        assert np.allclose(point, np.round(exact, 1))
    pasted = from_dict(
        {"start": {"position_mm": points[0].tolist()}, "goal": {"position_mm": points[1].tolist()}}
    )
    np.testing.assert_allclose(pasted.start_deg, scenario.start_deg, atol=0.01)
    np.testing.assert_allclose(pasted.goal_deg, scenario.goal_deg, atol=0.01)
    for name in builtin_names():  # and every description is quoted by `twin scenarios`
        assert load_scenario(name, check_collisions=False).description


def test_ik_snaps_a_target_just_outside_the_workspace() -> None:
    goal = load_scenario("paper-free").goal_mm
    outward = goal / np.linalg.norm(goal[:2] * [1, 1])  # outwards, in the horizontal plane
    outward[2] = 0.0
    near = from_dict(
        {
            "start": {"joints_deg": [0, 150, 210]},
            "goal": {"position_mm": (goal + 3 * outward).tolist()},
        }
    )
    assert any(
        "3.00 mm outside the reachable workspace" in n and "snapped" in n for n in near.ik_notes
    )
    assert np.linalg.norm(near.goal_mm - goal) < 0.01
    with pytest.raises(ScenarioError, match=rf"more than the {IK_SNAP_TOL_MM:g} mm tolerance"):
        from_dict(
            {
                "start": {"joints_deg": [0, 150, 210]},
                "goal": {"position_mm": (goal + 10 * outward).tolist()},
            }
        )


def test_servo_sim_starts_where_the_scenarios_start(twin_cli) -> None:
    """The default in --help is the built-in start; the conformance suite reads it back."""
    help_text = " ".join(twin_cli("servo-sim", "--help").stdout.split())
    default = re.search(r"default ([\d.,]+), where the built-in scenarios", help_text)
    assert default, help_text
    start = [float(v) for v in default.group(1).split(",")]
    for name in ("paper-free", "paper-sphere", "detour-sphere"):
        np.testing.assert_array_equal(start, load_scenario(name).start_deg)


def test_plan_computes_the_optimum_only_when_asked(twin_cli, tmp_path: Path) -> None:
    args = ("plan", "paper-free", "--resolution", "5", "--json")
    quick = twin_cli(*args, "--log", str(tmp_path / "quick.mcap"))
    assert quick.returncode == 0 and quick.json()["optimum_cost_mm"] is None
    assert quick.stderr == ""  # no progress lines when stderr is not a terminal
    full = twin_cli(*args, "--optimum", "--log", str(tmp_path / "full.mcap"))
    assert full.json()["ratio_to_optimum"] >= 1.0


def test_plan_says_what_it_is_doing_on_a_terminal(tmp_path: Path) -> None:
    """stderr on a real pty: one line per phase, each ending with its time."""
    main, child = pty.openpty()
    argv = [sys.executable, "-m", "twin", "plan", "paper-free", "--resolution", "5", "--optimum"]
    proc = subprocess.run(
        [*argv, "--log", str(tmp_path / "p.mcap")],
        stderr=child,
        stdout=subprocess.PIPE,
        timeout=120,
    )
    os.close(child)
    seen = b""
    while True:
        try:
            chunk = os.read(main, 4096)
        except OSError:  # the child side is closed and drained
            break
        if not chunk:
            break
        seen += chunk
    os.close(main)
    assert proc.returncode == 0
    lines = [line.rsplit("\r\x1b[K", 1)[-1] for line in seen.decode().split("\r\n") if line]
    assert re.fullmatch(
        r"twin plan: planning paper-free with hmdp \(body model\)… done in [\d.]+ s", lines[0]
    )
    assert re.fullmatch(r"twin plan: computing the grid optimum .*… done in [\d.]+ s", lines[1])


def test_logs_go_to_the_checkout_wherever_twin_runs(twin_cli, tmp_path: Path) -> None:
    assert paths.logs_dir() == REPO / "logs"
    out = twin_cli("plan", "paper-free", "--resolution", "10", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    log = Path(out.stdout.split("log ")[-1].strip())
    try:
        assert log.parent == REPO / "logs" and log.is_file()
        assert not (tmp_path / "logs").exists()
    finally:
        log.unlink()


def test_an_installed_package_logs_to_the_user_data_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(paths, "PROJECT_DIR", tmp_path / "site-packages")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert paths.checkout_root() is None
    assert paths.logs_dir() == tmp_path / "data" / "palletizer-twin" / "logs"


def test_run_and_replay_state_the_requirement_in_the_same_words(twin_cli, tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    ran = twin_cli("run", "detour-sphere", "--driver", "mock", "--log", str(log))
    replayed = twin_cli("replay", str(log))
    assert ran.returncode == replayed.returncode == 0, ran.stderr + replayed.stderr

    def requirement(stdout: str) -> str:
        (line,) = [ln for ln in stdout.splitlines() if ln.strip().startswith("requirement")]
        return line.split("requirement", 1)[1].strip()

    assert requirement(ran.stdout) == requirement(replayed.stdout) == "≤ 6 mm: met"


def test_figures_from_the_readme_are_git_ignored() -> None:
    assert "--out figures/" in README
    check = subprocess.run(
        ["git", "check-ignore", "-q", "figures/trajectory_3d.png"], cwd=REPO, check=False
    )
    assert check.returncode == 0


def test_twin_logs_dir_chooses_the_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TWIN_LOGS_DIR", str(tmp_path / "mine"))
    assert paths.logs_dir() == tmp_path / "mine"
