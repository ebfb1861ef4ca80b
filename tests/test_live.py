"""The live view, seen by a client the project did not write: ``websockets`` speaking the
Foxglove WebSocket protocol (serverInfo, advertise, subscribe, binary message data), with
rosbags' own typestore decoding the CDR payloads, against the run's MCAP recording."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from twin.errors import InputError  # noqa: E402
from twin.live import LiveServer, parse_address  # noqa: E402
from twin.live.mailbox import Mailbox  # noqa: E402
from twin.live.server import VIEWER_PERIOD_S  # noqa: E402
from twin.recording.recorder import CHANNELS  # noqa: E402

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)  # rosbags' shipped definitions, not the project's
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Seen:
    subprotocol: str | None = None
    server_info: dict = field(default_factory=dict)
    channels: dict[str, dict] = field(default_factory=dict)  # topic -> advertised channel
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    refused_subscribes: int = 0  # the SDK's race (see watch)


async def watch(port: int, connect_timeout_s: float = 60.0) -> Seen:
    """Connect (retrying until the server is up), subscribe to every channel of the
    recording's layout once advertised, collect message data until the server goes away."""
    seen = Seen()
    deadline = time.monotonic() + connect_timeout_s
    while True:
        try:
            ws = await websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, max_size=None
            )
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    seen.subprotocol = ws.subprotocol
    topics: dict[int, str] = {}
    try:
        async for frame in ws:
            if isinstance(frame, bytes):
                assert frame[0] == MESSAGE_DATA
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                seen.messages.setdefault(topics[sub_id], []).append((log_time, frame[13:]))
                continue
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                seen.server_info = msg
            elif msg["op"] == "status" and msg["message"].startswith("Unknown channel ID: "):
                # foxglove-sdk 0.30 advertises a new channel to a client before it knows the
                # channel for that client; a subscribe sent at once can be refused: again
                cid = int(msg["message"].rsplit(" ", 1)[1])
                seen.refused_subscribes += 1
                await asyncio.sleep(0.05)
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": cid, "channelId": cid}]}))  # fmt: skip
            elif msg["op"] == "advertise":
                new = [c for c in msg["channels"] if c["topic"] not in seen.channels]
                for c in new:
                    seen.channels[c["topic"]] = c
                    topics[c["id"]] = c["topic"]
                subscriptions = [{"id": c["id"], "channelId": c["id"]} for c in new]
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
    except websockets.ConnectionClosed:
        pass
    return seen


