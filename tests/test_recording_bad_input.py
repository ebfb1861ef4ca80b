"""Bad input to the recording commands: one line on stderr, a non-zero exit, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from twin.bench.record import SyntheticRun, synthetic_info
from twin.recording.recorder import RunRecorder

REPO = Path(__file__).resolve().parent.parent


def twin(*args: str, cwd: Path = REPO, env: dict[str, str] | None = None):
    """``python -m twin ARGS`` in a subprocess, as a user runs it."""
    done = subprocess.run(
        [sys.executable, "-m", "twin", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
    )
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr
    return done


def one_line(done, code: int, words: str) -> None:
    assert done.returncode == code, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], done.stderr


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "run.mcap"
    info = synthetic_info()
    with RunRecorder(path, info) as rec:
        SyntheticRun.make(info.robot, 30).feed(rec, info.robot)
    return path


def test_commissioning_that_is_a_folder(tmp_path: Path) -> None:
    done = twin("run", "paper-free", "--driver", "modbus", "--host", "127.0.0.1",
                "--commissioning", str(tmp_path), "--log", str(tmp_path / "r.mcap"))  # fmt: skip
    one_line(done, 5, f"commissioning file {tmp_path}: Is a directory")


@pytest.mark.slow
def test_a_full_disk_is_one_line(tmp_path: Path, log: Path) -> None:
    one_line(twin("run", "paper-free", "--log", "/dev/full"), 2, "/dev/full: exists")
    done = twin("run", "paper-free", "--log", "/dev/full", "--force")
    one_line(done, 2, "/dev/full: cannot write the recording: No space left on device")
    one_line(twin("log", "recover", str(log), "/dev/full"), 2, "/dev/full: exists")
    done = twin("log", "recover", str(log), "/dev/full", "--force")
    one_line(done, 2, "/dev/full: cannot write: No space left on device")
    done = twin("plan", "paper-free", "--no-optimum", "--log", "/dev/full", "--force")
    one_line(done, 2, "No space left on device")


@pytest.mark.slow
def test_existing_outputs_are_kept_unless_forced(tmp_path: Path, log: Path) -> None:
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"keep me")
    one_line(twin("log", "recover", str(log), str(out)), 2, f"{out}: exists")
    one_line(twin("run", "paper-free", "--log", str(out)), 2, "--force to overwrite")
    one_line(twin("plan", "paper-free", "--no-optimum", "--log", str(out)), 2, "exists")
    assert out.read_bytes() == b"keep me"
    assert twin("log", "recover", str(log), str(out), "--force").returncode == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_plot_into_a_folder_it_cannot_write(tmp_path: Path, log: Path) -> None:
    if os.geteuid() == 0:  # root writes through permissions; sysfs refuses new files
        folder = Path("/sys")
    else:
        folder = tmp_path / "read-only"
        folder.mkdir()
        folder.chmod(0o555)
    one_line(twin("plot", str(log), "--out", str(folder)), 2, "cannot write the figure")


def test_rrtconnect_without_ompl_says_how_to_install_it(tmp_path: Path) -> None:
    shadow = tmp_path / "site" / "ompl"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'ompl'\")\n")
    env = {"PYTHONPATH": f"{shadow.parent}{os.pathsep}{REPO}"}
    for command in ("plan", "run"):
        done = twin(command, "paper-free", "--planner", "rrtconnect", "--log",
                    str(tmp_path / f"{command}.mcap"), env=env)  # fmt: skip
        one_line(done, 2, "pip install 'palletizer-twin[ompl]'")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "code", "mark", "outcome"),
    [
        (("paper-sphere", "--collision", "ee"), 4, "_STOPPED", "STOPPED"),  # the whole-arm guard
        # no drive answers on that port: the driver fails before anything is planned
        (
            (
                "paper-free",
                "--driver",
                "modbus",
                "--host",
                "127.0.0.1",
                "--port",
                "9",
                "--commissioning",
                "emulator",
                "--arm",
            ),
            5,
            "_FAILED",
            "FAILED",
        ),
    ],
    ids=["safety-stop", "driver-failure"],
)
def test_a_failed_run_is_marked_in_its_name_and_metadata(
    tmp_path: Path, args: tuple[str, ...], code: int, mark: str, outcome: str
) -> None:
    done = twin("run", *args, env={"TWIN_LOGS_DIR": str(tmp_path / "logs")})
    assert done.returncode == code, done.stderr
    (path,) = (tmp_path / "logs").iterdir()
    assert path.stem.endswith(mark), path
    info = twin("log", "info", str(path))
    assert f"outcome {outcome}" in info.stdout
    js = twin("log", "info", str(path), "--json")
    assert js.returncode == 0 and f'"outcome": "{outcome.lower()}"' in js.stdout
