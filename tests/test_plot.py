"""twin plot: real PNGs from real recordings (matplotlib Agg), read back as images."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from planner.obstacles import Box, Cylinder, Sphere
from twin.analysis.plot import plot_all
from twin.bench.record import SyntheticRun, synthetic_info
from twin.recording.reader import load
from twin.recording.recorder import RunRecorder, record_plan

OBSTACLES = (
    Sphere("ball", (0.0, 1800.0, 900.0), 300.0),
    Box("crate", (1500.0, -800.0, -1200.0), (400.0, 500.0, 600.0)),
    Cylinder("post", (-900.0, 900.0, -1000.0), 150.0, 1200.0),
)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("plots")
    out = []
    for i, lag_s in enumerate((0.05, 0.2)):
        info = synthetic_info(OBSTACLES)
        run = SyntheticRun.make(info.robot, 150, obstacles=OBSTACLES, margin_mm=50.0, lag_s=lag_s)
        with RunRecorder(folder / f"r{i}.mcap", info) as rec:
            run.feed(rec, info.robot)
        out.append(folder / f"r{i}.mcap")
    plan = synthetic_info(kind="plan")
    path_deg = np.linspace(plan.start_deg, plan.goal_deg, 9)
    out.append(
        record_plan(
            folder / "plan.mcap", plan, path_deg, np.arange(9.0), plan.robot.forward_deg(path_deg)
        )
    )
    return out


def _image(path: Path) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(path)


def test_every_figure_is_written_and_has_content(recordings: list[Path], tmp_path: Path) -> None:
    paths = plot_all([load(p) for p in recordings], tmp_path / "figs")
    names = sorted(p.name for p in paths)
    assert names == [
        "joints_1.png",
        "joints_2.png",
        "joints_3.png",
        "tracking.png",
        "trajectory_3d.png",
    ]
    for path in paths:
        img = _image(path)
        assert img.shape[0] >= 500 and img.shape[1] >= 800
        assert img[..., :3].std() > 0.05  # not a blank canvas


def test_obstacles_are_drawn_in_red(recordings: list[Path], tmp_path: Path) -> None:
    with_obstacles = plot_all([load(recordings[0])], tmp_path / "with")[0]
    without = plot_all([load(recordings[2])], tmp_path / "without")[0]

    def reddish(path: Path) -> int:
        rgb = _image(path)[..., :3]
        return int(np.sum((rgb[..., 0] > 0.6) & (rgb[..., 1] < 0.45) & (rgb[..., 2] < 0.45)))

    assert reddish(with_obstacles) > 1000
    assert reddish(without) < reddish(with_obstacles) / 10


def test_plot_command(recordings: list[Path], tmp_path: Path, twin_cli) -> None:
    done = twin_cli("plot", str(recordings[0]), str(recordings[1]), "--out", str(tmp_path / "o"))
    assert done.returncode == 0, done.stderr
    listed = [Path(line) for line in done.stdout.split()]
    assert len(listed) == 4 and all(p.is_file() for p in listed)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    bad = twin_cli("plot", str(recordings[0]), "--out", str(blocker))
    assert bad.returncode == 2 and "not a folder" in bad.stderr
