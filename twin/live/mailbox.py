"""What the live view sends next: the latest message of each sampled channel, every message of
the others.

A viewer shows the arm's current state: of a channel written every control cycle (``/tf``,
``/joint_states``, ...) it needs the newest message each time the publisher sends (~30 times
a second), not the hundreds of cycles a fast run makes in between. Events and latched topics
are not sampled: each of their messages goes out. ``put`` is cheap (the control loop's thread
calls it); ``take`` hands everything due to the publisher, in the order it was put.
"""

from __future__ import annotations

import itertools
import threading

Message = tuple[int, int, bytes]  # (channel id, log time in ns, the encoded message)


class Mailbox:
    """Messages waiting for the publisher; thread-safe."""

    def __init__(self) -> None:
        self._sampled: set[int] = set()
        self._latest: dict[int, tuple[int, int, bytes]] = {}  # channel -> (seq, time, data)
        self._every: list[tuple[int, Message]] = []  # (seq, message)
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self.replaced = 0  # messages of sampled channels a newer one replaced before sending

    def sample(self, channel_id: int) -> None:
        """Keep only the newest waiting message of ``channel_id``."""
        self._sampled.add(channel_id)

    def put(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        with self._lock:
            seq = next(self._seq)
            if channel_id in self._sampled:
                self.replaced += channel_id in self._latest
                self._latest[channel_id] = (seq, log_time_ns, data)
            else:
                self._every.append((seq, (channel_id, log_time_ns, data)))

    def take(self) -> list[Message]:
        """Everything waiting, in the order put (a sampled channel's newest only); emptied."""
        with self._lock:
            latest, self._latest = self._latest, {}
            every, self._every = self._every, []
        due = every + [(seq, (cid, t, data)) for cid, (seq, t, data) in latest.items()]
        return [message for _, message in sorted(due, key=lambda item: item[0])]
