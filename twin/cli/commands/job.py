"""``twin job FILE``: build a pallet box by box on the simulated arm or the drives, recorded to
one MCAP (``--driver modbus``: the gripper is the commissioning file's ``[gripper]`` station).

The work is ``twin.job.run.run_job``; this module parses, calls it and prints.
Exit 2: a job that cannot be built (one line per box); 3: no path; 4: a stop.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin.pipeline import PLANNERS

HELP = "run a palletizing job (pick, carry, place, box by box) on the simulated arm or the drives"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.cli.live_flags import add_live_arguments
    from twin.cli.output import add_json_flag

    parser.add_argument(
        "job", nargs="?", help="built-in job name (eur-4x3, fence-detour) or a TOML file"
    )
    parser.add_argument("--planner", choices=PLANNERS, default="hmdp")
    from twin.cli.commands.run import add_modbus_arguments, add_mode_argument

    parser.add_argument("--driver", choices=("sim", "modbus"), default="sim")
    add_modbus_arguments(parser)
    add_mode_argument(parser)
    parser.add_argument(
        "--from-box",
        type=int,
        default=1,
        metavar="N",
        help="resume: boxes 1..N-1 are already on the pallet (default 1)",
    )
    parser.add_argument(
        "--resume", type=Path, metavar="LOG", help="resume after the boxes a job recording placed"
    )
    parser.add_argument(
        "--replay",
        type=Path,
        metavar="LOG",
        help="print a job recording's per-box table, run nothing",
    )
    parser.add_argument(
        "--plot", type=Path, metavar="PNG", help="with --replay: draw the pallet in 3D to PNG"
    )
    parser.add_argument("--check", action="store_true", help="check the job only, run nothing")
    parser.add_argument("--gui", action="store_true", help="show the twin in a PyBullet window")
    parser.add_argument("--seed", type=int, default=0, help="seed for the planner")
    parser.add_argument(
        "--rate",
        type=float,
        default=60.0,
        help="control rate in Hz, at most (default 60; an RTU bus may hold less, as in twin run)",
    )
    parser.add_argument("--log", type=Path, metavar="PATH", help="recording to write")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    add_live_arguments(parser)
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    import contextlib

    from tqdm import tqdm

    from twin.cli.live_flags import live_options
    from twin.cli.output import print_json
    from twin.errors import EXIT_SAFETY_STOP, InputError
    from twin.job.layout import refuse_unbuildable
    from twin.job.load import load_job
    from twin.job.recording import start_job_recording
    from twin.job.run import run_job
    from twin.pipeline import RunOptions, open_live

    if args.replay is not None:
        if args.plot is not None:
            from twin.job.plot import plot_pallet

            print(f"pallet: {plot_pallet(args.replay, args.plot)}")
        return replay(args.replay, args.json)
    if args.plot is not None:
        raise InputError("--plot draws a recording: give it with --replay LOG")
    if args.job is None:
        raise InputError("give a job (built-in name or TOML file), or --replay LOG")
    from twin.cli.commands.run import driver_fields

    live = live_options(args)
    options = RunOptions(
        planner=args.planner,
        **driver_fields(args),
        mode=args.mode,
        speed=args.speed,
    )
    if live is not None:
        options = options.watched()  # a simulated job paced at real time, to be watched
    job = load_job(args.job)
    check = refuse_unbuildable(job)
    if args.check:
        gaps = ", ".join(
            f"layer {k}: {g:.1f} mm" for k, g in check.min_gap_mm.items() if g is not None
        )
        print(
            f"{job.name}: {job.boxes_total} boxes in {len(job.layers)} layers can be built"
            f" (least gap between boxes {gaps or 'none'})"
        )
        return 0
    if args.resume is not None:
        from twin.job.replay import read_job

        args.from_box = read_job(args.resume).resume_from
        if args.from_box > job.boxes_total:
            print(f"{args.resume}: every box of {job.name} is placed; nothing to resume")
            return 0
    if not 1 <= args.from_box <= job.boxes_total:
        raise InputError(f"--from-box {args.from_box} is outside [1, {job.boxes_total}]")
    todo = job.boxes_total - args.from_box + 1
    with contextlib.ExitStack() as serving:
        sinks = []
        if live is not None:
            sinks.append(serving.enter_context(open_live(live, note)))
        with (
            start_job_recording(
                args.log, job, options, args.from_box, force=args.force, sinks=sinks
            ) as recorder,
            tqdm(  # shown after a second: a job refused at its checks prints just its error
                total=max(todo, 0), unit="box", disable=args.json, file=sys.stderr, delay=1.0
            ) as bar,
        ):

            def progress(box: object) -> None:
                bar.set_postfix_str(f"box {box.number} error {box.error_mm or 0:.2f} mm")  # type: ignore[attr-defined]
                bar.update(1)

            report = run_job(
                job, options, from_box=args.from_box, sink=recorder, progress=progress, check=check
            )
            report.log = str(recorder.path)
            summary = report.summary()
            recorder.set_result(summary)
        for server in sinks:
            server.linger(live.linger_s)
    if args.json:
        print_json(summary)
    else:
        print_table(summary)
    lost_at = summary["planner_worker_lost_at"]
    if lost_at is not None:
        note(f"the planning worker was lost (killed?); box {lost_at} on was planned here")
    if summary["stopped"] is not None:
        print(f"twin job: stopped: {summary['stopped']}", file=sys.stderr)
        return EXIT_SAFETY_STOP
    return 0


def note(line: str) -> None:
    print(f"twin job: {line}", file=sys.stderr)


def replay(log: Path, as_json: bool) -> int:
    from twin.cli.output import print_json
    from twin.job.replay import read_job

    record = read_job(log)
    state = "finished" if record.finished else "not finished"
    if not record.complete:
        state += ", the file ends early (killed?)"
    if as_json:
        print_json(
            {
                "finished": record.finished,
                "complete": record.complete,
                "resume_from": record.resume_from,
                "boxes": record.boxes,
            }
        )
        return 0
    print(
        f"{log}: {len(record.boxes)} boxes recorded, {state}; resume from box {record.resume_from}"
    )
    print_boxes(record.boxes)
    return 0


def _f(value: object, fmt: str, none: str = "—") -> str:
    return none if value is None else format(value, fmt)


def print_table(s: dict[str, object]) -> None:
    lines = [
        f"job {s['job']}  planner {s['planner']}  driver {s['driver']}",
        f"boxes placed        {s['boxes_placed']} of {s['boxes_total']} (from box {s['from_box']})",
        f"execution           {s['mode']} mode at {_f(s['rate_hz'], '.0f')} Hz"
        + ("" if s["link"] is None else f" ({s['link']})"),
        f"job time            {_f(s['job_time_s'], '.1f')} s (wall {_f(s['wall_time_s'], '.1f')} s,"
        f" {_f(s['real_time_factor'], '.1f')}× real time)",
        f"cycle time          mean {_f(s['cycle_time_s_mean'], '.2f')} s,"
        f" worst {_f(s['cycle_time_s_max'], '.2f')} s;"
        f" {_f(s['time_over_bound'], '.2f')}× the joints' lower bound",
        f"picks per hour      {_f(s['picks_per_hour'], '.0f')}",
        f"planning per pick   median {_f(s['planning_time_ms_median'], '.1f')} ms,"
        f" worst {_f(s['planning_time_ms_max'], '.1f')} ms",
        f"min clearance       {_f(s['min_clearance_mm'], '.1f')} mm (margin included)",
        f"max placement error {_f(s['max_placement_error_mm'], '.2f')} mm",
        "",
    ]
    print("\n".join(lines))
    print_boxes(s["boxes"])  # type: ignore[arg-type]
    print(f"log                 {s['log']}")


def print_boxes(boxes: list[dict[str, object]]) -> None:
    """The per-box table: target and measured box centres, error, cycle and planning time."""
    print(
        f"{'box':>4} {'layer':>5} {'index':>5} {'target x, y, z (mm)':>22}"
        f" {'measured x, y, z (mm)':>28} {'error mm':>9} {'cycle s':>8} {'plan ms':>8}"
    )
    for b in boxes:
        target = ", ".join(f"{v:.0f}" for v in b["target_mm"])  # type: ignore[attr-defined]
        measured = b["measured_mm"]
        seen = "—" if measured is None else ", ".join(f"{v:.1f}" for v in measured)  # type: ignore[attr-defined]
        print(
            f"{b['number']:>4} {b['layer']:>5} {b['index']:>5} {target:>22} {seen:>28}"
            f" {_f(b['error_mm'], '.2f'):>9} {_f(b['cycle_time_s'], '.2f'):>8}"
            f" {_f(b['planning_time_ms'], '.1f'):>8}"
        )
