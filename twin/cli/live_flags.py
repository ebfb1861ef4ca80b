"""The ``--live [HOST:PORT]``, ``--speed X`` and ``--live-linger S`` flags of run and replay."""

from __future__ import annotations

import argparse

from twin.pipeline import LiveOptions


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live",
        nargs="?",
        const=LiveOptions.address,
        metavar="HOST:PORT",
        help=f"serve the run to Foxglove over WebSocket (default {LiveOptions.address}; another "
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
        default=LiveOptions.linger_s,
        metavar="S",
        help=f"keep the live server up S seconds after the end (default {LiveOptions.linger_s:g})",
    )


def live_options(args: argparse.Namespace) -> LiveOptions | None:
    """The flags as LiveOptions (which checks them); None without --live."""
    if args.live is None:
        return None
    return LiveOptions(address=args.live, linger_s=args.live_linger)
