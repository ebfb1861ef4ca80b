"""The run loop's sink: a run (or a plan) as ROS 2 messages, written to one MCAP file.

``RunRecorder`` implements ``RunSink`` (docs/CONTRACTS.md): it turns plans, cycles and events
into CDR messages (see ../shared/notes/mcap-conventions.md §6) and writes them to a
``FanOut`` whose first sink is the ``McapWriter``; more ``MessageSink``s (a live viewer) may
be given or attached, and get the very same bytes.

Latched, once: /robot_description (the URDF), /tf_static (world→base_link, link3→tool0),
/obstacles (markers), /plan/joint_trajectory and /plan/ee_path. Every cycle: /joint_states
(measured), /joint_commands, /tf (base_link→link1→link2→link3 from the measured joints),
/ee_pose (point A in base_link), /metrics (tracking error and clearance, mm). On events:
/events (rcl_interfaces/Log, JSON text). Metadata ``palletizer.run`` at the start and
``palletizer.result`` at close, after a ``closed`` event; attachments: the URDF, the scenario
TOML, plan.json. Lengths in messages are metres (ROS), in metadata millimetres (``_mm`` keys).

Time base (stored as ``time_base`` in ``palletizer.run``): ``"sim"`` stamps a message at
``epoch_ns`` + its simulated run time ``t_s``, ``epoch_ns`` being the wall clock when the
recording started; ``"wall"`` (hardware runs) stamps each message with the wall clock at the
moment the recorder receives it — for a cycle, right after the driver's read returned —
measured as the start's wall clock plus the monotonic time since, so a clock step during the
run cannot reorder the file.

Crash safety: the file is flushed after the latched messages, after each event, and every
``flush_period_s`` of run or wall time (or ``flush_every_cycles`` cycles), so a SIGKILL loses
at most that much. Signals are the process owner's business (``twin.recording.signals``,
which the CLI uses): ``call_when_idle`` runs its callback between writes, never inside one.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner.obstacles import Obstacle
from twin.errors import NoPathError, SafetyStopError
from twin.jsonable import to_jsonable
from twin.recording import rosmsg
from twin.recording.metadata import (
    COMPLETED,
    FAILED,
    NO_PATH,
    RESULT_METADATA,
    RUN_METADATA,
    STOPPED,
    RunInfo,
    log_path,
    marked_name,
    metadata_strings,
    run_metadata,
)
from twin.recording.sinks import ROS2_MESSAGE_ENCODING, FanOut, MessageSink
from twin.recording.writer import CHUNK_SIZE, McapWriter

BASE_FRAME = "base_link"  # the D-H base frame (shoulder height) = the URDF's root link
WORLD_FRAME = "world"
NODE_NAME = "palletizer"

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
CYCLE_TOPICS = ("/tf", "/joint_states", "/joint_commands", "/ee_pose", "/metrics")
# /metrics is a Float64MultiArray of these, one per cycle (its layout names them too).
METRICS = ("tracking_error_mm", "clearance_mm", "path_deviation_mm", "time_lag_mm")
TIME_BASE_SIM, TIME_BASE_WALL = "sim", "wall"


class RunRecorder:
    """The run loop's sink (``RunSink`` in docs/CONTRACTS.md) writing one MCAP file.

    ``mark_outcome`` renames the file at close when the run did not succeed
    (``…_STOPPED.mcap``, ``…_FAILED.mcap``); the outcome is in ``palletizer.result`` always.
    """

    def __init__(
        self,
        path: Path | str,
        info: RunInfo,
        *,
        time_base: str = TIME_BASE_SIM,
        sinks: Iterable[MessageSink] = (),
        mark_outcome: bool = False,
        epoch_ns: int | None = None,
        flush_period_s: float = 1.0,
        flush_every_cycles: int = 1000,
        chunk_size: int = CHUNK_SIZE,
    ) -> None:
        if time_base not in (TIME_BASE_SIM, TIME_BASE_WALL):
            raise ValueError(f"time_base {time_base!r}: 'sim' or 'wall'")
        self.info = info
        self.path = Path(path)
        self.time_base = time_base
        self._mono0_ns = time.monotonic_ns()
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self.flush_period_s = flush_period_s
        self.flush_every_cycles = flush_every_cycles
        self.mark_outcome = mark_outcome
        self.cycles = 0
        self.outcome: str | None = None  # set at close
        self._result: dict[str, Any] = {}
        self._failure: tuple[str, str] | None = None  # (outcome, reason) of an abnormal end
        self._last: tuple[float, list[float]] | None = None
        self._max_tracking_mm = -np.inf
        self._min_clearance_mm = np.inf
        self._busy = 0
        self._when_idle: list[Callable[[], None]] = []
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
        # cycles since the last flush: (stamp_ns, t_s, q, cmd, vel, ee_mm, tracking, clearance)
        self._pending: list[tuple[Any, ...]] = []
        self._last_flush_t_s = 0.0
        self._last_flush_wall = time.monotonic()
        self._cycles_since_flush = 0
        # buffered cycles are handed to the sinks at least this often (wall time): the flush
        # period, or less when a sink says it wants them sooner (its ``max_delay_s``)
        self.deliver_period_s = flush_period_s
        self._last_deliver_wall = self._last_flush_wall
        rosmsg.prepare_codecs()
        self.file = McapWriter(self.path, chunk_size=chunk_size)
        self.out = FanOut([self.file])
        for sink in sinks:
            self.attach_sink(sink)
        self._channels = {
            topic: self.out.add_channel(
                topic,
                msgtype,
                rosmsg.msgdef(msgtype).decode(),
                ROS2_MESSAGE_ENCODING,
                latched=latched,
            )
            for topic, (msgtype, latched) in CHANNELS.items()
        }
        try:
            self._write_start()
        except BaseException:
            self.file.close()
            raise

    # ------------------------------------------------------------ RunSink
    def plan(
        self, t_s: float, path_deg: np.ndarray, times_s: np.ndarray, ee_path_mm: np.ndarray
    ) -> None:
        """The planned trajectory (latched topics) and plan.json; flushed at once.

        ``times_s`` count from the trajectory's start at run time ``t_s`` (JointTrajectory's
        header.stamp + time_from_start).
        """
        with self._critical():
            self._drain()
            stamp = self._stamp(t_s)
            path_deg = np.asarray(path_deg, dtype=float)
            times_s = np.asarray(times_s, dtype=float)
            ee_path_mm = np.asarray(ee_path_mm, dtype=float)
            traj = rosmsg.joint_trajectory(
                stamp, BASE_FRAME, self.info.robot.joint_names, times_s, np.radians(path_deg)
            )
            self._write("/plan/joint_trajectory", stamp, rosmsg.serialize(traj))
            waypoint_stamps = [stamp + round(t * 1e9) for t in times_s]
            path = rosmsg.path_msg(stamp, BASE_FRAME, waypoint_stamps, ee_path_mm / 1000.0)
            self._write("/plan/ee_path", stamp, rosmsg.serialize(path))
            plan_json = {
                "planner": self.info.planner,
                "planning_time_s": self.info.planning_time_s,
                "path_cost_mm": self.info.path_cost_mm,
                "t_s": t_s,
                "times_s": times_s,
                "path_deg": path_deg,
                "ee_path_mm": ee_path_mm,
            }
            data = json.dumps(to_jsonable(plan_json)).encode()
            self.file.attach("plan.json", "application/json", data, stamp)
            self.out.flush()

    def cycle(
        self,
        t_s: float,
        measured_rad: np.ndarray,
        commanded_rad: np.ndarray,
        velocity_rad_s: np.ndarray | None,
        ee_position_mm: np.ndarray,
        tracking_error_mm: float,
        clearance_mm: float,
        *,
        path_deviation_mm: float | None = None,
        time_lag_mm: float | None = None,
    ) -> None:
        self._busy += 1  # as _critical(), inline: this runs every cycle
        try:
            q = np.asarray(measured_rad, dtype=float).tolist()
            self._pending.append(
                (
                    self._stamp(t_s),
                    t_s,
                    q,
                    np.asarray(commanded_rad, dtype=float).tolist(),
                    None if velocity_rad_s is None else np.asarray(velocity_rad_s, float).tolist(),
                    np.asarray(ee_position_mm, dtype=float).tolist(),
                    float(tracking_error_mm),
                    float(clearance_mm),
                    math.nan if path_deviation_mm is None else float(path_deviation_mm),
                    math.nan if time_lag_mm is None else float(time_lag_mm),
                )
            )
            self._last = (t_s, q)
            self._max_tracking_mm = max(self._max_tracking_mm, float(tracking_error_mm))
            self._min_clearance_mm = min(self._min_clearance_mm, float(clearance_mm))
            self.cycles += 1
            self._cycles_since_flush += 1
            now = time.monotonic()
            if (
                t_s - self._last_flush_t_s >= self.flush_period_s
                or self._cycles_since_flush >= self.flush_every_cycles
                or now - self._last_flush_wall >= self.flush_period_s
            ):
                self._flush(t_s)
            elif now - self._last_deliver_wall >= self.deliver_period_s:
                self._drain()  # a sink that wants cycles sooner (a live view) gets this batch
        finally:
            self._busy -= 1
        if not self._busy and self._when_idle:
            self._run_when_idle()

    def event(self, t_s: float, kind: str, level: str = "info", **fields: object) -> None:
        """One /events Log message with a JSON text {"kind", "t_s", ...}; flushed at once."""
        with self._critical():
            self._drain()
            stamp = self._stamp(t_s)
            text = json.dumps(to_jsonable({"kind": kind, "t_s": t_s, **fields}), default=str)
            log = rosmsg.log_msg(stamp, level, NODE_NAME, text)
            self._write("/events", stamp, rosmsg.serialize(log))
            self._flush(t_s)

    def close(self) -> None:
        """Write the ``closed`` event and the result record, finish the file (once), and
        rename it when ``mark_outcome`` and the run did not succeed."""
        if self.file.closed:
            return
        with self._critical():
            self.outcome = self._outcome()
            final = marked_name(self.path, self.outcome) if self.mark_outcome else self.path
            try:
                self.file.close(before_finish=lambda: self._finish(final))
            finally:
                self.out.close()
            if final != self.path and self.file.failure is None:
                self.path = self.path.rename(final)

    # ------------------------------------------------------------ extras
    def obstacles(self, t_s: float, obstacles: Sequence[Obstacle]) -> None:
        """/obstacles again, when the scene changed (a palletizing job placed a box); flushed."""
        with self._critical():
            self._drain()
            stamp = self._stamp(t_s)
            markers = rosmsg.obstacle_markers(stamp, BASE_FRAME, obstacles, self.info.margin_mm)
            self._write("/obstacles", stamp, rosmsg.serialize(markers))
            self._flush(t_s)

    def job_event(self, t_s: float, kind: str, **fields: object) -> None:
        """One /job/events Log message (JSON text {"kind", "t_s", ...}); flushed at once."""
        with self._critical():
            self._drain()
            stamp = self._stamp(t_s)
            text = json.dumps(to_jsonable({"kind": kind, "t_s": t_s, **fields}), default=str)
            log = rosmsg.log_msg(stamp, "info", NODE_NAME, text)
            if JOB_EVENTS not in self._channels:  # registered on first use
                self._channels[JOB_EVENTS] = self.out.add_channel(
                    JOB_EVENTS,
                    rosmsg.LOG,
                    rosmsg.msgdef(rosmsg.LOG).decode(),
                    ROS2_MESSAGE_ENCODING,
                )
            self._write(JOB_EVENTS, stamp, rosmsg.serialize(log))
            self._flush(t_s)

    def set_result(self, result: Mapping[str, Any]) -> None:
        """The run's own result (``twin run --json``), stored in ``palletizer.result`` at close."""
        self._result.update(result)

    def attach_sink(self, sink: MessageSink) -> None:
        """Feed ``sink`` too from now on (it first gets the channels and latched messages);
        a sink with a ``max_delay_s`` gets the buffered cycles at least that often."""
        self.out.attach(sink)
        delay_s = getattr(sink, "max_delay_s", None)
        if delay_s is not None:
            self.deliver_period_s = min(self.deliver_period_s, float(delay_s))

    def call_when_idle(self, callback: Callable[[], None]) -> None:
        """Run ``callback`` now, or right after the write in progress (for signal handlers)."""
        if self._busy:
            self._when_idle.append(callback)
        else:
            callback()

    def set_outcome(self, outcome: str, reason: str) -> None:
        """Record that the run ended abnormally (``failed``, ``no path``, ``stopped``): the
        first call wins; ``reason`` goes into the result as ``stopped``."""
        self._failure = self._failure or (outcome, reason)
        self._result.setdefault("stopped", reason)

    def note_signal(self, name: str) -> None:
        """A signal ended the run: logged as a ``signal`` event, the outcome is ``failed``."""
        self.set_outcome(FAILED, name)
        self.event(self._last_t_s(), "signal", "warn", signal=name)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, _tb: object
    ) -> None:
        """Close; an exception leaving the block (no path, a crash) is logged as ``aborted``,
        unless it is the interrupt a logged signal raised."""
        signalled = isinstance(exc, KeyboardInterrupt | SystemExit) and self._failure is not None
        if exc is not None and not self.file.dead and not signalled:
            message = str(exc) or type(exc).__name__
            outcome = {NoPathError: NO_PATH, SafetyStopError: STOPPED}.get(type(exc), FAILED)
            self.set_outcome(outcome, message)
            with contextlib.suppress(Exception):  # the original error matters more
                self.event(
                    self._last_t_s(),
                    "aborted",
                    "error",
                    error=type(exc).__name__,
                    message=message,
                )
        if exc is None:
            self.close()
            return
        with contextlib.suppress(Exception):
            self.close()

    def tf_only(self, t_s: float, q_rad: Sequence[float]) -> None:
        """/tf alone (a plan-only recording animates the arm along its plan)."""
        with self._critical():
            stamp = self._stamp(t_s)
            head = np.array([divmod(stamp, 1_000_000_000)], dtype=float)
            tf, _ = self._tf_rows(head, np.asarray(q_rad, dtype=float).reshape(1, -1))
            self._write("/tf", stamp, tf[0])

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

    # ------------------------------------------------------------ internals
    @contextlib.contextmanager
    def _critical(self) -> Iterator[None]:
        """A write in progress: callbacks asked for meanwhile run when the outermost ends."""
        self._busy += 1
        try:
            yield
        finally:
            self._busy -= 1
            if not self._busy and self._when_idle:
                self._run_when_idle()

    def _run_when_idle(self) -> None:
        while not self._busy and self._when_idle:
            self._when_idle.pop(0)()

    def _outcome(self) -> str:
        if self._failure is not None:
            return self._failure[0]
        if self._result.get("stopped"):
            return STOPPED
        return COMPLETED

    def _last_t_s(self) -> float:
        return self._last[0] if self._last else 0.0

    def _stamp(self, t_s: float) -> int:
        if self.time_base == TIME_BASE_WALL:
            return self.epoch_ns + time.monotonic_ns() - self._mono0_ns
        return self.epoch_ns + round(t_s * 1e9)

    def _write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        self.out.write(self._channels[topic], stamp_ns, data)

    def _drain(self) -> None:
        """Encode the buffered cycles as one batch and write them (cheaper than per cycle)."""
        batch, self._pending = self._pending, []
        self._last_deliver_wall = time.monotonic()
        if not batch:
            return
        stamps = np.array([b[0] for b in batch], dtype=np.int64)
        head = np.column_stack(np.divmod(stamps, 1_000_000_000)).astype(float)
        q = np.array([b[2] for b in batch])
        cmd = np.array([b[3] for b in batch])
        joints = self._joint_states(head, q, [b[4] for b in batch])
        commands = self._js_positions.pack_rows(np.hstack((head, cmd)))
        tf, orientation = self._tf_rows(head, q)
        ee_m = np.array([b[5] for b in batch]) / 1000.0
        poses = self._pose.pack_rows(np.hstack((head, ee_m, orientation)))
        metrics = self._metrics.pack_rows(np.array([b[6:10] for b in batch]))
        write, ids = self.out.write, self._channels
        topics = [(ids[t], rows) for t, rows in (
            ("/joint_states", joints),
            ("/joint_commands", commands),
            ("/tf", tf),
            ("/ee_pose", poses),
            ("/metrics", metrics),
        )]  # fmt: skip
        for k, stamp in enumerate(stamps.tolist()):
            for cid, rows in topics:
                write(cid, stamp, rows[k])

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

    def _flush(self, t_s: float) -> None:
        self._drain()
        self.out.flush()
        self._last_flush_t_s = t_s
        self._last_flush_wall = time.monotonic()
        self._cycles_since_flush = 0

    def _write_start(self) -> None:
        info, stamp, out = self.info, self.epoch_ns, self.file
        settings = {
            "flush_period_s": self.flush_period_s,
            "flush_every_cycles": self.flush_every_cycles,
        }
        out.metadata(RUN_METADATA, run_metadata(info, self.epoch_ns, self.time_base, settings))
        description = rosmsg.string_msg(info.urdf_text)
        self._write("/robot_description", stamp, rosmsg.serialize(description))
        statics = [
            rosmsg.transform_stamped(
                stamp, WORLD_FRAME, self._root, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
            )
        ]
        statics += [
            rosmsg.transform_stamped(stamp, j.parent, j.child, j.xyz_m, j.rotation)
            for j in self._static
        ]
        self._write("/tf_static", stamp, rosmsg.serialize(rosmsg.tf_message(statics)))
        markers = rosmsg.obstacle_markers(stamp, BASE_FRAME, info.obstacles, info.margin_mm)
        self._write("/obstacles", stamp, rosmsg.serialize(markers))
        out.attach("urdf/palletizer.urdf", "application/xml", info.urdf_text.encode(), stamp)
        if info.scenario_text is not None:
            name = Path(info.scenario_file).name if info.scenario_file else f"{info.scenario}.toml"
            out.attach(f"scenario/{name}", "application/toml", info.scenario_text.encode(), stamp)
        self.out.flush()

    def _finish(self, final_path: Path) -> None:
        """The ``closed`` event and the result record, the last things in the file."""
        self._drain()
        reason = None if self._failure is None else self._failure[1]
        self.event(self._last_t_s(), "closed", outcome=self.outcome, reason=reason)
        result = {**self.summary(), **self._result, "outcome": self.outcome}
        if "log" in result:
            result["log"] = str(final_path)
        self.file.metadata(RESULT_METADATA, metadata_strings(result))


