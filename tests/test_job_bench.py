"""``twin bench job --run``'s figures on a three-box job: every figure computed, none invented."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.test_job_run import small_job
from twin.bench.job import run_figures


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
