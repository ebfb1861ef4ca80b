"""``twin bench segments``: path-exact execution over the bus, figures from real runs.

For each scenario (paper-free, detour-sphere, and ``corner-sphere.toml`` beside this module,
whose sphere across the straight joint-space line keeps a corner, by default) and each link
(RTU at 38400 and 115200 baud on a socat pty pair paced by ``twin servo-sim`` at 11 bits a
byte, and TCP on loopback), ``twin run --driver modbus`` is run as its own process against
``twin servo-sim`` in segment mode (and, for comparison, in stream mode), with a real
recording. Beside them the sim runs the same scenario (its default, streaming the blended
trajectory, and segment mode's trajectory: the fewest certified straight segments, at rest at
each waypoint). Figures, all at the end effector:

- ``path_deviation_mm``: distance of each recorded pose from the trajectory's joint-space
  polyline (its waypoints), mapped through the kinematics: the largest over the run;
- ``true_path_deviation_mm``: the same for the emulated arm's own positions (all axes at one
  instant, ``servo-sim --trace``), what the arm really did between the twin's samples;
- ``final_error_mm``; ``swept_collisions``: cycles whose swept check (the motion since the
  previous sample) came inside an obstacle's margin, with ``swept_min_clearance_mm``;
- ``motion_time_s`` (the run's duration) and ``motion_time_vs_sim``: its ratio to the sim's
  run of the *same* timed trajectory (segment mode's: the drives' per-segment synchronised
  trapezoids, at rest at every waypoint; ``twin run --mode segment`` on the sim), like with
  like; beside it ``motion_time_vs_blended_sim``, the ratio to the sim's default run of the
  blended plan, which does not stop at the waypoints (nothing hidden: that is what the stops
  cost);
- ``waypoints`` and ``ee_path_length_mm``: the trajectory's waypoints and the end effector's
  path length along its straight joint-space segments (segment mode's fewest-stop chain is
  quicker but need not be as short for the end effector as the plan: the figure says);
- the loop's rate and the driver's computed bus plan (the line it printed at start).
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from planner.kinematics import Palletizer

HELP = "segment mode over RTU (paced pty) and TCP: path deviation, final error, motion time"

# a sphere across the straight joint-space line from start to goal: segment mode keeps a corner
CORNER_SCENARIO = Path(__file__).with_name("corner-sphere.toml")
SCENARIOS = ("paper-free", "detour-sphere", str(CORNER_SCENARIO))
BAUDS = (38400, 115200)
POLYLINE_STEP_DEG = 0.02


def polyline_deg(waypoints_deg: np.ndarray, step_deg: float = POLYLINE_STEP_DEG) -> np.ndarray:
    """Points along the straight joint-space segments, no joint moving more than ``step_deg``."""
    pieces = [waypoints_deg[:1]]
    for a, b in itertools.pairwise(waypoints_deg):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step_deg)))
        pieces.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    return np.vstack(pieces)


def path_deviation_mm(
    robot: Palletizer, waypoints_deg: np.ndarray, poses_deg: np.ndarray
) -> np.ndarray:
    """Per pose: the end effector's distance from the end-effector image of the polyline."""
    path_mm = robot.forward_deg(polyline_deg(np.asarray(waypoints_deg, dtype=float)))
    poses_mm = robot.forward_deg(np.atleast_2d(poses_deg))
    out = np.empty(len(poses_mm))
    for k, p in enumerate(poses_mm):
        out[k] = float(np.min(np.linalg.norm(path_mm - p, axis=1)))
    return out


