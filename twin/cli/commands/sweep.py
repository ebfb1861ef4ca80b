"""``twin sweep SPEC --out DIR``: many variations of a scenario on Ray (or a local pool).

The work is ``twin.sweep``; this module parses, shows a progress bar and prints the summary.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "run a grid or a random sample of variations of a scenario, one table of results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from twin.cli.output import add_json_flag
    from twin.sweep.engine import ENGINES

    parser.add_argument("spec", type=Path, help="sweep spec (TOML; see examples/sweeps/)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the table and MCAPs")
    parser.add_argument(
        "--workers", type=int, help="runs at once (default: the CPUs here, or the cluster's)"
    )
    parser.add_argument(
        "--address",
        help="an existing Ray cluster (auto, HEAD:6379 or ray://HEAD:10001); its nodes need "
        "this package installed, and --out on a path they share",
    )
    parser.add_argument("--engine", choices=ENGINES, default="ray", help="default ray")
    parser.add_argument("--resume", action="store_true", help="skip runs already in the table")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from twin.cli.output import print_json
    from twin.sweep import load_spec, run_sweep, write_summary
    from twin.sweep.table import read_rows

    spec = load_spec(args.spec)
    bar: list[tqdm] = []

    def start(total: int) -> None:
        bar.append(tqdm(total=total, unit="run", desc=spec.name, file=sys.stderr))

    def progress(_row: dict, failures: int) -> None:
        bar[0].set_postfix(failures=failures, refresh=False)
        bar[0].update()

    outcome = run_sweep(
        spec,
        args.out,
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        resume=args.resume,
        progress=progress,
        on_start=start,
    )
    if bar:
        bar[0].close()
    rows = read_rows(outcome.csv_path)
    summary, figures = write_summary(rows, spec.param_keys, spec.varied, args.out)
    report = {
        "spec": str(args.spec),
        "engine": outcome.engine,
        "workers": outcome.workers,
        "runs": outcome.total_runs,
        "skipped": outcome.skipped,
        "finished_now": outcome.finished,
        "interrupted": outcome.interrupted,
        "wall_s": outcome.wall_s,
        "run_wall_s": outcome.run_wall_s,
        "engine_start_s": outcome.engine_start_s,
        "overhead_ratio": outcome.overhead_ratio,
        "table": str(outcome.csv_path),
        "parquet": None if outcome.parquet_path is None else str(outcome.parquet_path),
        "summary": {k: v for k, v in summary.items() if k != "per_parameter"},
    }
    if args.json:
        print_json(report)
    else:
        state = "interrupted" if outcome.interrupted else "done"
        print(
            f"{spec.name}: {state}, {len(rows)} of {outcome.total_runs} runs in the table "
            f"({outcome.skipped} resumed, {outcome.finished} now in {outcome.wall_s:.1f} s), "
            f"{summary['feasible']} feasible, {summary['failures']} failed"
        )
        for failure in summary["failure_list"][:10]:
            varied = ", ".join(f"{k}={failure['params'][k]}" for k in spec.varied)
            print(f"  failed #{failure['index']} ({varied}): {failure['why']}")
        if summary["failures"] > 10:
            print(f"  ... {summary['failures'] - 10} more in {args.out / 'summary.json'}")
        parquet = outcome.parquet_path or (
            "(no results.parquet: pyarrow is not installed; pip install 'palletizer-twin[sweep]')"
        )
        print(f"table   {outcome.csv_path}  {parquet}")
        print(f"summary {args.out / 'summary.json'}  " + "  ".join(str(f) for f in figures))
    return 130 if outcome.interrupted else 0
