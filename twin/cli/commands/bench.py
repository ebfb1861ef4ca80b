"""``twin bench WHAT``: benchmarks that print measured figures (never timed unit tests).

Each benchmark module defines ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse

from twin.cli.commands import register

HELP = "run a benchmark and print its measured figures (JSON with --json FILE)"

BENCHES: dict[str, str] = {
    "record": "twin.bench.record",
    "plan": "twin.bench.plan",
    "control": "twin.bench.control",
    "bus": "twin.bench.bus",
    "segments": "twin.bench.segments",
    "live": "twin.bench.live",
    "sweep": "twin.bench.sweep",
    "job": "twin.bench.job",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    register(
        parser.add_subparsers(dest="bench", metavar="WHAT", required=True), BENCHES, "_bench_run"
    )


def run(args: argparse.Namespace) -> int:
    return int(args._bench_run(args) or 0)