def twin_run(scenario: str, *args: str) -> tuple[dict[str, Any], str]:
    """``twin run SCENARIO --json ARGS`` as a process: its report and its stderr."""
    done = subprocess.run(
        [sys.executable, "-m", "twin", "run", scenario, "--json", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if done.returncode not in (0, 4):
        raise RuntimeError(f"twin run {scenario} {' '.join(args)}: {done.stderr.strip()}")
    return json.loads(done.stdout), done.stderr


def figures_of(report: dict[str, Any], trace: Path | None) -> dict[str, Any]:
    from twin.recording.reader import load

    recording = load(report["log"])
    waypoints = np.asarray(report["waypoints_deg"], dtype=float)
    deviation = path_deviation_mm(recording.robot, waypoints, np.degrees(recording.measured_rad))
    clearance = np.asarray(recording.clearance_mm, dtype=float)
    ee_path_mm = recording.robot.forward_deg(polyline_deg(waypoints))
    out: dict[str, Any] = {
        "path_deviation_mm": float(np.max(deviation)),
        "waypoints": len(waypoints),
        "ee_path_length_mm": float(np.sum(np.linalg.norm(np.diff(ee_path_mm, axis=0), axis=1))),
        "final_error_mm": report["final_error_mm"],
        "swept_collisions": int(np.sum(clearance < 0.0)),
        "swept_min_clearance_mm": report["min_clearance_mm"],
        "motion_time_s": report["duration_s"],
        "trajectory_duration_s": report["trajectory_duration_s"],
        "max_time_lag_mm": report["max_tracking_error_mm"],
        "cycles": report["cycles"],
        "rate_hz": report["rate_hz"],
        "mode": report["mode"],
        "link": report["link"],
        "stopped": report["stopped"],
    }
    if trace is not None and trace.exists():
        data = np.loadtxt(trace, delimiter=",", skiprows=1, ndmin=2)
        true = path_deviation_mm(recording.robot, waypoints, data[:, 1:])
        out["true_path_deviation_mm"] = float(np.max(true))
        out["true_samples"] = len(data)
    return out


def run_links(
    scenario: str, folder: Path, modes: tuple[str, ...], extra: tuple[str, ...] = ()
) -> dict[str, Any]:
    from twin.bench.bus import paced_commissioning, servo_sim, socat_pair

    start = "0,150,210"
    commissioning = str(paced_commissioning(folder))
    name = Path(scenario).stem  # a built-in's name, or a scenario file's
    out: dict[str, Any] = {}
    for mode in modes:
        for baud in BAUDS:
            trace = folder / f"{name}-{mode}-{baud}.csv"
            log = folder / f"{name}-{mode}-{baud}.mcap"
            with socat_pair(folder) as (server_end, client_end):
                sim_args = ["--serial", server_end, "--baud", str(baud), "--parity", "N"]
                sim_args += ["--stopbits", "2", "--start-deg", start, "--trace", str(trace)]
                with servo_sim(folder, *sim_args) as sim:
                    report, _ = twin_run(
                        scenario,
                        *("--driver", "modbus", "--serial", client_end, "--baud", str(baud)),
                        *("--parity", "N", "--stopbits", "2", "--commissioning", commissioning),
                        *("--arm", "--mode", mode, "--log", str(log)),
                        *extra,
                    )
                    sim.stop()
            out[f"rtu_{baud}_{mode}"] = figures_of(report, trace)
        trace = folder / f"{name}-{mode}-tcp.csv"
        log = folder / f"{name}-{mode}-tcp.mcap"
        with servo_sim(folder, "--start-deg", start, "--trace", str(trace)) as sim:
            report, _ = twin_run(
                scenario,
                *("--driver", "modbus", "--host", "127.0.0.1", "--port", str(sim.port)),
                *("--commissioning", commissioning, "--arm", "--mode", mode, "--log", str(log)),
                *extra,
            )
            sim.stop()
        out[f"tcp_{mode}"] = figures_of(report, trace)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", action="append", help="scenario (repeatable)")
    parser.add_argument(
        "--with-stream", action="store_true", help="also run stream mode on each link"
    )
    parser.add_argument(
        "--max-lengthening",
        type=float,
        metavar="FRACTION",
        help="passed to every twin run (default: twin run's, 0.01; inf: the quickest path)",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def run(args: argparse.Namespace) -> int:
    from twin.errors import InputError

    if shutil.which("socat") is None:
        raise InputError("twin bench segments needs socat (apt-get install socat)")
    modes = ("segment", "stream") if args.with_stream else ("segment",)
    ml = args.max_lengthening
    if ml is not None:
        from twin.pipeline import RunOptions

        RunOptions(max_lengthening=ml)  # checks the range as twin run does (InputError)
    extra = () if ml is None else ("--max-lengthening", str(ml))
    figures: dict[str, Any] = {
        "bench": "segments",
        "max_lengthening": "0.01 (default)" if ml is None else str(ml),
        "scenarios": {},
    }
    with tempfile.TemporaryDirectory(prefix="bench-segments-") as tmp:
        folder = Path(tmp)
        for scenario in args.scenario or SCENARIOS:
            sims = {}
            for mode in ("stream", "segment"):
                log = folder / f"{Path(scenario).stem}-sim-{mode}.mcap"
                report, _ = twin_run(scenario, "--mode", mode, "--log", str(log), *extra)
                sims[f"sim_{mode}"] = figures_of(report, None)
            links = run_links(scenario, folder, modes, extra)
            for result in links.values():
                motion_s = result["motion_time_s"]
                result["motion_time_vs_sim"] = motion_s / sims["sim_segment"]["motion_time_s"]
                result["motion_time_vs_blended_sim"] = (
                    motion_s / sims["sim_stream"]["motion_time_s"]
                )
            plans = {
                "blended_plan_s": sims["sim_stream"]["trajectory_duration_s"],
                "segment_plan_s": sims["sim_segment"]["trajectory_duration_s"],
            }
            figures["scenarios"][Path(scenario).stem] = {**plans, **sims, **links}
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
