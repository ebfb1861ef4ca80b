"""``twin bench live``: the control loop's rate with and without a viewer on the live view.

A scenario runs as ``twin run --live`` runs it (the recorder feeding the Foxglove server)
under three conditions: no live view, a live server with no client, and a live server with a
connected client (``twin.live.probe`` in its own process, subscribed to every channel before
the motion starts). Two pacings: the sim at its fastest (at ``--fast-rate`` Hz, so a run has
enough cycles to time: thousands, seconds of wall time) and a sim paced at real time
(``--speed 1``, at ``--rate`` Hz). After one untimed run (a process's first run is slower),
the conditions are interleaved in blocks, each block in a rotated order (A B C, B C A, ...),
so a change in the machine's other load falls on every condition alike. The loop rate is the
run's cycles over its loop wall time; the figure to watch is, per block, the rate with a
client over the rate without the live view: its median over the blocks, with the spread
(quartiles, extremes). The same ratios of cycles per CPU second of the loop's thread and of
the process are printed too: what the live view costs the loop, whatever the other load.
"""

from __future__ import annotations

import argparse
import json
import os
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
    parser.add_argument("--rate", type=float, default=60.0, help="real-time run's rate (Hz)")
    parser.add_argument(
        "--fast-rate", type=float, default=480.0, help="the fastest runs' control rate (Hz)"
    )
    parser.add_argument("--repeats", type=int, default=5, help="blocks of the fastest runs")
    parser.add_argument(
        "--paced-repeats", type=int, default=3, help="blocks of the real-time runs (default 3)"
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
            thread0, process0 = time.thread_time(), time.process_time()
            report = run(scenario, options, sink=recorder)
            thread_s, process_s = time.thread_time() - thread0, time.process_time() - process0
    finally:
        if live is not None:
            live.stop()
    out = {
        "rate_hz": report.cycles / report.wall_time_s,
        "cycles_per_thread_cpu_s": report.cycles / thread_s,
        "cycles_per_process_cpu_s": report.cycles / process_s,
        "cycles": report.cycles,
    }
    if client is not None:
        stdout, _ = client.communicate(timeout=30)
        out["client_messages"] = json.loads(stdout)["messages"]
    return out


def spread(values: list[float]) -> dict[str, float]:
    """Median, quartiles and extremes of a few figures."""
    q1, _, q3 = statistics.quantiles(values, n=4) if len(values) > 1 else [values[0]] * 3
    median = statistics.median(values)
    return {"median": median, "q1": q1, "q3": q3, "min": min(values), "max": max(values)}


def paired_ratios(runs: dict[str, list[dict[str, float]]], key: str) -> dict[str, list[float]]:
    """Per block, each live condition's ``key`` over the no-live-view run's."""
    base = [r[key] for r in runs[CONDITIONS[0]]]
    return {c: [r[key] / b for r, b in zip(runs[c], base, strict=True)] for c in CONDITIONS[1:]}


def pacing_figures(scenario: Any, options: Any, blocks: int, folder: Path) -> dict[str, Any]:
    """``blocks`` runs of each condition, interleaved in rotated order; paired ratios."""
    runs: dict[str, list[dict[str, float]]] = {c: [] for c in CONDITIONS}
    for block in range(blocks):
        for k in range(len(CONDITIONS)):
            condition = CONDITIONS[(block + k) % len(CONDITIONS)]
            runs[condition].append(_one_run(scenario, options, condition, folder))
    rates = {c: [r["rate_hz"] for r in runs[c]] for c in CONDITIONS}
    client = spread(paired_ratios(runs, "rate_hz")[CONDITIONS[2]])
    cpu_keys = ("cycles_per_thread_cpu_s", "cycles_per_process_cpu_s")
    return {
        "blocks": blocks,
        "cycles_per_run": runs[CONDITIONS[0]][0]["cycles"],
        "loop_rate_hz": {c: spread(rates[c]) for c in CONDITIONS},
        "paired_ratios_over_no_live_view": {
            c: spread(values) for c, values in paired_ratios(runs, "rate_hz").items()
        },
        # cycles per CPU second (the loop's own thread; the whole process, the live server's
        # threads included), from the start of the run (planning too): the live view's cost
        # on the loop, whatever share of the CPUs the machine's other load leaves it
        "cpu_paired_ratios_over_no_live_view": {
            key: {c: spread(v) for c, v in paired_ratios(runs, key).items()} for key in cpu_keys
        },
        "with_client_over_without_live": client["median"],
        "all_rates_hz": rates,
        "client_messages": [r["client_messages"] for r in runs[CONDITIONS[2]]],
        "goal": f">= {GOAL_RATIO}",
        "goal_met_by_median": client["median"] >= GOAL_RATIO,
    }


def measure(scenario_name: str, rates_hz: tuple[float, float], blocks: tuple[int, int]) -> dict:
    from twin.model.scenario import load_scenario
    from twin.pipeline import RunOptions

    scenario = load_scenario(scenario_name)
    figures: dict[str, Any] = {"scenario": scenario_name, "load_before": os.getloadavg()}
    with tempfile.TemporaryDirectory(prefix="twin-bench-live-") as tmp:
        # untimed: a process's first run pays for imports and first uses (encoders, PyBullet)
        _one_run(scenario, RunOptions(rate_hz=rates_hz[0]), CONDITIONS[2], Path(tmp))
        for pacing, speed, rate_hz, n in (
            ("fastest", None, rates_hz[0], blocks[0]),
            ("real time", 1.0, rates_hz[1], blocks[1]),
        ):
            options = RunOptions(rate_hz=rate_hz, speed=speed)
            figures[pacing] = {"control_rate_hz": rate_hz} | pacing_figures(
                scenario, options, n, Path(tmp)
            )
    figures["load_after"] = os.getloadavg()
    return figures


def run(args: argparse.Namespace) -> int:
    rates = (args.fast_rate, args.rate)
    if not all(1.0 <= r <= 1000.0 for r in rates) or args.repeats < 1 or args.paced_repeats < 1:
        raise InputError(
            "--rate and --fast-rate must be in [1, 1000] Hz, --repeats and --paced-repeats >= 1"
        )
    figures = measure(args.scenario, rates, (args.repeats, args.paced_repeats))
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
