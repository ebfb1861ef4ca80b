"""ROS 2 message types for recordings: definitions, CDR encoders and a URDF joint chain.

The typestore is rosbags' Humble store (its wire format equals Jazzy's and Kilted's for the
types used here). Latched and per-plan messages are built as rosbags classes and serialized
by rosbags; the per-cycle messages (JointState, TFMessage, PoseStamped, Float64) go through
``CdrPacker``, a precompiled ``struct`` layout whose bytes equal rosbags' output (tested),
because the rosbags path costs ~8 µs a message and a recorder must stay cheap per cycle.

ROS messages carry SI units (REP 103): metres and radians. The rest of the twin uses mm and
degrees; conversion happens here and in ``twin.recording.reader``.
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from planner.obstacles import Box, Cylinder, Obstacle, Sphere

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
T = TYPESTORE.types

STRING = "std_msgs/msg/String"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
PATH = "nav_msgs/msg/Path"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
LOG = "rcl_interfaces/msg/Log"

LOG_LEVELS: dict[str, int] = {"debug": 10, "info": 20, "warn": 30, "error": 40, "fatal": 50}
CDR_LE_HEADER = b"\x00\x01\x00\x00"


def msgdef(msgtype: str) -> bytes:
    """The full concatenated ``ros2msg`` definition (as rosbag2 writes it) of a type."""
    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def serialize(msg: Any) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    return TYPESTORE.deserialize_cdr(bytes(data), msgtype)


def split_ns(stamp_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of an epoch time in ns."""
    return stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000


def time_msg(stamp_ns: int) -> Any:
    sec, nsec = split_ns(stamp_ns)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def header(stamp_ns: int, frame_id: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=time_msg(stamp_ns), frame_id=frame_id)


# ---------------------------------------------------------------- fast per-cycle encoders
_CDR_DTYPES = {"i": "<i4", "I": "<u4", "d": "<f8"}


class CdrPacker:
    """A little-endian CDR layout whose strings and sequence lengths are fixed.

    Build it with the field methods in message order. It keeps a template message and the
    byte offset of every numeric slot (int32/uint32/float64), so ``pack_rows`` encodes a
    whole batch of messages with a few numpy operations per slot.
    """

    def __init__(self) -> None:
        self._template = bytearray(CDR_LE_HEADER)
        self._slots: list[tuple[int, str]] = []  # (byte offset, numpy dtype)

    def _align(self, n: int) -> None:
        body = len(self._template) - len(CDR_LE_HEADER)
        self._template += bytes((-body) % n)

    def _number(self, code: str, size: int, value: float | None = None) -> CdrPacker:
        self._align(size)
        if value is None:
            self._slots.append((len(self._template), _CDR_DTYPES[code]))
            self._template += bytes(size)
        else:
            self._template += struct.pack("<" + code, value)
        return self

    def i32(self) -> CdrPacker:
        return self._number("i", 4)

    def u32(self) -> CdrPacker:
        return self._number("I", 4)

    def f64(self, count: int = 1) -> CdrPacker:
        for _ in range(count):
            self._number("d", 8)
        return self

    def string(self, text: str) -> CdrPacker:
        raw = text.encode() + b"\0"
        self._number("I", 4, len(raw))
        self._template += raw
        return self

    def count(self, n: int) -> CdrPacker:
        """A sequence length prefix (or any constant uint32)."""
        return self._number("I", 4, n)

    def f64_sequence(self, n: int) -> CdrPacker:
        self.count(n)
        return self.f64(n)

    def header(self, frame_id: str) -> CdrPacker:
        return self.i32().u32().string(frame_id)

    def pack_rows(self, values: np.ndarray) -> list[bytes]:
        """One message per row of ``values`` (n, slots); integer slots take exact integers."""
        rows = np.asarray(values)
        if rows.ndim != 2 or rows.shape[1] != len(self._slots):
            raise ValueError(f"expected (n, {len(self._slots)}) numbers, got {rows.shape}")
        size = len(self._template)
        out = np.tile(np.frombuffer(bytes(self._template), dtype=np.uint8), (len(rows), 1))
        for (offset, dtype), column in zip(self._slots, rows.T, strict=True):
            cells = np.ascontiguousarray(column.astype(dtype)).view(np.uint8)
            width = np.dtype(dtype).itemsize
            out[:, offset : offset + width] = cells.reshape(len(rows), width)
        blob = out.tobytes()
        return [blob[k : k + size] for k in range(0, len(blob), size)]


