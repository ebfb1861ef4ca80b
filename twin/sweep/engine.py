"""Runs a sweep's jobs on Ray (the default) or a local process pool, gathering one table.

Both engines keep ``workers`` processes warm for the whole sweep: each one is started once,
imports what a run uses before its first run (``twin.sweep.worker.warm_up``, counted in the
engine's start, not in the runs) and then serves runs one after the other, each with its own
PyBullet clients and its own MCAP; each has one BLAS/OpenMP thread (``THREAD_ENV``).

Ray: ``ray.init(num_cpus=workers)`` starts a local instance (and stops it after), or
``ray.init(address=...)`` joins an existing cluster (or uses the instance this process has
already started); a worker is an actor of one CPU (``WarmWorker``), at most the cluster's
CPUs of them. The local engine is a spawn ``ProcessPoolExecutor``. Rows arrive as runs
finish; Ctrl-C cancels what is left and keeps them.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from twin.errors import InputError
from twin.sweep.spec import RunJob, SweepSpec, expand
from twin.sweep.table import ResultsTable, columns
from twin.sweep.worker import RESULT_COLUMNS, WarmWorker, blank_row, run_one, warm_up
from twin.threads import THREAD_ENV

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
    engine_start_s: float  # of wall_s: starting the engine and warming its workers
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
    worker_env: Mapping[str, str] = THREAD_ENV,
) -> SweepOutcome:
    """Run every job of ``spec`` not yet in ``out_dir``'s table; ``progress(row, failures)``
    after each finished run. KeyboardInterrupt stops the sweep with the rows so far kept.

    ``workers``: runs at once (default: this machine's CPUs, or the cluster's with ``address``;
    never more than the runs). ``worker_env``: environment variables of the worker processes
    (default: one BLAS/OpenMP thread each; ``{}`` leaves them as they are, for comparison).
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
    pool: Engine = (
        RayEngine(address, workers, len(jobs), worker_env)
        if engine == "ray"
        else LocalEngine(min(workers or os.cpu_count() or 1, len(jobs)), worker_env)
    )
    engine_start_s = time.perf_counter() - wall0
    try:
        table = ResultsTable(out_dir, columns(spec.param_keys, RESULT_COLUMNS), resume=resume)
        todo = [j for j in jobs if j.run_id not in table.done_ids]
        outcome = SweepOutcome(
            out_dir=out_dir,
            csv_path=table.path,
            engine=engine,
            workers=pool.workers,
            total_runs=len(jobs),
            skipped=len(jobs) - len(todo),
            engine_start_s=engine_start_s,
        )
        if on_start is not None:
            on_start(len(todo))
        try:
            for row in pool.rows(todo):
                table.append(row)
                outcome.rows.append(row)
                outcome.finished += 1
                outcome.failures += is_failure(row)
                outcome.run_wall_s += float(row["run_wall_s"] or 0.0)
                if progress is not None:
                    progress(row, outcome.failures)
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            outcome.parquet_path = table.close()
    finally:
        pool.close()
    outcome.wall_s = time.perf_counter() - wall0
    return outcome


class Engine(Protocol):
    """Warm worker processes running jobs: ``rows`` yields each job's row as it finishes."""

    workers: int

    def rows(self, jobs: list[RunJob]) -> Iterator[dict[str, Any]]: ...

    def close(self) -> None: ...


class RayEngine:
    """Ray for one sweep: joins the running instance or ``address``, else starts a local one
    with ``workers`` CPUs (and stops only what it started); then one warm actor per worker."""

    def __init__(
        self, address: str | None, workers: int | None, runs: int, env: Mapping[str, str]
    ) -> None:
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
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.workers = max(1, min(workers or cpus, cpus, runs))
        options: dict[str, Any] = {"num_cpus": 1, "max_restarts": 0, "max_task_retries": 0}
        if env:
            options["runtime_env"] = {"env_vars": dict(env)}
        self._actor_class = ray.remote(WarmWorker).options(**options)
        self.actors: list[Any] = []
        try:
            self.actors = [self._actor_class.remote() for _ in range(self.workers)]
            ray.get([a.ready.remote() for a in self.actors])  # warm before the first run
        except BaseException:
            self.close()
            raise

    def rows(self, jobs: list[RunJob]) -> Iterator[dict[str, Any]]:
        """Rows as runs finish, each actor running one job at a time; a job whose worker died
        is a row saying so (and a new worker takes the actor's place)."""
        ray = self.ray
        queue = iter(jobs)
        pending: dict[Any, tuple[int, RunJob]] = {}

        def submit(slot: int) -> None:
            job = next(queue, None)
            if job is not None:
                pending[self.actors[slot].run.remote(job)] = (slot, job)

        for slot in range(len(self.actors)):
            submit(slot)
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            slot, job = pending.pop(ref)
            try:
                row = ray.get(ref)
            except ray.exceptions.RayError as exc:  # the worker process died under the run
                row = blank_row(job) | {"error": f"worker lost: {type(exc).__name__}"}
                self.actors[slot] = self._actor_class.remote()
            submit(slot)
            yield row

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []
        if self.started:
            self.ray.shutdown()
            self.started = False


class LocalEngine:
    """A spawn process pool of ``workers`` processes, each warmed up when it starts."""

    def __init__(self, workers: int, env: Mapping[str, str]) -> None:
        self.workers = max(1, workers)
        self.pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=warm_up,
        )
        with child_environment(env):  # the pool starts a process per submit, up to workers
            wait([self.pool.submit(os.getpid) for _ in range(self.workers)])

    def rows(self, jobs: list[RunJob]) -> Iterator[dict[str, Any]]:
        futures = [self.pool.submit(run_one, job) for job in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            for future in futures:
                future.cancel()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def child_environment(env: Mapping[str, str]) -> Iterator[None]:
    """``env`` in this process's environment while child processes are started (they copy it
    at start; this process, its numpy already loaded, is not affected), then as it was."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
