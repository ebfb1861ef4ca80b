"""The twin's PyBullet world for a job: the stack grows, and the carried box is part of the arm.

``JobWorld`` is a ``twin.model.world.World`` whose obstacles can be added as boxes are placed,
and which, while a box is gripped, holds it as one more link ("payload"): the real box, level,
yawed with θ1, hanging below point A. Its clearance to every obstacle joins the arm's (margin
included), except to the surfaces it rests on while it is set down or picked up (``supports``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from planner.kinematics import Palletizer, Payload
from planner.obstacles import Obstacle
from twin.model.urdf import SHAPE_LINKS
from twin.model.world import MM, Clearance, CollisionModel, World, pybullet, shape_of

# Closest-point queries look this far (m); a farther pair reports this distance. Shorter than the
# plain World's range: the broadphase then skips far pairs, which makes a cycle's check cheap.
QUERY_RANGE_M = 1.0
MERGED_LINKS = 64  # obstacles per merged collision body
HINT_PAD_M = 0.05  # the first query looks this much farther than the last closest pair


class JobWorld(World):
    """A World with a growing set of obstacles and an optional carried box."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._payload: tuple[Payload, int] | None = None
        self.supports: frozenset[str] = frozenset()
        self._merged: list[int] = []  # collision-only bodies, obstacles as links (see _merge)
        self._query = self.client.getClosestPoints
        self._tool_state = self.client.getLinkState
        self._tool = self._link_index["tool0"]
        self._shapes = {self._link_index[link]: shape for shape, link in SHAPE_LINKS.items()}
        self._hint_m = QUERY_RANGE_M  # the last closest distance (m)

    def add_obstacle(self, obstacle: Obstacle) -> None:
        """One more fixed obstacle (a placed box, a slip sheet)."""
        self.obstacles = (*self.obstacles, obstacle)
        self.obstacle_ids.append(self._add_obstacle(obstacle))
        self._unmerge()
        self.revision += 1

    def _unmerge(self) -> None:
        for body in self._merged:
            self.client.removeBody(body)
        self._merged = []

    def _merge(self) -> list[int]:
        """The obstacles as the links of a few static, collision-only bodies (``MERGED_LINKS``
        links each; link k of body b is obstacle ``b · MERGED_LINKS + k``): one closest-points
        query then covers them all."""
        if self._merged or not self.obstacles:
            return self._merged
        c = self.client
        for first in range(0, len(self.obstacles), MERGED_LINKS):
            chunk = self.obstacles[first : first + MERGED_LINKS]
            shapes = [_collision_shape(c, o) for o in chunk]
            n = len(chunk)
            body = c.createMultiBody(
                baseMass=0,
                baseCollisionShapeIndex=-1,
                baseVisualShapeIndex=-1,
                basePosition=[0, 0, 0],
                linkMasses=[0] * n,
                linkCollisionShapeIndices=shapes,
                linkVisualShapeIndices=[-1] * n,
                linkPositions=[[v * MM for v in o.center_mm] for o in chunk],
                linkOrientations=[[0, 0, 0, 1]] * n,
                linkInertialFramePositions=[[0, 0, 0]] * n,
                linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
                linkParentIndices=[0] * n,
                linkJointTypes=[pybullet.JOINT_FIXED] * n,
                linkJointAxis=[[0, 0, 1]] * n,
            )
            c.setCollisionFilterGroupMask(body, -1, 0, 0)
            for k in range(n):
                c.setCollisionFilterGroupMask(body, k, 0, 0)
            self._merged.append(body)
        return self._merged

    def sync(self, obstacles: Sequence[Obstacle]) -> None:
        """Make the obstacles exactly these (by name): drop the others, add the new ones."""
        wanted = {o.name for o in obstacles}
        keep = [
            (o, i)
            for o, i in zip(self.obstacles, self.obstacle_ids, strict=True)
            if o.name in wanted
        ]
        for o, i in zip(self.obstacles, self.obstacle_ids, strict=True):
            if o.name not in wanted:
                self.client.removeBody(i)
        self.obstacles = tuple(o for o, _ in keep)
        self.obstacle_ids = [i for _, i in keep]
        self._unmerge()
        self.revision += 1
        have = {o.name for o in self.obstacles}
        for o in obstacles:
            if o.name not in have:
                self.add_obstacle(o)

    def grip(self, payload: Payload, supports: Sequence[str] = ()) -> None:
        """The box is now carried (checked against everything but ``supports``)."""
        self.release()
        half = [v * MM / 2.0 for v in payload.size_mm]
        col = self.client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        vis = self.client.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.8, 0.6, 0.3, 1.0]
        )
        body = self.client.createMultiBody(0, col, vis, [0, 0, 0])
        self.client.setCollisionFilterGroupMask(body, -1, 0, 0)
        self._payload = (payload, body)
        self.supports = frozenset(supports)
        self.revision += 1
        self._follow(self.joint_positions())

    def release(self) -> None:
        if self._payload is not None:
            self.client.removeBody(self._payload[1])
            self._payload = None
        self.supports = frozenset()
        self.revision += 1

    @property
    def carrying(self) -> bool:
        return self._payload is not None

    def _checked_robot(self) -> Palletizer:
        """The arm, and while carrying the box as one more link (it turns with θ1)."""
        return (
            self.robot if self._payload is None else replace(self.robot, payload=self._payload[0])
        )

    def set_joint_positions(self, q_rad: Sequence[float]) -> None:
        super().set_joint_positions(q_rad)
        self._follow(np.asarray(q_rad, dtype=float))

    def _follow(self, q_rad: np.ndarray) -> None:
        """The carried box below point A as the mirrored arm puts it (PyBullet's own forward
        kinematics of the URDF, the D-H model's to 1e-4 mm), level, yawed with θ1."""
        if self._payload is None:
            return
        payload, body = self._payload
        x, y, z = self._tool_state(self.body_id, self._tool, computeForwardKinematics=True)[4]
        drop_m = (payload.hang_mm + payload.size_mm[2] / 2.0) * MM
        orn = self.client.getQuaternionFromEuler([0.0, 0.0, float(q_rad[0])])
        self.client.resetBasePositionAndOrientation(body, (x, y, z - drop_m), orn)

    def min_clearance(self, model: CollisionModel = "body") -> Clearance | None:
        """The closest pair of ``clearances`` (what the monitor and the guard ask every cycle).

        Body model: one closest-points query per merged body (``_merge``) for the arm and one
        for the carried box, each looking only as far as the closest pair found so far, and
        first only a little farther than the last answer (consecutive poses are close): a pair
        found within that range makes the least of them the closest pair, as every pair closer
        than the range is reported; if none is, the full range is asked.
        """
        if model == "ee" or not self.obstacles:
            return super().min_clearance(model)
        found = self._closest(min(self._hint_m + HINT_PAD_M, QUERY_RANGE_M))
        if found is None:
            found = self._closest(QUERY_RANGE_M)
        best_m, link, index = found or (QUERY_RANGE_M, next(iter(SHAPE_LINKS)), 0)
        self._hint_m = best_m
        return Clearance(link, self.obstacles[index].name, best_m / MM - self.margin_mm)

    def _closest(self, range_m: float) -> tuple[float, str, int] | None:
        """(distance m, link, obstacle index) of the closest pair nearer than range_m, or None."""
        links, best_m, best = self._shapes, range_m, None
        for b, body in enumerate(self._merge()):
            first = b * MERGED_LINKS
            for pt in self._query(self.body_id, body, best_m):
                if pt[8] < best_m and pt[3] in links:
                    best_m, best = pt[8], (links[pt[3]], first + pt[4])
            if self._payload is not None:
                for pt in self._query(self._payload[1], body, best_m):
                    name = self.obstacles[first + pt[4]].name
                    if pt[8] < best_m and name not in self.supports:
                        best_m, best = pt[8], ("payload", first + pt[4])
        return None if best is None else (best_m, *best)

    def clearances(self, model: CollisionModel = "body") -> list[Clearance]:
        """The arm's pairs, then (body model, while carrying) the box's against each obstacle.

        Body model: one closest-points query per obstacle for the whole arm (split by link),
        the same pairs as ``World.clearances`` at a third of the queries; distances beyond
        ``QUERY_RANGE_M`` are reported as that range.
        """
        if model == "ee":
            return super().clearances(model)
        links = {self._link_index[link]: shape for shape, link in SHAPE_LINKS.items()}
        arm: dict[str, list[Clearance]] = {shape: [] for shape in SHAPE_LINKS}
        carried: list[Clearance] = []
        for obstacle, oid in zip(self.obstacles, self.obstacle_ids, strict=True):
            nearest = dict.fromkeys(links, QUERY_RANGE_M)
            for pt in self.client.getClosestPoints(self.body_id, oid, QUERY_RANGE_M):
                if pt[3] in nearest:
                    nearest[pt[3]] = min(nearest[pt[3]], pt[8])
            for index, shape in links.items():
                arm[shape].append(
                    Clearance(shape, obstacle.name, nearest[index] / MM - self.margin_mm)
                )
            if self._payload is not None and obstacle.name not in self.supports:
                points = self.client.getClosestPoints(self._payload[1], oid, QUERY_RANGE_M)
                d = min((pt[8] for pt in points), default=QUERY_RANGE_M) / MM
                carried.append(Clearance("payload", obstacle.name, d - self.margin_mm))
        return [c for shape in SHAPE_LINKS for c in arm[shape]] + carried


def _collision_shape(client: object, obstacle: Obstacle) -> int:
    shape, kw = shape_of(obstacle)
    return client.createCollisionShape(shape, **kw)  # type: ignore[attr-defined]
