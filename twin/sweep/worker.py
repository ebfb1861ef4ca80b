"""One run of a sweep, as ``twin run`` does it: ``twin.pipeline.run`` recording its own MCAP.

A ``modbus`` run drives the project's servo emulator, started for that run on a free
loopback port at the scenario's start pose (in real time: such runs take seconds).

``run_one`` is what an engine ships to a worker process; it never raises for a run that
fails (no path, a safety stop, a bad parameter): the row says what happened. A worker process
serves many runs: ``warm_up`` (once, when it starts) imports what a run uses, so no run pays
for it, and ``twin.threads.THREAD_ENV`` (set before the process imports numpy) keeps it to one
thread.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import time
from collections.abc import Iterator, Sequence
from typing import Any

from twin.sweep.spec import RunJob, apply_scenario_params, run_options

RESULT_COLUMNS = (
    "feasible",
    "planning_time_s",
    "path_cost_mm",
    "optimum_cost_mm",
    "cost_ratio",
    "final_error_mm",
    "final_error_reason",
    "max_tracking_error_mm",
    "max_path_deviation_mm",
    "max_time_lag_mm",
    "min_clearance_mm",
    "obstacle_count",
    "duration_s",
    "mode",
    "stopped",
    "stop_kind",
    "error",
    "run_wall_s",
    "log",
)
# What a run imports lazily (~1 s the first time in a process; the rest follows from these).
RUN_MODULES = (
    "pybullet",
    "drivers.sim",
    "planner.api",
    "twin.pipeline",
    "twin.model.planning",
    "twin.model.world",
    "twin.execution.loop",
    "twin.execution.safety",
    "twin.execution.segment_mode",
    "twin.recording.recorder",
    "twin.recording.signals",
    "twin.analysis.replay",
    "twin.scenarios",
)


def warm_up() -> int:
    """Import what a run uses and build the message encoders, once per worker process before
    its first run (engines call it when a worker starts); returns the process id."""
    for name in RUN_MODULES:
        importlib.import_module(name)
    from twin.recording import rosmsg

    rosmsg.prepare_codecs()
    return os.getpid()


class WarmWorker:
    """One worker process serving many runs, one after the other (the Ray engine's actor)."""

    def __init__(self) -> None:
        self.pid = warm_up()

    def ready(self) -> int:
        return self.pid

    def run(self, job: RunJob) -> dict[str, Any]:
        return run_one(job)


def run_one(job: RunJob) -> dict[str, Any]:
    """Run one job in this process; the table row (parameters, then ``RESULT_COLUMNS``)."""
    from twin.errors import NoPathError, TwinError
    from twin.pipeline import load_scenario, run

    wall0 = time.perf_counter()
    row = blank_row(job)
    try:
        scenario = apply_scenario_params(load_scenario(job.scenario), job.params)
        row["obstacle_count"] = len(scenario.obstacles)
        with contextlib.ExitStack() as stack:
            drives = {}
            if job.params.get("driver") == "modbus":
                drives = stack.enter_context(emulated_drives(scenario.start_deg))
            options = run_options(job.params, **drives)
            report = run(scenario, options, log=job.log_path, force=True).to_dict()
        row.update(feasible=True, **{k: report[k] for k in RESULT_COLUMNS if k in report})
        if job.optimum:
            row["optimum_cost_mm"] = _optimum_mm(scenario, options)
            if row["optimum_cost_mm"]:
                row["cost_ratio"] = row["path_cost_mm"] / row["optimum_cost_mm"]
    except NoPathError as exc:
        row.update(feasible=False, error=str(exc), log=str(job.log_path))
    except TwinError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # a crashed run is a row, not the end of the sweep
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["run_wall_s"] = time.perf_counter() - wall0
    return row


def blank_row(job: RunJob) -> dict[str, Any]:
    """The job's parameters, every result null (a run that did not happen, until filled in)."""
    row: dict[str, Any] = {"run_id": job.run_id, "index": job.index, **job.params}
    row.update(dict.fromkeys(RESULT_COLUMNS))
    return row


@contextlib.contextmanager
def emulated_drives(start_deg: Sequence[float]) -> Iterator[dict[str, Any]]:
    """The project's servo emulator on a free loopback port, its axes at ``start_deg``, for
    one modbus run; yields the ``RunOptions`` fields that reach it (armed)."""
    from drivers.emulator import Emulator, TcpServer
    from drivers.profile import emulator_commissioning_path, load_binding

    commissioning = emulator_commissioning_path()
    binding = load_binding(None, commissioning)
    axes = binding.commissioning.axes
    units = {a.station: a.to_units(float(d)) for a, d in zip(axes, start_deg, strict=True)}
    server = TcpServer(Emulator(binding, initial_units=units), "127.0.0.1", 0).start()
    try:
        yield {
            "host": server.host,
            "port": server.port,
            "commissioning": commissioning,
            "arm": True,
        }
    finally:
        server.stop()


def _optimum_mm(scenario: Any, options: Any) -> float | None:
    """The grid optimum (Dijkstra) of the run's planning problem, or None if it has no path."""
    from twin.pipeline import plan

    result = plan(scenario, options.plan_options(), planner="astar")
    return result.path_cost_mm if result.feasible else None
