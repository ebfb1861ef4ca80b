"""The recorder's MCAP, read back by readers that did not write it (mcap with CRCs, rosbags)."""

from __future__ import annotations

import json
import subprocess
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from planner.obstacles import Box, Cylinder, Sphere
from twin.bench.record import SyntheticRun, synthetic_info
from twin.errors import InputError
from twin.recording import rosmsg
from twin.recording.metadata import RESULT_METADATA, RUN_METADATA
from twin.recording.reader import _decode_columns, _joint_state_regions, load
from twin.recording.recorder import CHANNELS, CYCLE_TOPICS, RunRecorder, record_plan
from twin.recording.writer import McapWriter

CYCLES = 240
OBSTACLES = (
    Sphere("ball", (0.0, 1800.0, 900.0), 300.0),
    Box("crate", (1500.0, -800.0, -1200.0), (400.0, 500.0, 600.0)),
    Cylinder("post", (-900.0, 900.0, -1000.0), 150.0, 1200.0),
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SyntheticRun, RunRecorder]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    info = synthetic_info(OBSTACLES)
    run = SyntheticRun.make(info.robot, CYCLES, obstacles=OBSTACLES, margin_mm=info.margin_mm)
    rec = RunRecorder(path, info)
    run.feed(rec, info.robot)
    rec.set_result({"final_error_mm": 1.25, "stopped": None})
    rec.close()
    return path, run, rec


finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    stamp_ns=st.integers(0, (2**31 - 1) * 10**9),
    q=st.lists(finite, min_size=3, max_size=3),
    v=st.lists(finite, min_size=3, max_size=3),
    frame=st.text(st.characters(codec="utf-8", exclude_characters="\0"), max_size=12),
)
def test_fast_packers_give_rosbags_bytes(
    stamp_ns: int, q: list[float], v: list[float], frame: str
) -> None:
    """Each packer's batch encoding equals rosbags' serialize_cdr, message by message."""
    sec, nsec = rosmsg.split_ns(stamp_ns)

    def pack(packer: rosmsg.CdrPacker, *values: float) -> bytes:
        other = [0.5 * x for x in values]  # a second, different row in the same batch
        first, second = packer.pack_rows(np.array([values, other], dtype=float))
        assert first != second or values == tuple(other)
        return first

    T = rosmsg.T
    hdr = rosmsg.header(stamp_ns, "")
    names = ["joint1", "joint2", "joint3"]
    full = T[rosmsg.JOINT_STATE](
        header=hdr, name=names, position=np.array(q), velocity=np.array(v), effort=np.zeros(0)
    )
    assert pack(rosmsg.joint_state_packer(names, True), sec, nsec, *q, *v) == rosmsg.serialize(full)
    bare = T[rosmsg.JOINT_STATE](
        header=hdr, name=names, position=np.array(q), velocity=np.zeros(0), effort=np.zeros(0)
    )
    assert pack(rosmsg.joint_state_packer(names, False), sec, nsec, *q) == rosmsg.serialize(bare)
    rot = (0.0, 0.6, 0.0, 0.8)
    pose = T[rosmsg.POSE_STAMPED](header=rosmsg.header(stamp_ns, frame), pose=rosmsg.pose(q, rot))
    assert pack(rosmsg.pose_packer(frame), sec, nsec, *q, *rot) == rosmsg.serialize(pose)
    pairs = [("base_link", frame), (frame, "x")]
    tf = rosmsg.tf_message([rosmsg.transform_stamped(stamp_ns, a, b, q, rot) for a, b in pairs])
    values = [sec, nsec, *q, *rot] * 2
    assert pack(rosmsg.tf_packer(pairs), *values) == rosmsg.serialize(tf)
    dim = T["std_msgs/msg/MultiArrayDimension"](label=frame, size=2, stride=2)
    arr = T[rosmsg.FLOAT64_ARRAY](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0), data=np.array(v[:2])
    )
    assert pack(rosmsg.float64_array_packer(frame, 2), *v[:2]) == rosmsg.serialize(arr)


