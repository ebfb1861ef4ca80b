"""The PyBullet world that mirrors the arm: the URDF, a floor and the scenario's obstacles.

Each ``World`` owns its own physics client (DIRECT by default, GUI on request), never the
global one, so several worlds live side by side in one process. It answers the twin's
questions about the mirrored arm: where the end effector is, how far each moving link is from
each obstacle (minus the safety margin), and whether the arm collides, under the whole-arm
model ("body", the default) or the paper's end-effector-only model ("ee", point A).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers.native_output import suppress_native_output
from planner.collision import CollisionChecker
from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere
from twin.model.urdf import SHAPE_LINKS, urdf_path

with suppress_native_output():
    import pybullet
    from pybullet_utils import bullet_client

MM = 1e-3
CollisionModel = Literal["body", "ee"]
# Closest-point queries look this far (m); beyond it a pair reports this distance.
QUERY_RANGE_M = 20.0


@dataclass(frozen=True)
class Clearance:
    """Distance (mm) between one link and one obstacle, minus the margin; negative = collision."""

    link: str
    obstacle: str
    clearance_mm: float


def shape_of(obstacle: Obstacle) -> tuple[int, dict[str, Any]]:
    """The PyBullet geometry of an obstacle and its size arguments (m)."""
    if isinstance(obstacle, Sphere):
        return pybullet.GEOM_SPHERE, {"radius": obstacle.radius_mm * MM}
    if isinstance(obstacle, Box):
        return pybullet.GEOM_BOX, {"halfExtents": [s * MM / 2 for s in obstacle.size_mm]}
    if isinstance(obstacle, Cylinder):
        return pybullet.GEOM_CYLINDER, {
            "radius": obstacle.radius_mm * MM,
            "height": obstacle.height_mm * MM,
        }
    raise TypeError(f"unknown obstacle type {type(obstacle).__name__}")


class World:
    """A PyBullet world holding the palletizer (fixed base) and static obstacles, in metres."""

    def __init__(
        self,
        robot: Palletizer | None = None,
        obstacles: Iterable[Obstacle] = (),
        margin_mm: float = 0.0,
        *,
        gui: bool = False,
        urdf: Path | None = None,
    ) -> None:
        self.robot = robot or Palletizer()
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        self.margin_mm = float(margin_mm)
        mode = pybullet.GUI if gui else pybullet.DIRECT
        with suppress_native_output():
            self.client = bullet_client.BulletClient(connection_mode=mode)
            self.body_id = self.client.loadURDF(
                str(urdf or urdf_path()),
                useFixedBase=True,
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER,
            )
        self.client.setGravity(0, 0, -9.81)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {"base_link": -1}
        for i in range(self.client.getNumJoints(self.body_id)):
            info = self.client.getJointInfo(self.body_id, i)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
        self.joint_indices = [self._joint_index[n] for n in self.robot.joint_names]
        self.link_names: tuple[str, ...] = tuple(self._link_index)
        self._add_floor()
        self.obstacle_ids = [self._add_obstacle(o) for o in self.obstacles]
        self._probe_id = self._add_probe()
        self._closed = False
        self.revision = 0  # counts changes of what is checked (a job's world grows, grips)
        self._bound: tuple[int, np.ndarray] | None = None  # (revision, Lipschitz mm/rad)

    # ---------------------------------------------------------------- lifecycle
    def close(self) -> None:
        if not self._closed:
            self.client.disconnect()
            self._closed = True

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- building
    def _add_floor(self) -> int:
        """A 20 m square slab whose top face is the floor (a box: planes have no visual)."""
        c = self.client
        half = [10.0, 10.0, 0.05]
        shape = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        visual = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.8] * 3 + [1])
        return c.createMultiBody(0, shape, visual, [0, 0, self.robot.floor_z_mm * MM - half[2]])

    def _add_obstacle(self, obstacle: Obstacle) -> int:
        c = self.client
        color = [0.2, 0.5, 0.9, 0.6]
        shape, kw = shape_of(obstacle)
        visual_kw = dict(kw)
        if "height" in visual_kw:
            visual_kw["length"] = visual_kw.pop("height")
        col = c.createCollisionShape(shape, **kw)
        vis = c.createVisualShape(shape, rgbaColor=color, **visual_kw)
        center = [v * MM for v in obstacle.center_mm]
        return c.createMultiBody(0, col, vis, center)

    def _add_probe(self) -> int:
        """A collision-only point (tiny sphere) that follows point A for the end-effector model."""
        c = self.client
        col = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=1e-6)
        body = c.createMultiBody(0, col, -1, [0, 0, 0])
        c.setCollisionFilterGroupMask(body, -1, 0, 0)
        return body

    # ---------------------------------------------------------------- mirroring
    def set_joint_positions(self, q_rad: Sequence[float]) -> None:
        """Mirror a configuration (kinematically, no dynamics) into the world."""
        values = [[float(v)] for v in q_rad]
        if len(values) != len(self.joint_indices):
            raise ValueError(f"{len(values)} joint values for {len(self.joint_indices)} joints")
        self.client.resetJointStatesMultiDof(self.body_id, self.joint_indices, values)

    def set_joint_positions_deg(self, q_deg: Sequence[float]) -> None:
        self.set_joint_positions(np.radians(np.asarray(q_deg, dtype=float)))

    def joint_positions(self) -> np.ndarray:
        """The mirrored joint angles (rad)."""
        states = self.client.getJointStates(self.body_id, self.joint_indices)
        return np.array([s[0] for s in states])

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """A link frame's position (mm) and quaternion (x, y, z, w) in the base frame."""
        index = self._link_index[link]
        if index < 0:
            pos, orn = self.client.getBasePositionAndOrientation(self.body_id)
        else:
            state = self.client.getLinkState(self.body_id, index, computeForwardKinematics=True)
            pos, orn = state[4], state[5]
        return np.asarray(pos) / MM, np.asarray(orn)

    def ee_position_mm(self) -> np.ndarray:
        """Point A, the end effector (URDF link tool0), in mm."""
        return self.link_pose("tool0")[0]

    # ---------------------------------------------------------------- collision queries
    def _distance_m(self, body_a: int, link_a: int | None, body_b: int) -> float:
        kwargs = {} if link_a is None else {"linkIndexA": link_a}
        points = self.client.getClosestPoints(body_a, body_b, QUERY_RANGE_M, **kwargs)
        if not points:
            return QUERY_RANGE_M
        return min(pt[8] for pt in points)

    def clearances(self, model: CollisionModel = "body") -> list[Clearance]:
        """Clearance of every (moving link, obstacle) pair, minus the margin, in mm.

        ``body``: the upper arm, forearm and end-effector volumes of the URDF; ``ee``: point A
        only (the paper's model), reported as link "end_effector".
        """
        out: list[Clearance] = []
        if model == "ee":
            self.client.resetBasePositionAndOrientation(
                self._probe_id, (self.ee_position_mm() * MM).tolist(), [0, 0, 0, 1]
            )
            for obstacle, oid in zip(self.obstacles, self.obstacle_ids, strict=True):
                d = self._distance_m(self._probe_id, None, oid) / MM
                out.append(Clearance("end_effector", obstacle.name, d - self.margin_mm))
            return out
        for shape_name, link in SHAPE_LINKS.items():
            index = self._link_index[link]
            for obstacle, oid in zip(self.obstacles, self.obstacle_ids, strict=True):
                d = self._distance_m(self.body_id, index, oid) / MM
                out.append(Clearance(shape_name, obstacle.name, d - self.margin_mm))
        return out

    def travel_bound_mm(self, dq_rad: np.ndarray) -> float:
        """An upper bound (mm) on how far any point of the checked volumes moves over a
        straight joint move of ``dq_rad``: the planner's Lipschitz bound on the same link
        shapes (planner.collision), so no clearance changes by more along the move."""
        if self._bound is None or self._bound[0] != self.revision:  # once per change
            lipschitz = CollisionChecker(self._checked_robot(), (), 0.0, "body")
            self._bound = (self.revision, lipschitz.lipschitz_mm_per_rad)
        return float(np.abs(np.asarray(dq_rad, dtype=float)) @ self._bound[1])

    def _checked_robot(self) -> Palletizer:
        """The robot description whose volumes are checked (a job's world adds its box)."""
        return self.robot

    def min_clearance(self, model: CollisionModel = "body") -> Clearance | None:
        """The closest (link, obstacle) pair, or None when there are no obstacles."""
        pairs = self.clearances(model)
        return min(pairs, key=lambda c: c.clearance_mm) if pairs else None

    def in_collision(self, model: CollisionModel = "body") -> bool:
        """True if some link (or point A) is closer to an obstacle than the margin."""
        closest = self.min_clearance(model)
        return closest is not None and closest.clearance_mm < 0.0
