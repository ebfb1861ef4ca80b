"""Collision model: clearances of the arm (or of point A) to the obstacles, vectorised in numpy.

Models:
- ``body``: the URDF's collision shapes, from ``Palletizer.link_shapes()``: the upper-arm capsule
  (shoulder→elbow), the forearm capsule (elbow→A) and the end-effector sphere at A.
- ``ee``: the paper's model, point A alone.

A carried box (``robot.payload``, body model only) is one more link, "payload": its axis-aligned
bounding box (the box turns with θ1, so the bounds are exact at θ1 = 0°, 90° and conservative in
between) against each obstacle, with the exact signed distance between two axis-aligned boxes
(spheres: to their centre; cylinders: through their own bounding box, conservative).

The clearance of a (link, obstacle) pair is the signed distance between the link's core (segment or
point) and the obstacle, minus the link radius and the margin: negative means collision. Spheres
use the closed-form segment distance; boxes (axis-aligned) and vertical cylinders minimise their
exact signed distance along the segment by golden-section search (it is convex along a segment,
since the shapes are convex) and subtract the search's error bound, so the value is conservative
(never larger than the truth) by at most ~1e-6 of the link length.

Moves between configurations are certified with a Lipschitz bound: while the joints move by
Δθ (rad) no point of the arm moves more than ``Σ_j |Δθ_j|·R_j`` mm, with R_1 = R_2 = l2 + l3 (the
farthest arm point from the base axis and from the shoulder) and R_3 = l3; a clearance therefore
changes at most that much. A move from a to b is collision-free if c(a) ≥ 0, c(b) ≥ 0 and
c(a) + c(b) ≥ bound (the clearance along it is at least (c(a) + c(b) − bound) / 2). The planners
use this certificate for every grid move; ``move_is_clear`` bisects moves it cannot certify.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
GOLDEN_ITERATIONS = 24
REFINE_BELOW_MM = 600.0  # segment distances above this are kept as a (valid) lower bound
CHUNK = 262_144
# Up to this many configurations per call, boxes are measured all at once (the per-obstacle loop's
# overhead dominates); above it, one obstacle at a time is faster.
BATCH_BOXES_BELOW = 4096


def point_signed_distance(obstacle: Obstacle, p_mm: np.ndarray) -> np.ndarray:
    """Exact signed distance (mm) from points (..., 3) to an obstacle's surface."""
    c = np.asarray(obstacle.center_mm, dtype=float)
    d = np.asarray(p_mm, dtype=float) - c
    if isinstance(obstacle, Sphere):
        return np.linalg.norm(d, axis=-1) - obstacle.radius_mm
    if isinstance(obstacle, Box):
        q = np.abs(d) - np.asarray(obstacle.size_mm, dtype=float) / 2.0
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(np.max(q, axis=-1), 0.0)
    if isinstance(obstacle, Cylinder):
        qr = np.hypot(d[..., 0], d[..., 1]) - obstacle.radius_mm
        qz = np.abs(d[..., 2]) - obstacle.height_mm / 2.0
        outside = np.hypot(np.maximum(qr, 0.0), np.maximum(qz, 0.0))
        return outside + np.minimum(np.maximum(qr, qz), 0.0)
    raise TypeError(f"unknown obstacle type {type(obstacle).__name__}")


def bounds_signed_distance(
    obstacle: Obstacle, centre_mm: np.ndarray, half_mm: np.ndarray
) -> np.ndarray:
    """Signed distance (mm) from axis-aligned boxes (centre, half extents; (..., 3)) to an
    obstacle: exact for boxes and spheres, never over-estimated for cylinders."""
    centre = np.asarray(centre_mm, dtype=float)
    half = np.asarray(half_mm, dtype=float)
    if isinstance(obstacle, Sphere):
        q = np.abs(np.asarray(obstacle.center_mm) - centre) - half
        return _box_distance(q) - obstacle.radius_mm
    if isinstance(obstacle, Box):
        other = np.asarray(obstacle.size_mm, dtype=float) / 2.0
    elif isinstance(obstacle, Cylinder):
        other = np.array([obstacle.radius_mm, obstacle.radius_mm, obstacle.height_mm / 2.0])
    else:
        raise TypeError(f"unknown obstacle type {type(obstacle).__name__}")
    return _box_distance(np.abs(np.asarray(obstacle.center_mm) - centre) - half - other)