def test_packer_refuses_a_wrong_number_of_values() -> None:
    with pytest.raises(ValueError, match=r"expected \(n, 8\) numbers"):
        rosmsg.joint_state_packer(["a", "b", "c"], True).pack_rows(np.zeros((2, 3)))


def test_mcap_reader_with_crcs_sees_every_channel_and_count(recorded) -> None:
    path, _run, _rec = recorded
    counts: Counter[str] = Counter()
    sequences: dict[str, list[int]] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "cdr"
            assert schema is not None and schema.encoding == "ros2msg"
            assert schema.name == CHANNELS[channel.topic][0]
            assert message.log_time == message.publish_time
            counts[channel.topic] += 1
            sequences[channel.topic].append(message.sequence)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    assert set(counts) == set(CHANNELS)
    for topic in CYCLE_TOPICS:
        assert counts[topic] == CYCLES, topic
    assert counts["/events"] == 4  # activated, settled, servo_off, closed
    for topic, (_type, latched) in CHANNELS.items():
        assert sequences[topic] == list(range(counts[topic]))
        qos = next(c for c in summary.channels.values() if c.topic == topic).metadata
        assert ("durability: 1" in qos["offered_qos_profiles"]) == latched
    run_meta = meta[RUN_METADATA]
    assert json.loads(run_meta["target_mm"]) == pytest.approx(list(synthetic_info().target_mm))
    assert run_meta["scenario"] == "synthetic" and run_meta["has_obstacles"] == "true"
    assert int(run_meta["epoch_ns"]) > 1_600_000_000 * 10**9
    known = subprocess.run(
        ["git", "cat-file", "-e", run_meta["git_sha"] + "^{commit}"], check=False
    )
    assert len(run_meta["git_sha"]) == 40 and known.returncode == 0  # a real commit of this repo
    assert json.loads(meta[RESULT_METADATA]["final_error_mm"]) == 1.25
    assert json.loads(meta[RESULT_METADATA]["cycles"]) == CYCLES
    assert {"urdf/palletizer.urdf", "plan.json"} <= set(attachments)
    urdf = attachments["urdf/palletizer.urdf"].data.decode()
    assert '<joint name="joint1"' in urdf


def test_rosbags_decodes_every_message_with_consistent_stamps(recorded) -> None:
    path, run, _rec = recorded
    counts: Counter[str] = Counter()
    with AnyReader([path]) as reader:
        for connection, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
            stamp = getattr(msg, "header", None) or getattr(msg, "stamp", None)
            if connection.topic == "/tf":
                stamp = msg.transforms[0].header
            if stamp is not None and hasattr(stamp, "stamp"):
                stamp = stamp.stamp
            if stamp is not None:
                assert stamp.sec * 10**9 + stamp.nanosec == log_time, connection.topic
            if connection.topic == "/joint_states" and counts[connection.topic] == CYCLES:
                assert list(msg.name) == ["joint1", "joint2", "joint3"]
                assert np.allclose(msg.position, run.measured_rad[-1])
    assert counts["/joint_states"] == counts["/joint_commands"] == CYCLES
    assert counts["/robot_description"] == counts["/tf_static"] == counts["/obstacles"] == 1


def _rotate(q: rosmsg.Quat, v: tuple[float, float, float]) -> np.ndarray:
    """v rotated by the unit quaternion q (q v q*)."""
    conj = (-q[0], -q[1], -q[2], q[3])
    x, y, z, _ = rosmsg.quat_mul(rosmsg.quat_mul(q, (*v, 0.0)), conj)
    return np.array([x, y, z])


def test_tf_chain_reaches_the_kinematics_end_effector(recorded) -> None:
    """/tf (movable joints) + /tf_static (tool joint) compose to the D-H point A."""
    path, run, rec = recorded
    with AnyReader([path]) as reader:
        static = next(
            reader.deserialize(raw, c.msgtype)
            for c, _t, raw in reader.messages()
            if c.topic == "/tf_static"
        )
        last_tf = None
        for c, _t, raw in reader.messages():
            if c.topic == "/tf":
                last_tf = reader.deserialize(raw, c.msgtype)
    links = {t.child_frame_id: t for t in [*static.transforms, *last_tf.transforms]}
    chain = ["link1", "link2", "link3", "tool0"]
    pos, rot = np.zeros(3), (0.0, 0.0, 0.0, 1.0)
    for link in chain:
        tr = links[link].transform
        step = (tr.translation.x, tr.translation.y, tr.translation.z)
        pos = pos + _rotate(rot, step)
        rot = rosmsg.quat_mul(rot, (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w))
    assert links["link1"].header.frame_id == "base_link"
    expected = rec.info.robot.forward(run.measured_rad[-1])
    assert np.allclose(pos * 1000.0, expected, atol=1e-6)