def joint_state_packer(names: Sequence[str], with_velocity: bool) -> CdrPacker:
    """JointState with fixed names: pack(sec, nsec, *positions[, *velocities])."""
    p = CdrPacker().header("").count(len(names))
    for name in names:
        p.string(name)
    p.f64_sequence(len(names))
    p.f64_sequence(len(names) if with_velocity else 0)
    return p.f64_sequence(0)


def tf_packer(pairs: Sequence[tuple[str, str]]) -> CdrPacker:
    """TFMessage of fixed (parent, child) pairs; per transform: sec, nsec, x, y, z, qx..qw."""
    p = CdrPacker().count(len(pairs))
    for parent, child in pairs:
        p.header(parent).string(child).f64(7)
    return p


def pose_packer(frame_id: str) -> CdrPacker:
    """PoseStamped: pack(sec, nsec, x, y, z, qx, qy, qz, qw)."""
    return CdrPacker().header(frame_id).f64(7)


def float64_array_packer(label: str, size: int) -> CdrPacker:
    """Float64MultiArray with one labelled dimension of ``size``: pack(*values)."""
    # layout.dim = [label, size, stride], layout.data_offset = 0, then the data sequence
    return CdrPacker().count(1).string(label).count(size).count(size).count(0).f64_sequence(size)


# ------------------------------------------------ URDF joint chain (robot_state_publisher TF)
Quat = tuple[Any, Any, Any, Any]  # x, y, z, w: floats, or arrays of them