def _box_distance(q: np.ndarray) -> np.ndarray:
    """Signed distance of a point from a box, given |p − c| − half per axis (..., 3)."""
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)


def segment_signed_distance(obstacle: Obstacle, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Signed distance (mm) from segments p0→p1 (..., 3) to an obstacle; never over-estimated.

    Far from the obstacle (lower bound ≥ REFINE_BELOW_MM) the cheap midpoint bound is returned:
    clearances that large never decide a collision or a move certificate.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    seg = p1 - p0
    length = np.linalg.norm(seg, axis=-1)
    if isinstance(obstacle, Sphere):
        c = np.asarray(obstacle.center_mm, dtype=float)
        denom = np.maximum(np.sum(seg * seg, axis=-1), 1e-12)
        t = np.clip(np.sum((c - p0) * seg, axis=-1) / denom, 0.0, 1.0)
        return point_signed_distance(obstacle, p0 + t[..., None] * seg)

    # 1-Lipschitz lower bound from the midpoint; refine only where it is small enough to matter.
    lead = length.shape
    p0, seg, length = p0.reshape(-1, 3), seg.reshape(-1, 3), length.reshape(-1)
    out = point_signed_distance(obstacle, p0 + 0.5 * seg) - 0.5 * length
    near = out < REFINE_BELOW_MM
    if near.any():
        out[near] = _golden_min(obstacle, p0[near], seg[near], length[near])
    return out.reshape(lead)


def _golden_min(
    obstacle: Obstacle, p0: np.ndarray, seg: np.ndarray, length: np.ndarray
) -> np.ndarray:
    """Minimum of the convex signed distance along p0 + t·seg, t in [0, 1], less its error."""
    return _golden_search(
        lambda t: point_signed_distance(obstacle, p0 + t[..., None] * seg), length
    )


def _golden_search(f: Callable[[np.ndarray], np.ndarray], length: np.ndarray) -> np.ndarray:
    """Golden-section minimum of convex f(t), t in [0, 1] (one per row), less its error bound."""
    a = np.zeros(length.shape)
    b = np.ones(length.shape)
    x1, x2 = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    f1, f2 = f(x1), f(x2)
    for _ in range(GOLDEN_ITERATIONS):
        left = f1 < f2
        a = np.where(left, a, x1)
        b = np.where(left, x2, b)
        x_new = np.where(left, b - GOLDEN * (b - a), a + GOLDEN * (b - a))
        f_new = f(x_new)
        x1, x2 = np.where(left, x_new, x2), np.where(left, x1, x_new)
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
    best = np.minimum(np.minimum(f1, f2), np.minimum(f(np.zeros_like(a)), f(np.ones_like(a))))
    return best - length * (b - a)


def boxes_point_distance(centres: np.ndarray, halves: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance (N, K) from points (N, 3) to K axis-aligned boxes (centres, halves)."""
    return _box_distance(np.abs(p[:, None, :] - centres[None]) - halves[None])


def boxes_segment_distance(
    centres: np.ndarray, halves: np.ndarray, p0: np.ndarray, p1: np.ndarray
) -> np.ndarray:
    """``segment_signed_distance`` for K boxes at once: (N, K), never over-estimated."""
    seg = p1 - p0
    length = np.linalg.norm(seg, axis=-1)
    out = boxes_point_distance(centres, halves, p0 + 0.5 * seg) - 0.5 * length[:, None]
    n, k = np.nonzero(out < REFINE_BELOW_MM)
    if len(n):
        c, h, a, d = centres[k], halves[k], p0[n], seg[n]

        def f(t: np.ndarray) -> np.ndarray:
            return _box_distance(np.abs(a + t[:, None] * d - c) - h)

        out[n, k] = _golden_search(f, length[n])
    return out


@dataclass(frozen=True)
class CollisionChecker:
    """Clearances of one robot against a set of obstacles under one collision model."""

    robot: Palletizer
    obstacles: tuple[Obstacle, ...]
    margin_mm: float
    model: str = "body"

    @property
    def link_names(self) -> tuple[str, ...]:
        if self.model == "ee":
            return ("end_effector",)
        names = tuple(s.name for s in self.robot.link_shapes())
        return (*names, "payload") if self.robot.payload is not None else names

    @property
    def pairs(self) -> list[tuple[str, str]]:
        """(link, obstacle) names in the order of the last axis of ``pair_clearances``."""
        return [(link, obs.name) for link in self.link_names for obs in self.obstacles]

    @property
    def lipschitz_mm_per_rad(self) -> np.ndarray:
        reach = self.robot.l2_mm + self.robot.l3_mm
        payload = self.robot.payload
        turn = (
            0.0
            if payload is None or self.model == "ee"
            else np.sqrt(2.0) * payload.half_diagonal_mm
        )
        return np.array([reach + turn, reach, self.robot.l3_mm])

    def displacement_bound_mm(self, dq_deg: np.ndarray) -> np.ndarray:
        """Upper bound on any arm point's travel for joint changes dq (degrees), shape (...,)."""
        return np.abs(np.radians(np.asarray(dq_deg, dtype=float))) @ self.lipschitz_mm_per_rad

    def pair_clearances(self, q_deg: np.ndarray) -> np.ndarray:
        """Clearance (mm) per (link, obstacle) pair, shape (..., len(pairs)); margin included."""
        q = np.asarray(q_deg, dtype=float)
        lead = q.shape[:-1]
        flat = q.reshape(-1, 3)
        out = np.empty((len(flat), len(self.pairs)))
        for start in range(0, len(flat), CHUNK):
            out[start : start + CHUNK] = self._pairs_chunk(flat[start : start + CHUNK])
        return out.reshape(*lead, len(self.pairs))

    def _pairs_chunk(self, q_deg: np.ndarray) -> np.ndarray:
        pts = self.robot.link_points(np.radians(q_deg))
        shoulder, elbow, tip = pts[:, 0], pts[:, 1], pts[:, 2]
        if self.model == "ee":
            cores = [(tip, tip, 0.0)]
        else:
            shapes = self.robot.link_shapes()
            cores = [
                (shoulder, elbow, shapes[0].radius_mm),
                (elbow, tip, shapes[1].radius_mm),
                (tip, tip, shapes[2].radius_mm),
            ]
        few = len(q_deg) <= BATCH_BOXES_BELOW
        boxes = [k for k, obs in enumerate(self.obstacles) if few and isinstance(obs, Box)]
        others = [k for k in range(len(self.obstacles)) if k not in set(boxes)]
        centres = np.array([self.obstacles[k].center_mm for k in boxes]).reshape(-1, 3)
        halves = np.array([self.obstacles[k].size_mm for k in boxes]).reshape(-1, 3) / 2.0  # type: ignore[union-attr]
        blocks = []
        for p0, p1, radius in cores:
            d = np.empty((len(q_deg), len(self.obstacles)))
            if boxes and p0 is p1:
                d[:, boxes] = boxes_point_distance(centres, halves, p0)
            elif boxes:
                d[:, boxes] = boxes_segment_distance(centres, halves, p0, p1)
            for k in others:
                obs = self.obstacles[k]
                if p0 is p1:
                    d[:, k] = point_signed_distance(obs, p0)
                else:
                    d[:, k] = segment_signed_distance(obs, p0, p1)
            blocks.append(d - radius - self.margin_mm)
        payload = self.robot.payload
        if payload is not None and self.model == "body":
            centre, half = payload.bounds(tip, np.radians(q_deg[:, 0]))
            d = np.empty((len(q_deg), len(self.obstacles)))
            if boxes:
                gap = np.abs(centres[None] - centre[:, None]) - half[:, None] - halves[None]
                d[:, boxes] = _box_distance(gap)
            for k in others:
                d[:, k] = bounds_signed_distance(self.obstacles[k], centre, half)
            blocks.append(d - self.margin_mm)
        if not self.obstacles:
            return np.full((len(q_deg), 0), np.inf)
        return np.concatenate(blocks, axis=-1)

    def clearance(self, q_deg: np.ndarray) -> np.ndarray:
        """The smallest pair clearance (mm), shape (...,); +inf without obstacles."""
        pairs = self.pair_clearances(q_deg)
        if pairs.shape[-1] == 0:
            return np.full(pairs.shape[:-1], np.inf)
        return pairs.min(axis=-1)

    def closest_pair(self, q_deg: np.ndarray) -> tuple[str, str] | None:
        """The (link, obstacle) pair with the least clearance at one configuration."""
        if not self.obstacles:
            return None
        return self.pairs[int(np.argmin(self.pair_clearances(np.asarray(q_deg, dtype=float))))]

    def blocker(self, q_deg: np.ndarray) -> tuple[str, str] | None:
        """What blocks a set of configurations (N, 3): the pair colliding at the most of them.

        Pairs within 10 % of the top count are tied, and the tie goes to the link nearest the
        base: the distal joints cannot move a proximal link out of the way.
        """
        q = np.asarray(q_deg, dtype=float).reshape(-1, 3)
        if not self.obstacles or len(q) == 0:
            return None
        pairs = self.pair_clearances(q)
        counts = np.sum(pairs < 0, axis=0)
        if counts.max() == 0:
            counts = np.bincount(np.argmin(pairs, axis=-1), minlength=pairs.shape[-1])
        return self.pairs[int(np.flatnonzero(counts >= 0.9 * counts.max())[0])]

    def move_is_clear(self, qa_deg: np.ndarray, qb_deg: np.ndarray, depth: int = 14) -> np.ndarray:
        """Whether each straight joint move a→b (M, 3) is collision-free at every point.

        Certified by the Lipschitz bound, bisecting the parts it cannot certify, up to ``depth``
        halvings (then the move is refused: conservative).
        """
        qa = np.atleast_2d(np.asarray(qa_deg, dtype=float))
        qb = np.atleast_2d(np.asarray(qb_deg, dtype=float))
        ok = np.ones(len(qa), dtype=bool)
        owner = np.arange(len(qa))
        ca, cb = self.clearance(qa), self.clearance(qb)
        for _ in range(depth + 1):
            bad = (ca < 0) | (cb < 0)
            ok[owner[bad]] = False
            certain = ca + cb >= self.displacement_bound_mm(qb - qa)
            open_ = ~bad & ~certain & ok[owner]
            if not open_.any():
                return ok
            qa, qb, ca, cb, owner = qa[open_], qb[open_], ca[open_], cb[open_], owner[open_]
            qm = (qa + qb) / 2.0
            cm = self.clearance(qm)
            qa, qb = np.concatenate([qa, qm]), np.concatenate([qm, qb])
            ca, cb = np.concatenate([ca, cm]), np.concatenate([cm, cb])
            owner = np.concatenate([owner, owner])
        ok[owner] = False
        return ok


def edge_ok(c_from: np.ndarray, c_to: np.ndarray, bound_mm: np.ndarray | float) -> np.ndarray:
    """The planners' move certificate: both ends clear and c_from + c_to ≥ the travel bound."""
    with np.errstate(invalid="ignore"):
        return (c_from >= 0) & (c_to >= 0) & (c_from + c_to >= bound_mm)