def test_load_gives_back_the_arrays_that_were_recorded(recorded) -> None:
    path, run, _rec = recorded
    rec = load(path)
    assert rec.kind == "run" and rec.has_obstacles and rec.obstacles == OBSTACLES
    assert np.allclose(rec.t_s, run.t_s, atol=1e-9)
    assert np.array_equal(rec.measured_rad, run.measured_rad)
    assert np.array_equal(rec.commanded_rad, run.commanded_rad)
    assert np.array_equal(rec.velocity_rad_s, run.velocity_rad_s)
    assert np.allclose(rec.ee_mm, run.ee_mm, atol=1e-9)
    assert np.array_equal(rec.tracking_error_mm, run.tracking_error_mm)
    assert np.array_equal(rec.clearance_mm, run.clearance_mm)
    assert np.allclose(rec.plan.times_s, run.plan_times_s)
    assert np.allclose(rec.plan.path_deg, run.plan_deg)
    assert np.allclose(rec.plan.ee_path_mm, rec.robot.forward_deg(run.plan_deg))
    assert [e.kind for e in rec.events] == ["activated", "settled", "servo_off", "closed"]
    assert rec.events[-1].fields == {"outcome": "completed", "reason": None}
    assert rec.events[0].fields == {"driver": "synthetic", "armed": False}
    assert rec.result["final_error_mm"] == 1.25
    assert rec.counts["/tf"] == CYCLES


def test_column_decoder_refuses_messages_whose_layout_differs() -> None:
    names = ["joint1", "joint2", "joint3"]
    (a,) = rosmsg.joint_state_packer(names, False).pack_rows(np.array([[1, 2, 0.1, 0.2, 0.3]]))
    other = rosmsg.joint_state_packer(["jointX", "joint2", "joint3"], False)
    (b,) = other.pack_rows(np.array([[1, 2, 0.4, 0.5, 0.6]]))
    assert _decode_columns([a, b], _joint_state_regions) is None
    cols = _decode_columns([a, a], _joint_state_regions)
    assert cols is not None and np.allclose(cols[0], [[0.1, 0.2, 0.3]] * 2)


@pytest.mark.parametrize("frames", [["", "base_link", "x"], ["ab", "cd", "ef"]])
def test_load_falls_back_to_rosbags_for_mixed_layouts(tmp_path: Path, frames: list[str]) -> None:
    """Joint states whose layouts differ (frame ids: other sizes, or same size other bytes)."""
    path = tmp_path / "mixed.mcap"
    out = McapWriter(path)
    cid = out.add_channel(
        "/joint_states", rosmsg.JOINT_STATE, rosmsg.msgdef(rosmsg.JOINT_STATE).decode(), "cdr"
    )
    T = rosmsg.T
    for k, frame in enumerate(frames):
        msg = T[rosmsg.JOINT_STATE](
            header=rosmsg.header(k * 10**9, frame),
            name=["joint1", "joint2", "joint3"],
            position=np.array([k, 2.0 * k, 3.0 * k]),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )
        out.write(cid, k * 10**9, rosmsg.serialize(msg))
    out.close()
    rec = load(path)
    assert np.allclose(rec.measured_rad, [[0, 0, 0], [1, 2, 3], [2, 4, 6]])
    assert rec.velocity_rad_s is None
    assert np.allclose(rec.t_s, [0.0, 1.0, 2.0])


