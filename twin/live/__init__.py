"""The live view: a Foxglove WebSocket server fed the recording's encoded messages.

``LiveServer`` (``twin.live.server``) is a ``MessageSink`` the run recorder feeds during
``twin run --live`` (``twin.pipeline.run(..., live=LiveOptions())``); ``play_recording``
(``twin.live.replay``) sends a finished recording to it in real time for ``twin replay LOG
--live`` (``twin.pipeline.replay_live``).
"""

from twin.live.replay import Playback, play_recording
from twin.live.server import Address, LiveServer, parse_address

__all__ = ["Address", "LiveServer", "Playback", "parse_address", "play_recording"]
