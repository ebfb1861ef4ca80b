"""``twin bench job --run``'s figures on a three-box job: every figure computed, none invented."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest

from tests.test_job_run import small_job
from twin.bench.job import measure, run_figures


@pytest.mark.slow
def test_the_run_figures_come_from_a_real_run_and_both_checks(tmp_path: Path) -> None:
    small_job(tmp_path)
    figures = run_figures(str(tmp_path / "three.toml"), samples=40)
    assert figures["boxes_placed"] == figures["boxes_total"] == 3 and figures["stopped"] is None
    assert figures["max_placement_error_mm"] < 2.0
    assert figures["recording_bytes"] > 0
    assert 0.0 < figures["preparation_wall_s"] < figures["wall_time_s"]
    assert figures["real_time_factor"] == pytest.approx(
        figures["job_time_s"] / figures["wall_time_s"]
    )
    ahead, first = figures["wall_times_s_planned_ahead"], figures["wall_times_s_planned_first"]
    assert len(ahead) == len(first) == 2  # ahead, first, first, ahead
    assert figures["plan_ahead_speedup"] == pytest.approx(sum(first) / sum(ahead))
    assert figures["wall_time_s"] == ahead[-1]  # the figures are the last run planned ahead
    cpu = figures["process_cpu_s_planned_ahead"]
    assert len(cpu) == 2 and all(c > 0 for c in cpu) and len(figures["worker_cpu_s"]) == 2
    assert all(c > 0 for c in figures["worker_cpu_s"])  # boxes 2 and 3 were planned there
    assert figures["cpu_real_time_factor_planned_ahead"] == pytest.approx(
        figures["job_time_s"] / (sum(cpu) / 2)
    )
    assert figures["check_us_merged"] > 0 and figures["check_us_pairs"] > 0
    assert figures["check_speedup"] == pytest.approx(
        figures["check_us_pairs"] / figures["check_us_merged"]
    )
    assert figures["check_cpu_speedup"] == pytest.approx(
        figures["check_cpu_us_pairs"] / figures["check_cpu_us_merged"]
    )


@pytest.mark.slow
def test_the_planning_figures_come_from_each_planners_own_runs(tmp_path: Path) -> None:
    small_job(tmp_path)
    figures = measure(str(tmp_path / "three.toml"), 3)
    rows = figures["moves"]
    assert [(r["box"], r["move"]) for r in rows] == [
        (b, m) for b in (1, 2, 3) for m in ("transfer", "return")
    ]
    for key in ("hmdp_reuse", "hmdp", "astar", "rrtconnect"):
        picks = [sum(r[f"{key}_ms"] for r in rows if r["box"] == b) for b in (1, 2, 3)]
        f = figures[key]
        assert f["pick_ms_median"] == pytest.approx(statistics.median(picks))
        assert f["pick_ms_max"] == pytest.approx(max(picks))
        assert f["job_s"] == pytest.approx(sum(picks) / 1000.0)
        ratios = [r[f"{key}_cost_mm"] / r["astar_cost_mm"] for r in rows]
        assert f["cost_ratio_max"] == pytest.approx(max(ratios))
    assert figures["astar"]["cost_ratio_max"] == 1.0
    assert figures["hmdp_reuse"]["cost_ratio_max"] <= 1.05
    starts = [r["warm_start"] for r in rows]
    assert starts[0] is None  # box 1's transfer: nothing known yet
    assert starts[1] == 1.0  # its return: the transfer's path, run backwards without the box
    assert all(s in (0.0, 1.0) for s in starts[2:])  # then both kinds are known and near
    assert (figures["warm_starts"], figures["warm_tries"]) == (starts.count(1.0), 5)
    assert figures["warm_starts"] >= 1
    assert figures["reuse_speedup"] == pytest.approx(
        figures["hmdp"]["job_s"] / figures["hmdp_reuse"]["job_s"]
    )
