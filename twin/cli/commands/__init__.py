"""One module per ``twin`` subcommand (see ``twin.cli.app.COMMANDS``).

Each module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Mapping


def register(sub: argparse._SubParsersAction, table: Mapping[str, str], run_attr: str) -> None:
    """Add one subparser per ``name -> module`` entry; its ``run`` lands in ``args.<run_attr>``."""
    for name, module_name in table.items():
        module = importlib.import_module(module_name)
        parser = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(parser)
        parser.set_defaults(**{run_attr: module.run})
