"""``twin run SCENARIO``: plan, time-parameterise, execute on the sim arm or the drives, report.

The work is ``twin.pipeline.run``; this module parses, calls it and prints (the report, and
whether the paper's requirement was met, in ``twin replay``'s words).
Exit 3: no path; 4: safety stop, or servo OFF not confirmed by every drive.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from twin.pipeline import DRIVERS, MODES, PLANNERS, RunOptions, RunReport

HELP = "plan a scenario and execute it on the simulated arm or on the servo drives"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.cli.live_flags import add_live_arguments
    from twin.cli.output import add_json_flag

    parser.add_argument("scenario", help="built-in scenario name or a TOML file")
    parser.add_argument("--planner", choices=PLANNERS, default="hmdp")
    parser.add_argument("--collision", choices=("body", "ee"), help="override the scenario's")
    parser.add_argument(
        "--resolution", type=float, default=1.0, metavar="DEG", help="planning grid step"
    )
    parser.add_argument("--driver", choices=DRIVERS, default="sim", help="mock: no physics")
    add_modbus_arguments(parser)
    parser.add_argument("--gui", action="store_true", help="show the twin in a PyBullet window")
    parser.add_argument("--seed", type=int, default=0, help="seed for planner and servo noise")
    parser.add_argument(
        "--rate",
        type=float,
        default=60.0,
        help="control rate in Hz, at most (default 60; an RTU bus may hold less: the driver "
        "picks the rate its bus holds and says it)",
    )
    add_mode_argument(parser)
    parser.add_argument(
        "--max-lengthening",
        type=float,
        default=0.01,
        metavar="FRACTION",
        help="a shortcut may make the end-effector path this much longer than the part of the "
        "plan it replaces (default 0.01; inf: the quickest certified path, e.g. for segment "
        "mode, which stops at every waypoint)",
    )
    parser.add_argument(
        "--servo-noise-deg",
        type=float,
        default=0.0,
        help="sim driver: std. dev. of the joint measurement noise, seeded by --seed (default 0)",
    )
    parser.add_argument(
        "--servo-lag-ms",
        type=float,
        default=0.0,
        help="sim driver: delay before a command reaches the motors (default 0)",
    )
    parser.add_argument(
        "--log",
        type=Path,
        metavar="PATH",
        help="recording to write (default <logs>/<UTC time>_<scenario>_<planner>_<driver>.mcap, "
        "<logs> = the checkout's logs/ or $XDG_DATA_HOME/palletizer-twin/logs; a default name "
        "is renamed …_STOPPED.mcap or …_FAILED.mcap if the run does not succeed)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --log file")
    add_live_arguments(parser)
    add_json_flag(parser)


def add_mode_argument(parser: argparse.ArgumentParser) -> None:
    """The execution mode's flag (``twin run``, ``twin job``)."""
    parser.add_argument(
        "--mode",
        choices=MODES,
        default="auto",
        help="modbus: segment (each straight segment as one synchronised move of the drives) "
        "or stream (set-points every cycle); auto: segment on RTU or a slow link, stream on "
        "fast TCP",
    )


def add_modbus_arguments(parser: argparse.ArgumentParser) -> None:
    """The drives' flags (``twin run``, ``twin job``)."""
    parser.add_argument("--host", help="Modbus TCP host (e.g. 127.0.0.1)")
    parser.add_argument("--port", type=int, default=5020, help="Modbus TCP port (default 5020)")
    parser.add_argument("--serial", metavar="DEV", help="Modbus RTU serial device")
    parser.add_argument("--baud", type=int, default=38400, help="RTU baud rate (default 38400)")
    parser.add_argument("--parity", choices=("N", "E", "O"), help="RTU parity (profile default)")
    parser.add_argument(
        "--stopbits", type=int, choices=(1, 2), help="RTU stop bits (profile default)"
    )
    parser.add_argument("--profile", type=Path, help="drive profile TOML (default: built-in)")
    parser.add_argument("--commissioning", type=Path, help="commissioning TOML for the drives")
    parser.add_argument("--arm", action="store_true", help="allow writing to the drives")


def driver_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The driver's flags (``add_modbus_arguments`` and the common ones) as RunOptions fields;
    ``twin run`` and ``twin job`` share them."""
    return {
        "driver": args.driver,
        "host": args.host,
        "port": args.port,
        "serial": args.serial,
        "baud": args.baud,
        "parity": args.parity,
        "stopbits": args.stopbits,
        "profile": args.profile,
        "commissioning": args.commissioning,
        "arm": args.arm,
        "gui": args.gui,
        "seed": args.seed,
        "rate_hz": args.rate,
    }


def options_from_args(args: argparse.Namespace) -> RunOptions:
    """The flags as RunOptions (which checks their ranges)."""
    return RunOptions(
        planner=args.planner,
        collision=args.collision,
        resolution_deg=args.resolution,
        **driver_fields(args),
        mode=args.mode,
        max_lengthening=args.max_lengthening,
        servo_noise_deg=args.servo_noise_deg,
        servo_lag_ms=args.servo_lag_ms,
        speed=args.speed,
    )


def run(args: argparse.Namespace) -> int:
    from twin.cli.live_flags import live_options
    from twin.cli.output import print_json
    from twin.errors import EXIT_SAFETY_STOP
    from twin.pipeline import load_scenario
    from twin.pipeline import run as run_scenario

    options = options_from_args(args)
    report = run_scenario(
        load_scenario(args.scenario),
        options,
        log=args.log or True,
        force=args.force,
        handle_signals=True,
        on_note=lambda line: print(line, file=sys.stderr),
        live=live_options(args),
    )
    if args.json:
        print_json(report.to_dict())
    else:
        print_text(report)
    if report.stopped is not None:
        print(f"twin run: safety stop: {report.stopped}", file=sys.stderr)
    if report.servo_off is not None:
        print(f"twin run: {report.servo_off}", file=sys.stderr)
    if report.stopped is not None or report.servo_off is not None:
        return EXIT_SAFETY_STOP
    return 0


def print_text(report: RunReport) -> None:
    from twin.analysis.replay import MET, NOT_MET, STOPPED, UNJUDGED, requirement_text

    clearance = report.min_clearance_mm
    final = report.final_error_mm
    verdict = (
        STOPPED if report.stopped else UNJUDGED if report.met is None else
        MET if report.met else NOT_MET
    )  # fmt: skip
    lines = [
        f"scenario {report.scenario}  planner {report.planner}  driver {report.driver}",
        "final error        "
        + (f"{final:.2f} mm" if final is not None else f"none ({report.final_error_reason})"),
        "requirement        "
        + requirement_text(
            report.requirement_mm, verdict, report.stopped or report.final_error_reason
        ),
        f"max tracking error {report.max_tracking_error_mm:.2f} mm",
        f"max path deviation {report.max_path_deviation_mm:.2f} mm from the checked path",
        "min clearance      "
        + ("no obstacles" if clearance is None else f"{clearance:.1f} mm (margin included)"),
        f"duration           {report.duration_s:.2f} s (wall {report.wall_time_s:.2f} s)",
        f"log                {report.log}",
    ]
    print("\n".join(lines))
