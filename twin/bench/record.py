"""``twin bench record``: recording overhead on ``twin run``, and replay read rate.

The overhead runs a scenario as ``twin run`` does (plan, retime, execute on the sim driver)
without and with the recorder, interleaved, and compares the best of each (the runs least
disturbed by other load on the machine), for the whole run and for the control loop alone.
The read rate times ``twin.recording.reader.load`` on a synthetic run; that synthetic run (a smooth
move with a lagging arm) also feeds the recorder tests.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Obstacle, Sphere
from twin.recording.metadata import RunInfo
from twin.recording.recorder import RunRecorder

HELP = "recording overhead as a fraction of run wall time, and replay read rate"

PAPER_START_DEG = (0.0, 150.0, 210.0)
PAPER_GOAL_DEG = (120.0, 30.0, 330.0)
OVERHEAD_GOAL = 0.10
READ_RATE_GOAL = 100_000.0


def synthetic_info(
    obstacles: Sequence[Obstacle] = (), margin_mm: float = 50.0, kind: str = "run"
) -> RunInfo:
    """A RunInfo for the paper's start and goal on the default arm, with its real URDF."""
    from twin.model.urdf import urdf_path

    robot = Palletizer()
    return RunInfo(
        kind=kind,
        scenario="synthetic",
        planner="synthetic",
        robot=robot,
        urdf_text=urdf_path().read_text(),
        start_deg=PAPER_START_DEG,
        goal_deg=PAPER_GOAL_DEG,
        start_mm=robot.forward_deg(PAPER_START_DEG),
        target_mm=robot.forward_deg(PAPER_GOAL_DEG),
        obstacles=tuple(obstacles),
        margin_mm=margin_mm if obstacles else 0.0,
        driver="synthetic",
        planning_time_s=0.05,
        path_cost_mm=6004.0,
        parameters={"dt_s": 0.01, "seed": 0},
    )


@dataclass
class SyntheticRun:
    """A smooth joint move with a lagging arm: what a run loop would hand its sink."""

    t_s: np.ndarray
    commanded_rad: np.ndarray
    measured_rad: np.ndarray
    velocity_rad_s: np.ndarray
    ee_mm: np.ndarray
    tracking_error_mm: np.ndarray
    clearance_mm: np.ndarray
    plan_times_s: np.ndarray
    plan_deg: np.ndarray

    @classmethod
    def make(
        cls,
        robot: Palletizer,
        cycles: int,
        dt_s: float = 0.01,
        obstacles: Sequence[Obstacle] = (),
        margin_mm: float = 0.0,
        lag_s: float = 0.05,
    ) -> SyntheticRun:
        t = np.arange(cycles) * dt_s
        duration = max(t[-1] * 0.8, dt_s)
        start, goal = np.radians(PAPER_START_DEG), np.radians(PAPER_GOAL_DEG)

        def blend(time_s: np.ndarray) -> np.ndarray:
            s = 0.5 - 0.5 * np.cos(np.pi * np.clip(time_s / duration, 0.0, 1.0))
            return start + s[:, None] * (goal - start)

        cmd = blend(t)
        meas = blend(t - lag_s)
        vel = np.gradient(meas, dt_s, axis=0) if cycles > 1 else np.zeros((cycles, 3))
        ee = robot.forward(meas)
        tracking = np.linalg.norm(robot.forward(cmd) - ee, axis=1)
        clearance = np.full(cycles, np.inf)
        for ob in obstacles:
            if isinstance(ob, Sphere):
                d = np.linalg.norm(ee - np.asarray(ob.center_mm), axis=1) - ob.radius_mm
                clearance = np.minimum(clearance, d - margin_mm)
        plan_t = np.linspace(0.0, duration, 25)
        return cls(t, cmd, meas, vel, ee, tracking, clearance, plan_t, np.degrees(blend(plan_t)))

    def feed(self, sink: Any, robot: Palletizer) -> None:
        """Drive a RunSink the way the run loop does: plan, events, every cycle, stop."""
        sink.plan(0.0, self.plan_deg, self.plan_times_s, robot.forward_deg(self.plan_deg))
        sink.event(0.0, "activated", driver="synthetic", armed=False)
        for k in range(len(self.t_s)):
            sink.cycle(
                float(self.t_s[k]),
                self.measured_rad[k],
                self.commanded_rad[k],
                self.velocity_rad_s[k],
                self.ee_mm[k],
                float(self.tracking_error_mm[k]),
                float(self.clearance_mm[k]),
            )
        t_end = float(self.t_s[-1]) if len(self.t_s) else 0.0
        sink.event(t_end, "settled")
        sink.event(t_end, "servo_off")


