"""``twin replay LOG.mcap``: the paper's Table 4 figures from a recording alone."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from twin.cli.live_flags import add_live_arguments, open_live_server
from twin.cli.output import add_json_flag, print_json

HELP = "Table 4 figures (target, actual final position, error) from a recording alone"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="a .mcap recording from twin run or twin plan")
    parser.add_argument(
        "--tolerance",
        type=float,
        metavar="MM",
        help="requirement on the final error (default 3 mm, 6 mm with obstacles)",
    )
    parser.add_argument(
        "--resimulate",
        action="store_true",
        help="re-drive the PyBullet twin through the measured joints and report collisions",
    )
    add_live_arguments(parser)
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from twin.analysis.replay import figures, resimulate, table_rows
    from twin.errors import InputError
    from twin.recording.reader import load

    if args.tolerance is not None and not 0.0 < args.tolerance <= 10_000.0:
        raise InputError(f"--tolerance {args.tolerance} mm outside (0, 10000]")
    if args.live is not None:
        return play_live(args)
    rec = load(args.log)
    fig = figures(rec, args.tolerance)
    report = fig.as_dict()
    rows = table_rows(fig)
    if args.resimulate:
        sim = resimulate(rec)
        report["resimulation"] = sim.as_dict()
        first = (
            ""
            if sim.first_collision is None
            else (f", first at {sim.first_collision_s:.2f} s ({sim.first_collision})")
        )
        rows.append(("resimulated", f"{sim.samples} states, {sim.collisions} in collision{first}"))
        if sim.min_clearance_mm is not None:
            rows.append(("twin min clearance", f"{sim.min_clearance_mm:.1f} mm ({sim.model})"))
    if args.json:
        print_json(report)
        return 0
    width = max(len(name) for name, _ in rows)
    print(f"{args.log}")
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    return 0


def play_live(args: argparse.Namespace) -> int:
    """``--live``: the recording to a Foxglove WebSocket server in real time (``--speed``)."""
    from twin.live import play_recording

    live = open_live_server(args, "replay")
    assert live is not None
    with live:
        played = play_recording(args.log, live, args.speed or 1.0)
        live.linger(args.live_linger)
    report = {"log": str(args.log), "live": live.url, **dataclasses.asdict(played)}
    if args.json:
        print_json(report)
    else:
        print(
            f"{args.log}: {played.messages} messages on {played.channels} channels, "
            f"{played.duration_s:.2f} s of log time in {played.wall_s:.2f} s, to {live.url}"
        )
    return 0