def test_plan_only_recording(tmp_path: Path) -> None:
    info = synthetic_info(kind="plan")
    path_deg = np.linspace(info.start_deg, info.goal_deg, 11)
    times = np.linspace(0.0, 4.0, 11)
    out = record_plan(
        tmp_path / "plan.mcap", info, path_deg, times, info.robot.forward_deg(path_deg)
    )
    rec = load(out)
    assert rec.kind == "plan" and len(rec.t_s) == 0
    assert np.allclose(rec.plan.path_deg, path_deg) and np.allclose(rec.plan.times_s, times)
    assert rec.counts["/tf"] == 11 and rec.counts["/joint_states"] == 0
    assert rec.result == {"cycles": 0, "outcome": "completed"}


def test_the_library_installs_no_signal_handler_and_the_cli_restores_its_own(
    tmp_path: Path,
) -> None:
    import signal

    from twin.recording.signals import stop_on_signals

    before = signal.getsignal(signal.SIGTERM)
    rec = RunRecorder(tmp_path / "r.mcap", synthetic_info())
    assert signal.getsignal(signal.SIGTERM) == before
    with stop_on_signals(rec):
        assert signal.getsignal(signal.SIGTERM) != before
    assert rec.file.closed and signal.getsignal(signal.SIGTERM) == before
    rec.close()  # twice is fine


def test_load_refuses_missing_and_unfinished_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such recording"):
        load(tmp_path / "nope.mcap")
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    with pytest.raises(InputError, match="twin log recover"):
        load(broken)


def test_infinite_clearance_survives_the_round_trip(tmp_path: Path) -> None:
    info = synthetic_info()
    run = SyntheticRun.make(info.robot, 20)
    with RunRecorder(tmp_path / "free.mcap", info) as rec:
        run.feed(rec, info.robot)
    back = load(tmp_path / "free.mcap")
    assert np.all(np.isinf(back.clearance_mm)) and not back.has_obstacles
    assert back.result["min_clearance_mm"] is None  # JSON has no infinity: null, no obstacles


def _rewrite(src: Path, dst: Path, **writer_options: object) -> None:
    """``src`` copied record by record by the mcap package's own writer, with its options."""
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(out, **writer_options)
        writer.start(profile="ros2", library="mcap python")
        for sid, schema in summary.schemas.items():
            writer.register_schema(schema.name, schema.encoding, schema.data)
            assert sid == schema.id
        for channel in summary.channels.values():
            writer.register_channel(
                channel.topic, channel.message_encoding, channel.schema_id, channel.metadata
            )
        for _schema, channel, m in reader.iter_messages(log_time_order=False):
            writer.add_message(channel.id, m.log_time, m.data, m.publish_time, m.sequence)
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, meta.metadata)
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()


@pytest.mark.parametrize(
    "options",
    [
        {"use_chunking": False},
        {"compression": "lz4"},
        {"compression": "zstd", "chunk_size": 4096},
        {"index_types": "chunk"},  # chunk indexes, but no message indexes
    ],
    ids=["unchunked", "lz4", "zstd-4KiB", "no-message-index"],
)
def test_any_valid_mcap_reads_the_same(recorded, tmp_path: Path, options: dict) -> None:
    """The same recording rewritten by the mcap package's writer reads back identically."""
    from mcap.writer import CompressionType, IndexType

    path, _run, _rec = recorded
    if "compression" in options:
        options["compression"] = CompressionType[options["compression"].upper()]
    if "index_types" in options:
        options["index_types"] = IndexType.CHUNK
    other = tmp_path / "other.mcap"
    _rewrite(path, other, **options)
    mine, theirs = load(path), load(other)
    assert len(theirs.t_s) == CYCLES == theirs.counts["/joint_states"]
    assert theirs.counts == mine.counts
    for field in ("t_s", "measured_rad", "commanded_rad", "velocity_rad_s", "ee_mm",
                  "tracking_error_mm", "clearance_mm"):  # fmt: skip
        assert np.array_equal(getattr(theirs, field), getattr(mine, field)), field
    assert np.array_equal(theirs.plan.path_deg, mine.plan.path_deg)
    assert [e.kind for e in theirs.events] == [e.kind for e in mine.events]
    assert theirs.result == mine.result and theirs.complete