def _timed_run(scenario: Any, options: Any, log: Path | None) -> tuple[float, float, int]:
    """One ``twin run`` minus its CLI: (whole wall s, loop wall s, cycles); records if ``log``."""
    from twin.pipeline import run_scenario
    from twin.recording.recorder import start_run_recording

    t0 = time.perf_counter()
    if log is None:
        report = run_scenario(scenario, options)
    else:
        with start_run_recording(log, scenario, options) as recorder:
            report = run_scenario(scenario, options, sink=recorder)
    return time.perf_counter() - t0, float(report["wall_time_s"]), int(report["cycles"])


def measure_overhead(
    scenario_name: str, rate_hz: float, repeats: int, folder: Path
) -> dict[str, Any]:
    """``twin run`` (plan, retime, execute on the sim driver) without and with the recorder.

    Two views: the whole run (recorder set-up and close included) and the control loop
    alone (``twin.execution.loop.execute``'s wall time, whose cycles feed the recorder).
    """
    from twin.model.scenario import load_scenario
    from twin.pipeline import RunOptions

    scenario = load_scenario(scenario_name)
    options = RunOptions(rate_hz=rate_hz)
    plain, recorded = [], []
    for i in range(repeats + 1):  # the first pair warms caches and imports, and is dropped
        plain.append(_timed_run(scenario, options, None))
        recorded.append(_timed_run(scenario, options, folder / f"overhead_{i}.mcap"))
    run_without, run_with = min(r[0] for r in plain[1:]), min(r[0] for r in recorded[1:])
    loop_without, loop_with = min(r[1] for r in plain[1:]), min(r[1] for r in recorded[1:])
    cycles = recorded[-1][2]
    run_fraction = (run_with - run_without) / run_with
    return {
        "scenario": scenario_name,
        "rate_hz": rate_hz,
        "cycles": cycles,
        "repeats": repeats,
        "run_wall_without_s": run_without,
        "run_wall_with_s": run_with,
        "overhead_fraction": run_fraction,
        "loop_wall_without_s": loop_without,
        "loop_wall_with_s": loop_with,
        "loop_overhead_fraction": (loop_with - loop_without) / loop_with,
        "loop_cycle_us": loop_without / cycles * 1e6,
        "recorder_cycle_us": (loop_with - loop_without) / cycles * 1e6,
        "goal_fraction": OVERHEAD_GOAL,
        "met": run_fraction <= OVERHEAD_GOAL,
    }


def measure_read_rate(cycles: int, folder: Path) -> dict[str, Any]:
    from twin.recording.reader import load

    info = synthetic_info()
    path = folder / "read_rate.mcap"
    with RunRecorder(path, info) as rec:
        SyntheticRun.make(info.robot, cycles).feed(rec, info.robot)
    t0 = time.perf_counter()
    recording = load(path)
    seconds = time.perf_counter() - t0
    n = len(recording.t_s)
    return {
        "joint_state_messages": n,
        "messages_in_file": sum(recording.counts.values()),
        "file_bytes": path.stat().st_size,
        "load_s": seconds,
        "joint_states_per_s": n / seconds,
        "goal_per_s": READ_RATE_GOAL,
        "met": n / seconds >= READ_RATE_GOAL,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="detour-sphere", help="scenario run for the overhead")
    parser.add_argument("--rate", type=float, default=60.0, help="control rate in Hz (as twin run)")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved repeats (best of)")
    parser.add_argument(
        "--read-cycles", type=int, default=50_000, help="cycles in the file whose load() is timed"
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def run(args: argparse.Namespace) -> int:
    from twin.errors import InputError

    if not 1.0 <= args.rate <= 1000.0 or args.repeats < 1 or args.read_cycles < 10:
        raise InputError("--rate must be in [1, 1000] Hz, --repeats >= 1, --read-cycles >= 10")
    with tempfile.TemporaryDirectory(prefix="twin-bench-record-") as tmp:
        folder = Path(tmp)
        figures = {
            "record": measure_overhead(args.scenario, args.rate, args.repeats, folder),
            "replay": measure_read_rate(args.read_cycles, folder),
        }
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
