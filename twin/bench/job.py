"""``twin bench job``: per-pick planning time of each planner as the stack grows.

The problems are a job's own transfers (carrying the box to above its place, then back empty
to above the pick), in build order, against the stack as it is before each box. Every planner
runs on the same sequence side by side: the HMDP carrying its lazy collision maps from pick
to pick and starting each transfer from the nearest path it found before
(``planner.growing.GrowingScene``), the HMDP from scratch, Dijkstra (the grid optimum)
and RRTConnect with simplification. A pick's planning time is its two transfers'; path costs
are divided by Dijkstra's on the same problem. ``--run`` then runs the whole job on the sim four
times, each box's cycle planned in a worker while the one before runs or every cycle planned
first, in the order ahead, first, first, ahead (the machine's drift cancels), and times the
cycle's collision check both ways side by side.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Callable
from pathlib import Path

HELP = "per-pick planning time of hmdp (reused / from scratch), dijkstra and rrtconnect on a job"
RUNS = (("hmdp", True), ("hmdp", False), ("astar", False), ("rrtconnect", False))
GOAL_HMDP_MS = 25.0
GOAL_RATIO = 1.05
GOAL_REAL_TIME = 20.0
CHECK_SAMPLES = 2000
PLAN_ORDER = (True, False, False, True)  # --run: ahead, first, first, ahead (drift cancels)
WALKS = 20  # the check's poses: straight joint walks between random poses, in small steps


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", nargs="?", default="eur-4x3", help="job name or file")
    parser.add_argument("--boxes", type=int, default=3, help="picks to plan (default 3)")
    parser.add_argument(
        "--run",
        action="store_true",
        help="also run the whole job on the sim (DIRECT, recorded), planned ahead and planned "
        "first: real-time factors; and the cycle's collision check, merged against pair by "
        "pair, side by side",
    )
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")


def measure(job_name: str, boxes: int) -> dict[str, object]:
    import planner
    from planner.cmap import clear_cache
    from planner.growing import GrowingScene
    from twin.errors import InputError
    from twin.job.cycle import CyclePlanner
    from twin.job.layout import refuse_unbuildable
    from twin.job.load import load_job

    job = load_job(job_name)
    plan = refuse_unbuildable(job).placements
    if not 1 <= boxes <= len(plan):
        raise InputError(f"--boxes {boxes} is outside [1, {len(plan)}]")
    poses = CyclePlanner(job, plan)
    problems = [(p, name, prob) for p in plan[:boxes] for name, prob in poses.transfers(p)]
    scene = GrowingScene()
    rows = []
    for p, name, problem in problems:
        row: dict[str, object] = {"box": p.number, "layer": p.layer, "move": name}
        for method, reusing in RUNS:
            clear_cache()  # each planner builds its own collision maps (cold)
            result = planner.plan(problem, method, scene=scene if reusing else None)
            key = f"{method}_reuse" if reusing else method
            row[f"{key}_ms"] = 1000.0 * result.planning_time_s if result.feasible else None
            row[f"{key}_cost_mm"] = result.path_cost_mm
            if reusing:  # 1: started from a known path; 0: its tube closed; None: none near
                row["warm_start"] = result.stats.get("warm_start")
        rows.append(row)
    figures: dict[str, object] = {"job": job.name, "boxes": boxes, "moves": rows}
    for method, reusing in RUNS:
        key = f"{method}_reuse" if reusing else method
        per_pick = [
            sum(r[f"{key}_ms"] for r in rows if r["box"] == b)  # type: ignore[misc]
            for b in range(1, boxes + 1)
            if all(r[f"{key}_ms"] is not None for r in rows if r["box"] == b)
        ]
        per_move = [r[f"{key}_ms"] for r in rows if r[f"{key}_ms"] is not None]
        figures[key] = {
            "pick_ms_median": statistics.median(per_pick) if per_pick else None,
            "transfer_ms_median": statistics.median(per_move) if per_move else None,
            "pick_ms_max": max(per_pick) if per_pick else None,
            "job_s": sum(per_pick) / 1000.0,
            "solved_picks": len(per_pick),
            "cost_ratio_max": _ratio(rows, key),
        }
    scratch, reused = figures["hmdp"]["job_s"], figures["hmdp_reuse"]["job_s"]  # type: ignore[index]
    figures["reuse_speedup"] = scratch / reused if reused else None
    figures["maps_extended"], figures["maps_built"] = scene.maps.extended, scene.maps.built
    starts = [r["warm_start"] for r in rows]
    figures["warm_starts"] = starts.count(1.0)
    figures["warm_tries"] = len(starts) - starts.count(None)
    return figures


def run_figures(job_name: str, samples: int = CHECK_SAMPLES) -> dict[str, object]:
    """The whole job on the sim (DIRECT, recorded to a scratch file), then the per-cycle
    collision check on its final stack: the merged query (``JobWorld.min_clearance``) and the
    pair-by-pair one it replaced (``World.min_clearance`` over ``JobWorld.clearances``),
    interleaved walk by walk at the same poses (joint walks in small steps, as a run asks),
    carrying the box."""
    import itertools
    import tempfile
    import time

    import numpy as np

    from twin.job.layout import box_obstacle, refuse_unbuildable, stack_before
    from twin.job.load import load_job
    from twin.job.recording import start_job_recording
    from twin.job.run import run_job
    from twin.job.world import JobWorld
    from twin.model.world import World
    from twin.pipeline import RunOptions

    job = load_job(job_name)
    options = RunOptions()
    walls: dict[bool, list[float]] = {True: [], False: []}
    loop_cpu: dict[bool, list[float]] = {True: [], False: []}  # this process: the run loop
    worker_cpu: list[float] = []  # the planning worker's (a child process, waited for)
    with tempfile.TemporaryDirectory() as tmp:
        for k, ahead in enumerate(PLAN_ORDER):  # planned ahead in a worker, or all first
            log = Path(tmp) / f"job-{k}.mcap"
            w0 = _children_cpu_s()
            with start_job_recording(log, job, options, 1) as recorder:
                report = run_job(job, options, sink=recorder, plan_ahead=ahead)
                recorder.set_result(report.summary())
            walls[ahead].append(report.wall_time_s)
            loop_cpu[ahead].append(report.process_cpu_s)
            if ahead:
                worker_cpu.append(_children_cpu_s() - w0)
            if ahead:
                summary = report.summary()
        log_bytes = log.stat().st_size
    ahead_s, first_s = statistics.mean(walls[True]), statistics.mean(walls[False])
    plan = refuse_unbuildable(job).placements
    stack = (*stack_before(job, plan, len(plan)), box_obstacle(job, plan[-1]))  # the last world
    robot = job.robot
    rng = np.random.default_rng(0)
    ends = rng.uniform(robot.lower_deg, robot.upper_deg, (WALKS + 1, 3))
    steps = np.linspace(0.0, 1.0, max(samples // WALKS, 2))[:, None]
    walks = [a + steps * (b - a) for a, b in itertools.pairwise(ends)]
    q = np.radians(np.concatenate(walks))  # poses in a row, as the monitor asks them
    samples = len(q)
    spent = {"merged": 0.0, "pairs": 0.0}
    cpu = dict(spent)  # process time: less shaken by the machine's other work than wall time
    with JobWorld(robot, stack, job.margin_mm) as world:
        world.grip(job.payload)
        for block in np.array_split(np.arange(samples), WALKS):
            for name, ask in (("merged", world.min_clearance), ("pairs", _pairwise(world, World))):
                t0, c0 = time.perf_counter(), time.process_time()
                for k in block:
                    world.set_joint_positions(q[k])
                    ask("body")
                spent[name] += time.perf_counter() - t0
                cpu[name] += time.process_time() - c0
    keys = (
        "boxes_placed", "boxes_total", "job_time_s", "wall_time_s", "preparation_wall_s",
        "waited_for_planner_s", "real_time_factor", "time_over_bound", "picks_per_hour",
        "planning_time_ms_median", "planning_time_ms_max", "max_placement_error_mm",
        "min_clearance_mm", "stopped",
    )  # fmt: skip
    return {
        **{k: summary[k] for k in keys},
        "wall_times_s_planned_ahead": walls[True],
        "wall_times_s_planned_first": walls[False],
        "planned_ahead_real_time_factor": summary["job_time_s"] / ahead_s,  # type: ignore[operator]
        "planned_first_real_time_factor": summary["job_time_s"] / first_s,  # type: ignore[operator]
        "plan_ahead_speedup": first_s / ahead_s,
        "process_cpu_s_planned_ahead": loop_cpu[True],
        "process_cpu_s_planned_first": loop_cpu[False],
        "worker_cpu_s": worker_cpu,
        # simulated time per CPU second of the job's process: the real-time factor it would
        # have on a core of its own (the worker on the other), however loaded the machine is
        "cpu_real_time_factor_planned_ahead": summary["job_time_s"]  # type: ignore[operator]
        / statistics.mean(loop_cpu[True]),
        "cpu_real_time_factor_planned_first": summary["job_time_s"]  # type: ignore[operator]
        / statistics.mean(loop_cpu[False]),
        "recording_bytes": log_bytes,
        "check_samples": samples,
        "check_obstacles": len(stack),
        "check_us_merged": 1e6 * spent["merged"] / samples,
        "check_us_pairs": 1e6 * spent["pairs"] / samples,
        "check_speedup": spent["pairs"] / spent["merged"] if spent["merged"] else None,
        "check_cpu_us_merged": 1e6 * cpu["merged"] / samples,
        "check_cpu_us_pairs": 1e6 * cpu["pairs"] / samples,
        "check_cpu_speedup": cpu["pairs"] / cpu["merged"] if cpu["merged"] else None,
        "goal_real_time_factor": GOAL_REAL_TIME,
    }


def _children_cpu_s() -> float:
    """CPU seconds of this process's finished children (the planning workers)."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _pairwise(world: object, base: type) -> Callable[[str], object]:
    """The closest pair as the plain World finds it: every pair, then the least."""
    return lambda model: base.min_clearance(world, model)  # type: ignore[attr-defined]


