"""Silence what C extensions (PyBullet) print straight to the process's stdout and stderr.

PyBullet writes banners and importer warnings with printf, below Python's ``sys.stdout``,
which would corrupt ``--json`` output. The redirection is at file-descriptor level and only
around the calls that print.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def suppress_native_output() -> Iterator[None]:
    """Point fds 1 and 2 at /dev/null for the duration; Python-level streams are flushed first."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
