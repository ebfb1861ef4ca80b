"""Obstacle shapes as plain data (mm, in the base frame), shared by the planner and the twin.

The planner's collision map and the PyBullet world both build from these, so a scenario
describes its obstacles once.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Sphere:
    name: str
    center_mm: tuple[float, float, float]
    radius_mm: float


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: center and full edge lengths."""

    name: str
    center_mm: tuple[float, float, float]
    size_mm: tuple[float, float, float]


@dataclass(frozen=True)
class Cylinder:
    """A cylinder with a vertical (z) axis: center of its axis, radius and full height."""

    name: str
    center_mm: tuple[float, float, float]
    radius_mm: float
    height_mm: float


Obstacle = Sphere | Box | Cylinder
