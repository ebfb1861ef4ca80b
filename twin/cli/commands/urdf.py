"""``twin urdf``: regenerate urdf/palletizer.urdf from the D-H description."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "regenerate urdf/palletizer.urdf from the D-H model (or write it to --out)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, help="write here instead of urdf/palletizer.urdf")


def run(args: argparse.Namespace) -> int:
    from twin.model.urdf import write

    print(write(args.out))
    return 0
