"""What a recording says about itself: the run's description, its metadata records, its name.

``palletizer.run`` (written first) holds ``run_metadata(info, ...)``: the task, the robot, the
time base, tool versions. ``palletizer.result`` (written at close) holds the run's result and
its ``outcome``; a file without it was never closed (a killed run: ``twin log recover``).
``palletizer.recovery`` (written by recovery) says what a recovered file lost. MCAP metadata
is str → str: strings stay, everything else is JSON (non-finite numbers become null).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import platform
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner.kinematics import Palletizer
from planner.obstacles import Obstacle
from twin.errors import RecordingError
from twin.jsonable import to_jsonable
from twin.paths import logs_dir

FORMAT = "palletizer-twin recording 1"
RUN_METADATA = "palletizer.run"
RESULT_METADATA = "palletizer.result"
RECOVERY_METADATA = "palletizer.recovery"

# The ``outcome`` of a closed recording, and the mark a default file name gets for each one
# that is not a success (``…_STOPPED.mcap``).
COMPLETED, STOPPED, FAILED, NO_PATH = "completed", "stopped", "failed", "no path"
OUTCOME_MARKS = {STOPPED: "STOPPED", FAILED: "FAILED", NO_PATH: "FAILED"}

TIME_BASES = {
    "sim": "log_time = publish_time = header.stamp = epoch_ns + simulated run time t_s "
    "(epoch_ns: the wall clock when the recording started)",
    "wall": "log_time = publish_time = header.stamp = the wall clock when the recorder received "
    "the sample (the driver's read just returned); epoch_ns: the wall clock when the recording "
    "started, so log_time - epoch_ns is the time since then",
}


@dataclass
class RunInfo:
    """What a recording needs to be replayed alone: the robot, the task and how it was run."""

    kind: str  # "run" or "plan"
    scenario: str
    planner: str
    robot: Palletizer
    urdf_text: str
    start_deg: Sequence[float]
    goal_deg: Sequence[float]
    start_mm: Sequence[float]
    target_mm: Sequence[float]
    obstacles: tuple[Obstacle, ...] = ()
    margin_mm: float = 0.0
    collision: str = "body"
    driver: str | None = None
    planning_time_s: float | None = None
    path_cost_mm: float | None = None
    scenario_file: str | None = None
    scenario_text: str | None = None
    # planner settings, profile, seed, dt_s...
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def has_obstacles(self) -> bool:
        return bool(self.obstacles)

    @classmethod
    def from_scenario(
        cls,
        scenario: Any,
        *,
        kind: str,
        planner: str,
        driver: str | None = None,
        collision: str | None = None,
        planning_time_s: float | None = None,
        path_cost_mm: float | None = None,
        **parameters: Any,
    ) -> RunInfo:
        """Fill from a ``twin.model.scenario.Scenario``."""
        from twin.model.urdf import urdf_path

        return cls(
            kind=kind,
            scenario=scenario.name,
            planner=planner,
            robot=scenario.robot,
            urdf_text=urdf_path().read_text(),
            start_deg=scenario.start_deg,
            goal_deg=scenario.goal_deg,
            start_mm=scenario.start_mm,
            target_mm=scenario.goal_mm,
            obstacles=tuple(scenario.obstacles),
            margin_mm=float(scenario.margin_mm),
            collision=collision or scenario.collision,
            driver=driver,
            planning_time_s=planning_time_s,
            path_cost_mm=path_cost_mm,
            scenario_file=str(scenario.path),
            scenario_text=scenario.text,
            parameters=parameters,
        )


def log_path(requested: Path | str | None, *name_parts: str | None, force: bool = False) -> Path:
    """``requested`` (refused if a folder, or if it exists and not ``force``), or a free
    ``<logs>/<UTC time>_<parts>.mcap`` (``twin.paths.logs_dir``)."""
    if requested is not None:
        path = Path(requested)
        if path.is_dir():
            raise RecordingError(f"{path}: is a folder; give a file name such as run.mcap")
        if path.exists() and not force:
            raise RecordingError(f"{path}: exists; give another name, or --force to overwrite it")
        return path
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    safe = [re.sub(r"[^A-Za-z0-9_-]+", "-", p) for p in name_parts if p]
    return free_name(logs_dir() / ("_".join([stamp, *safe]) + ".mcap"))


def free_name(path: Path) -> Path:
    """``path``, or ``<stem>-1<suffix>``, ``-2``… whichever does not exist yet."""
    out, n = path, 1
    while out.exists():
        out, n = path.with_name(f"{path.stem}-{n}{path.suffix}"), n + 1
    return out


def marked_name(path: Path, outcome: str) -> Path:
    """Where a default-named recording goes at close: ``…_STOPPED.mcap`` etc., or unchanged."""
    mark = OUTCOME_MARKS.get(outcome)
    return path if mark is None else free_name(path.with_name(f"{path.stem}_{mark}{path.suffix}"))


def obstacle_to_dict(ob: Obstacle) -> dict[str, Any]:
    return {"type": type(ob).__name__.lower(), **dataclasses.asdict(ob)}


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("palletizer-twin", "numpy", "mcap", "rosbags", "pybullet", "pymodbus"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def _git_sha() -> str:
    """The checkout's commit, read from .git (no subprocess in a control program); "" if none.

    A worktree's ``.git`` is a file naming its git folder, whose refs live in the common one."""
    git = Path(__file__).resolve().parents[2] / ".git"
    try:
        if git.is_file():
            git = (git.parent / git.read_text().strip().removeprefix("gitdir: ")).resolve()
        common = git
        if (git / "commondir").is_file():
            common = (git / (git / "commondir").read_text().strip()).resolve()
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head.removeprefix("ref: ")
        for folder in (git, common):
            if (folder / ref).is_file():
                return (folder / ref).read_text().strip()
        for line in (common / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except OSError:
        pass
    return ""


def metadata_strings(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: strings stay, everything else is JSON (no NaN: null)."""
    return {
        k: v if isinstance(v, str) else json.dumps(to_jsonable(v), allow_nan=False, default=str)
        for k, v in values.items()
        if v is not None
    }


def decode_metadata(values: Mapping[str, str]) -> dict[str, Any]:
    """The inverse of ``metadata_strings``: JSON where it parses, the string otherwise."""
    out: dict[str, Any] = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


def run_metadata(
    info: RunInfo, epoch_ns: int, time_base: str, extra: Mapping[str, Any] = ()
) -> dict[str, str]:
    """The ``palletizer.run`` record."""
    fields = {
        "format": FORMAT,
        "kind": info.kind,
        "scenario": info.scenario,
        "scenario_file": info.scenario_file,
        "planner": info.planner,
        "driver": info.driver,
        "start_deg": list(info.start_deg),
        "goal_deg": list(info.goal_deg),
        "start_mm": list(info.start_mm),
        "target_mm": list(info.target_mm),
        "planning_time_s": info.planning_time_s,
        "path_cost_mm": info.path_cost_mm,
        "has_obstacles": info.has_obstacles,
        "obstacles": [obstacle_to_dict(o) for o in info.obstacles],
        "margin_mm": info.margin_mm,
        "collision": info.collision,
        "robot": dataclasses.asdict(info.robot),
        "joint_names": list(info.robot.joint_names),
        "epoch_ns": str(epoch_ns),
        "time_base": time_base,
        "time_base_rule": TIME_BASES[time_base],
        "units": "messages SI (m, rad); metadata mm and deg as named",
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(epoch_ns / 1e9)),
        "urdf_sha256": hashlib.sha256(info.urdf_text.encode()).hexdigest(),
        "git_sha": _git_sha(),
        "versions": _versions(),
        **info.parameters,
        **dict(extra),
    }
    return metadata_strings(fields)
