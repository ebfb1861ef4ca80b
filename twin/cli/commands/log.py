"""``twin log recover BROKEN FIXED`` and ``twin log info FILE``: recordings as files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twin.cli.output import add_json_flag, print_json

HELP = "recover a recording cut short by a crash, or summarise a recording"
EXIT_LOST = 6
RECOVER_EPILOG = (
    "exit codes: 0 nothing was lost; 6 something was lost (listed; the rest is in FIXED); "
    "2 bad input (no such file, FIXED exists without --force, cannot write FIXED)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    rec = sub.add_parser(
        "recover",
        help="copy every intact record of a cut or damaged MCAP file, and say what was lost",
        epilog=RECOVER_EPILOG,
    )
    rec.add_argument("broken", type=Path, help="the cut or damaged .mcap")
    rec.add_argument("fixed", type=Path, help="where to write the valid, indexed copy")
    rec.add_argument("--force", action="store_true", help="overwrite FIXED if it exists")
    add_json_flag(rec)
    info = sub.add_parser("info", help="channels, message counts, duration and metadata")
    info.add_argument("file", type=Path, help="a finished .mcap recording")
    add_json_flag(info)


def run(args: argparse.Namespace) -> int:
    if args.log_command == "recover":
        return _recover(args)
    return _info(args)


def _recover(args: argparse.Namespace) -> int:
    from twin.recording.recover import recover

    report = recover(args.broken, args.fixed, force=args.force)
    if args.json:
        print_json({"fixed": str(args.fixed), **report.as_dict()})
    else:
        print(
            f"{args.fixed}: {report.messages} messages on {report.channels} channels "
            f"({report.chunks} intact chunks), {report.attachments} attachments, "
            f"{report.metadata} metadata records"
        )
        for repair in report.repairs:
            print(f"  repaired: {repair}")
        for loss in report.losses:
            print(f"  lost: {loss.summary()}")
    if not report.lost:
        return 0
    known = report.messages_lost
    count = "an unknown number of messages" if known is None else f"{known} messages"
    print(
        f"twin log recover: {count} lost in {len(report.losses)} place(s); "
        f"the rest is in {args.fixed}",
        file=sys.stderr,
    )
    return EXIT_LOST


def _info(args: argparse.Namespace) -> int:
    from twin.recording.reader import summarize

    info = summarize(args.file)
    if args.json:
        print_json(info)
        return 0
    print(f"{args.file}: profile {info['profile']!r}, {info['duration_s']:.3f} s")
    if not info["complete"]:
        print("  INCOMPLETE: no result record (its writer never closed it)")
    elif info["outcome"]:
        why = f": {info['stopped']}" if info["stopped"] and info["outcome"] != "completed" else ""
        print(f"  outcome {info['outcome'].upper() if why else info['outcome']}{why}")
    if info["recovered_from"]:
        print(f"  recovered from {info['recovered_from']}")
        for loss in info["lost"]:
            print(f"  lost: {loss}")
    width = max((len(c["topic"]) for c in info["channels"]), default=0)
    for c in info["channels"]:
        print(f"  {c['topic']:<{width}}  {c['messages']:>8}  {c['type']}")
    for name, keys in info["metadata"].items():
        print(f"  metadata {name}: {len(keys)} keys")
    for name in info["attachments"]:
        print(f"  attachment {name}")
    return 0
