"""``twin run SCENARIO``: plan, time-parameterise, execute on the sim arm or the drives, report.

The work is ``twin.pipeline.run_scenario``; this module parses, calls it and prints.
Exit 3: no path; 4: safety stop.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from twin.pipeline import PLANNERS, RunOptions

HELP = "plan a scenario and execute it on the simulated arm or on the servo drives"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.cli.live_flags import add_live_arguments
    from twin.cli.output import add_json_flag

    parser.add_argument("scenario", help="built-in scenario name or a TOML file")
    parser.add_argument("--planner", choices=PLANNERS, default="hmdp")
    parser.add_argument("--collision", choices=("body", "ee"), help="override the scenario's")
    parser.add_argument("--driver", choices=("sim", "modbus"), default="sim")
    parser.add_argument("--host", help="Modbus TCP host (e.g. 127.0.0.1)")
    parser.add_argument("--port", type=int, default=5020, help="Modbus TCP port (default 5020)")
    parser.add_argument("--serial", metavar="DEV", help="Modbus RTU serial device")
    parser.add_argument("--baud", type=int, default=38400, help="RTU baud rate (default 38400)")
    parser.add_argument("--parity", choices=("N", "E", "O"), help="RTU parity (profile default)")
    parser.add_argument("--profile", type=Path, help="drive profile TOML (default: built-in)")
    parser.add_argument("--commissioning", type=Path, help="commissioning TOML for the drives")
    parser.add_argument("--arm", action="store_true", help="allow writing to the drives")
    parser.add_argument("--gui", action="store_true", help="show the twin in a PyBullet window")
    parser.add_argument("--seed", type=int, default=0, help="seed for planner and servo noise")
    parser.add_argument("--rate", type=float, default=60.0, help="control rate in Hz (default 60)")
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
        help="recording to write (default logs/<UTC time>_<scenario>_<planner>_<driver>.mcap)",
    )
    add_live_arguments(parser)
    add_json_flag(parser)


def options_from_args(args: argparse.Namespace) -> RunOptions:
    from twin.errors import InputError

    if not 1.0 <= args.rate <= 1000.0:
        raise InputError(f"--rate {args.rate} Hz outside [1, 1000]")
    if args.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise InputError("--gui needs a display, and DISPLAY is not set")
    if args.driver == "modbus" and (args.host is None) == (args.serial is None):
        raise InputError("--driver modbus needs exactly one of --host or --serial")
    if args.driver == "modbus" and args.commissioning is None:
        raise InputError(
            "--driver modbus needs --commissioning FILE (the drives' stations, scale and signal "
            "bindings); use `--commissioning emulator` with twin servo-sim"
        )
    if not 0.0 <= args.servo_noise_deg <= 1.0:
        raise InputError(f"--servo-noise-deg {args.servo_noise_deg:g} outside [0, 1]°")
    if not 0.0 <= args.servo_lag_ms <= 500.0:
        raise InputError(f"--servo-lag-ms {args.servo_lag_ms:g} outside [0, 500] ms")
    speed = args.speed if args.speed is not None else (1.0 if args.live else None)
    if args.speed is not None and (args.driver != "sim" or args.gui):
        raise InputError("--speed paces the simulated arm; this run is in real time already")
    return RunOptions(
        planner=args.planner,
        collision=args.collision,
        driver=args.driver,
        host=args.host,
        port=args.port,
        serial=args.serial,
        baud=args.baud,
        parity=args.parity,
        profile=args.profile,
        commissioning=args.commissioning,
        arm=args.arm,
        gui=args.gui,
        seed=args.seed,
        rate_hz=args.rate,
        servo_noise_deg=args.servo_noise_deg,
        servo_lag_ms=args.servo_lag_ms,
        speed=speed if args.driver == "sim" and not args.gui else None,
    )


def run(args: argparse.Namespace) -> int:
    from twin.cli.live_flags import open_live_server
    from twin.cli.output import print_json
    from twin.errors import EXIT_SAFETY_STOP
    from twin.model.scenario import load_scenario
    from twin.pipeline import run_scenario
    from twin.recording.recorder import start_run_recording

    options = options_from_args(args)
    scenario = load_scenario(args.scenario)
    live = open_live_server(args, "run")
    try:
        tees = () if live is None else (live,)
        with start_run_recording(args.log, scenario, options, tees) as recorder:
            report = run_scenario(scenario, options, sink=recorder)
            report["log"] = str(recorder.path)
            recorder.set_result(report)
        if live is not None:
            live.linger(args.live_linger)
    finally:
        if live is not None:
            live.close()
    if args.json:
        print_json(report)
    else:
        print_text(report)
        print(f"log                {report['log']}")
    if report["stopped"] is not None:
        print(f"twin run: safety stop: {report['stopped']}", file=sys.stderr)
        return EXIT_SAFETY_STOP
    return 0


def print_text(report: dict[str, object]) -> None:
    clearance = report["min_clearance_mm"]
    lines = [
        f"scenario {report['scenario']}  planner {report['planner']}  driver {report['driver']}",
        f"final error        {report['final_error_mm']:.2f} mm",
        f"max tracking error {report['max_tracking_error_mm']:.2f} mm",
        "min clearance      "
        + ("no obstacles" if clearance is None else f"{clearance:.1f} mm (margin included)"),
        f"duration           {report['duration_s']:.2f} s (wall {report['wall_time_s']:.2f} s)",
    ]
    print("\n".join(lines))
