"""One run of a sweep, as ``twin run`` does it: the pipeline with its own recorder and MCAP.

A ``modbus`` run drives the project's servo emulator, started for that run on a free
loopback port at the scenario's start pose (in real time: such runs take seconds).

``run_one`` is what an engine ships to a worker process; it never raises for a run that
fails (no path, a safety stop, a bad parameter): the row says what happened.
"""

from __future__ import annotations

import contextlib
import dataclasses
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
    "max_tracking_error_mm",
    "path_deviation_mm",
    "min_clearance_mm",
    "obstacle_count",
    "duration_s",
    "stopped",
    "stop_kind",
    "error",
    "run_wall_s",
    "log",
)


def run_one(job: RunJob) -> dict[str, Any]:
    """Run one job in this process; the table row (parameters, then ``RESULT_COLUMNS``)."""
    from twin.errors import NoPathError, TwinError
    from twin.model.scenario import load_scenario
    from twin.pipeline import run_scenario
    from twin.recording.recorder import start_run_recording

    wall0 = time.perf_counter()
    row: dict[str, Any] = {"run_id": job.run_id, "index": job.index, **job.params}
    row.update(dict.fromkeys(RESULT_COLUMNS))
    try:
        scenario = apply_scenario_params(load_scenario(job.scenario), job.params)
        row["obstacle_count"] = len(scenario.obstacles)
        options = run_options(job.params)
        with contextlib.ExitStack() as stack:
            if options.driver == "modbus":
                drives = stack.enter_context(emulated_drives(scenario.start_deg))
                options = dataclasses.replace(options, **drives)
            recorder = stack.enter_context(start_run_recording(job.log_path, scenario, options))
            report = run_scenario(scenario, options, sink=recorder)
            report["log"] = str(recorder.path)
            recorder.set_result(report)
        row.update(
            feasible=True,
            log=str(job.log_path),
            **{k: report.get(k) for k in RESULT_COLUMNS if k in report and k != "log"},
        )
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
    from twin.errors import NoPathError
    from twin.pipeline import plan_path

    try:
        return plan_path(scenario, dataclasses.replace(options, planner="astar")).path_cost_mm
    except NoPathError:
        return None
