"""Shared output helpers: ``--json`` on stdout, plain text otherwise."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from twin.jsonable import to_jsonable


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", action="store_true", help="print one machine-readable JSON object on stdout"
    )


def print_json(obj: Any) -> None:
    json.dump(to_jsonable(obj), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
