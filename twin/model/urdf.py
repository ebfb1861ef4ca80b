"""Writes urdf/palletizer.urdf from the D-H description, so the two cannot drift.

URDF link k's frame is D-H frame k-1 turned by θk about its z axis; the fixed part of each D-H
row (d, then a, then the twist α) becomes the origin of the next joint. So link2's origin is
the shoulder, link3's the elbow and tool0's the end effector (point A), and the joint angles
are the paper's θ1, θ2, θ3 with no offsets. Lengths in the URDF are metres (SI), as URDF wants.
Each moving link's collision volume is the capsule of ``Palletizer.link_shapes()``, written as
a cylinder with a sphere on each end (URDF has no capsule that every tool reads).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

from planner.kinematics import LinkShape, Palletizer

MM = 1e-3
URDF_FILE = Path(__file__).resolve().parents[2] / "urdf" / "palletizer.urdf"
# The moving links the collision model covers, by URDF link name.
SHAPE_LINKS: dict[str, str] = {"upper_arm": "link2", "forearm": "link3", "end_effector": "tool0"}
PEDESTAL_TOP_MM = -250.0


def urdf_path() -> Path:
    """The committed URDF that PyBullet, the recorder and external tools load.

    Outside a source checkout (an installed wheel has no ``urdf/`` folder) the same text is
    generated once into the user's cache folder.
    """
    if URDF_FILE.is_file():
        return URDF_FILE
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "palletizer-twin"
    cached = cache / URDF_FILE.name
    text = generate()
    if not cached.is_file() or cached.read_text() != text:
        write(cached)
    return cached


def _f(value: float) -> str:
    return repr(float(value))


def _origin(xyz: tuple[float, float, float], rpy: tuple[float, float, float] = (0, 0, 0)) -> str:
    return f'<origin xyz="{" ".join(_f(v) for v in xyz)}" rpy="{" ".join(_f(v) for v in rpy)}"/>'


def _solid_cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float]:
    """(I about the axis, I about a transverse axis through the centre), kg·m²."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    return axial, transverse


def _capsule_elements(shape: LinkShape) -> list[str]:
    """Visual and collision elements of a capsule along +x from 0 to length (metres)."""
    length, radius = shape.length_mm * MM, shape.radius_mm * MM
    parts: list[tuple[str, str]] = [(_origin((0, 0, 0)), f'<sphere radius="{_f(radius)}"/>')]
    if length > 0:
        parts.append(
            (
                _origin((length / 2, 0, 0), (0, math.pi / 2, 0)),
                f'<cylinder radius="{_f(radius)}" length="{_f(length)}"/>',
            )
        )
        parts.append((_origin((length, 0, 0)), f'<sphere radius="{_f(radius)}"/>'))
    out = []
    for tag in ("visual", "collision"):
        for origin, geometry in parts:
            material = '<material name="arm"/>' if tag == "visual" else ""
            out.append(f"    <{tag}>{origin}<geometry>{geometry}</geometry>{material}</{tag}>")
    return out


def _inertial(
    mass: float, com: tuple[float, float, float], ixx: float, iyy: float, izz: float
) -> str:
    return (
        f"    <inertial>{_origin(com)}<mass value={quoteattr(_f(mass))}/>"
        f'<inertia ixx="{_f(ixx)}" ixy="0.0" ixz="0.0" iyy="{_f(iyy)}" iyz="0.0" izz="{_f(izz)}"/>'
        "</inertial>"
    )


def _moving_link(name: str, shape: LinkShape) -> str:
    length, radius = shape.length_mm * MM, shape.radius_mm * MM
    axial, transverse = _solid_cylinder_inertia(shape.mass_kg, radius, length)
    if length == 0:  # the end effector: a solid sphere
        axial = transverse = 0.4 * shape.mass_kg * radius**2
    lines = [f'  <link name="{name}">']
    lines.append(_inertial(shape.mass_kg, (length / 2, 0, 0), axial, transverse, transverse))
    lines.extend(_capsule_elements(shape))
    lines.append("  </link>")
    return "\n".join(lines)