def _ratio(rows: list[dict[str, object]], key: str) -> float | None:
    ratios = [
        r[f"{key}_cost_mm"] / r["astar_cost_mm"]  # type: ignore[operator]
        for r in rows
        if r[f"{key}_cost_mm"] is not None and r["astar_cost_mm"]
    ]
    return max(ratios) if ratios else None


def run(args: argparse.Namespace) -> int:
    figures = measure(args.job, args.boxes)
    print(f"job {figures['job']}: {figures['boxes']} picks, 2 transfers each, in build order")
    print(
        f"{'box':>4} {'layer':>5} {'move':>9} {'hmdp reuse':>11} {'hmdp':>8} {'dijkstra':>9}"
        f" {'rrtconnect':>11}  (ms)"
    )
    for r in figures["moves"]:  # type: ignore[attr-defined]
        cells = [_ms(r[f"{k}_ms"]) for k in ("hmdp_reuse", "hmdp", "astar", "rrtconnect")]
        print(
            f"{r['box']:>4} {r['layer']:>5} {r['move']:>9} {cells[0]:>11} {cells[1]:>8}"
            f" {cells[2]:>9} {cells[3]:>11}"
        )
    print()
    print(
        f"{'planner':>12} {'pick median ms':>15} {'pick worst ms':>14}"
        f" {'transfer median ms':>19} {'job s':>7} {'cost / optimum (max)':>21}"
    )
    for key, label in (
        ("hmdp_reuse", "hmdp reuse"),
        ("hmdp", "hmdp"),
        ("astar", "dijkstra"),
        ("rrtconnect", "rrtconnect"),
    ):
        f = figures[key]  # type: ignore[index]
        print(
            f"{label:>12} {_ms(f['pick_ms_median']):>15} {_ms(f['pick_ms_max']):>14}"
            f" {_ms(f['transfer_ms_median']):>19} {f['job_s']:>7.2f}"
            f" {_num(f['cost_ratio_max']):>21}"
        )
    speed = figures["reuse_speedup"]
    print(
        f"reuse speed-up over from scratch: {_num(speed)}× (the lazy maps extended"
        f" {figures['maps_extended']} times, built {figures['maps_built']}: one per robot"
        f" description and stack that only grew; {figures['warm_starts']} of"
        f" {len(figures['moves'])} transfers started from a known path, of"
        f" {figures['warm_tries']} tried); goals: HMDP median ≤ {GOAL_HMDP_MS:g} ms per"
        f" pick (its two transfers), cost ≤ {GOAL_RATIO}× optimum"
    )
    if args.run:
        figures["run"] = run = run_figures(args.job)
        print()
        print(
            f"whole job on the sim (DIRECT, recorded): {run['boxes_placed']}/{run['boxes_total']}"
            f" boxes, {_num(run['job_time_s'])} s of job in {_num(run['wall_time_s'])} s of wall"
            f" time ({_num(run['real_time_factor'])}× real time, goal ≥ {GOAL_REAL_TIME:g}×;"
            f" planning before the first motion {_num(run['preparation_wall_s'])} s, then"
            f" ahead of the motions in a worker, waited for"
            f" {_num(run['waited_for_planner_s'])} s); over 4 runs in the order"
            f" ahead, first, first, ahead: planned ahead"
            f" {_num(run['planned_ahead_real_time_factor'])}×,"
            f" every cycle planned first {_num(run['planned_first_real_time_factor'])}×"
            f" (speed-up of planning ahead {_num(run['plan_ahead_speedup'])}×); per CPU second"
            f" of this process {_num(run['cpu_real_time_factor_planned_ahead'])}× against"
            f" {_num(run['cpu_real_time_factor_planned_first'])}× (the worker's CPU"
            f" {', '.join(_num(c) for c in run['worker_cpu_s'])} s);"
            f" {_num(run['time_over_bound'])}× the joints' lower bound,"
            f" {_num(run['picks_per_hour'])} picks/h"
        )
        print(
            f"cycle collision check on the final stack ({run['check_obstacles']} obstacles,"
            f" carrying): merged {_num(run['check_us_merged'])} µs, pair by pair"
            f" {_num(run['check_us_pairs'])} µs per call ({_num(run['check_speedup'])}×); CPU"
            f" {_num(run['check_cpu_us_merged'])} against {_num(run['check_cpu_us_pairs'])} µs"
            f" ({_num(run['check_cpu_speedup'])}×), the pose's mirroring included"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


def _ms(v: object) -> str:
    return "—" if v is None else f"{v:.1f}"


def _num(v: object) -> str:
    return "—" if v is None else f"{v:.3f}"
