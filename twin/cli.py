"""The ``twin`` command line: one module per command under ``twin.commands``.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Heavy imports stay inside ``run`` so ``twin --help`` is quick.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from twin.commands import register
from twin.errors import UserError

COMMANDS: dict[str, str] = {
    "scenarios": "twin.commands.scenarios",
    "check": "twin.commands.check",
    "plan": "twin.commands.plan",
    "run": "twin.commands.run",
    "servo-sim": "twin.commands.servo_sim",
    "replay": "twin.commands.replay",
    "compare": "twin.commands.compare",
    "plot": "twin.commands.plot",
    "log": "twin.commands.log",
    "paper": "twin.commands.paper",
    "bench": "twin.commands.bench",
    "urdf": "twin.commands.urdf",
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
    except UserError as exc:
        print(f"twin {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: stop quietly, as Unix tools do.
        sys.stderr.close()
        return 141


if __name__ == "__main__":
    sys.exit(main())
