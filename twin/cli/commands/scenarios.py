"""``twin scenarios``: the built-in scenarios, one line each."""

from __future__ import annotations

import argparse

from twin.cli.output import add_json_flag, print_json

HELP = "list the built-in scenarios with a one-line description each"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from twin.model.scenario import builtin_names, load_scenario

    rows = []
    for name in builtin_names():
        scenario = load_scenario(name, check_collisions=False)
        rows.append({"name": name, "description": scenario.description})
    if args.json:
        print_json(rows)
    else:
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            print(f"{r['name']:<{width}}  {r['description']}")
    return 0