def quat_mul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> Quat:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: its fixed origin (metres, quaternion) and, if it moves, its axis."""

    name: str
    kind: str
    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    rotation: Quat
    axis: tuple[float, float, float]

    @property
    def moves(self) -> bool:
        return self.kind in ("revolute", "continuous")

    def transform(self, q_rad: Any = 0.0) -> tuple[tuple[float, float, float], Quat]:
        """Child frame in the parent frame: origin, then a rotation of q about the axis.

        ``q_rad`` may be an array: the quaternion's parts are then arrays alike.
        """
        if not self.moves:
            return self.xyz_m, self.rotation
        s, c = np.sin(np.asarray(q_rad) / 2), np.cos(np.asarray(q_rad) / 2)
        ax = self.axis
        turn = (ax[0] * s, ax[1] * s, ax[2] * s, c)
        if self.rotation == (0.0, 0.0, 0.0, 1.0):
            return self.xyz_m, turn
        return self.xyz_m, quat_mul(self.rotation, turn)


def _floats(text: str | None, default: str) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in (text or default).split())
    return a, b, c


def parse_urdf_joints(urdf_text: str) -> tuple[str, list[UrdfJoint]]:
    """The root link and every joint of a URDF, in file order."""
    root = ET.fromstring(urdf_text)
    joints = []
    for j in root.findall("joint"):
        origin = j.find("origin")
        axis = j.find("axis")
        norm_axis = np.asarray(_floats(None if axis is None else axis.get("xyz"), "1 0 0"))
        norm_axis = norm_axis / np.linalg.norm(norm_axis)
        joints.append(
            UrdfJoint(
                name=j.get("name", ""),
                kind=j.get("type", "fixed"),
                parent=j.find("parent").get("link", ""),  # type: ignore[union-attr]
                child=j.find("child").get("link", ""),  # type: ignore[union-attr]
                xyz_m=_floats(None if origin is None else origin.get("xyz"), "0 0 0"),
                rotation=quat_from_rpy(
                    *_floats(None if origin is None else origin.get("rpy"), "0 0 0")
                ),
                axis=(float(norm_axis[0]), float(norm_axis[1]), float(norm_axis[2])),
            )
        )
    children = {j.child for j in joints}
    links = [link.get("name", "") for link in root.findall("link")]
    roots = [name for name in links if name not in children]
    return (roots[0] if roots else "base_link"), joints


# ---------------------------------------------------------------- latched / per-plan messages
def string_msg(text: str) -> Any:
    return T[STRING](data=text)


def transform_stamped(
    stamp_ns: int, parent: str, child: str, xyz_m: Sequence[float], q: Quat
) -> Any:
    g = "geometry_msgs/msg/"
    return T[g + "TransformStamped"](
        header=header(stamp_ns, parent),
        child_frame_id=child,
        transform=T[g + "Transform"](
            translation=T[g + "Vector3"](x=xyz_m[0], y=xyz_m[1], z=xyz_m[2]),
            rotation=T[g + "Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def tf_message(transforms: Sequence[Any]) -> Any:
    return T[TF_MESSAGE](transforms=list(transforms))


def pose(xyz_m: Sequence[float], q: Quat = (0.0, 0.0, 0.0, 1.0)) -> Any:
    g = "geometry_msgs/msg/"
    return T[g + "Pose"](
        position=T[g + "Point"](x=float(xyz_m[0]), y=float(xyz_m[1]), z=float(xyz_m[2])),
        orientation=T[g + "Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def duration_msg(t_s: float) -> Any:
    ns = round(t_s * 1e9)
    return T["builtin_interfaces/msg/Duration"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def joint_trajectory(
    stamp_ns: int,
    frame_id: str,
    names: Sequence[str],
    times_s: np.ndarray,
    positions_rad: np.ndarray,
) -> Any:
    point = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0)
    points = [
        point(
            positions=np.asarray(q, dtype=float),
            velocities=empty,
            accelerations=empty,
            effort=empty,
            time_from_start=duration_msg(float(t)),
        )
        for t, q in zip(times_s, positions_rad, strict=True)
    ]
    return T[JOINT_TRAJECTORY](
        header=header(stamp_ns, frame_id), joint_names=list(names), points=points
    )


def path_msg(stamp_ns: int, frame_id: str, stamps_ns: Sequence[int], xyz_m: np.ndarray) -> Any:
    poses = [
        T[POSE_STAMPED](header=header(int(s), frame_id), pose=pose(p))
        for s, p in zip(stamps_ns, xyz_m, strict=True)
    ]
    return T[PATH](header=header(stamp_ns, frame_id), poses=poses)


def obstacle_markers(
    stamp_ns: int, frame_id: str, obstacles: Sequence[Obstacle], margin_mm: float
) -> Any:
    """A MarkerArray with one translucent red marker per obstacle (sphere, cube, cylinder)."""
    v = "visualization_msgs/msg/"
    m = T[v + "Marker"]
    markers = []
    for i, ob in enumerate(obstacles):
        if isinstance(ob, Sphere):
            kind, size = m.SPHERE, (2 * ob.radius_mm,) * 3
        elif isinstance(ob, Box):
            kind, size = m.CUBE, tuple(ob.size_mm)
        elif isinstance(ob, Cylinder):
            kind, size = m.CYLINDER, (2 * ob.radius_mm, 2 * ob.radius_mm, ob.height_mm)
        else:
            raise TypeError(f"unknown obstacle {ob!r}")
        markers.append(
            m(
                header=header(stamp_ns, frame_id),
                ns=f"obstacles (margin {margin_mm:g} mm)",
                id=i,
                type=kind,
                action=m.ADD,
                pose=pose(np.asarray(ob.center_mm) / 1000.0),
                scale=T["geometry_msgs/msg/Vector3"](
                    x=size[0] / 1000, y=size[1] / 1000, z=size[2] / 1000
                ),
                color=T["std_msgs/msg/ColorRGBA"](r=0.9, g=0.2, b=0.2, a=0.5),
                lifetime=duration_msg(0.0),
                frame_locked=False,
                points=[],
                colors=[],
                texture_resource="",
                texture=T["sensor_msgs/msg/CompressedImage"](
                    header=header(stamp_ns, ""), format="", data=np.zeros(0, np.uint8)
                ),
                uv_coordinates=[],
                text=ob.name,
                mesh_resource="",
                mesh_file=T["visualization_msgs/msg/MeshFile"](
                    filename="", data=np.zeros(0, np.uint8)
                ),
                mesh_use_embedded_materials=False,
            )
        )
    return T[MARKER_ARRAY](markers=markers)


def log_msg(stamp_ns: int, level: str, name: str, text: str) -> Any:
    return T[LOG](
        stamp=time_msg(stamp_ns),
        level=LOG_LEVELS[level],
        name=name,
        msg=text,
        file="",
        function="",
        line=0,
    )


def prepare_codecs() -> None:
    """Serialize one small message of each type sent during a run: rosbags builds a type's
    encoder on first use (~5 ms), which should not stall the control loop's first cycles."""
    zero = np.zeros((1, 3))
    serialize(log_msg(0, "info", "", ""))
    serialize(joint_trajectory(0, "", ["j"], np.zeros(1), zero[:, :1]))
    serialize(path_msg(0, "", [0], zero))
