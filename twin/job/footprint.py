"""Rectangles on the floor plan: a placed box's real footprint (turned by θ1) and its relations.

Exact 2-D geometry for the job check: corners, overlap depth by the separating-axis theorem,
the distance between separated rectangles (a vertex–edge minimum, exact for convex polygons),
overhang past an axis-aligned outline, and the axis-aligned bounds the collision model uses.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Footprint:
    """A rectangle: centre (mm), full edge lengths along its own axes, turned by yaw (deg)."""

    center_mm: tuple[float, float]
    size_mm: tuple[float, float]
    yaw_deg: float

    def axes(self) -> np.ndarray:
        a = math.radians(self.yaw_deg)
        return np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])

    def corners(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise."""
        u, v = self.axes() * (np.array(self.size_mm)[:, None] / 2.0)
        c = np.array(self.center_mm)
        return np.array([c + u + v, c - u + v, c - u - v, c + u - v])

    def half_bounds_mm(self) -> np.ndarray:
        """Half extents (x, y) of the axis-aligned bounds."""
        return np.abs(self.axes().T) @ (np.array(self.size_mm) / 2.0)

    def contains(self, p_mm: np.ndarray) -> bool:
        local = self.axes() @ (np.asarray(p_mm, dtype=float) - np.array(self.center_mm))
        return bool(np.all(np.abs(local) <= np.array(self.size_mm) / 2.0 + 1e-9))


def overlap_mm(a: Footprint, b: Footprint) -> float:
    """Penetration depth (> 0) if the interiors overlap, else 0 (separating-axis theorem)."""
    ca, cb = a.corners(), b.corners()
    depth = math.inf
    for axis in (*a.axes(), *b.axes()):
        pa, pb = ca @ axis, cb @ axis
        depth = min(depth, min(pa.max(), pb.max()) - max(pa.min(), pb.min()))
    return max(0.0, float(depth))


def gap_mm(a: Footprint, b: Footprint) -> float:
    """Distance between two rectangles (0 if they touch or overlap)."""
    if overlap_mm(a, b) > 0:
        return 0.0
    best = math.inf
    for poly, other in ((a.corners(), b.corners()), (b.corners(), a.corners())):
        for p in poly:
            for q0, q1 in itertools.pairwise([*other, other[0]]):
                best = min(best, _point_segment(p, q0, q1))
    return float(best)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def overhang_mm(
    fp: Footprint, center_mm: tuple[float, float], size_mm: tuple[float, float]
) -> float:
    """How far (mm) the rectangle reaches past an axis-aligned outline; 0 if inside."""
    past = np.abs(fp.corners() - np.array(center_mm)) - np.array(size_mm) / 2.0
    return max(0.0, float(past.max()))


def bounds_gap_mm(a: Footprint, b: Footprint) -> float:
    """Distance between the two rectangles' axis-aligned bounds (negative: they overlap)."""
    q = np.abs(np.subtract(a.center_mm, b.center_mm)) - a.half_bounds_mm() - b.half_bounds_mm()
    outside = float(np.linalg.norm(np.maximum(q, 0.0)))
    return outside if outside > 0 else float(q.max())
