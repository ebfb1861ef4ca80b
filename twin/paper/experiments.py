"""``twin paper``: the paper's experiments, each recorded to MCAP, then a report from them.

The experiments are run the way a user runs them: each one is a ``twin plan`` or ``twin run``
process writing its own recording (so planning times are those of a fresh process), and the
hardware-in-the-loop runs go through ``twin servo-sim`` started as a separate process. The
report (``report.md`` and its PNG figures) is computed from the recordings alone, so
``twin paper --from DIR`` rebuilds it without re-running anything, and ``twin replay`` on any
recording gives the same numbers.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from twin.errors import EXIT_NO_PATH, EXIT_SAFETY_STOP, InputError


@dataclass(frozen=True)
class PlanCase:
    """One row pair of Table 3: a scenario under a collision model, planned by MDP and HMDP."""

    key: str
    scenario: str
    collision: str
    label: str
    paper_row: str | None  # "free" or "obstacle": the paper's Table 3 row it stands beside


@dataclass(frozen=True)
class RunCase:
    """One group of Table 4 rows: repeated runs of the HMDP plan on one driver.

    ``may_stop``: the plan comes from the paper's end-effector model, so the run's whole-arm
    guard may refuse it; that safety stop is a result to report, not a failure.
    """

    key: str
    scenario: str
    collision: str
    driver: str
    label: str
    may_stop: bool = False


PLAN_CASES: tuple[PlanCase, ...] = (
    PlanCase("free", "paper-free", "body", "no obstacle", "free"),
    PlanCase("sphere-ee", "paper-sphere", "ee", "paper's sphere, end-effector model", "obstacle"),
    PlanCase("sphere-body", "paper-sphere", "body", "paper's sphere, whole-arm model", "obstacle"),
    PlanCase("detour", "detour-sphere", "body", "detour sphere, whole-arm model", None),
    PlanCase("pallet", "pallet", "body", "pallet cell, whole-arm model", None),
)
# The flat model solved both ways (value-iteration sweeps as the paper; label-setting as the
# HMDP's levels), the HMDP, and the exact search for the grid optimum.
PLANNERS: tuple[str, ...] = ("mdp", "mdp-label", "hmdp", "astar")
RUN_SCENARIOS: tuple[tuple[str, str, str, str, bool], ...] = (
    ("free", "paper-free", "body", "no obstacle", False),
    ("sphere-ee", "paper-sphere", "ee", "paper's sphere planned with its end-effector model", True),
    ("detour", "detour-sphere", "body", "detour sphere (whole-arm model)", False),
)
DRIVERS: tuple[str, ...] = ("sim", "modbus")
# The simulated servos of Table 4's sim runs: encoder noise (seeded per run) and command lag.
SIM_NOISE_DEG = 0.01
SIM_LAG_MS = 20.0


def run_cases(drivers: Sequence[str] = DRIVERS) -> list[RunCase]:
    return [
        RunCase(f"{key}-{driver}", scenario, collision, driver, label, may_stop)
        for driver in drivers
        for key, scenario, collision, label, may_stop in RUN_SCENARIOS
    ]


@dataclass(frozen=True)
class Experiment:
    """One process to run and the recording it writes."""

    name: str
    argv: tuple[str, ...]
    log: Path
    ok_codes: tuple[int, ...] = (0,)


def plan_experiments(out: Path, resolution_deg: float) -> list[Experiment]:
    experiments = []
    for case in PLAN_CASES:
        for planner in PLANNERS:
            log = out / f"plan_{case.key}_{planner}.mcap"
            argv = (
                "plan", case.scenario, "--planner", planner, "--collision", case.collision,
                "--resolution", f"{resolution_deg:g}", "--no-optimum", "--json", "--force", "--log",
                str(log),
            )  # fmt: skip
            experiments.append(Experiment(log.stem, argv, log, ok_codes=(0, EXIT_NO_PATH)))
    return experiments


def run_experiments(out: Path, repeats: int, drivers: Sequence[str]) -> list[Experiment]:
    experiments = []
    for number, case in enumerate(run_cases(drivers)):
        for repeat in range(1, repeats + 1):
            seed = 100 * number + repeat  # a different noise sequence for every run
            log = out / f"run_{case.key}_{seed}.mcap"
            argv = (
                "run", case.scenario, "--planner", "hmdp", "--collision", case.collision,
                "--seed", str(seed), "--json", "--log", str(log), "--force",
            )  # fmt: skip
            if case.driver == "modbus":
                argv = (*argv, "--driver", "modbus", "--commissioning", "emulator", "--arm")
            else:
                noise = f"{SIM_NOISE_DEG:g}", f"{SIM_LAG_MS:g}"
                argv = (*argv, "--servo-noise-deg", noise[0], "--servo-lag-ms", noise[1])
            ok_codes = (0, EXIT_SAFETY_STOP) if case.may_stop else (0,)
            experiments.append(Experiment(log.stem, argv, log, ok_codes))
    return experiments


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def servo_emulator(start_deg: str) -> Iterator[int]:
    """A ``twin servo-sim`` process on a free loopback port, stopped (SIGTERM) afterwards."""
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "twin", "servo-sim", "--port", str(port), "--start-deg", start_deg],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            line = proc.stdout.readline() if proc.stdout else ""
            if "ready" in line:
                break
            if proc.poll() is not None:
                raise InputError(f"servo emulator exited early: {proc.stderr.read().strip()}")
        else:
            raise InputError("servo emulator did not report ready within 15 s")
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def _run(experiment: Experiment, extra: Sequence[str] = ()) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "twin", *experiment.argv, *extra],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    if proc.returncode not in experiment.ok_codes:
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise InputError(f"{experiment.name}: `twin {' '.join(experiment.argv)}` failed: {last}")
    return json.loads(proc.stdout) if proc.stdout.strip() else {}


def start_deg_of(scenario: str) -> str:
    from twin.model.scenario import load_scenario

    return ",".join(f"{v:.6f}" for v in load_scenario(scenario, check_collisions=False).start_deg)


def run_all(out: Path, *, repeats: int, resolution_deg: float, drivers: Sequence[str]) -> None:
    """Run every experiment (progress bar on stderr), each writing its MCAP under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    plans = plan_experiments(out, resolution_deg)
    runs = run_experiments(out, repeats, drivers)
    with tqdm(total=len(plans) + len(runs), desc="twin paper", unit="run", file=sys.stderr) as bar:
        for experiment in plans:
            bar.set_postfix_str(experiment.name)
            _run(experiment)
            bar.update()
        for experiment in runs:
            bar.set_postfix_str(experiment.name)
            if "--driver" in experiment.argv:
                scenario = experiment.argv[1]
                with servo_emulator(start_deg_of(scenario)) as port:
                    _run(experiment, ("--host", "127.0.0.1", "--port", str(port)))
            else:
                _run(experiment)
            bar.update()


def case_of(log: Path) -> tuple[str, str, str]:
    """(kind, case key, planner or seed) from a recording's file name."""
    match = re.fullmatch(r"(plan|run)_(.+)_([^_]+)", log.stem)
    if not match:
        raise InputError(f"{log}: not a `twin paper` recording name")
    return match.group(1), match.group(2), match.group(3)
