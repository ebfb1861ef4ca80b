"""The message-sink protocol and its fan-out: every sink sees the same channels and messages."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from twin.recording.sinks import FanOut, MessageSink


@dataclass
class Collector:
    """A sink that keeps what it is given (the shape a live viewer's sink has)."""

    fail_on_close: bool = False
    channels: list[tuple[str, str, bool]] = field(default_factory=list)
    messages: list[tuple[str, int, bytes]] = field(default_factory=list)
    flushes: int = 0
    closed: bool = False

    def add_channel(
        self, topic: str, schema_name: str, schema_text: str, encoding: str, *, latched=False
    ) -> int:
        self.channels.append((topic, encoding, latched))
        return 100 + len(self.channels)  # ids of its own, not the fan-out's

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        self.messages.append((self.channels[channel_id - 101][0], log_time_ns, bytes(data)))

    def flush(self) -> None:
        self.flushes += 1

    def close(self) -> None:
        self.closed = True
        if self.fail_on_close:
            raise OSError("disk gone")


def test_fan_out_gives_each_sink_the_same_messages_on_its_own_ids() -> None:
    a, b = Collector(), Collector()
    out = FanOut([a, b])
    assert isinstance(out, MessageSink) and isinstance(a, MessageSink)
    urdf = out.add_channel("/robot_description", "std_msgs/msg/String", "string data", "cdr",
                           latched=True)  # fmt: skip
    joints = out.add_channel("/joint_states", "sensor_msgs/msg/JointState", "...", "cdr")
    out.write(urdf, 1, b"<robot/>")
    out.write(joints, 2, b"q1")
    out.flush()
    assert a.messages == b.messages == [("/robot_description", 1, b"<robot/>"),
                                        ("/joint_states", 2, b"q1")]  # fmt: skip
    assert a.flushes == b.flushes == 1


def test_a_sink_attached_late_gets_the_channels_and_the_latched_messages() -> None:
    first, late = Collector(), Collector()
    out = FanOut([first])
    urdf = out.add_channel("/robot_description", "std_msgs/msg/String", "", "cdr", latched=True)
    joints = out.add_channel("/joint_states", "sensor_msgs/msg/JointState", "", "cdr")
    out.write(urdf, 1, b"old")
    out.write(urdf, 2, b"new")
    out.write(joints, 3, b"q")
    out.attach(late)
    out.write(joints, 4, b"q2")
    assert late.channels == [("/robot_description", "cdr", True), ("/joint_states", "cdr", False)]
    assert late.messages == [("/robot_description", 2, b"new"), ("/joint_states", 4, b"q2")]


def test_close_closes_every_sink_then_raises_the_first_failure() -> None:
    bad, good = Collector(fail_on_close=True), Collector()
    out = FanOut([bad, good])
    with pytest.raises(OSError, match="disk gone"):
        out.close()
    assert bad.closed and good.closed
    out.close()  # once only
    out.write(0, 0, b"")  # ignored after close
