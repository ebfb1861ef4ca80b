"""``twin plan SCENARIO``: plan a path with one planner, print its figures, optionally save it.

Path cost is the end effector's path length in mm; with ``--optimum`` the ratio divides it by
the grid optimum (Dijkstra on the same grid, moves and collision model; seconds on the 1° grid).
The work is ``twin.pipeline.plan`` and ``log_plan``; this module parses, calls and prints.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from twin.cli.output import add_json_flag, print_json
from twin.errors import EXIT_NO_PATH, EXIT_NOT_FOUND, InputError
from twin.model.planning import ACTION_SETS, TRANSITION_MODELS
from twin.pipeline import MOVE_CHECKS, PLANNERS

HELP = "plan a joint path for a scenario (hmdp, mdp, astar or rrtconnect) and print its figures"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="built-in scenario name or path to a scenario TOML")
    parser.add_argument("--planner", choices=PLANNERS, default="hmdp")
    parser.add_argument(
        "--collision", choices=("body", "ee"), help="collision model (default: the scenario's)"
    )
    parser.add_argument("--resolution", type=float, default=1.0, metavar="DEG", help="grid step")
    parser.add_argument("--actions", choices=ACTION_SETS, default="combined26", help="action set")
    parser.add_argument("--transitions", choices=TRANSITION_MODELS, default="deterministic")
    parser.add_argument(
        "--p-execute", type=float, default=0.9, help="stochastic model: P(move executes fully)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (rrtconnect)")
    parser.add_argument(
        "--optimum",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also run Dijkstra for the ratio to the grid optimum (default: no; seconds)",
    )
    parser.add_argument(
        "--move-check",
        choices=MOVE_CHECKS,
        default="conservative",
        help="grid moves: the conservative certificate, or also bisect the moves it rejects",
    )
    parser.add_argument(
        "--time-limit", type=float, default=2.0, metavar="S", help="rrtconnect's time limit"
    )
    parser.add_argument("--out", metavar="PATH.json", help="write the path: [[θ1, θ2, θ3], ...] °")
    parser.add_argument(
        "--log",
        type=Path,
        metavar="PATH",
        help="plan-only recording (default <logs>/<UTC time>_<scenario>_<planner>_plan.mcap)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from twin.cli.output import Progress
    from twin.model.scenario import load_scenario
    from twin.pipeline import PlanOptions, log_plan, plan, plan_summary

    options = PlanOptions(
        planner=args.planner,
        collision=args.collision,
        resolution_deg=args.resolution,
        actions=args.actions,
        transitions=args.transitions,
        p_execute=args.p_execute,
        seed=args.seed,
        optimum=args.optimum,
        move_check=args.move_check,
        rrt_time_limit_s=args.time_limit,
    )
    scenario = load_scenario(args.scenario, check_collisions=False)  # plan checks, per model
    progress = Progress("plan")
    try:
        result = plan(scenario, options, progress=progress)
    finally:
        progress.done()
    summary = plan_summary(scenario, result, options)
    if args.out and result.feasible:
        _write_path(Path(args.out), result.path_deg.tolist())
    summary["log"] = str(log_plan(scenario, result, options, args.log, force=args.force))
    if args.json:
        print_json(summary)
    else:
        _print_text(summary)
    if not result.feasible:
        print(f"twin plan: {result.reason}", file=sys.stderr)
        return EXIT_NO_PATH if result.proven else EXIT_NOT_FOUND
    return 0


def _write_path(path: Path, rows: list[list[float]]) -> None:
    try:
        path.write_text(json.dumps(rows) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--out {path}: cannot write: {exc}") from None


def _print_text(s: dict[str, object]) -> None:
    print(
        f"scenario {s['scenario']}  planner {s['planner']}  collision {s['collision']}"
        f"  resolution {s['resolution_deg']:g}°"
    )
    print(
        f"states {s['states']:,}  clusters {s['clusters']:,}"
        f"  cluster sequence {len(s['cluster_sequence'])}"  # type: ignore[arg-type]
    )
    print(f"planning time {float(s['planning_time_s']) * 1e3:.1f} ms")  # type: ignore[arg-type]
    if s["feasible"]:
        line = f"path cost {s['path_cost_mm']:,.1f} mm in {s['steps']} steps"
        if s["ratio_to_optimum"] is not None:
            line += f"  ({s['ratio_to_optimum']:.3f} × grid optimum {s['optimum_cost_mm']:,.1f} mm)"
        print(line)
    else:
        print("no path")
    print(f"log {s['log']}")
