"""``twin bench live``: the control loop's rate with and without a viewer on the live view.

A scenario runs as ``twin run --live`` runs it (the recorder feeding the Foxglove server),
interleaved under three conditions: no live view, a live server with no client, and a live
server with a connected client (``twin.live.probe`` in its own process, subscribed to every
channel before the motion starts). Two pacings: the sim at its fastest and a sim paced at
real time (``--speed 1``). The loop rate is the run's cycles over its loop wall time; the
figure to watch is the rate with a client over the rate without the live view (medians, and
the best of each: the runs least disturbed by other load on the machine).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from twin.errors import InputError

HELP = "control-loop rate with and without a client on the live view (twin run --live)"
CONDITIONS = ("no live view", "live, no client", "live + client")
GOAL_RATIO = 0.95
SUBSCRIBE_TIMEOUT_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="detour-sphere", help="scenario to run")
    parser.add_argument("--rate", type=float, default=60.0, help="control rate in Hz")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (median)")
    parser.add_argument(
        "--paced-repeats", type=int, default=1, help="repeats of the real-time run (default 1)"
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def _one_run(scenario: Any, options: Any, condition: str, folder: Path) -> dict[str, float]:
    from twin.pipeline import LiveOptions, open_live, record_run, run
    from twin.recording.recorder import CHANNELS

    live = None if condition == CONDITIONS[0] else open_live(LiveOptions("127.0.0.1:0"))
    client = None
    try:
        sinks = () if live is None else (live,)
        with record_run(
            scenario, options, folder / "run.mcap", force=True, sinks=sinks
        ) as recorder:
            if live is not None and condition == CONDITIONS[2]:
                client = subprocess.Popen(
                    [sys.executable, "-m", "twin.live.probe", live.url],
                    stdout=subprocess.PIPE,
                    text=True,
                )
                deadline = time.monotonic() + SUBSCRIBE_TIMEOUT_S
                while live.subscriptions < len(CHANNELS):
                    if time.monotonic() > deadline or client.poll() is not None:
                        raise InputError("the probe client did not subscribe to every channel")
                    time.sleep(0.02)
            report = run(scenario, options, sink=recorder)
    finally:
        if live is not None:
            live.stop()
    out = {"rate_hz": report.cycles / report.wall_time_s, "cycles": report.cycles}
    if client is not None:
        stdout, _ = client.communicate(timeout=30)
        out["client_messages"] = json.loads(stdout)["messages"]
    return out


def measure(scenario_name: str, rate_hz: float, repeats: int, paced_repeats: int) -> dict:
    from twin.model.scenario import load_scenario
    from twin.pipeline import RunOptions

    scenario = load_scenario(scenario_name)
    figures: dict[str, Any] = {"scenario": scenario_name, "control_rate_hz": rate_hz}
    with tempfile.TemporaryDirectory(prefix="twin-bench-live-") as tmp:
        for pacing, speed, n in (("fastest", None, repeats), ("real time", 1.0, paced_repeats)):
            options = RunOptions(rate_hz=rate_hz, speed=speed)
            runs: dict[str, list[dict[str, float]]] = {c: [] for c in CONDITIONS}
            for _ in range(n):
                for condition in CONDITIONS:
                    runs[condition].append(_one_run(scenario, options, condition, Path(tmp)))
            rates = {c: statistics.median(r["rate_hz"] for r in runs[c]) for c in CONDITIONS}
            best = {c: max(r["rate_hz"] for r in runs[c]) for c in CONDITIONS}
            figures[pacing] = {
                "repeats": n,
                "loop_rate_hz": rates,
                "best_loop_rate_hz": best,
                "best_with_client_over_best_without_live": best[CONDITIONS[2]]
                / best[CONDITIONS[0]],
                "all_rates_hz": {c: [r["rate_hz"] for r in runs[c]] for c in CONDITIONS},
                "cycles": runs[CONDITIONS[0]][0]["cycles"],
                "client_messages": [r["client_messages"] for r in runs[CONDITIONS[2]]],
                "with_client_over_without_live": rates[CONDITIONS[2]] / rates[CONDITIONS[0]],
                "goal": f">= {GOAL_RATIO}",
            }
    return figures


def run(args: argparse.Namespace) -> int:
    if not 1.0 <= args.rate <= 1000.0 or args.repeats < 1 or args.paced_repeats < 1:
        raise InputError("--rate must be in [1, 1000] Hz, --repeats and --paced-repeats >= 1")
    figures = measure(args.scenario, args.rate, args.repeats, args.paced_repeats)
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
