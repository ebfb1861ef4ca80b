"""``twin check SCENARIO``: the robot, the start and goal, collisions and clearances.

The work is ``twin.pipeline.check``; this module parses, calls it and prints."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from twin.cli.output import add_json_flag, print_json

if TYPE_CHECKING:
    from twin.pipeline import PoseCheck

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


def _pose(pose: PoseCheck) -> dict[str, object]:
    return {
        "deg": [round(float(v), 6) for v in pose.joints_deg],
        "mm": [round(float(v), 3) for v in pose.position_mm],
        "in_collision": pose.in_collision,
        "clearance": {
            link: {"obstacle": obstacle, "clearance_mm": round(mm, 3)}
            for link, (obstacle, mm) in pose.clearance_mm.items()
        },
    }


def run(args: argparse.Namespace) -> int:
    from twin.pipeline import check

    found = check(args.scenario, args.collision)
    scenario, robot = found.scenario, found.scenario.robot
    start, goal = _pose(found.start), _pose(found.goal)
    report = {
        "scenario": scenario.name,
        "file": str(scenario.path),
        "description": scenario.description,
        "collision_model": found.collision,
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
        "clearance": {"start": start["clearance"], "goal": goal["clearance"]},
    }
    if args.json:
        print_json(report)
    else:
        _print_text(report)
    if not found.ok:
        which = [k for k in ("start", "goal") if report["collision"][k]]
        print(
            f"twin check: {' and '.join(which)} in collision under the {found.collision} model",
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
