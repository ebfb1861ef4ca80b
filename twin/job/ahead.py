"""Box cycles planned while the boxes before them run, on the sim.

On the drives every cycle is planned and verified before anything moves
(``CyclePlanner.job_cycles``: their watchdogs never wait on the planner). ``PlannedAhead`` plans
the first box here and the others, in build order, in a worker process while the boxes
before them run (nothing waits on it but the simulated loop, and the planner's work takes the
machine's other core). Each cycle starts where the one before ends, and the cycles are the ones
``job_cycles`` makes (``CyclePlanner`` is deterministic, and each transfer starts from the
nearest path of those before it): the first cycle is sent to the worker once planned (its end
is the worker's first start, its transfers known paths there), and each cycle the worker sends
back becomes known here too (``CyclePlanner.remember``).

A box without a path raises its ``NoPathError`` when the job reaches it, the boxes before it
placed. A worker that dies (killed, out of memory) costs only time: the job plans the rest
itself, and says from which box.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from types import TracebackType

import numpy as np

from twin.job.cycle import BoxCycle, CyclePlanner
from twin.job.layout import Placement
from twin.threads import THREAD_ENV


@dataclass
class PlannedAhead:
    """The cycles of ``boxes`` as the job reaches them; a context manager that plans the first
    (``worker``, the sim) or every one (the drives) on entry, and ends the worker on exit.
    ``waited_s``: how long the job waited, between two boxes, for the worker's next cycle;
    ``worker_lost_at``: the box from which the worker was gone (killed?) and the cycles were
    planned here instead, or None."""

    cycles: CyclePlanner
    boxes: list[Placement]
    q_start: np.ndarray
    worker: bool
    waited_s: float = 0.0
    worker_lost_at: int | None = None
    _ready: list[BoxCycle] = field(default_factory=list, init=False)
    _link: Connection | None = field(default=None, init=False)
    _process: subprocess.Popen[bytes] | None = field(default=None, init=False)

    def __enter__(self) -> PlannedAhead:
        if not self.worker:
            self._ready = self.cycles.job_cycles(self.boxes, self.q_start)
            return self
        if len(self.boxes) > 1:  # started first: its imports overlap the first box's planning
            self._link, self._process = _start_worker()
            c = self.cycles
            self._link.send((c.job, c.plan, c.method, c.seed, [p.number for p in self.boxes[1:]]))
        try:
            self._ready = [self.cycles.box_cycle(self.boxes[0], self.q_start)]
            if self._link is not None:  # where to start, and its transfers' paths
                self._link.send(self._ready[0])
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        if self._link is not None:
            self._link.close()
        if self._process is not None:
            self._process.kill()  # a stopped job leaves the rest unplanned
            self._process.wait()

    def __iter__(self) -> Iterator[BoxCycle]:
        yield from self._ready
        if self._link is None:
            return
        q = self._ready[-1].segments[-1].path_deg[-1]
        for box in self.boxes[1:]:
            t0 = time.perf_counter()
            item = self._from_worker()
            if item is None:  # the worker is gone (killed?): the rest is planned here
                self.worker_lost_at = self.worker_lost_at or box.number
                item = self.cycles.box_cycle(box, q)
            elif isinstance(item, BoxCycle):  # its paths, as if planned here
                self.cycles.remember(item)
            self.waited_s += time.perf_counter() - t0
            if isinstance(item, BaseException):
                raise item
            q = item.segments[-1].path_deg[-1]
            yield item

    def _from_worker(self) -> BoxCycle | BaseException | None:
        """The worker's next cycle (or the error it met), None once it has gone."""
        if self.worker_lost_at is not None or self._link is None:
            return None
        try:
            return self._link.recv()
        except (EOFError, OSError):
            return None


def _start_worker() -> tuple[Connection, subprocess.Popen[bytes]]:
    """A fresh interpreter running this module, and a connection to it (a socket pair): not
    ``multiprocessing``'s spawn, which imports the caller's main script again in the worker."""
    ours, theirs = socket.socketpair()
    with theirs:
        process = subprocess.Popen(
            [sys.executable, "-m", __name__, str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            env={**os.environ, **THREAD_ENV},
        )
    return Connection(ours.detach()), process


def _work(link: Connection) -> None:
    """The worker: the job, then the first cycle; plan box after box and send each cycle (or the
    error that stops the job, and no more)."""
    try:
        job, plan, method, seed, numbers = link.recv()
        cycles = CyclePlanner(job, plan, method, seed)
        by_number = {p.number: p for p in plan}
        first = link.recv()
        cycles.remember(first)
        q = first.segments[-1].path_deg[-1]
        for n in numbers:
            try:
                cycle = cycles.box_cycle(by_number[n], q)
            except Exception as exc:  # the job stops there and raises it
                _send_error(link, exc)
                return
            link.send(cycle)
            q = cycle.segments[-1].path_deg[-1]
    except (EOFError, OSError):  # the job ended first
        return


def _send_error(link: Connection, exc: Exception) -> None:
    try:
        link.send(exc)
    except Exception:  # an error that does not pickle: its type and message
        link.send(RuntimeError(f"{type(exc).__name__}: {exc}"))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the job's: it ends the worker
    _work(Connection(int(sys.argv[1])))
