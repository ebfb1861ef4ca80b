"""``twin check SCENARIO``: the robot, the start and goal, collisions and clearances."""

from __future__ import annotations

import argparse
import sys

from twin.cli.output import add_json_flag, print_json

HELP = "check a scenario: robot, start and goal (deg and mm), collisions, clearance per link"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", help="a built-in scenario name (see `twin scenarios`) or a TOML file"
    )
    parser.add_argument(
        "--collision",
        choices=("body", "ee"),
        help="collision model: whole arm (body, default) or the paper's end effector only (ee)",
    )
    add_json_flag(parser)


def _pose_report(world, scenario, q_deg, model: str) -> dict:
    world.set_joint_positions_deg(q_deg)
    clearances = world.clearances(model)
    per_link: dict[str, dict] = {}
    for c in clearances:
        best = per_link.get(c.link)
        if best is None or c.clearance_mm < best["clearance_mm"]:
            per_link[c.link] = {"obstacle": c.obstacle, "clearance_mm": round(c.clearance_mm, 3)}
    return {
        "deg": [round(float(v), 6) for v in q_deg],
        "mm": [round(float(v), 3) for v in scenario.robot.forward_deg(q_deg)],
        "in_collision": any(c.clearance_mm < 0 for c in clearances),
        "min_clearance_per_link_mm": per_link,
    }


def run(args: argparse.Namespace) -> int:
    from twin.model.scenario import load_scenario
    from twin.model.world import World

    scenario = load_scenario(args.scenario, check_collisions=False)
    model = args.collision or scenario.collision
    robot = scenario.robot
    with World(robot, scenario.obstacles, scenario.margin_mm) as world:
        start = _pose_report(world, scenario, scenario.start_deg, model)
        goal = _pose_report(world, scenario, scenario.goal_deg, model)
    report = {
        "scenario": scenario.name,
        "file": str(scenario.path),
        "description": scenario.description,
        "collision_model": model,
        "margin_mm": scenario.margin_mm,
        "robot": {
            "l1_mm": robot.l1_mm,
            "l2_mm": round(robot.l2_mm, 3),
            "l3_mm": robot.l3_mm,
            "lower_deg": list(robot.lower_deg),
            "upper_deg": list(robot.upper_deg),
        },
        "obstacles": [o.name for o in scenario.obstacles],
        "start_deg": start["deg"],
        "goal_deg": goal["deg"],
        "start_mm": start["mm"],
        "goal_mm": goal["mm"],
        "ik_notes": list(scenario.ik_notes),
        "collision": {"start": start["in_collision"], "goal": goal["in_collision"]},
        "clearance": {
            "start": start["min_clearance_per_link_mm"],
            "goal": goal["min_clearance_per_link_mm"],
        },
    }
    broken = start["in_collision"] or goal["in_collision"]
    if args.json:
        print_json(report)
    else:
        _print_text(report)
    if broken:
        which = [k for k in ("start", "goal") if report["collision"][k]]
        print(
            f"twin check: {' and '.join(which)} in collision under the {model} model",
            file=sys.stderr,
        )
        return 1
    return 0


def _print_text(r: dict) -> None:
    rb = r["robot"]
    print(f"scenario   {r['scenario']}  ({r['file']})")
    print(f"           {r['description']}")
    print(f"robot      l1 = {rb['l1_mm']:g} mm, l2 = {rb['l2_mm']:g} mm, l3 = {rb['l3_mm']:g} mm")
    for j, (lo, hi) in enumerate(zip(rb["lower_deg"], rb["upper_deg"], strict=True), start=1):
        print(f"           θ{j} ∈ [{lo:g}, {hi:g}]°")
    print(
        f"model      {r['collision_model']} (margin {r['margin_mm']:g} mm), obstacles: "
        f"{', '.join(r['obstacles']) or 'none'}"
    )
    for which in ("start", "goal"):
        deg = ", ".join(f"{v:.3f}" for v in r[f"{which}_deg"])
        mm = ", ".join(f"{v:.1f}" for v in r[f"{which}_mm"])
        state = "IN COLLISION" if r["collision"][which] else "free"
        print(f"{which:<10} θ = ({deg})°  A = ({mm}) mm  {state}")
        for link, c in r["clearance"][which].items():
            print(f"           {link:<13} {c['clearance_mm']:10.1f} mm to {c['obstacle']}")
    for note in r["ik_notes"]:
        print(f"note       {note}")
