"""Runs a sweep's jobs on Ray (the default) or a local process pool, gathering one table.

Ray: ``ray.init(num_cpus=workers)`` starts a local instance (and stops it after), or
``ray.init(address=...)`` joins an existing cluster (or uses the instance this process has
already started), where each job is a task of one CPU and at most ``workers`` run at once.
Every worker process runs its jobs one after the other, each with its own PyBullet clients
and its own MCAP. Rows arrive as runs finish; Ctrl-C cancels what is left and keeps them.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.errors import InputError
from twin.sweep.spec import RunJob, SweepSpec, expand
from twin.sweep.table import ResultsTable, columns
from twin.sweep.worker import RESULT_COLUMNS, run_one

ENGINES = ("ray", "local")
RAY_HINT = "pip install 'palletizer-twin[sweep]' (or pip install ray), or use --engine local"


@dataclass
class SweepOutcome:
    """What a sweep did: the table it wrote and its own timing."""

    out_dir: Path
    csv_path: Path
    engine: str
    workers: int
    total_runs: int
    skipped: int  # already in the table (resume)
    engine_start_s: float  # of wall_s: starting or joining Ray (0 for the local pool)
    parquet_path: Path | None = None  # None: pyarrow is not installed
    finished: int = 0
    failures: int = 0
    interrupted: bool = False
    wall_s: float = 0.0
    run_wall_s: float = 0.0  # the sum of the runs' own wall times (this session's runs)
    rows: list[dict[str, Any]] = field(default_factory=list)

    @property
    def overhead_ratio(self) -> float | None:
        """Sweep wall time × workers over the runs' own wall times (1.0 = no overhead)."""
        if not self.finished or self.run_wall_s <= 0:
            return None
        return self.wall_s * min(self.workers, self.finished) / self.run_wall_s


def is_failure(row: dict[str, Any]) -> bool:
    return bool(row.get("error")) or bool(row.get("stopped"))


def run_sweep(
    spec: SweepSpec,
    out_dir: Path,
    *,
    engine: str = "ray",
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    progress: Callable[[dict[str, Any], int], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> SweepOutcome:
    """Run every job of ``spec`` not yet in ``out_dir``'s table; ``progress(row, failures)``
    after each finished run. KeyboardInterrupt stops the sweep with the rows so far kept.

    ``workers``: runs at once (default: this machine's CPUs, or the cluster's with ``address``).
    """
    if engine not in ENGINES:
        raise InputError(f"--engine {engine!r}: choose one of {list(ENGINES)}")
    if address is not None and engine != "ray":
        raise InputError("--address needs --engine ray")
    if workers is not None and not 1 <= workers <= 1024:
        raise InputError(f"--workers {workers}: outside [1, 1024]")
    out_dir = Path(out_dir)
    jobs = expand(spec, out_dir.resolve())
    ResultsTable.check_free(out_dir, resume=resume)  # before Ray takes seconds to start
    wall0 = time.perf_counter()
    session = RaySession(address, workers) if engine == "ray" else None
    engine_start_s = time.perf_counter() - wall0
    try:
        workers = workers or (session.cpus if session else os.cpu_count() or 1)
        table = ResultsTable(out_dir, columns(spec.param_keys, RESULT_COLUMNS), resume=resume)
        todo = [j for j in jobs if j.run_id not in table.done_ids]
        outcome = SweepOutcome(
            out_dir=out_dir,
            csv_path=table.path,
            engine=engine,
            workers=workers,
            total_runs=len(jobs),
            skipped=len(jobs) - len(todo),
            engine_start_s=engine_start_s,
        )
        if on_start is not None:
            on_start(len(todo))
        try:
            rows = session.rows(todo, workers) if session else _local_rows(todo, workers)
            for row in rows:
                table.append(row)
                outcome.rows.append(row)
                outcome.finished += 1
                outcome.failures += is_failure(row)
                outcome.run_wall_s += float(row["run_wall_s"])
                if progress is not None:
                    progress(row, outcome.failures)
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            outcome.parquet_path = table.close()
    finally:
        if session is not None:
            session.close()
    outcome.wall_s = time.perf_counter() - wall0
    return outcome


class RaySession:
    """Ray for one sweep: joins the running instance or ``address``, else starts a local one
    with ``workers`` CPUs (and stops only what it started)."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        try:
            import ray
        except ImportError:
            raise InputError(
                f"the Ray engine needs Ray, which is not installed: {RAY_HINT}"
            ) from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            kwargs: dict[str, Any] = {"address": address} if address else {
                "num_cpus": workers or os.cpu_count() or 1, "include_dashboard": False
            }  # fmt: skip
            try:
                ray.init(**kwargs, log_to_driver=False, configure_logging=False)
            except ConnectionError as exc:
                raise InputError(
                    f"--address {address}: cannot join the Ray cluster: {exc}"
                ) from None
        self.cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def rows(self, jobs: list[RunJob], workers: int) -> Iterator[dict[str, Any]]:
        """Rows as runs finish, with at most ``workers`` tasks in flight."""
        ray = self.ray
        task = ray.remote(num_cpus=1, max_retries=0)(run_one)
        queue = iter(jobs)
        pending = [task.remote(job) for job in itertools.islice(queue, workers)]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                pending += [task.remote(job) for job in itertools.islice(queue, 1)]
                yield ray.get(done[0])
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()


def _local_rows(jobs: list[RunJob], workers: int) -> Iterator[dict[str, Any]]:
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)
    futures = [pool.submit(run_one, job) for job in jobs]
    try:
        for future in as_completed(futures):
            yield future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
