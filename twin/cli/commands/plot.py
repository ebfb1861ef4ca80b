"""``twin plot LOG.mcap [...] --out DIR``: PNG figures of one or several recordings."""

from __future__ import annotations

import argparse
from pathlib import Path

from twin.cli.output import add_json_flag, print_json

HELP = "PNG figures: 3D end-effector trajectories with obstacles, joint angles, tracking error"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", type=Path, nargs="+", metavar="LOG", help=".mcap recordings")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from twin.analysis.plot import plot_all
    from twin.errors import InputError
    from twin.recording.reader import load

    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {args.out}: exists and is not a folder")
    paths = plot_all([load(p) for p in args.logs], args.out)
    if args.json:
        print_json({"figures": [str(p) for p in paths]})
    else:
        print("\n".join(str(p) for p in paths))
    return 0
