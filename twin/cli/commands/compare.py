"""``twin compare A.mcap B.mcap [...]``: figures side by side and joint-trajectory differences."""

from __future__ import annotations

import argparse
from pathlib import Path

from twin.cli.output import add_json_flag, print_json

HELP = "compare recordings: Table 4 figures side by side, per-joint trajectory differences"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="two or more .mcap")
    parser.add_argument("--tolerance", type=float, metavar="MM", help="final-error requirement")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from twin.analysis.compare import compare
    from twin.errors import InputError
    from twin.recording.reader import load

    if len(args.logs) < 2:
        raise InputError("compare needs at least two recordings")
    if args.tolerance is not None and not 0.0 < args.tolerance <= 10_000.0:
        raise InputError(f"--tolerance {args.tolerance} mm outside (0, 10000]")
    result = compare([load(p) for p in args.logs], args.tolerance)
    if args.json:
        print_json(result.as_dict())
        return 0
    for i, path in enumerate(args.logs):
        print(f"#{i + 1}  {path}")
    rows = result.table()
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip())
    print("\njoint differences against #1 (measured joints, on #1's times over the overlap):")
    for i, d in enumerate(result.differences, start=2):
        if d.max_abs_deg is None:
            print(f"  #{i}: no overlapping trajectory")
            continue
        per_joint = ", ".join(
            f"joint{j + 1} max {m:.3f}° rms {r:.3f}°"
            for j, (m, r) in enumerate(zip(d.max_abs_deg, d.rms_deg, strict=True))
        )
        span_s = d.overlap_s[1] - d.overlap_s[0]
        print(f"  #{i}: {per_joint} ({d.samples} samples over {span_s:.2f} s)")
    return 0
