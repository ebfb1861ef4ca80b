"""``twin plan`` and ``twin bench plan`` through the real command line (coarse grids: fast)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner import PlanningProblem
from planner.kinematics import Palletizer
from planner.verify import verify_path
from twin.model.scenario import load_scenario

KEYS = {
    "planner",
    "feasible",
    "reason",
    "states",
    "clusters",
    "planning_time_s",
    "path_cost_mm",
    "steps",
}


@pytest.fixture
def plan_cli(twin_cli, tmp_path):
    """``twin plan`` with its plan-only recording written under tmp_path."""
    counter = iter(range(1000))

    def run(*args: str):
        return twin_cli("plan", *args, "--log", str(tmp_path / f"plan{next(counter)}.mcap"))

    return run


@pytest.mark.parametrize("planner", ["hmdp", "mdp", "astar", "rrtconnect"])
def test_plan_json_and_out_file(plan_cli, tmp_path, planner) -> None:
    out = tmp_path / "path.json"
    res = plan_cli(
        "detour-sphere",
        "--planner",
        planner,
        "--resolution",
        "6",
        "--optimum",
        "--json",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    summary = res.json()
    assert set(summary) >= KEYS and summary["feasible"] is True and summary["planner"] == planner
    assert summary["ratio_to_optimum"] >= 1.0 - 1e-9
    path = np.array(json.loads(out.read_text()))
    scenario = load_scenario("detour-sphere", check_collisions=False)
    assert np.allclose(path[0], scenario.start_deg) and np.allclose(path[-1], scenario.goal_deg)
    assert len(path) == summary["steps"] + 1
    pb = PlanningProblem(
        Palletizer(),
        scenario.obstacles,
        scenario.margin_mm,
        tuple(scenario.start_deg),
        tuple(scenario.goal_deg),
        resolution_deg=6,
    )
    assert verify_path(pb, path).ok


def test_pallet_ik_targets_are_joined_to_the_grid(plan_cli) -> None:
    res = plan_cli("pallet", "--resolution", "5", "--no-optimum", "--json")
    assert res.returncode == 0, res.stderr
    assert res.json()["feasible"] is True


def test_paper_sphere_has_no_whole_arm_path_naming_the_upper_arm(plan_cli) -> None:
    res = plan_cli("paper-sphere", "--resolution", "5")
    assert res.returncode == 3
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "upper_arm" in lines[0] and "sphere" in lines[0]
    assert "Traceback" not in res.stderr


def test_paper_sphere_under_the_end_effector_model_equals_the_free_run(plan_cli) -> None:
    """Point A never comes near the paper's sphere: the grid optimum is the free one."""
    common = ("--collision", "ee", "--resolution", "5", "--json", "--planner", "astar")
    a = plan_cli("paper-sphere", *common)
    b = plan_cli("paper-free", *common)
    assert a.returncode == b.returncode == 0
    assert a.json()["path_cost_mm"] == pytest.approx(b.json()["path_cost_mm"])
    hier = plan_cli("paper-sphere", "--collision", "ee", "--resolution", "5", "--json")
    assert hier.returncode == 0 and hier.json()["feasible"] is True


@pytest.mark.parametrize(
    ("args", "word"),
    [(["--resolution", "0.1"], "--resolution"), (["--p-execute", "0.2"], "--p-execute")],
)
def test_bad_settings_give_one_line_and_exit_2(plan_cli, args, word) -> None:
    res = plan_cli("paper-free", *args)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and word in res.stderr


def test_bench_plan_writes_a_table_and_json(twin_cli, tmp_path) -> None:
    out = tmp_path / "bench.json"
    res = twin_cli(
        "bench",
        "plan",
        "--scenario",
        "paper-free",
        "--scenario",
        "paper-sphere",
        "--planner",
        "hmdp",
        "--repeat",
        "2",
        "--resolution",
        "10",
        "--json",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    rows = {(r["scenario"], r["planner"]): r for r in report["rows"]}
    assert rows[("paper-free", "hmdp")]["verified"] and rows[("paper-free", "hmdp")]["ratio"] >= 1.0
    assert not rows[("paper-sphere", "hmdp")]["feasible"]
    assert rows[("paper-free", "hmdp")]["paper"]["cost"] == 7500
    assert "paper-free" in res.stdout and "hmdp" in res.stdout


def test_bench_plan_on_generated_scenes_reports_per_class(twin_cli, tmp_path) -> None:
    out = tmp_path / "scenes.json"
    res = twin_cli(
        "bench", "plan", "--random", "1", "--walls", "1", "--resolution", "10",
        "--planner", "hmdp", "--plain", "--first-seed", "2", "--json", str(out),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert {r["scene"] for r in report["rows"]} == {"random-2", "wall-2"}
    summary = {(r["class"], r["planner"]): r for r in report["summary"]}
    planners = ("hmdp", "astar", "mdp-label")
    assert set(summary) == {(k, p) for k in ("random", "wall") for p in planners}
    for row in summary.values():
        assert row["scenes"] == 1 and row["agree"] == 1 and row["worst_s"] >= row["median_s"]
        assert row["median_cpu_s"] > 0 and row["median_over_plain"] > 0
    for row in report["rows"]:  # each planner's time over the plain Dijkstra's, same scene
        plain = next(
            r for r in report["rows"] if r["scene"] == row["scene"] and r["planner"] == "mdp-label"
        )
        assert row["over_plain"] == pytest.approx(row["time_s"] / plain["time_s"])
    for (kind, planner), row in summary.items():  # paths the route check shortened
        mine = [r for r in report["rows"] if r["class"] == kind and r["planner"] == planner]
        assert row["shorter"] == sum(r["shorter"] for r in mine)
    assert "random" in res.stdout and "wall" in res.stdout and "/plain" in res.stdout
    assert "shorter" in res.stdout
