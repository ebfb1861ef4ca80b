"""``twin bench sweep``: sweep throughput with 2 workers against 1, and the engine's overhead.

One bench run measures, one after the other on the same machine:

- the machine's ceiling: a pure-Python CPU-bound loop in 1 process, then in 2 processes side
  by side (its throughput ratio; repeated, median): what 2 workers can give at best here;
- the same sweep (the detour sphere at ``--positions`` places × 4 noise seeds, planned on the
  ``--resolution`` grid, at ``--rate`` Hz: runs of a few seconds) with 1 and 2 workers on each
  ``--engine`` (a local Ray instance, and the plain process pool, the floor), each on a fresh
  engine with warm workers (one BLAS/OpenMP thread each);
- with ``--diagnose``, the process pool's 2 workers again without the one-thread limit, to show
  what thread oversubscription costs.

Throughput: runs per second of sweep wall time after the engine is up and warm (its start is
reported apart). Overhead: that wall time × workers over the sum of the runs' own wall times,
minus 1 (a run's own time is measured inside the worker, from loading the scenario to closing
its MCAP). ``slowdown_side_by_side``: a run's mean wall time with 2 workers over with 1.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from twin.errors import InputError

HELP = "sweep throughput with 2 workers vs 1, the machine's ceiling, the engine's overhead"
GOAL_SPEEDUP = 1.7
GOAL_OVERHEAD = 0.10
CEILING_LOOPS = 6_000_000  # ~0.5 s of pure Python on this machine, alone
CEILING_REPEATS = 3

SPEC = """
name = "bench"
scenario = "detour-sphere"
[base]
resolution_deg = {resolution}
rate_hz = {rate}
servo_noise_deg = 0.01
servo_lag_ms = 20
[vary]
"obstacles.sphere.center_x_mm" = {{ min = 800, max = 1000, steps = {positions} }}
seed = [0, 1, 2, 3]
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.sweep.engine import ENGINES

    parser.add_argument(
        "--engine", choices=ENGINES, action="append", help="engines to measure (default: both)"
    )
    parser.add_argument("--positions", type=int, default=4, help="sphere positions (× 4 seeds)")
    parser.add_argument("--resolution", type=float, default=1.0, help="planning grid (deg)")
    parser.add_argument("--rate", type=float, default=480.0, help="control rate of the runs (Hz)")
    parser.add_argument(
        "--diagnose", action="store_true", help="also 2 pool workers without the thread limit"
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def spin(loops: int) -> float:
    """A CPU-bound pure-Python loop; its own wall time (s)."""
    wall0 = time.perf_counter()
    total = 0
    for k in range(loops):
        total += k & 7
    return time.perf_counter() - wall0


def machine_ceiling(loops: int = CEILING_LOOPS, repeats: int = CEILING_REPEATS) -> dict:
    """Throughput of 2 CPU-bound processes side by side over 1 alone (2.0: two free cores)."""
    context = multiprocessing.get_context("spawn")
    ratios, alone, paired = [], [], []
    with context.Pool(2) as pool:
        pool.map(spin, [1000, 1000])  # both processes up before timing
        for _ in range(repeats):
            one = pool.apply(spin, (loops,))
            two = max(pool.map(spin, [loops, loops], chunksize=1))
            alone.append(one)
            paired.append(two)
            ratios.append(2 * one / two)
    return {
        "what": "pure-Python loop: 2 processes side by side vs 1 alone (throughput ratio)",
        "speedup_2_over_1": statistics.median(ratios),
        "all": ratios,
        "alone_s": alone,
        "side_by_side_s": paired,
    }


def sweep_figures(spec: Any, out: Path, engine: str, workers: int, env: dict | None) -> dict:
    from twin.sweep import run_sweep
    from twin.threads import THREAD_ENV

    done = run_sweep(
        spec, out, engine=engine, workers=workers, worker_env=THREAD_ENV if env is None else env
    )
    busy_s = done.wall_s - done.engine_start_s
    return {
        "finished": done.finished,
        "failures": done.failures,
        "wall_s": done.wall_s,
        "engine_start_s": done.engine_start_s,
        "runs_per_s": done.finished / busy_s,
        "run_wall_sum_s": done.run_wall_s,
        "mean_run_wall_s": done.run_wall_s / max(1, done.finished),
        "overhead": busy_s * workers / done.run_wall_s - 1.0,
        "overhead_with_engine_start": done.wall_s * workers / done.run_wall_s - 1.0,
    }


def compare(one: dict, two: dict) -> dict:
    return {
        "1_worker": one,
        "2_workers": two,
        "speedup_2_over_1": two["runs_per_s"] / one["runs_per_s"],
        "slowdown_side_by_side": two["mean_run_wall_s"] / one["mean_run_wall_s"],
    }


def measure(
    engines: list[str], positions: int, resolution_deg: float, rate_hz: float, diagnose: bool
) -> dict[str, Any]:
    from twin.sweep import load_spec

    figures: dict[str, Any] = {
        "runs": positions * 4,
        "rate_hz": rate_hz,
        "load_before": os.getloadavg(),
        "machine_ceiling": machine_ceiling(),
    }
    with tempfile.TemporaryDirectory(prefix="twin-bench-sweep-") as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(SPEC.format(resolution=resolution_deg, rate=rate_hz, positions=positions))
        spec = load_spec(path)
        for engine in engines:
            one, two = (
                sweep_figures(spec, Path(tmp) / f"{engine}{w}", engine, w, None) for w in (1, 2)
            )
            figures[engine] = compare(one, two)
        if diagnose:
            two = sweep_figures(spec, Path(tmp) / "unlimited", "local", 2, {})
            limited = figures.get("local", {}).get("2_workers")  # None: the pool not measured
            figures["local_2_workers_threads_unlimited"] = two | {
                "slowdown_over_limited_2_workers": None
                if limited is None
                else two["mean_run_wall_s"] / limited["mean_run_wall_s"],
            }
    figures["load_after"] = os.getloadavg()
    figures["goals"] = {"speedup": f">= {GOAL_SPEEDUP}", "overhead": f"<= {GOAL_OVERHEAD}"}
    return figures


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.positions <= 100:
        raise InputError(f"--positions {args.positions}: outside [1, 100]")
    if not 1.0 <= args.rate <= 1000.0:
        raise InputError(f"--rate {args.rate}: outside [1, 1000] Hz")
    engines = list(dict.fromkeys(args.engine or ["ray", "local"]))
    figures = measure(engines, args.positions, args.resolution, args.rate, args.diagnose)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
