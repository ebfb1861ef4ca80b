"""The ``twin`` command line: one module per command under ``twin.cli.commands``.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Heavy imports stay inside ``run`` so ``twin --help`` is quick.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from twin.cli.commands import register
from twin.errors import TwinError, exit_code

COMMANDS: dict[str, str] = {
    "scenarios": "twin.cli.commands.scenarios",
    "check": "twin.cli.commands.check",
    "plan": "twin.cli.commands.plan",
    "run": "twin.cli.commands.run",
    "job": "twin.cli.commands.job",
    "servo-sim": "twin.cli.commands.servo_sim",
    "replay": "twin.cli.commands.replay",
    "compare": "twin.cli.commands.compare",
    "plot": "twin.cli.commands.plot",
    "log": "twin.cli.commands.log",
    "paper": "twin.cli.commands.paper",
    "sweep": "twin.cli.commands.sweep",
    "bench": "twin.cli.commands.bench",
    "urdf": "twin.cli.commands.urdf",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twin",
        description="Digital twin of a 3-joint palletizing robot: plan, simulate, drive, record.",
    )
    register(
        parser.add_subparsers(dest="command", metavar="COMMAND", required=True), COMMANDS, "_run"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except TwinError as exc:
        print(f"twin {args.command}: {exc}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: stop quietly, as Unix tools do.
        sys.stderr.close()
        return 141


if __name__ == "__main__":
    sys.exit(main())
