"""No planner's answer claims more than it proved: timeouts, and the conservative move check."""

from __future__ import annotations

from dataclasses import replace

import pytest

from planner import PlanningProblem, plan
from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.verify import verify_path
from twin.errors import EXIT_NO_PATH, EXIT_NOT_FOUND

# Found by the HMDP/Dijkstra property test: on the 10° grid the move certificate rejects every
# crossing of this sphere's neighbourhood, though bisecting the same moves finds them clear.
LOW_SPHERE = (Sphere("sphere0", (0.0, 378.0, 0.0), 100.0),)


def low_sphere_problem(**kw) -> PlanningProblem:
    return PlanningProblem(
        Palletizer(), LOW_SPHERE, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=10.0, **kw
    )


@pytest.mark.parametrize("method", ["astar", "hmdp"])
def test_conservative_no_path_says_so_and_the_dense_check_finds_the_path(method) -> None:
    conservative = plan(low_sphere_problem(), method)
    assert not conservative.feasible and conservative.proven is False
    assert "conservative move check" in conservative.reason and "dense" in conservative.reason
    dense_pb = low_sphere_problem(move_check="dense")
    dense = plan(dense_pb, method)
    assert dense.feasible, dense.reason
    assert verify_path(dense_pb, dense.path_deg).ok


def test_a_proven_no_path_is_marked_proven() -> None:
    paper_sphere = (Sphere("sphere", (0.0, 320.0, 1300.0), 400.0),)
    pb = PlanningProblem(
        Palletizer(), paper_sphere, 50.0, (0, 150, 210), (120, 30, 330), resolution_deg=6.0
    )
    for method in ("astar", "hmdp"):
        result = plan(pb, method)
        assert not result.feasible and result.proven is True
        assert result.blocking == ("upper_arm", "sphere")


def test_rrtconnect_timeout_is_not_a_proof() -> None:
    pb = replace(low_sphere_problem(), obstacles=(Sphere("sphere", (0.0, 320.0, 1300.0), 400.0),))
    result = plan(replace(pb, rrt_time_limit_s=0.2), "rrtconnect")
    assert not result.feasible and result.proven is False
    assert result.reason.startswith("no path found in 0.2 s")
    assert "does not prove" in result.reason


def test_plan_cli_exit_codes_tell_not_found_from_proven(twin_cli, tmp_path) -> None:
    log = str(tmp_path / "p.mcap")
    timeout = twin_cli(
        "plan",
        "paper-sphere",
        "--planner",
        "rrtconnect",
        "--time-limit",
        "0.2",
        "--log",
        log,
        "--force",
    )
    assert timeout.returncode == EXIT_NOT_FOUND, timeout.stderr
    assert "no path found in 0.2 s" in timeout.stderr
    proven = twin_cli("plan", "paper-sphere", "--resolution", "6", "--log", log, "--force")
    assert proven.returncode == EXIT_NO_PATH
    assert len(proven.stderr.strip().splitlines()) == 1 and "upper_arm" in proven.stderr
    scene = tmp_path / "low.toml"
    scene.write_text(
        'name = "low"\ncollision = "body"\nmargin_mm = 50\n[start]\njoints_deg = [0, 150, 210]\n'
        '[goal]\njoints_deg = [120, 30, 330]\n[[obstacles]]\ntype = "sphere"\n'
        'name = "sphere0"\ncenter_mm = [0, 378, 0]\nradius_mm = 100\n',
        encoding="utf-8",
    )
    common = (str(scene), "--resolution", "10", "--planner", "astar", "--log", log, "--force")
    conservative = twin_cli("plan", *common)
    assert conservative.returncode == EXIT_NOT_FOUND and "--move-check dense" in conservative.stderr
    dense = twin_cli("plan", *common, "--move-check", "dense", "--json")
    assert dense.returncode == 0, dense.stderr
    assert dense.json()["feasible"] is True