def _fixed_links(robot: Palletizer) -> list[str]:
    """Pedestal (base_link, floor to below the shoulder) and turret (link1, turns with θ1)."""
    floor, top = robot.floor_z_mm * MM, PEDESTAL_TOP_MM * MM
    ped_r, ped_h = robot.pedestal_radius_mm * MM, top - floor
    turret_r, turret_h = 0.8 * ped_r, -top
    ped_ax, ped_tr = _solid_cylinder_inertia(500.0, ped_r, ped_h)
    tur_ax, tur_tr = _solid_cylinder_inertia(80.0, turret_r, turret_h)
    pedestal = f'<cylinder radius="{_f(ped_r)}" length="{_f(ped_h)}"/>'
    turret = f'<cylinder radius="{_f(turret_r)}" length="{_f(turret_h)}"/>'
    ped_origin = _origin((0, 0, floor + ped_h / 2))
    tur_origin = _origin((0, 0, top / 2))
    return [
        '  <link name="base_link">',
        _inertial(500.0, (0, 0, floor + ped_h / 2), ped_tr, ped_tr, ped_ax),
        f'    <visual>{ped_origin}<geometry>{pedestal}</geometry><material name="base"/></visual>',
        f"    <collision>{ped_origin}<geometry>{pedestal}</geometry></collision>",
        "  </link>",
        '  <link name="link1">',
        _inertial(80.0, (0, 0, top / 2), tur_tr, tur_tr, tur_ax),
        f'    <visual>{tur_origin}<geometry>{turret}</geometry><material name="base"/></visual>',
        f"    <collision>{tur_origin}<geometry>{turret}</geometry></collision>",
        "  </link>",
    ]


def _joint(robot: Palletizer, index: int, parent: str, child: str, origin: str) -> str:
    lo, hi = math.radians(robot.lower_deg[index]), math.radians(robot.upper_deg[index])
    vel = math.radians(robot.max_velocity_deg_s[index])
    return (
        f'  <joint name="{robot.joint_names[index]}" type="revolute">'
        f'<parent link="{parent}"/><child link="{child}"/>{origin}<axis xyz="0 0 1"/>'
        f'<limit lower="{_f(lo)}" upper="{_f(hi)}" velocity="{_f(vel)}" '
        f'effort="{_f(robot.max_effort_nm[index])}"/></joint>'
    )


def generate(robot: Palletizer | None = None) -> str:
    """The URDF text for ``robot`` (default: the paper's arm)."""
    robot = robot or Palletizer()
    rows = robot.dh_table()
    shapes = {s.name: s for s in robot.link_shapes()}
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by `twin urdf` from planner/kinematics.py (the paper's D-H model). "
        "Do not edit by hand. -->",
        '<robot name="palletizer">',
        '  <material name="base"><color rgba="0.35 0.35 0.38 1"/></material>',
        '  <material name="arm"><color rgba="0.95 0.55 0.1 1"/></material>',
        *_fixed_links(robot),
        _moving_link("link2", shapes["upper_arm"]),
        _moving_link("link3", shapes["forearm"]),
        _moving_link("tool0", shapes["end_effector"]),
        _joint(robot, 0, "base_link", "link1", _origin((0, 0, 0))),
        _joint(
            robot,
            1,
            "link1",
            "link2",
            _origin((rows[0].a_mm * MM, 0, rows[0].d_mm * MM), (rows[0].alpha_rad, 0, 0)),
        ),
        _joint(
            robot,
            2,
            "link2",
            "link3",
            _origin((rows[1].a_mm * MM, 0, rows[1].d_mm * MM), (rows[1].alpha_rad, 0, 0)),
        ),
        '  <joint name="tool_joint" type="fixed"><parent link="link3"/><child link="tool0"/>'
        f"{_origin((rows[2].a_mm * MM, 0, rows[2].d_mm * MM), (rows[2].alpha_rad, 0, 0))}</joint>",
        "</robot>",
        "",
    ]
    return "\n".join(lines)


def write(path: Path | None = None, robot: Palletizer | None = None) -> Path:
    """Regenerate the URDF file; returns its path."""
    target = path or URDF_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(generate(robot))
    return target
