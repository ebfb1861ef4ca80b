"""``twin plan SCENARIO``: plan a path with one planner, print its figures, optionally save it.

Path cost is the end effector's path length in mm; the ratio divides it by the grid optimum
(Dijkstra on the same grid, moves and collision model), computed unless ``--no-optimum``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from twin.cli.output import add_json_flag, print_json
from twin.errors import EXIT_NO_PATH, EXIT_NOT_FOUND, InputError

HELP = "plan a joint path for a scenario (hmdp, mdp, astar or rrtconnect) and print its figures"
PLANNERS = ("hmdp", "mdp", "mdp-label", "astar", "rrtconnect")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="built-in scenario name or path to a scenario TOML")
    parser.add_argument("--planner", choices=PLANNERS, default="hmdp")
    parser.add_argument(
        "--collision", choices=("body", "ee"), help="collision model (default: the scenario's)"
    )
    parser.add_argument("--resolution", type=float, default=1.0, metavar="DEG", help="grid step")
    parser.add_argument(
        "--actions", choices=("combined26", "table2"), default="combined26", help="action set"
    )
    parser.add_argument(
        "--transitions", choices=("deterministic", "stochastic"), default="deterministic"
    )
    parser.add_argument(
        "--p-execute", type=float, default=0.9, help="stochastic model: P(move executes fully)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (rrtconnect)")
    parser.add_argument(
        "--move-check",
        choices=("conservative", "dense"),
        default="conservative",
        help="grid moves: the conservative certificate, or also bisect the moves it rejects",
    )
    parser.add_argument(
        "--time-limit", type=float, default=2.0, metavar="S", help="rrtconnect's time limit"
    )
    parser.add_argument(
        "--no-optimum", action="store_true", help="skip the Dijkstra run for the optimum ratio"
    )
    parser.add_argument("--out", metavar="PATH.json", help="write the path: [[θ1, θ2, θ3], ...] °")
    parser.add_argument(
        "--log",
        type=Path,
        metavar="PATH",
        help="plan-only recording (default logs/<UTC time>_<scenario>_<planner>_plan.mcap)",
    )
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from planner.api import plan, with_optimum
    from twin.model.planning import problem_from_scenario
    from twin.model.scenario import check_start_goal_clear, load_scenario
    from twin.recording.recorder import record_planned_path

    if args.time_limit <= 0:
        raise InputError(f"--time-limit: {args.time_limit:g} s must be > 0")
    scenario = load_scenario(args.scenario, check_collisions=False)
    problem = problem_from_scenario(
        scenario,
        collision=args.collision,
        resolution_deg=args.resolution,
        actions=args.actions,
        transitions=args.transitions,
        p_execute=args.p_execute,
        seed=args.seed,
    )
    problem = replace(problem, move_check=args.move_check, rrt_time_limit_s=args.time_limit)
    check_start_goal_clear(scenario, problem.collision)
    result = plan(problem, args.planner)
    if result.feasible and not args.no_optimum:
        reference = result if args.planner == "astar" else plan(problem, "astar")
        result = with_optimum(result, reference)
    summary = {"scenario": scenario.name, "collision": problem.collision, **result.summary()}
    if args.out and result.feasible:
        _write_path(Path(args.out), result.path_deg.tolist())
    summary["log"] = str(
        record_planned_path(
            args.log,
            scenario,
            result.path_deg if result.feasible else np.zeros((0, 3)),
            planner=result.planner,
            planning_time_s=result.planning_time_s,
            path_cost_mm=result.path_cost_mm,
            collision=problem.collision,
            resolution_deg=problem.resolution_deg,
            plan_summary=summary,
        )
    )
    if args.json:
        print_json(summary)
    else:
        _print_text(summary, problem.resolution_deg)
        print(f"log {summary['log']}")
    if not result.feasible:
        print(f"twin plan: {result.reason}", file=sys.stderr)
        return EXIT_NO_PATH if result.proven else EXIT_NOT_FOUND
    return 0


def _write_path(path: Path, rows: list[list[float]]) -> None:
    try:
        path.write_text(json.dumps(rows) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--out {path}: cannot write: {exc}") from None


def _print_text(s: dict[str, object], resolution_deg: float) -> None:
    print(
        f"scenario {s['scenario']}  planner {s['planner']}  collision {s['collision']}"
        f"  resolution {resolution_deg:g}°"
    )
    print(
        f"states {s['states']:,}  clusters {s['clusters']:,}"
        f"  cluster sequence {len(s['cluster_sequence'])}"  # type: ignore[arg-type]
    )
    print(f"planning time {float(s['planning_time_s']) * 1e3:.1f} ms")  # type: ignore[arg-type]
    if not s["feasible"]:
        print("no path")
        return
    line = f"path cost {s['path_cost_mm']:,.1f} mm in {s['steps']} steps"
    if s["ratio_to_optimum"] is not None:
        line += f"  ({s['ratio_to_optimum']:.3f} × grid optimum {s['optimum_cost_mm']:,.1f} mm)"
    print(line)
