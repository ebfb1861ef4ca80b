"""Records a run (or a plan) to one ros2-profile MCAP file, crash-bounded.

Layout (see ../shared/notes/mcap-conventions.md §6): every channel is CDR with a full
``ros2msg`` definition (``CHANNELS``). Latched, once: /robot_description (the URDF),
/tf_static (world→base_link, link3→tool0), /obstacles (markers), /plan/joint_trajectory and
/plan/ee_path. Every cycle: /joint_states (measured), /joint_commands, /tf (base_link→link1→
link2→link3 from the measured joints), /ee_pose (point A in base_link), /metrics
(tracking error and clearance, mm). On events: /events (rcl_interfaces/Log, JSON text).
Metadata ``palletizer.run`` at the start (``run_metadata``) and ``palletizer.result`` at
close; attachments: the URDF, the scenario TOML, plan.json.

Time base: log_time = publish_time = header.stamp = ``epoch_ns`` + run time, where
``epoch_ns`` is the wall clock when the recording started (stored in the ``palletizer.run``
metadata). Lengths in messages are metres (ROS), in metadata millimetres (``_mm`` keys).

Crash safety: ``Writer.flush()`` closes the open chunk and flushes the file after the
latched messages, after each event, and every ``flush_period_s`` of run time or wall time
(or ``flush_every_cycles`` cycles), so a SIGKILL loses at most that much. While recording,
SIGINT/SIGTERM handlers write a ``signal`` event (flushed) and raise KeyboardInterrupt /
SystemExit, so the run loop's ``finally`` still stops the drives and logs it; ``close()`` then
runs from the caller's ``finally``/``with``, or at interpreter exit as a last resort.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import hashlib
import importlib.metadata
import json
import platform
import re
import signal
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from planner.kinematics import Palletizer
from planner.obstacles import Obstacle
from twin.errors import RecordingError
from twin.jsonable import to_jsonable
from twin.recording import rosmsg

FORMAT = "palletizer-twin recording 1"
RUN_METADATA = "palletizer.run"
RESULT_METADATA = "palletizer.result"
BASE_FRAME = "base_link"  # the D-H base frame (shoulder height) = the URDF's root link
WORLD_FRAME = "world"
NODE_NAME = "palletizer"
CHUNK_SIZE = 1 << 20

# rosbag2's offered_qos_profiles: reliable + transient_local (latched) or volatile.
_QOS = """- history: 3
  depth: 0
  reliability: 1
  durability: {durability}
  deadline:
    sec: 2147483647
    nsec: 4294967295
  lifespan:
    sec: 2147483647
    nsec: 4294967295
  liveliness: 1
  liveliness_lease_duration:
    sec: 2147483647
    nsec: 4294967295
  avoid_ros_namespace_conventions: false