def recorded(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [
            (m.log_time, bytes(m.data))
            for _, _, m in make_reader(f).iter_messages(topics=[topic], log_time_order=True)
        ]


def check_against_recording(seen: Seen, log: Path) -> None:
    assert seen.subprotocol == "foxglove.sdk.v1"
    assert seen.server_info["name"] == "palletizer-twin"
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    # every channel of the recording (a job's adds /job/events), advertised with its schema
    assert set(seen.channels) == {ch.topic for ch in summary.channels.values()} >= set(CHANNELS)
    for ch in summary.channels.values():  # the recording's channels and schemas, as they are
        schema = summary.schemas[ch.schema_id]
        channel = seen.channels[ch.topic]
        assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
        assert (channel["schemaName"], channel["schema"]) == (schema.name, schema.data.decode())

    urdf = TYPESTORE.deserialize_cdr(seen.messages["/robot_description"][0][1], CHANNELS[
        "/robot_description"][0]).data  # fmt: skip
    assert urdf.startswith("<?xml") and "<robot" in urdf

    # /joint_states sampled (the newest at each send, ~30 a second), the final state included
    live = seen.messages["/joint_states"]
    stored = dict(recorded(log, "/joint_states"))
    assert 10 <= len(live) <= len(stored) and live[-1][0] == max(stored)
    # events are not sampled: once subscribed, the client gets every one, to the last
    events = seen.messages["/events"]
    assert events and events == recorded(log, "/events")[-len(events) :]
    for log_time, data in live:
        ours = TYPESTORE.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        theirs = TYPESTORE.deserialize_cdr(stored[log_time], "sensor_msgs/msg/JointState")
        assert list(ours.name) == ["joint1", "joint2", "joint3"]
        assert ours.position.tolist() == theirs.position.tolist()
        assert ours.velocity.tolist() == theirs.velocity.tolist()
        assert (ours.header.stamp.sec, ours.header.stamp.nanosec) == divmod(log_time, 10**9)
    assert [t for t, _ in live] == sorted(t for t, _ in live)


def twin(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "twin.cli.app", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
def test_a_client_watching_a_run_sees_the_recordings_channels_and_joint_states(
    tmp_path: Path,
) -> None:
    port, log = free_port(), tmp_path / "run.mcap"
    run = twin(
        "run", "detour-sphere", "--log", str(log), "--live", f"127.0.0.1:{port}",
        "--speed", "2", "--live-linger", "0.5", "--json",
    )  # fmt: skip
    seen = asyncio.run(watch(port))
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    assert f"live view at ws://127.0.0.1:{port}" in err
    report = json.loads(out)
    assert report["stopped"] is None and report["settled"]
    # paced: 3.7 s of motion at 2× takes over 1.5 s of wall time (unpaced it is ~0.1 s)
    assert report["wall_time_s"] > 0.4 * report["duration_s"] / 2
    check_against_recording(seen, log)


@pytest.mark.slow
def test_a_client_watching_a_job_sees_its_channels_and_joint_states(tmp_path: Path) -> None:
    port, log = free_port(), tmp_path / "job.mcap"
    job = twin(
        "job", "eur-4x3", "--from-box", "12", "--log", str(log), "--live", f"127.0.0.1:{port}",
        "--speed", "20", "--live-linger", "0.5", "--json",
    )  # fmt: skip
    seen = asyncio.run(watch(port, connect_timeout_s=120.0))
    out, err = job.communicate(timeout=300)
    assert job.returncode == 0, err
    assert f"twin job: live view at ws://127.0.0.1:{port}" in err
    assert json.loads(out)["stopped"] is None
    assert "/job/events" in seen.channels
    check_against_recording(seen, log)


@pytest.mark.slow
def test_replay_live_plays_a_recording_to_the_same_client(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "twin.cli.app", "run", "detour-sphere", "--log", str(log)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    port = free_port()
    replay = twin("replay", str(log), "--live", str(port), "--speed", "4", "--live-linger", "1")
    seen = asyncio.run(watch(port))
    out, err = replay.communicate(timeout=120)
    assert replay.returncode == 0, err
    assert "messages on 11 channels" in out
    check_against_recording(seen, log)


def test_addresses() -> None:
    assert parse_address("127.0.0.1:8765") == parse_address(":8765") == parse_address("8765")
    assert parse_address("0.0.0.0:9000").loopback is False
    assert parse_address("localhost:1").loopback and parse_address("[::1]:2").loopback
    for bad, message in (("host:port", "give HOST:PORT"), ("1.2.3.4:70000", "outside")):
        with pytest.raises(InputError, match=message):
            parse_address(bad)


def test_a_port_in_use_is_a_one_line_error() -> None:
    first = LiveServer(parse_address("127.0.0.1:0"))
    try:
        with pytest.raises(InputError, match=f"127.0.0.1:{first.address.port}: cannot serve"):
            LiveServer(parse_address(f"127.0.0.1:{first.address.port}"))
    finally:
        first.stop()


def test_without_the_sdk_live_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(InputError, match=r"palletizer-twin\[live\]"):
        LiveServer(parse_address("127.0.0.1:0"))


def test_cli_refuses_speed_on_real_time_runs(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "twin.cli.app", "run", "pallet", "--driver", "modbus",
         "--host", "127.0.0.1", "--commissioning", "emulator", "--speed", "2"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 2 and "--speed paces a simulated run" in done.stderr
    assert "RunOptions.speed" in done.stderr


def test_a_paced_sim_clock_keeps_to_speed_times_real_time() -> None:
    from twin.execution.loop import SimClock

    clock, wall0 = SimClock(0.01, speed=2.0), time.monotonic()
    for _ in range(30):
        clock.wait_next()
    assert clock.now_s() == pytest.approx(0.3)
    assert 0.15 <= time.monotonic() - wall0 < 0.3


def test_live_and_run_options_are_checked_when_built() -> None:
    from twin.pipeline import LiveOptions, RunOptions

    cases = [
        (lambda: LiveOptions(linger_s=-1.0), r"--live-linger -1.0 s outside \[0, 3600\]"),
        (lambda: LiveOptions("here:there"), "give HOST:PORT"),
        (lambda: RunOptions(speed=0.0), r"--speed 0.0 x real time outside .*RunOptions\.speed"),
        (lambda: RunOptions(resolution_deg=0.1), r"RunOptions\.resolution_deg"),
        (
            lambda: RunOptions(
                driver="modbus", host="127.0.0.1", commissioning="emulator", speed=2.0
            ),
            "--speed paces a simulated run",
        ),
    ]
    for build, message in cases:
        with pytest.raises(InputError, match=message):
            build()
    assert RunOptions(resolution_deg=5.0).plan_options().resolution_deg == 5.0


def test_a_live_view_needs_the_recording_it_serves() -> None:
    import twin

    with pytest.raises(InputError, match="live view serves the recording"):
        twin.run("detour-sphere", live=twin.LiveOptions("127.0.0.1:0"))


class Collect:
    """A MessageSink keeping what it is given; ``max_delay_s`` as a live view has one."""

    def __init__(self, max_delay_s: float | None) -> None:
        self.max_delay_s = max_delay_s
        self.topics: list[str] = []
        self.written: list[str] = []

    def add_channel(self, topic, schema_name, schema_text, encoding, *, latched=False) -> int:
        self.topics.append(topic)
        return len(self.topics) - 1

    def write(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        self.written.append(self.topics[channel_id])

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_sink_with_a_max_delay_gets_the_cycles_before_the_file_is_flushed(
    tmp_path: Path,
) -> None:
    import numpy as np

    from twin.pipeline import RunOptions, load_scenario, record_run

    scenario = load_scenario("detour-sphere")
    q = np.radians(scenario.start_deg)
    for sink, seen_before_close in ((Collect(0.0), 5), (Collect(None), 0)):
        with record_run(
            scenario, RunOptions(), tmp_path / "r.mcap", force=True, sinks=(sink,)
        ) as rec:
            for k in range(5):
                rec.cycle(k / 60, q, q, None, scenario.start_mm, 0.0, 100.0)
            # max_delay_s 0: each cycle as it comes; none: the file's flush period (1 s)
            assert sink.written.count("/joint_states") == seen_before_close
        assert sink.written.count("/joint_states") == 5


@pytest.mark.slow
def test_the_library_serves_a_run_and_stops_after_lingering(tmp_path: Path) -> None:
    import twin
    from twin.recording.reader import load

    notes: list[str] = []
    report = twin.run(
        "detour-sphere",
        log=tmp_path / "run.mcap",
        live=twin.LiveOptions("127.0.0.1:0", linger_s=0.2),
        on_note=notes.append,
        speed=20.0,
    )
    (note,) = (n for n in notes if n.startswith("live view at ws://127.0.0.1:"))
    port = int(note.rsplit(":", 1)[1])
    assert report.stopped is None and report.wall_time_s > 0.5 * report.duration_s / 20
    assert load(report.log).metadata["options"]["speed"] == 20.0
    assert _port_frees(port), f"the live server still holds 127.0.0.1:{port}"


def _port_frees(port: int, within_s: float = 3.0) -> bool:
    """True once 127.0.0.1:``port`` can be bound again (the SDK stops its server off-thread;
    SO_REUSEADDR only passes over TIME_WAIT, never over a listener still there)."""
    deadline = time.monotonic() + within_s
    while True:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
                return True
            except OSError:
                if time.monotonic() > deadline:
                    return False
        time.sleep(0.05)


def test_replay_refuses_speed_without_live(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "twin.cli.app", "replay", str(tmp_path / "x.mcap"), "--speed", "2"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "--speed paces the --live playback" in done.stderr


# a put (channel 0..3; channels 0 and 1 sampled) or a take (None)
STEPS = st.lists(st.one_of(st.none(), st.integers(0, 3)), max_size=60)


@given(STEPS)
def test_the_mailbox_sends_every_event_and_the_newest_state(steps: list[int | None]) -> None:
    box, sampled = Mailbox(), {0, 1}
    for cid in sampled:
        box.sample(cid)
    taken: list[list[tuple[int, int, bytes]]] = []
    since_take: list[tuple[int, int, bytes]] = []
    expected: list[list[tuple[int, int, bytes]]] = []
    for t, cid in enumerate([*steps, None]):
        if cid is None:
            taken.append(box.take())
            newest = {m[0]: m for m in since_take if m[0] in sampled}
            expected.append([m for m in since_take if m[0] not in sampled or newest[m[0]] is m])
            since_take = []
        else:
            message = (cid, t, bytes([t % 256]))
            box.put(*message)
            since_take.append(message)
    assert taken == expected
    puts = sum(cid is not None for cid in steps)
    assert box.replaced == puts - sum(map(len, taken))


def test_a_fast_writer_reaches_the_viewers_at_30_hz_with_its_last_state() -> None:
    """However fast cycles are written, a sampled channel is sent at most once per publisher
    period (plus once at close), its newest message last; every event is sent."""
    server = LiveServer(parse_address("127.0.0.1:0"))
    try:
        state = server.add_channel("/joint_states", "sensor_msgs/msg/JointState", "", "cdr")
        events = server.add_channel("/events", "rcl_interfaces/msg/Log", "", "cdr")
        wall0 = time.monotonic()
        for k in range(20_000):
            server.write(state, k, b"s%d" % k)
            if k % 1000 == 0:
                server.write(events, k, b"e%d" % k)
        server.close()
        elapsed_s = time.monotonic() - wall0
    finally:
        server.stop()
    sent_states = server.sent - 20
    assert 1 <= sent_states <= elapsed_s / VIEWER_PERIOD_S + 2
    assert server.mailbox.replaced == 20_000 - sent_states
