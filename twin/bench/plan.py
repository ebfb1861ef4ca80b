"""``twin bench plan``: every planner on every built-in scenario, Table 3 style, with the paper's.

The flat model is solved both ways: "mdp" by value-iteration sweeps (the paper's way) and
"mdp-label" by label-setting (Dijkstra in C, as the HMDP solves its levels), so the HMDP's
speed-up over each separates the hierarchy's effect from the solver's.

``--random N --walls M`` benchmarks generated scenes instead (planner.scenes: seeded cluttered
cells and walls with a door), every planner once per scene, cold (the collision-map cache is
emptied before every plan), and prints per scene class the median and worst planning time of
each planner, its cost ratio to the exact search's optimum and whether its feasibility agrees
with the exact search's, how often the HMDP rerouted a closed corridor (planner.cells), found a
shorter way round than its descent's with its route check ("shorter") or fell back to the
exact search, and on how many scenes a planner was slower than the exact search
(``--plain`` adds the plain state-checked full-grid Dijkstra, "mdp-label",
the reference the exact search's speed is measured against: "/plain" is each planner's time
over its time on the same scene, median and worst per class). Per class it also prints the
median process CPU time of a plan ("cpu med": less sensitive to other load than the wall time)
and the worst time of an answer without a path ("no-path max"). ``--first-seed K`` starts the
seeds at K (e.g. to benchmark further cells than the first N).

Planning times are medians over ``--repeat`` runs in this process (the flat MDP and Dijkstra,
which take seconds, run ``--repeat-slow`` times); the planners run round robin, so load from
elsewhere on the machine hits them alike. "cpu ms" is the median process CPU time of a whole
``plan()`` call (verification included): less sensitive to other load than the wall time. The
first run of each planner on each scenario is reported separately as "first" (nothing is cached
between runs, so it differs from the median by warm-up effects only). Path cost is the
end-effector path length in mm; the ratio divides it by the grid optimum (Dijkstra's cost on the
same problem).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

HELP = "benchmark hmdp, mdp, astar and rrtconnect on the built-in scenarios (Table 3 style)"
SCENARIOS = ("paper-free", "paper-sphere", "detour-sphere", "pallet")
PLANNERS = ("hmdp", "rrtconnect", "mdp", "mdp-label", "astar")
SLOW = {"mdp", "mdp-label", "astar"}
SCENE_PLANNERS = ("hmdp", "astar", "rrtconnect")
# Table 3 of the paper: combination states, planning time (ms), path cost.
PAPER = {
    ("paper-free", "mdp"): (3, 64, 7500),
    ("paper-free", "hmdp"): (3, 64, 7500),
    ("paper-sphere", "mdp"): (5, 92, 8943),
    ("paper-sphere", "hmdp"): (4, 65, 7515),
}
GOAL_HMDP_MS = 25.0
GOAL_RATIO = 1.05


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    parser.add_argument("--repeat", type=int, default=11, help="runs of hmdp and rrtconnect")
    parser.add_argument("--repeat-slow", type=int, default=1, help="runs of mdp and astar")
    parser.add_argument("--scenario", action="append", choices=SCENARIOS, help="only these")
    parser.add_argument("--planner", action="append", choices=PLANNERS, help="only these")
    parser.add_argument("--resolution", type=float, default=1.0, metavar="DEG")
    parser.add_argument("--random", type=int, default=0, metavar="N", help="N random cells")
    parser.add_argument("--walls", type=int, default=0, metavar="M", help="M wall scenes")
    parser.add_argument(
        "--plain", action="store_true", help="scenes: also the plain state-checked Dijkstra"
    )
    parser.add_argument(
        "--first-seed", type=int, default=0, metavar="K", help="scenes: seeds K, K+1, ..."
    )
    parser.add_argument(
        "--time-limit", type=float, default=2.0, metavar="S", help="rrtconnect's time limit"
    )


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from planner.api import plan
    from twin.errors import InputError
    from twin.model.planning import problem_from_scenario
    from twin.model.scenario import load_scenario

    if args.repeat < 1 or args.repeat_slow < 1:
        raise InputError("--repeat and --repeat-slow must be at least 1")
    if args.random < 0 or args.walls < 0 or args.first_seed < 0 or args.time_limit <= 0:
        raise InputError("--random, --walls and --first-seed must be ≥ 0 and --time-limit > 0")
    if args.random or args.walls:
        return _run_scenes(args)
    scenarios = args.scenario or list(SCENARIOS)
    planners = args.planner or list(PLANNERS)
    if "astar" not in planners:
        planners.append("astar")  # the optimum every ratio is divided by
    counts = {p: args.repeat_slow if p in SLOW else args.repeat for p in planners}
    rows = []
    with tqdm(
        total=len(scenarios) * sum(counts.values()), file=sys.stderr, desc="bench plan"
    ) as bar:
        for name in scenarios:
            problem = problem_from_scenario(
                load_scenario(name, check_collisions=False), resolution_deg=args.resolution
            )
            runs: dict[str, list] = {p: [] for p in planners}
            cpu_ms: dict[str, list[float]] = {p: [] for p in planners}
            for rep in range(max(counts.values())):  # round robin: planners side by side
                for planner in planners:
                    if rep < counts[planner]:
                        bar.set_postfix_str(f"{name} {planner}")
                        cpu0 = time.process_time()
                        result = plan(problem, planner)
                        cpu_ms[planner].append((time.process_time() - cpu0) * 1e3)
                        runs[planner].append(result)
                        bar.update()
            optimum = runs["astar"][0].path_cost_mm
            rows.extend(_row(name, p, runs[p], cpu_ms[p], optimum) for p in planners)
    _speedups(rows)
    report = {"resolution_deg": args.resolution, "rows": rows, "goals": _goals(rows)}
    _print_table(rows, report["goals"])
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return 0


def _row(
    scenario: str, planner: str, runs: list, cpu_ms: list[float], optimum: float | None
) -> dict[str, object]:
    times_ms = [r.planning_time_s * 1e3 for r in runs]
    later = times_ms[1:] or times_ms
    first = runs[0]
    costs = [r.path_cost_mm for r in runs if r.feasible]
    cost = statistics.median(costs) if costs else None
    paper = PAPER.get((scenario, planner))
    return {
        "scenario": scenario,
        "planner": planner,
        "runs": len(runs),
        "feasible": all(r.feasible for r in runs),
        "verified": all(r.feasible for r in runs) if first.feasible else None,
        "reason": first.reason,
        "blocking": list(first.blocking) if first.blocking else None,
        "states": first.states,
        "clusters": first.clusters,
        "sequence": len(first.cluster_sequence),
        "first_ms": times_ms[0],
        "median_ms": statistics.median(later),
        "cpu_median_ms": statistics.median(cpu_ms[1:] or cpu_ms),
        "min_ms": min(later),
        "max_ms": max(later),
        "path_cost_mm": cost,
        "cost_spread_mm": (max(costs) - min(costs)) if costs else None,
        "ratio": (cost / optimum) if cost is not None and optimum else None,
        "steps": first.steps,
        "paper": {"states": paper[0], "time_ms": paper[1], "cost": paper[2]} if paper else None,
    }


def _speedups(rows: list[dict[str, object]]) -> None:
    """HMDP speed-up over the flat MDP (same scenario, same run)."""
    mdp = {r["scenario"]: r["median_ms"] for r in rows if r["planner"] == "mdp"}
    for r in rows:
        if r["planner"] == "hmdp" and r["scenario"] in mdp:
            r["speedup_vs_mdp"] = mdp[r["scenario"]] / r["median_ms"]  # type: ignore[operator]


def _goals(rows: list[dict[str, object]]) -> dict[str, object]:
    by = {(r["scenario"], r["planner"]): r for r in rows}
    goals: dict[str, object] = {}
    for name in ("paper-free", "detour-sphere"):
        h, s = by.get((name, "hmdp")), by.get((name, "rrtconnect"))
        if h:
            goals[f"{name}: hmdp median ≤ {GOAL_HMDP_MS:g} ms"] = h["median_ms"] <= GOAL_HMDP_MS  # type: ignore[operator]
        if h and s:
            goals[f"{name}: hmdp ≤ rrtconnect"] = h["median_ms"] <= s["median_ms"]  # type: ignore[operator]
    for r in rows:
        if r["planner"] == "hmdp" and r["ratio"] is not None:
            goals[f"{r['scenario']}: hmdp cost ≤ {GOAL_RATIO}× optimum"] = r["ratio"] <= GOAL_RATIO  # type: ignore[operator]
    return goals


def _fmt(value: object, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _print_table(rows: list[dict[str, object]], goals: dict[str, object]) -> None:
    head = (
        f"{'scenario':<14}{'planner':<11}{'answer':>18}{'states':>11}{'clusters':>11}{'seq':>5}"
        f"{'median ms':>11}{'min-max ms':>19}{'cpu ms':>9}{'first ms':>10}{'cost mm':>9}"
        f"{'ratio':>7}{'verified':>9}   paper (states, ms, cost)"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        paper = r["paper"]
        paper_s = f"{paper['states']}, {paper['time_ms']}, {paper['cost']}" if paper else ""
        spread = f"{r['min_ms']:.1f}-{r['max_ms']:.1f}"
        answer = "path" if r["feasible"] else f"no path: {(r['blocking'] or ['?'])[0]}"
        verified = "-" if r["verified"] is None else ("yes" if r["verified"] else "NO")
        print(
            f"{r['scenario']:<14}{r['planner']:<11}{answer:>18}"
            f"{r['states']:>11,}{r['clusters']:>11,}{r['sequence']:>5}"
            f"{r['median_ms']:>11.1f}{spread:>19}{r['cpu_median_ms']:>9.1f}{r['first_ms']:>10.1f}"
            f"{_fmt(r['path_cost_mm'], ',.0f'):>9}{_fmt(r['ratio'], '.3f'):>7}"
            f"{verified:>9}   {paper_s}"
        )
    for r in rows:
        if "speedup_vs_mdp" in r:
            print(f"{r['scenario']}: hmdp is {r['speedup_vs_mdp']:,.0f}× faster than the flat MDP")
    for r in rows:
        if not r["feasible"] and r["planner"] == "hmdp":
            print(f"{r['scenario']}: {r['reason']}")
    for goal, met in goals.items():
        print(f"goal {'met' if met else 'MISSED'}: {goal}")


def _run_scenes(args: argparse.Namespace) -> int:
    """``--random N --walls M``: every planner once per generated scene (module docstring)."""
    from dataclasses import replace

    from tqdm import tqdm

    from planner.api import plan
    from planner.cmap import clear_cache
    from planner.scenes import random_cell, wall_scene

    planners = list(args.planner or SCENE_PLANNERS)
    if "astar" not in planners:
        planners.append("astar")
    if args.plain and "mdp-label" not in planners:
        planners.append("mdp-label")
    seeds = args.first_seed
    scenes = [random_cell(k) for k in range(seeds, seeds + args.random)] + [
        wall_scene(k) for k in range(seeds, seeds + args.walls)
    ]
    rows = []
    with tqdm(total=len(scenes) * len(planners), file=sys.stderr, desc="bench scenes") as bar:
        for scene in scenes:
            problem = replace(scene.problem(args.resolution), rrt_time_limit_s=args.time_limit)
            results, cpu_s = {}, {}
            for planner in planners:
                bar.set_postfix_str(f"{scene.name} {planner}")
                clear_cache()
                cpu0 = time.process_time()
                results[planner] = plan(problem, planner)
                cpu_s[planner] = time.process_time() - cpu0
                bar.update()
            exact, plain = results["astar"], results.get("mdp-label")
            bar.write(
                f"{scene.name} ({len(scene.obstacles)} obstacles): "
                + "  ".join(
                    f"{p} {_answer(r)} {r.planning_time_s:.2f} s" for p, r in results.items()
                )
            )
            for planner, r in results.items():
                ratio = None
                if r.feasible and exact.feasible and exact.path_cost_mm:
                    ratio = r.path_cost_mm / exact.path_cost_mm  # type: ignore[operator]
                rows.append(
                    {
                        "scene": scene.name,
                        "class": scene.kind,
                        "obstacles": len(scene.obstacles),
                        "planner": planner,
                        "feasible": r.feasible,
                        "proven": r.proven,
                        "agrees": r.feasible == exact.feasible,
                        "time_s": r.planning_time_s,
                        "cpu_s": cpu_s[planner],
                        "over_plain": (
                            r.planning_time_s / plain.planning_time_s if plain is not None else None
                        ),
                        "path_cost_mm": r.path_cost_mm,
                        "ratio": ratio,
                        "fallback": bool(r.stats.get("fallback")),
                        "rerouted": bool(r.stats.get("reroute_rounds")),
                        "shorter": bool(r.stats.get("check_kept")),
                        "slower_than_exact": r.planning_time_s > exact.planning_time_s,
                        "reason": r.reason,
                    }
                )
    summary = _scene_summary(rows)
    _print_scenes(summary)
    if args.json:
        report = {"resolution_deg": args.resolution, "rows": rows, "summary": summary}
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return 0


def _answer(result: object) -> str:
    """path / no path (proven) / not found, for one result."""
    if result.feasible:  # type: ignore[attr-defined]
        return "path"
    return "no path" if result.proven else "not found"  # type: ignore[attr-defined]


def _scene_summary(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    """Per (scene class, planner): scenes, feasible, agreement, median/worst time and ratio."""
    out = []
    keys = sorted({(r["class"], r["planner"]) for r in rows}, key=str)
    for kind, planner in keys:
        mine = [r for r in rows if r["class"] == kind and r["planner"] == planner]
        times = [float(r["time_s"]) for r in mine]  # type: ignore[arg-type]
        ratios = [float(r["ratio"]) for r in mine if r["ratio"] is not None]  # type: ignore[arg-type]
        over = [float(r["over_plain"]) for r in mine if r["over_plain"] is not None]  # type: ignore[arg-type]
        no_path = [float(r["time_s"]) for r in mine if not r["feasible"]]  # type: ignore[arg-type]
        out.append(
            {
                "class": kind,
                "planner": planner,
                "scenes": len(mine),
                "feasible": sum(bool(r["feasible"]) for r in mine),
                "not_found": sum(r["proven"] is False for r in mine),
                "agree": sum(bool(r["agrees"]) for r in mine),
                "fallbacks": sum(bool(r["fallback"]) for r in mine),
                "rerouted": sum(bool(r["rerouted"]) for r in mine),
                "shorter": sum(bool(r["shorter"]) for r in mine),
                "slower_than_exact": sum(bool(r["slower_than_exact"]) for r in mine),
                "median_s": statistics.median(times),
                "worst_s": max(times),
                "median_ratio": statistics.median(ratios) if ratios else None,
                "worst_ratio": max(ratios) if ratios else None,
                "median_cpu_s": statistics.median(float(r["cpu_s"]) for r in mine),  # type: ignore[arg-type]
                "median_over_plain": statistics.median(over) if over else None,
                "worst_over_plain": max(over) if over else None,
                "worst_no_path_s": max(no_path) if no_path else None,
            }
        )
    return out


def _print_scenes(summary: list[dict[str, object]]) -> None:
    head = (
        f"{'class':<8}{'planner':<12}{'scenes':>7}{'feasible':>9}{'not found':>10}{'agree':>7}"
        f"{'rerouted':>9}{'shorter':>8}{'fallback':>9}{'slower':>7}{'median s':>10}{'worst s':>9}"
        f"{'ratio med':>10}{'ratio max':>10}{'cpu med':>9}{'/plain med':>11}{'/plain max':>11}"
        f"{'no-path max':>12}"
    )
    print(head)
    print("-" * len(head))
    for r in summary:
        print(
            f"{r['class']:<8}{r['planner']:<12}{r['scenes']:>7}{r['feasible']:>9}"
            f"{r['not_found']:>10}{r['agree']:>7}{r['rerouted']:>9}{r['shorter']:>8}"
            f"{r['fallbacks']:>9}"
            f"{r['slower_than_exact']:>7}{r['median_s']:>10.3f}"
            f"{r['worst_s']:>9.3f}{_fmt(r['median_ratio'], '.3f'):>10}"
            f"{_fmt(r['worst_ratio'], '.3f'):>10}{r['median_cpu_s']:>9.3f}"
            f"{_fmt(r['median_over_plain'], '.3f'):>11}{_fmt(r['worst_over_plain'], '.3f'):>11}"
            f"{_fmt(r['worst_no_path_s'], '.3f'):>12}"
        )
