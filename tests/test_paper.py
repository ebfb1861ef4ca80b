"""``twin paper`` end to end on a coarse grid: recordings, report, and the paper's two facts."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from twin.paper.experiments import PLAN_CASES, PLANNERS, RUN_SCENARIOS


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory) -> Path:
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("paper")
    proc = subprocess.run(
        [sys.executable, "-m", "twin", "paper", "--out", str(out), "--resolution", "5",
         "--repeats", "1", "--drivers", "sim"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"report written to {out / 'report.md'}" in proc.stdout
    return out


def test_one_recording_per_experiment(report_dir: Path) -> None:
    expected = {f"plan_{c.key}_{p}.mcap" for c in PLAN_CASES for p in PLANNERS}
    runs = {p.name for p in report_dir.glob("run_*.mcap")}
    assert {p.name for p in report_dir.glob("plan_*.mcap")} == expected
    assert {name.rsplit("_", 1)[0] for name in runs} == {f"run_{k}-sim" for k, *_ in RUN_SCENARIOS}
    assert (report_dir / "figure3_free.png").stat().st_size > 10_000
    assert (report_dir / "figure4_obstacle.png").stat().st_size > 10_000


def test_report_states_the_two_facts(report_dir: Path) -> None:
    text = (report_dir / "report.md").read_text()
    blocked = re.search(r"paper's sphere, whole-arm model \| HMDP \| no path .*upper_arm", text)
    assert blocked, "Table 3 must show no path under the whole-arm model, naming the upper arm"
    assert "0 states collide" in text
    assert "path with the sphere is identical to the free one" in text


def test_table4_rows_are_what_twin_replay_computes(report_dir: Path, twin_cli) -> None:
    text = (report_dir / "report.md").read_text()
    rows = [line for line in text.splitlines() if re.match(r"\| \d+ \| .* \| sim \| \d+ \|", line)]
    logs = sorted(report_dir.glob("run_*.mcap"))
    assert len(rows) == len(logs) == len(RUN_SCENARIOS)
    for log in logs:
        replay = twin_cli("replay", str(log), "--json")
        assert replay.returncode in (0, 4), replay.stderr  # 4: a run the guard stopped
        error = replay.json()["final_error_mm"]
        assert any(f"| {error:,.2f} |" in row for row in rows), (log, error, rows)


def test_report_rebuilds_from_the_recordings(report_dir: Path, twin_cli) -> None:
    before = (report_dir / "report.md").read_text()
    result = twin_cli("paper", "--from", str(report_dir))
    assert result.returncode == 0, result.stderr
    after = (report_dir / "report.md").read_text()
    strip = re.compile(r"on \d{4}-\d\d-\d\d \d\d:\d\d UTC")
    assert strip.sub("", before) == strip.sub("", after)


def test_from_an_empty_folder_is_a_clear_error(tmp_path: Path, twin_cli) -> None:
    result = twin_cli("paper", "--from", str(tmp_path))
    assert result.returncode == 2 and "no .mcap recordings" in result.stderr
