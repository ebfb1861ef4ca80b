"""SIGINT and SIGTERM during a recorded run: logged, then the run unwinds and stops safely.

No constructor installs a handler: the process owner (the command line, or a script) opts in
for the time a recorder is open: ``with stop_on_signals(start_run_recording(...)) as rec:``.
A signal is logged as a ``signal`` event (flushed) between two writes, never inside one, then
raised as ``KeyboardInterrupt`` (SIGINT) or ``SystemExit(128 + n)`` (SIGTERM), so the run
loop's ``finally`` stops the drives and logs it, and the recorder closes a complete file. The
handlers stay until the file is closed, so a second signal cannot cut the close short.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from twin.recording.recorder import RunRecorder

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stop_on_signals(recorder: RunRecorder) -> Iterator[RunRecorder]:
    """Enter ``recorder`` with the handlers installed; restore the previous ones after close."""
    if threading.current_thread() is not threading.main_thread():
        with recorder:
            yield recorder
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        def stop() -> None:
            recorder.note_signal(signal.Signals(signum).name)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)

        recorder.call_when_idle(stop)

    previous = {sig: signal.signal(sig, handler) for sig in SIGNALS}
    try:
        with recorder:
            yield recorder
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
