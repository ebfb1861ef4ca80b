"""The live view: a Foxglove WebSocket server fed the recording's encoded messages.

``LiveServer`` (``twin.live.server``) is a ``MessageSink`` the recorder tees into during
``twin run --live``; ``play_recording`` (``twin.live.replay``) sends a finished recording to
it in real time for ``twin replay LOG --live``.
"""

from twin.live.replay import Playback, check_speed, play_recording
from twin.live.server import Address, LiveServer, open_live, parse_address

__all__ = [
    "Address",
    "LiveServer",
    "Playback",
    "check_speed",
    "open_live",
    "parse_address",
    "play_recording",
]
