"""``twin replay LOG.mcap``: the paper's Table 4 figures from a recording alone.

A job recording (``twin job``) prints its per-box table instead, judged on every box placed
within 2 mm (``--tolerance``) with the same exit codes (7: the job did not finish).

Exit codes: 0 requirement met; 4 the run was stopped for safety; 6 requirement not met;
7 it cannot be judged (incomplete recording, plan only, no measured sample, interrupted run);
2 bad input (a missing, damaged or unfinished file).

``--live [HOST:PORT]`` instead plays the recording to a Foxglove WebSocket server in real
time (``--speed X``), exit 0 once played (``twin.pipeline.replay_live``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin.cli.live_flags import add_live_arguments, live_options
from twin.cli.output import add_json_flag, print_json

HELP = "Table 4 figures (target, actual final position, error) from a recording alone"
EPILOG = (
    "exit codes: 0 requirement met; 4 the run was stopped for safety; 6 requirement not met; "
    "7 cannot be judged (incomplete recording, plan only, no measured sample, interrupted run); "
    "2 bad input; with --live: 0 once the recording is played"
)
EXIT_NOT_MET = 6
EXIT_UNJUDGED = 7


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EPILOG
    parser.add_argument(
        "log", type=Path, help="a .mcap recording from twin run, twin plan or twin job"
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        metavar="MM",
        help="requirement on the final error (default 3 mm, 6 mm with obstacles; 2 mm per job box)",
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
    if args.speed is not None:
        raise InputError("--speed paces the --live playback; give --live too")
    rec = load(args.log)
    if rec.kind == "job":
        return replay_job(args)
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
    else:
        width = max(len(name) for name, _ in rows)
        print(f"{args.log}")
        for name, value in rows:
            print(f"  {name:<{width}}  {value}")
    return exit_code(fig.verdict, fig.verdict_reason)


def exit_code(verdict: str, reason: str | None) -> int:
    """The replay's exit code for a verdict (README: 0 met, 4 stopped, 6 not met, 7 cannot be
    judged); any but met is said on stderr with its reason."""
    from twin.analysis.replay import MET, NOT_MET, STOPPED
    from twin.errors import EXIT_SAFETY_STOP

    code = {MET: 0, STOPPED: EXIT_SAFETY_STOP, NOT_MET: EXIT_NOT_MET}.get(verdict, EXIT_UNJUDGED)
    if code:
        print(f"twin replay: {verdict}: {reason}", file=sys.stderr)
    return code


def replay_job(args: argparse.Namespace) -> int:
    """A job recording: its per-box table, judged on every box's placement error."""
    from twin.analysis.replay import job_figures
    from twin.cli.commands.job import print_boxes
    from twin.errors import InputError

    if args.resimulate:
        raise InputError("--resimulate re-drives one run; a job recording is not one")
    fig = job_figures(args.log, args.tolerance)
    if args.json:
        print_json(fig.as_dict())
    else:
        total = "?" if fig.boxes_total is None else fig.boxes_total
        state = "finished" if fig.finished else "stopped" if fig.stopped else "not finished"
        worst = fig.max_placement_error_mm
        print(f"{args.log}")
        print(
            f"  job {fig.job}: {fig.boxes_placed} of {total} boxes placed (from box"
            f" {fig.from_box}), {state}; worst placement error"
            f" {'—' if worst is None else f'{worst:.2f} mm'}; resume from box {fig.resume_from}"
        )
        if fig.stopped:
            print(f"  stopped: {fig.stopped}")
        print_boxes(fig.boxes)
        print(f"  requirement ≤ {fig.requirement_mm:g} mm per box: {fig.verdict}")
    return exit_code(fig.verdict, fig.verdict_reason)


def play_live(args: argparse.Namespace) -> int:
    """``--live``: the recording to a Foxglove WebSocket server in real time (``--speed``)."""
    import dataclasses

    from twin.pipeline import replay_live

    played = replay_live(
        args.log,
        live_options(args),
        speed=1.0 if args.speed is None else args.speed,
        on_note=lambda line: print(f"twin replay: {line}", file=sys.stderr),
    )
    if args.json:
        print_json({"log": str(args.log), **dataclasses.asdict(played)})
    else:
        print(
            f"{args.log}: {played.messages} messages on {played.channels} channels, "
            f"{played.duration_s:.2f} s of log time in {played.wall_s:.2f} s"
        )
    return 0
