"""``twin job`` as a process: the check, a refused job (exit 2, one line per box), bad options."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EUR = Path(__file__).resolve().parent.parent / "twin" / "jobs" / "eur-4x3.toml"


def twin(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twin.cli.app", *args], capture_output=True, text=True, timeout=120
    )


def test_check_reports_a_buildable_job() -> None:
    out = twin("job", "eur-4x3", "--check")
    assert out.returncode == 0, out.stderr
    assert "eur-4x3: 36 boxes in 3 layers can be built" in out.stdout


@pytest.mark.slow
def test_an_unbuildable_job_is_refused_naming_each_box(tmp_path: Path) -> None:
    text = EUR.read_text().replace("rows = 4", "rows = 5")  # 5 × 240 mm rows on 1200 mm
    bad = tmp_path / "crowded.toml"
    bad.write_text(text)
    out = twin("job", str(bad), "--check")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert lines and all(str(bad) in line for line in lines)
    assert any("(layer 1, index" in line and "margin 20 mm" in line for line in lines)
    assert "Traceback" not in out.stderr


@pytest.mark.slow
def test_bad_options_are_one_line_errors(tmp_path: Path) -> None:
    out = twin("job", "eur-4x3", "--from-box", "99")
    assert out.returncode == 2 and "--from-box 99 is outside [1, 36]" in out.stderr
    out = twin("job", "eur-4x3", "--rate", "0")
    assert out.returncode == 2 and "--rate 0.0 Hz outside [1, 1000] (RunOptions.rate_hz)" in (
        out.stderr
    )
    out = twin("job", "no-such-job")
    assert out.returncode == 2 and "not a built-in job (built-in: eur-4x3, fence-detour)" in (
        out.stderr
    )
    assert "Traceback" not in out.stderr


def test_an_existing_log_is_kept_unless_forced(tmp_path: Path) -> None:
    log = tmp_path / "job.mcap"
    log.write_bytes(b"kept")
    out = twin("job", "eur-4x3", "--from-box", "36", "--log", str(log))
    assert out.returncode == 2 and f"{log}: exists; give another name, or --force" in out.stderr
    assert log.read_bytes() == b"kept" and "Traceback" not in out.stderr
