"""The ``--live [HOST:PORT]``, ``--speed X`` and ``--live-linger S`` flags of run and replay."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from twin.errors import InputError

if TYPE_CHECKING:
    from twin.live import LiveServer

DEFAULT_ADDRESS = "127.0.0.1:8765"
LINGER_RANGE_S = (0.0, 3600.0)


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_ADDRESS,
        metavar="HOST:PORT",
        help=f"serve the run to Foxglove over WebSocket (default {DEFAULT_ADDRESS}; another "
        "interface only when given)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        metavar="X",
        help="pace a simulated run (or a replay) at X × real time (default 1 with --live)",
    )
    parser.add_argument(
        "--live-linger",
        type=float,
        default=2.0,
        metavar="S",
        help="keep the live server up S seconds after the end (default 2)",
    )


def open_live_server(args: argparse.Namespace, command: str) -> LiveServer | None:
    """The live server the flags ask for (None without --live); says where it serves."""
    from twin.live import check_speed, open_live

    if args.speed is not None:
        check_speed(args.speed)
    lo, hi = LINGER_RANGE_S
    if not lo <= args.live_linger <= hi:
        raise InputError(f"--live-linger {args.live_linger:g} outside [{lo:g}, {hi:g}] s")
    live = open_live(args.live)
    if live is not None:
        where = "" if live.address.loopback else " (reachable from the network)"
        print(f"twin {command}: live view at {live.url}{where}", file=sys.stderr)
    return live
