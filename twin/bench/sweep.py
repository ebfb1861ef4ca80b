"""``twin bench sweep``: sweep throughput with 2 workers against 1, and the engine's overhead.

The same sweep (the detour sphere at ``--positions`` places × 4 noise seeds, planned on the
``--resolution`` grid) runs with 1 worker and then with 2, each on its own fresh engine (a
local Ray instance of that many CPUs by default). Throughput is runs per second of sweep
wall time after the engine is up; the engine start is reported apart. Overhead: sweep wall
time × workers over the sum of the runs' own wall times (1.0 = none; a run's own time is
measured inside the worker, from loading the scenario to closing its MCAP).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from twin.errors import InputError

HELP = "sweep throughput with 2 workers vs 1, and the engine's per-run overhead"
GOAL_SPEEDUP = 1.7
GOAL_OVERHEAD = 0.10

SPEC = """
name = "bench"
scenario = "detour-sphere"
[base]
resolution_deg = {resolution}
servo_noise_deg = 0.01
servo_lag_ms = 20
[vary]
"obstacles.sphere.center_x_mm" = {{ min = 800, max = 1000, steps = {positions} }}
seed = [0, 1, 2, 3]
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.sweep.engine import ENGINES

    parser.add_argument("--engine", choices=ENGINES, default="ray", help="default ray")
    parser.add_argument("--positions", type=int, default=4, help="sphere positions (× 4 seeds)")
    parser.add_argument("--resolution", type=float, default=1.0, help="planning grid (deg)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def measure(engine: str, positions: int, resolution_deg: float) -> dict[str, Any]:
    from twin.sweep import load_spec, run_sweep

    figures: dict[str, Any] = {"engine": engine, "runs": positions * 4}
    with tempfile.TemporaryDirectory(prefix="twin-bench-sweep-") as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(SPEC.format(resolution=resolution_deg, positions=positions))
        spec = load_spec(path)
        for workers in (1, 2):
            out = run_sweep(spec, Path(tmp) / f"w{workers}", engine=engine, workers=workers)
            busy_s = out.wall_s - out.engine_start_s
            figures[f"{workers}_worker{'s' if workers > 1 else ''}"] = {
                "finished": out.finished,
                "failures": out.failures,
                "wall_s": out.wall_s,
                "engine_start_s": out.engine_start_s,
                "runs_per_s": out.finished / busy_s,
                "run_wall_sum_s": out.run_wall_s,
                "mean_run_wall_s": out.run_wall_s / max(1, out.finished),
                "overhead": busy_s * workers / out.run_wall_s - 1.0,
                "overhead_with_engine_start": out.wall_s * workers / out.run_wall_s - 1.0,
            }
    one, two = figures["1_worker"], figures["2_workers"]
    figures["speedup_2_over_1"] = two["runs_per_s"] / one["runs_per_s"]
    figures["goals"] = {"speedup": f">= {GOAL_SPEEDUP}", "overhead": f"<= {GOAL_OVERHEAD}"}
    return figures


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.positions <= 100:
        raise InputError(f"--positions {args.positions}: outside [1, 100]")
    figures = measure(args.engine, args.positions, args.resolution)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
