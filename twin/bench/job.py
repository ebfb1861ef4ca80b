"""``twin bench job``: per-pick planning time of each planner as the stack grows.

The problems are a job's own transfers (carrying the box to above its place, then back empty
to above the pick), in build order, against the stack as it is before each box. Every planner
runs on the same sequence side by side: the HMDP reusing its clearances from pick to pick
(``twin.job.reuse``), the HMDP from scratch, Dijkstra (the grid optimum) and RRTConnect with
simplification. A pick's planning time is its two transfers'; path costs are divided by
Dijkstra's on the same problem.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

HELP = "per-pick planning time of hmdp (reused / from scratch), dijkstra and rrtconnect on a job"
RUNS = (("hmdp", True), ("hmdp", False), ("astar", False), ("rrtconnect", False))
GOAL_HMDP_MS = 25.0
GOAL_RATIO = 1.05


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", nargs="?", default="eur-4x3", help="job name or file")
    parser.add_argument("--boxes", type=int, default=3, help="picks to plan (default 3)")
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")


def measure(job_name: str, boxes: int) -> dict[str, object]:
    import planner
    from planner.cmap import clear_cache
    from twin.errors import InputError
    from twin.job.cycle import CyclePlanner
    from twin.job.layout import refuse_unbuildable
    from twin.job.load import load_job
    from twin.job.reuse import Reuse

    job = load_job(job_name)
    plan = refuse_unbuildable(job).placements
    if not 1 <= boxes <= len(plan):
        raise InputError(f"--boxes {boxes} is outside [1, {len(plan)}]")
    poses = CyclePlanner(job, plan, reuse=False)
    problems = [(p, name, prob) for p in plan[:boxes] for name, prob in poses.transfers(p)]
    reuse = Reuse(job.margin_mm)
    rows = []
    for p, name, problem in problems:
        row: dict[str, object] = {"box": p.number, "layer": p.layer, "move": name}
        for method, reusing in RUNS:
            checker = reuse.checker(problem.robot, problem.obstacles) if reusing else None
            clear_cache()  # each planner builds its own collision maps (cold)
            result = planner.plan(problem, method, checker)
            key = f"{method}_reuse" if reusing else method
            row[f"{key}_ms"] = 1000.0 * result.planning_time_s if result.feasible else None
            row[f"{key}_cost_mm"] = result.path_cost_mm
        rows.append(row)
    figures: dict[str, object] = {"job": job.name, "boxes": boxes, "moves": rows}
    for method, reusing in RUNS:
        key = f"{method}_reuse" if reusing else method
        per_pick = [
            sum(r[f"{key}_ms"] for r in rows if r["box"] == b)  # type: ignore[misc]
            for b in range(1, boxes + 1)
            if all(r[f"{key}_ms"] is not None for r in rows if r["box"] == b)
        ]
        figures[key] = {
            "pick_ms_median": statistics.median(per_pick) if per_pick else None,
            "pick_ms_max": max(per_pick) if per_pick else None,
            "job_s": sum(per_pick) / 1000.0,
            "solved_picks": len(per_pick),
            "cost_ratio_max": _ratio(rows, key),
        }
    scratch, reused = figures["hmdp"]["job_s"], figures["hmdp_reuse"]["job_s"]  # type: ignore[index]
    figures["reuse_speedup"] = scratch / reused if reused else None
    figures["cache_hit_rate"] = reuse.hit_rate
    return figures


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
        f"{'planner':>12} {'pick median ms':>15} {'pick worst ms':>14} {'job s':>7}"
        f" {'cost / optimum (max)':>21}"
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
            f" {f['job_s']:>7.2f} {_num(f['cost_ratio_max']):>21}"
        )
    speed = figures["reuse_speedup"]
    print(
        f"reuse speed-up over from scratch: {_num(speed)}× (clearance cache hit rate"
        f" {_num(figures['cache_hit_rate'])}); goals: HMDP median ≤ {GOAL_HMDP_MS:g} ms per"
        f" transfer, cost ≤ {GOAL_RATIO}× optimum"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    return 0


def _ms(v: object) -> str:
    return "—" if v is None else f"{v:.1f}"


def _num(v: object) -> str:
    return "—" if v is None else f"{v:.3f}"
