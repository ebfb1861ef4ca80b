"""Shared output helpers: ``--json`` on stdout, plain text otherwise, progress on stderr."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any, TextIO

from twin.jsonable import to_jsonable


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", action="store_true", help="print one machine-readable JSON object on stdout"
    )


def print_json(obj: Any) -> None:
    json.dump(to_jsonable(obj), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


class Progress:
    """Says on stderr what a command is doing while it waits, when stderr is a terminal.

    Each ``progress(message)`` ends the previous phase (``… done in 1.2 s``) and starts a line
    ``twin CMD: message…`` whose elapsed seconds are rewritten once a second; ``done()`` ends
    the last. Not a terminal (a pipe, a log file, the tests' capture): nothing is printed.
    """

    def __init__(self, command: str, stream: TextIO | None = None) -> None:
        self.command = command
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self._line = ""
        self._t0 = 0.0
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def __call__(self, message: str) -> None:
        self.done()
        if not self.enabled:
            return
        self._line, self._t0 = f"twin {self.command}: {message}…", time.monotonic()
        self._stop.clear()
        self._write(self._line)
        self._ticker = threading.Thread(target=self._tick, daemon=True)
        self._ticker.start()

    def done(self) -> None:
        if self._ticker is None:
            return
        self._stop.set()
        self._ticker.join()
        self._ticker = None
        self._write(f"{self._line} done in {time.monotonic() - self._t0:.1f} s\n")

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self._write(f"{self._line} {time.monotonic() - self._t0:.0f} s")

    def _write(self, text: str) -> None:
        self.stream.write("\r\x1b[K" + text)
        self.stream.flush()
