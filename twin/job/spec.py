"""A palletizing job as plain data: the cell, the box, the gripper, the pattern, the motions.

Lengths in mm in the robot's base frame (origin at shoulder height, z up; the floor is at
``robot.floor_z_mm``). The arm has no wrist: a palletizer's parallelogram keeps the tool level,
and the carried box turns with θ1, so its first edge (``box.size_mm[0]``) always lies along the
arm's radial direction. A placed box's yaw is therefore θ1 at its place pose, not a free choice.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planner.kinematics import Palletizer, Payload
from planner.obstacles import Box, Obstacle

# name -> (length along the pallet's x, along its y, deck height), mm
PALLETS: dict[str, tuple[float, float, float]] = {
    "EUR": (1200.0, 800.0, 144.0),  # EPAL 1 (ISO 6780)
    "GMA": (1219.0, 1016.0, 140.0),  # 48 × 40 in (ISO 6780)
}


@dataclass(frozen=True)
class Pallet:
    """A pallet on the floor; ``size_mm`` as laid (x, y), the deck's top at ``top_z_mm``."""

    kind: str
    center_mm: tuple[float, float]
    size_mm: tuple[float, float]
    height_mm: float
    floor_z_mm: float

    @property
    def top_z_mm(self) -> float:
        return self.floor_z_mm + self.height_mm

    def obstacle(self) -> Box:
        cx, cy = self.center_mm
        z = self.floor_z_mm + self.height_mm / 2.0
        return Box("pallet", (cx, cy, z), (*self.size_mm, self.height_mm))


@dataclass(frozen=True)
class Layer:
    """One layer: box centres (x, y) relative to the pallet's centre, and a slip sheet under it."""

    kind: str  # "columns" or "list"
    positions_mm: tuple[tuple[float, float], ...]
    slip_sheet_mm: float = 0.0


@dataclass(frozen=True)
class Motion:
    """Straight moves around the pick and the place, and their end-effector speeds."""

    lift_mm: float  # straight up after the grip (the safe height above the conveyor)
    approach_mm: float  # the straight descent onto the place starts this far above it
    slow_mm: float  # its last part, run at slow_speed_mm_s
    retreat_mm: float  # straight up after the release
    speed_mm_s: float
    slow_speed_mm_s: float


@dataclass(frozen=True)
class Job:
    """A validated job file (``twin.job.load.load_job``)."""

    name: str
    description: str
    path: Path
    text: str
    robot: Palletizer
    margin_mm: float
    pick_mm: tuple[float, float, float]  # centre of the box's top face when it is picked
    conveyor: Box
    pallet: Pallet
    obstacles: tuple[Obstacle, ...]  # fixed, besides the conveyor and the pallet
    box_size_mm: tuple[float, float, float]  # (radial, tangential, height)
    box_mass_kg: float
    pad_mm: tuple[float, float]
    hang_mm: float  # from point A down to the carried box's top face
    layers: tuple[Layer, ...]
    motion: Motion
    home_deg: tuple[float, float, float] | None = None

    @property
    def payload(self) -> Payload:
        return Payload(self.box_size_mm, self.hang_mm)

    @property
    def boxes_total(self) -> int:
        return sum(len(layer.positions_mm) for layer in self.layers)

    def fixed_obstacles(self) -> tuple[Obstacle, ...]:
        return (self.conveyor, self.pallet.obstacle(), *self.obstacles)
