"""Tighter sleeps for the thread that keeps a serial line's timing (Linux timer slack).

Linux lets a sleeping thread wake up to its timer slack late (50 µs by default), so that
timers can be merged; a ``time.sleep`` or ``select`` timeout then overshoots by about 0.1 ms.
On an RS-485 line at 115200 baud a character is 95 µs and every transaction has at least one
such wait (the master's T2 gap; the emulated drive's reply delay T1), so that slack is bus time
lost. ``tighten()`` sets the calling thread's slack to 1 ns (``prctl(PR_SET_TIMERSLACK)``);
threads it starts inherit it. Elsewhere than Linux it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

PR_SET_TIMERSLACK = 29
SLACK_NS = 1


def tighten() -> bool:
    """Set the calling thread's timer slack to ``SLACK_NS``; True if the kernel took it."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return int(libc.prctl(PR_SET_TIMERSLACK, SLACK_NS, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False
