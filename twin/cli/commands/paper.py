"""``twin paper``: run the paper's experiments (recorded), then write the report from them."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "reproduce the paper: Tables 3 and 4 and Figures 3 and 4, from recorded runs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=Path, help="run every experiment, recording into this folder")
    where.add_argument(
        "--from", dest="source", type=Path, help="rebuild the report from this folder's recordings"
    )
    parser.add_argument("--repeats", type=int, default=4, help="runs per Table 4 case (default 4)")
    parser.add_argument("--resolution", type=float, default=1.0, help="grid step in degrees")
    parser.add_argument(
        "--drivers",
        default="sim,modbus",
        help="Table 4 drivers, comma-separated: sim, modbus (default both)",
    )


def run(args: argparse.Namespace) -> int:
    from twin.errors import InputError
    from twin.paper.experiments import DRIVERS, run_all
    from twin.paper.report import build

    drivers = tuple(d for d in args.drivers.split(",") if d)
    unknown = sorted(set(drivers) - set(DRIVERS))
    if unknown or not drivers:
        raise InputError(f"--drivers: {','.join(unknown) or 'empty'}: allowed sim, modbus")
    if not 1 <= args.repeats <= 50:
        raise InputError(f"--repeats: {args.repeats} is outside the allowed range [1, 50]")
    if not 0.5 <= args.resolution <= 30:
        raise InputError(
            f"--resolution: {args.resolution:g} is outside the allowed range [0.5, 30]°"
        )
    folder = args.source or args.out
    if args.out is not None:
        run_all(args.out, repeats=args.repeats, resolution_deg=args.resolution, drivers=drivers)
    elif not folder.is_dir():
        raise InputError(f"--from: {folder}: no such folder")
    report = build(folder)
    print(f"twin paper: report written to {report}")
    return 0