"""
LATCHED_QOS = _QOS.format(durability=1)
VOLATILE_QOS = _QOS.format(durability=2)

# topic -> (type, latched)
CHANNELS: dict[str, tuple[str, bool]] = {
    "/robot_description": (rosmsg.STRING, True),
    "/tf_static": (rosmsg.TF_MESSAGE, True),
    "/obstacles": (rosmsg.MARKER_ARRAY, True),
    "/plan/joint_trajectory": (rosmsg.JOINT_TRAJECTORY, True),
    "/plan/ee_path": (rosmsg.PATH, True),
    "/tf": (rosmsg.TF_MESSAGE, False),
    "/joint_states": (rosmsg.JOINT_STATE, False),
    "/joint_commands": (rosmsg.JOINT_STATE, False),
    "/ee_pose": (rosmsg.POSE_STAMPED, False),
    "/metrics": (rosmsg.FLOAT64_ARRAY, False),
    "/events": (rosmsg.LOG, False),
}
JOB_EVENTS = "/job/events"  # a palletizing job's own events (rcl_interfaces/Log), job runs only
CYCLE_TOPICS = (
    "/tf",
    "/joint_states",
    "/joint_commands",
    "/ee_pose",
    "/metrics",
)
# /metrics is a Float64MultiArray of these, one per cycle (its layout names them too).
METRICS = ("tracking_error_mm", "clearance_mm")


@dataclass
class RunInfo:
    """What a recording needs to be replayed alone: the robot, the task and how it was run."""

    kind: str  # "run" or "plan"
    scenario: str
    planner: str
    robot: Palletizer
    urdf_text: str
    start_deg: Sequence[float]
    goal_deg: Sequence[float]
    start_mm: Sequence[float]
    target_mm: Sequence[float]
    obstacles: tuple[Obstacle, ...] = ()
    margin_mm: float = 0.0
    collision: str = "body"
    driver: str | None = None
    planning_time_s: float | None = None
    path_cost_mm: float | None = None
    scenario_file: str | None = None
    scenario_text: str | None = None
    parameters: dict[str, Any] = field(
        default_factory=dict
    )  # planner settings, profile, seed, dt_s...

    @property
    def has_obstacles(self) -> bool:
        return bool(self.obstacles)

    @classmethod
    def from_scenario(
        cls,
        scenario: Any,
        *,
        kind: str,
        planner: str,
        driver: str | None = None,
        collision: str | None = None,
        plan_result: Any = None,
        **parameters: Any,
    ) -> RunInfo:
        """Fill from a ``twin.model.scenario.Scenario`` (and a ``PlanResult`` if planned)."""
        from twin.model.urdf import urdf_path

        return cls(
            kind=kind,
            scenario=scenario.name,
            planner=planner,
            robot=scenario.robot,
            urdf_text=urdf_path().read_text(),
            start_deg=scenario.start_deg,
            goal_deg=scenario.goal_deg,
            start_mm=scenario.start_mm,
            target_mm=scenario.goal_mm,
            obstacles=tuple(scenario.obstacles),
            margin_mm=float(scenario.margin_mm),
            collision=collision or scenario.collision,
            driver=driver,
            planning_time_s=None if plan_result is None else plan_result.planning_time_s,
            path_cost_mm=None if plan_result is None else plan_result.path_cost_mm,
            scenario_file=str(scenario.path),
            scenario_text=scenario.text,
            parameters=parameters,
        )


def log_path(requested: Path | str | None, *name_parts: str | None) -> Path:
    """``requested``, or logs/<UTC time>_<parts>.mcap (a free name); refuses a folder."""
    if requested is not None:
        path = Path(requested)
        if path.is_dir():
            raise RecordingError(f"--log {path}: is a folder; give a file name such as run.mcap")
        return path
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    safe = [re.sub(r"[^A-Za-z0-9_-]+", "-", p) for p in name_parts if p]
    base = Path("logs") / "_".join([stamp, *safe])
    path, n = base.with_suffix(".mcap"), 1
    while path.exists():
        path, n = base.with_name(f"{base.name}-{n}.mcap"), n + 1
    return path


def obstacle_to_dict(ob: Obstacle) -> dict[str, Any]:
    return {"type": type(ob).__name__.lower(), **dataclasses.asdict(ob)}


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in ("palletizer-twin", "numpy", "mcap", "rosbags", "pybullet", "pymodbus"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def _git_sha() -> str:
    """The checkout's commit, read from .git (no subprocess in a control program); "" if none."""
    git = Path(__file__).resolve().parents[2] / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head
        ref = head.removeprefix("ref: ")
        if (git / ref).is_file():
            return (git / ref).read_text().strip()
        for line in (git / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except OSError:
        pass
    return ""


def _metadata_strings(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: strings stay, everything else is JSON."""
    return {
        k: v if isinstance(v, str) else json.dumps(to_jsonable(v), allow_nan=True, default=str)
        for k, v in values.items()
        if v is not None
    }


def run_metadata(info: RunInfo, epoch_ns: int, extra: Mapping[str, Any] = ()) -> dict[str, str]:
    """The ``palletizer.run`` record."""
    fields = {
        "format": FORMAT,
        "kind": info.kind,
        "scenario": info.scenario,
        "scenario_file": info.scenario_file,
        "planner": info.planner,
        "driver": info.driver,
        "start_deg": list(info.start_deg),
        "goal_deg": list(info.goal_deg),
        "start_mm": list(info.start_mm),
        "target_mm": list(info.target_mm),
        "planning_time_s": info.planning_time_s,
        "path_cost_mm": info.path_cost_mm,
        "has_obstacles": info.has_obstacles,
        "obstacles": [obstacle_to_dict(o) for o in info.obstacles],
        "margin_mm": info.margin_mm,
        "collision": info.collision,
        "robot": dataclasses.asdict(info.robot),
        "joint_names": list(info.robot.joint_names),
        "epoch_ns": str(epoch_ns),
        "time_base": "log_time = publish_time = header.stamp = epoch_ns + run time t_s "
        "(t_s: simulated time for sim, monotonic wall time since start for hardware)",
        "units": "messages SI (m, rad); metadata mm and deg as named",
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(epoch_ns / 1e9)),
        "urdf_sha256": hashlib.sha256(info.urdf_text.encode()).hexdigest(),
        "git_sha": _git_sha(),
        "versions": _versions(),
        **info.parameters,
        **dict(extra),
    }
    return _metadata_strings(fields)


class McapRecordingWriter:
    """An ``mcap.writer.Writer`` with our channels, per-channel sequences and signal-safe close."""

    def __init__(self, path: Path | str, *, install_signal_handlers: bool = True) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(
                f"{self.path}: cannot write the recording: {exc.strerror}"
            ) from None
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"palletizer-twin ({FORMAT})")
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._schemas: dict[str, int] = {}
        for topic, (msgtype, latched) in CHANNELS.items():
            self.add_channel(topic, msgtype, latched)
        self.closed = False
        self._busy = 0
        self._pending_signal: int | None = None
        self._signal_callbacks: list[Any] = []
        self._previous_handlers: dict[int, Any] = {}
        if install_signal_handlers and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous_handlers[sig] = signal.signal(sig, self._on_signal)

    def add_channel(self, topic: str, msgtype: str, latched: bool) -> None:
        """Register a channel (once; later calls for the same topic do nothing)."""
        if topic in self._channels:
            return
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                msgtype, "ros2msg", rosmsg.msgdef(msgtype)
            )
        qos = LATCHED_QOS if latched else VOLATILE_QOS
        cid = self._writer.register_channel(
            topic, "cdr", self._schemas[msgtype], {"offered_qos_profiles": qos}
        )
        self._channels[topic] = cid
        self._sequence[cid] = 0

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self.write_cycle(stamp_ns, ((topic, data),))

    def write_cycle(self, stamp_ns: int, messages: Sequence[tuple[str, bytes]]) -> None:
        """Messages sharing one stamp."""
        if self.closed:
            return
        add, channels, sequence = self._writer.add_message, self._channels, self._sequence
        with self.deferring_signals():
            for topic, data in messages:
                cid = channels[topic]
                seq = sequence[cid]
                sequence[cid] = seq + 1
                add(cid, stamp_ns, data, stamp_ns, seq)

    @contextlib.contextmanager
    def deferring_signals(self) -> Iterator[None]:
        """SIGINT/SIGTERM arriving inside (nestable) are handled after it, not mid-write."""
        self._busy += 1
        try:
            yield
        finally:
            self._busy -= 1
            if not self._busy and self._pending_signal is not None:
                self._handle_signal()

    def attach(self, name: str, media_type: str, data: bytes, stamp_ns: int) -> None:
        if not self.closed:
            self._writer.add_attachment(stamp_ns, stamp_ns, name, media_type, data)

    def metadata(self, name: str, values: Mapping[str, str]) -> None:
        if not self.closed:
            self._writer.add_metadata(name, dict(values))

    def flush(self) -> None:
        if not self.closed:
            self._writer.flush()

    def close(self, before_finish: Any = None) -> None:
        """Finish the file (summary and index) once; ``before_finish()`` may still write."""
        if self.closed:
            return
        try:
            if before_finish is not None:
                before_finish()
            self._writer.finish()
        finally:
            self.closed = True
            self._file.close()
            for sig, handler in self._previous_handlers.items():
                signal.signal(sig, handler)
            self._previous_handlers.clear()

    def on_signal(self, callback: Any) -> None:
        """Register ``callback(signum)``, called before a handled signal raises."""
        self._signal_callbacks.append(callback)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._pending_signal = signum
        if not self._busy:
            self._handle_signal()

    def _handle_signal(self) -> None:
        signum, self._pending_signal = self._pending_signal, None
        for callback in self._signal_callbacks:
            callback(signum)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + int(signum or 0))


class RunRecorder:
    """The run loop's sink (``RunSink`` in docs/CONTRACTS.md) writing one MCAP file."""

    def __init__(
        self,
        path: Path | str,
        info: RunInfo,
        *,
        epoch_ns: int | None = None,
        flush_period_s: float = 1.0,
        flush_every_cycles: int = 1000,
        install_signal_handlers: bool = True,
    ) -> None:
        self.info = info
        self.path = Path(path)
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self.flush_period_s = flush_period_s
        self.flush_every_cycles = flush_every_cycles
        self.cycles = 0
        self._result: dict[str, Any] = {}
        self._last: tuple[float, list[float]] | None = None
        self._max_tracking_mm = -np.inf
        self._min_clearance_mm = np.inf
        self._out = McapRecordingWriter(self.path, install_signal_handlers=install_signal_handlers)
        self._out.on_signal(self._note_signal)
        atexit.register(self.close)
        names = info.robot.joint_names
        root, joints = rosmsg.parse_urdf_joints(info.urdf_text)
        self._root = root
        self._static = [j for j in joints if not j.moves]
        by_name = {j.name: j for j in joints}
        self._moving = [by_name[n] for n in names]
        self._tool = [j for j in self._static if j.parent == self._moving[-1].child]
        self._js = rosmsg.joint_state_packer(names, with_velocity=True)
        self._js_positions = rosmsg.joint_state_packer(names, with_velocity=False)
        self._tf = rosmsg.tf_packer([(j.parent, j.child) for j in self._moving])
        self._pose = rosmsg.pose_packer(BASE_FRAME)
        self._metrics = rosmsg.float64_array_packer(",".join(METRICS), len(METRICS))
        # cycles since the last flush: (t_s, q, cmd, vel, ee_mm, tracking_mm, clearance_mm)
        self._pending: list[tuple[Any, ...]] = []
        self._last_flush_t_s = 0.0
        self._last_flush_wall = time.monotonic()
        self._cycles_since_flush = 0
        rosmsg.prepare_codecs()
        self._write_start()

    # ------------------------------------------------------------ RunSink
    def plan(
        self, t_s: float, path_deg: np.ndarray, times_s: np.ndarray, ee_path_mm: np.ndarray
    ) -> None:
        """The planned trajectory (latched topics) and plan.json; flushed at once.

        ``times_s`` count from the trajectory's start at run time ``t_s`` (JointTrajectory's
        header.stamp + time_from_start).
        """
        self._drain()
        stamp = self._stamp(t_s)
        path_deg = np.asarray(path_deg, dtype=float)
        times_s = np.asarray(times_s, dtype=float)
        ee_path_mm = np.asarray(ee_path_mm, dtype=float)
        traj = rosmsg.joint_trajectory(
            stamp, BASE_FRAME, self.info.robot.joint_names, times_s, np.radians(path_deg)
        )
        self._out.write("/plan/joint_trajectory", stamp, rosmsg.serialize(traj))
        path = rosmsg.path_msg(
            stamp, BASE_FRAME, [self._stamp(t_s + t) for t in times_s], ee_path_mm / 1000.0
        )
        self._out.write("/plan/ee_path", stamp, rosmsg.serialize(path))
        plan_json = {
            "planner": self.info.planner,
            "planning_time_s": self.info.planning_time_s,
            "path_cost_mm": self.info.path_cost_mm,
            "t_s": t_s,
            "times_s": times_s,
            "path_deg": path_deg,
            "ee_path_mm": ee_path_mm,
        }
        self._out.attach(
            "plan.json", "application/json", json.dumps(to_jsonable(plan_json)).encode(), stamp
        )
        self._out.flush()

    def cycle(
        self,
        t_s: float,
        measured_rad: np.ndarray,
        commanded_rad: np.ndarray,
        velocity_rad_s: np.ndarray | None,
        ee_position_mm: np.ndarray,
        tracking_error_mm: float,
        clearance_mm: float,
    ) -> None:
        q = np.asarray(measured_rad, dtype=float).tolist()
        self._pending.append(
            (
                t_s,
                q,
                np.asarray(commanded_rad, dtype=float).tolist(),
                None if velocity_rad_s is None else np.asarray(velocity_rad_s, float).tolist(),
                np.asarray(ee_position_mm, dtype=float).tolist(),
                float(tracking_error_mm),
                float(clearance_mm),
            )
        )
        self._last = (t_s, q)
        self._max_tracking_mm = max(self._max_tracking_mm, float(tracking_error_mm))
        self._min_clearance_mm = min(self._min_clearance_mm, float(clearance_mm))
        self.cycles += 1
        self._cycles_since_flush += 1
        if (
            t_s - self._last_flush_t_s >= self.flush_period_s
            or self._cycles_since_flush >= self.flush_every_cycles
            or time.monotonic() - self._last_flush_wall >= self.flush_period_s
        ):
            self._flush(t_s)

    def event(self, t_s: float, kind: str, level: str = "info", **fields: object) -> None:
        """One /events Log message with a JSON text {"kind", "t_s", ...}; flushed at once."""
        self._drain()
        stamp = self._stamp(t_s)
        text = json.dumps(to_jsonable({"kind": kind, "t_s": t_s, **fields}), default=str)
        self._out.write(
            "/events", stamp, rosmsg.serialize(rosmsg.log_msg(stamp, level, NODE_NAME, text))
        )
        self._flush(t_s)

    def close(self) -> None:
        """Write the result record and finish the file; safe to call twice."""
        atexit.unregister(self.close)
        self._out.close(before_finish=self._finish)

    # ------------------------------------------------------------ extras
    def obstacles(self, t_s: float, obstacles: Sequence[Obstacle]) -> None:
        """/obstacles again, when the scene changed (a palletizing job placed a box); flushed."""
        self._drain()
        stamp = self._stamp(t_s)
        markers = rosmsg.obstacle_markers(stamp, BASE_FRAME, obstacles, self.info.margin_mm)
        self._out.write("/obstacles", stamp, rosmsg.serialize(markers))
        self._flush(t_s)

    def job_event(self, t_s: float, kind: str, **fields: object) -> None:
        """One /job/events Log message (JSON text {"kind", "t_s", ...}); flushed at once."""
        self._drain()
        stamp = self._stamp(t_s)
        text = json.dumps(to_jsonable({"kind": kind, "t_s": t_s, **fields}), default=str)
        self._out.add_channel(JOB_EVENTS, rosmsg.LOG, latched=False)
        self._out.write(
            JOB_EVENTS, stamp, rosmsg.serialize(rosmsg.log_msg(stamp, "info", NODE_NAME, text))
        )
        self._flush(t_s)

    def set_result(self, result: Mapping[str, Any]) -> None:
        """The run's own result (``twin run --json``), stored in ``palletizer.result`` at close."""
        self._result.update(result)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, _tb: object
    ) -> None:
        """Close; an exception leaving the block (no path, a crash) is logged as ``aborted``."""
        if exc is not None and not self._out.closed:
            message = str(exc) or type(exc).__name__
            self._result.setdefault("stopped", message)
            self.event(
                self._last[0] if self._last else 0.0,
                "aborted",
                "error",
                error=type(exc).__name__,
                message=message,
            )
        self.close()

    def tf_only(self, t_s: float, q_rad: Sequence[float]) -> None:
        """/tf alone (a plan-only recording animates the arm along its plan)."""
        stamp = self._stamp(t_s)
        head = np.array([divmod(stamp, 1_000_000_000)], dtype=float)
        tf, _ = self._tf_rows(head, np.asarray(q_rad, dtype=float).reshape(1, -1))
        self._out.write("/tf", stamp, tf[0])

    # ------------------------------------------------------------ internals
    def _drain(self) -> None:
        """Encode the buffered cycles as one batch and write them (cheaper than per cycle)."""
        with self._out.deferring_signals():
            batch, self._pending = self._pending, []
            if not batch:
                return
            t_s = np.array([b[0] for b in batch])
            stamps = self.epoch_ns + np.round(t_s * 1e9).astype(np.int64)
            head = np.column_stack(np.divmod(stamps, 1_000_000_000)).astype(float)
            q = np.array([b[1] for b in batch])
            cmd = np.array([b[2] for b in batch])
            joints = self._joint_states(head, q, [b[3] for b in batch])
            commands = self._js_positions.pack_rows(np.hstack((head, cmd)))
            tf, orientation = self._tf_rows(head, q)
            ee_m = np.array([b[4] for b in batch]) / 1000.0
            poses = self._pose.pack_rows(np.hstack((head, ee_m, orientation)))
            metrics = self._metrics.pack_rows(np.array([b[5:7] for b in batch]))
            for k, stamp in enumerate(stamps.tolist()):
                self._out.write_cycle(
                    stamp,
                    (
                        ("/joint_states", joints[k]),
                        ("/joint_commands", commands[k]),
                        ("/tf", tf[k]),
                        ("/ee_pose", poses[k]),
                        ("/metrics", metrics[k]),
                    ),
                )

    def _joint_states(
        self, head: np.ndarray, q: np.ndarray, velocities: list[list[float] | None]
    ) -> list[bytes]:
        """JointState payloads; cycles without a velocity get an empty velocity field."""
        has = np.array([v is not None for v in velocities])
        out: list[bytes] = [b""] * len(q)
        if has.any():
            vel = np.array([v for v in velocities if v is not None])
            rows = np.hstack((head[has], q[has], vel))
            for k, data in zip(np.flatnonzero(has), self._js.pack_rows(rows), strict=True):
                out[k] = data
        if not has.all():
            rows = np.hstack((head[~has], q[~has]))
            for k, data in zip(
                np.flatnonzero(~has), self._js_positions.pack_rows(rows), strict=True
            ):
                out[k] = data
        return out

    def _tf_rows(self, head: np.ndarray, q: np.ndarray) -> tuple[list[bytes], np.ndarray]:
        """/tf of the moving joints (robot_state_publisher style), and tool0's orientation."""
        columns: list[np.ndarray] = []
        orientation: rosmsg.Quat = (0.0, 0.0, 0.0, 1.0)
        for j, joint in enumerate(self._moving):
            xyz, rot = joint.transform(q[:, j])
            orientation = rosmsg.quat_mul(orientation, rot)
            columns += [head, np.broadcast_to(xyz, (len(q), 3)), np.column_stack(rot)]
        for tool in self._tool:
            orientation = rosmsg.quat_mul(orientation, tool.rotation)
        quat = np.column_stack(np.broadcast_arrays(*orientation))
        return self._tf.pack_rows(np.hstack(columns)), quat

    def _stamp(self, t_s: float) -> int:
        return self.epoch_ns + round(t_s * 1e9)

    def _flush(self, t_s: float) -> None:
        self._drain()
        self._out.flush()
        self._last_flush_t_s = t_s
        self._last_flush_wall = time.monotonic()
        self._cycles_since_flush = 0

    def _write_start(self) -> None:
        info, stamp, out = self.info, self.epoch_ns, self._out
        out.metadata(
            RUN_METADATA,
            run_metadata(
                info,
                self.epoch_ns,
                {
                    "flush_period_s": self.flush_period_s,
                    "flush_every_cycles": self.flush_every_cycles,
                },
            ),
        )
        out.write("/robot_description", stamp, rosmsg.serialize(rosmsg.string_msg(info.urdf_text)))
        statics = [
            rosmsg.transform_stamped(
                stamp, WORLD_FRAME, self._root, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
            )
        ]
        statics += [
            rosmsg.transform_stamped(stamp, j.parent, j.child, j.xyz_m, j.rotation)
            for j in self._static
        ]
        out.write("/tf_static", stamp, rosmsg.serialize(rosmsg.tf_message(statics)))
        markers = rosmsg.obstacle_markers(stamp, BASE_FRAME, info.obstacles, info.margin_mm)
        out.write("/obstacles", stamp, rosmsg.serialize(markers))
        out.attach("urdf/palletizer.urdf", "application/xml", info.urdf_text.encode(), stamp)
        if info.scenario_text is not None:
            name = Path(info.scenario_file).name if info.scenario_file else f"{info.scenario}.toml"
            out.attach(f"scenario/{name}", "application/toml", info.scenario_text.encode(), stamp)
        out.flush()

    def summary(self) -> dict[str, Any]:
        """The recorder's own figures over the cycles it saw (the result record's base)."""
        out: dict[str, Any] = {"cycles": self.cycles}
        if self._last is not None:
            t_s, q = self._last
            final = self.info.robot.forward(np.asarray(q))
            out.update(
                duration_s=t_s,
                final_joints_deg=np.degrees(q),
                final_position_mm=final,
                final_error_mm=float(np.linalg.norm(final - np.asarray(self.info.target_mm))),
                max_tracking_error_mm=self._max_tracking_mm,
                min_clearance_mm=self._min_clearance_mm,
            )
        return out

    def _finish(self) -> None:
        self._drain()
        self._write_result()

    def _write_result(self) -> None:
        self._out.metadata(RESULT_METADATA, _metadata_strings({**self.summary(), **self._result}))

    def _note_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        self._result.setdefault("stopped", name)
        self.event(self._last[0] if self._last else 0.0, "signal", "warn", signal=name)


def record_plan(
    path: Path | str,
    info: RunInfo,
    path_deg: np.ndarray,
    times_s: np.ndarray,
    ee_path_mm: np.ndarray,
    *,
    epoch_ns: int | None = None,
) -> Path:
    """A plan-only recording: latched topics, the plan, and /tf along the plan for viewers."""
    with RunRecorder(path, info, epoch_ns=epoch_ns, install_signal_handlers=False) as rec:
        rec.plan(0.0, path_deg, times_s, ee_path_mm)
        q_rad = np.radians(np.asarray(path_deg, dtype=float))
        for t_s, q in zip(np.asarray(times_s, dtype=float), q_rad, strict=True):
            rec.tf_only(t_s, q)
    return Path(path)


def start_run_recording(requested: Path | str | None, scenario: Any, options: Any) -> RunRecorder:
    """The recorder for ``twin run``: ``options`` is its ``RunOptions`` (all kept as metadata)."""
    path = log_path(requested, scenario.name, options.planner, options.driver)
    info = RunInfo.from_scenario(
        scenario,
        kind="run",
        planner=options.planner,
        driver=options.driver,
        collision=options.collision,
        seed=options.seed,
        rate_hz=options.rate_hz,
        options=dataclasses.asdict(options),
    )
    return RunRecorder(path, info)


def record_planned_path(
    requested: Path | str | None,
    scenario: Any,
    path_deg: np.ndarray,
    *,
    planner: str,
    planning_time_s: float | None,
    path_cost_mm: float | None,
    collision: str | None = None,
    **parameters: Any,
) -> Path:
    """The plan-only recording of ``twin plan``: the grid path, timed as ``twin run`` would.

    The path is retimed within the arm's velocity/acceleration limits and sampled like the
    run loop's plan (``twin.execution.loop.PLAN_SAMPLE_S``), so viewers can play it back in real
    time; the grid path itself goes into the metadata.
    """
    from planner.trajectory import retime
    from twin.execution.loop import PLAN_SAMPLE_S

    robot = scenario.robot
    path_deg = np.asarray(path_deg, dtype=float)
    if len(path_deg) > 1:
        traj = retime(
            path_deg,
            np.radians(robot.max_velocity_deg_s),
            np.radians(robot.max_acceleration_deg_s2),
        )
        times = np.append(np.arange(0.0, traj.duration_s, PLAN_SAMPLE_S), traj.duration_s)
        q_deg = np.degrees(traj.sample(times))
    else:
        times, q_deg = np.zeros(len(path_deg)), path_deg
    info = RunInfo.from_scenario(
        scenario,
        kind="plan",
        planner=planner,
        collision=collision,
        grid_path_deg=path_deg,
        **parameters,
    )
    info.planning_time_s, info.path_cost_mm = planning_time_s, path_cost_mm
    path = log_path(requested, scenario.name, planner, "plan")
    return record_plan(path, info, q_deg, times, robot.forward_deg(q_deg))