def record_plan(
    path: Path | str,
    info: RunInfo,
    path_deg: np.ndarray,
    times_s: np.ndarray,
    ee_path_mm: np.ndarray,
    *,
    no_path: str | None = None,
    mark_outcome: bool = False,
    epoch_ns: int | None = None,
) -> Path:
    """A plan-only recording: latched topics, the plan, and /tf along the plan for viewers.

    ``no_path`` (the planner's reason) records a failed plan: outcome ``no path``.
    """
    with RunRecorder(path, info, epoch_ns=epoch_ns, mark_outcome=mark_outcome) as rec:
        if no_path is not None:
            rec.set_outcome(NO_PATH, f"no path: {no_path}")
        if len(path_deg):
            rec.plan(0.0, path_deg, times_s, ee_path_mm)
        q_rad = np.radians(np.asarray(path_deg, dtype=float))
        for t_s, q in zip(np.asarray(times_s, dtype=float), q_rad, strict=True):
            rec.tf_only(t_s, q)
    return rec.path


def record_planned_path(
    requested: Path | str | None,
    scenario: Any,
    times_s: np.ndarray,
    q_deg: np.ndarray,
    *,
    grid_path_deg: np.ndarray,
    planner: str,
    planning_time_s: float | None,
    path_cost_mm: float | None,
    no_path: str | None = None,
    collision: str | None = None,
    force: bool = False,
    **parameters: Any,
) -> Path:
    """The plan-only recording of ``twin plan``: the plan as timed samples (``times_s``,
    ``q_deg``, see ``twin.pipeline.timed_plan``), the grid path itself in the metadata."""
    info = RunInfo.from_scenario(
        scenario,
        kind="plan",
        planner=planner,
        collision=collision,
        planning_time_s=planning_time_s,
        path_cost_mm=path_cost_mm,
        grid_path_deg=np.asarray(grid_path_deg, dtype=float),
        **parameters,
    )
    path = log_path(requested, scenario.name, planner, "plan", force=force)
    q_deg = np.asarray(q_deg, dtype=float).reshape(-1, 3)
    return record_plan(
        path,
        info,
        q_deg,
        times_s,
        scenario.robot.forward_deg(q_deg),
        no_path=no_path,
        mark_outcome=requested is None,
    )


def start_run_recording(
    requested: Path | str | None,
    scenario: Any,
    options: Any,
    *,
    force: bool = False,
    sinks: Iterable[MessageSink] = (),
) -> RunRecorder:
    """The recorder for ``twin run``: ``options`` is its ``RunOptions`` (all kept as metadata).

    A run on the wall clock (the drives, or the GUI: as ``twin.pipeline.run_scenario`` picks
    its clock) is stamped in wall time; a default-named file is renamed if the run fails.
    """
    import dataclasses

    path = log_path(requested, scenario.name, options.planner, options.driver, force=force)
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
    wall = options.driver != "sim" or options.gui
    return RunRecorder(
        path,
        info,
        time_base=TIME_BASE_WALL if wall else TIME_BASE_SIM,
        sinks=sinks,
        mark_outcome=requested is None,
    )
