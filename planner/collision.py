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
and axis-aligned boxes use closed forms (``segment_box_distance``: exact to rounding); vertical
cylinders minimise their exact signed distance along the segment (convex along a segment, since
the shapes are convex) by a bracketing search on its slope whose tangents give a certified
lower bound (``segment_cylinder_distance``): never larger than the truth, and within 1e-6 mm
of it (``CYLINDER_TOL_MM``).

Moves between configurations are certified with a Lipschitz bound: while the joints move by
Δθ (rad) no point of the arm moves more than ``Σ_j |Δθ_j|·R_j`` mm, with R_1 = R_2 = l2 + l3 (the
farthest arm point from the base axis and from the shoulder) and R_3 = l3 (a carried box adds
√2 × its footprint's half diagonal to R_1: its bounds' half extents change with θ1); a
clearance therefore changes at most that much. A move from a to b is collision-free if
c(a) ≥ 0, c(b) ≥ 0 and c(a) + c(b) ≥ bound (the clearance along it is at least
(c(a) + c(b) − bound) / 2). The planners use this certificate for every grid move;
``move_is_clear`` bisects moves it cannot certify.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.kernels import box_entries, cylinder_entries
from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere

CYLINDER_TOL_MM = 1e-6  # a cylinder's segment distance is within this below the true one
BISECT_EVERY = 5  # the cylinder search bisects every fifth step (guaranteed convergence)
CYLINDER_STEPS = 200  # ... so its bracket is at most 2^-40 of the segment after these
REFINE_BELOW_MM = 600.0  # segment distances above this are kept as a (valid) lower bound
CHUNK = 262_144
# Up to this many configurations per call, the boxes are measured all at once per link: the
# per-pair loop's overhead dominates on a scene of many boxes (a job's stack, 3-15 obstacles:
# 1.5-8x faster for 50-500 configurations); at a few thousand both ways cost the same.
BATCH_BOXES_BELOW = 1024
FLAT_MM = 1e-9  # a segment's extent along an axis below which its box distance ignores it


def point_signed_distance(obstacle: Obstacle, p_mm: np.ndarray) -> np.ndarray:
    """Exact signed distance (mm) from points (..., 3) to an obstacle's surface."""
    c = np.asarray(obstacle.center_mm, dtype=float)
    d = np.asarray(p_mm, dtype=float) - c
    if isinstance(obstacle, Sphere):
        return _length(d) - obstacle.radius_mm
    if isinstance(obstacle, Box):
        return box_entries_distance(p_mm, _ZERO, c, np.asarray(obstacle.size_mm) / 2.0)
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
        sphere = np.asarray(obstacle.center_mm, dtype=float)
        return (
            box_entries_distance(sphere, _ZERO, centre, _ZERO, grown_mm=half) - obstacle.radius_mm
        )
    if isinstance(obstacle, Box):
        other = np.asarray(obstacle.size_mm, dtype=float) / 2.0
    elif isinstance(obstacle, Cylinder):
        other = np.array([obstacle.radius_mm, obstacle.radius_mm, obstacle.height_mm / 2.0])
    else:
        raise TypeError(f"unknown obstacle type {type(obstacle).__name__}")
    return box_entries_distance(centre, _ZERO, np.asarray(obstacle.center_mm), other, grown_mm=half)


def _length(v: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis (..., 3): one einsum, not norm's several passes."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def segment_signed_distance(
    obstacle: Obstacle,
    p0: np.ndarray,
    p1: np.ndarray,
    tolerance_mm: float = CYLINDER_TOL_MM,
    refine_below_mm: float | np.ndarray = REFINE_BELOW_MM,
) -> np.ndarray:
    """Signed distance (mm) from segments p0→p1 (..., 3) to an obstacle; never over-estimated.

    Far from the obstacle (lower bound ≥ ``refine_below_mm``, per segment or one for all) the
    cheap midpoint bound is returned: clearances that large never decide a collision or a move
    certificate (the collision map passes the least value its decisions need). Spheres and
    boxes are closed forms; a cylinder's value lies within ``tolerance_mm`` below the true one
    (``segment_cylinder_distance``).
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    seg = p1 - p0
    if isinstance(obstacle, Sphere):
        c = np.asarray(obstacle.center_mm, dtype=float)
        denom = np.maximum(np.sum(seg * seg, axis=-1), 1e-12)
        t = np.clip(np.sum((c - p0) * seg, axis=-1) / denom, 0.0, 1.0)
        return point_signed_distance(obstacle, p0 + t[..., None] * seg)

    # refine the midpoint bound only where it is small enough to matter
    lead = seg.shape[:-1]
    p0, seg = p0.reshape(-1, 3), seg.reshape(-1, 3)
    if isinstance(obstacle, Box):
        centre, half = np.asarray(obstacle.center_mm), np.asarray(obstacle.size_mm) / 2.0
        below = np.reshape(refine_below_mm, (-1,))
        return box_entries_distance(p0, seg, centre, half, below).reshape(lead)
    out = _midpoint_bound(obstacle, p0, seg)
    near = out < np.reshape(refine_below_mm, (-1,))
    if near.any() and isinstance(obstacle, Cylinder):
        out[near] = segment_cylinder_distance(obstacle, p0[near], seg[near], tolerance_mm)
    return out.reshape(lead)


def _midpoint_bound(obstacle: Obstacle, p0: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """A lower bound (mm) of the signed distance from segments p0 + t·seg (N, 3): the distance
    at the midpoint less half the length (the distance is 1-Lipschitz)."""
    return point_signed_distance(obstacle, p0 + 0.5 * seg) - 0.5 * _length(seg)


def is_exact(obstacle: Obstacle) -> bool:
    """Whether segment distances to this obstacle are closed-form (no search tolerance)."""
    return not isinstance(obstacle, Cylinder)


def segment_box_distance(a: np.ndarray, b: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Exact signed distance (mm) from segments a + t·b, t in [0, 1] (N, 3), given relative to
    the centres of axis-aligned boxes with half extents ``half`` ((N, 3) or (3,)):
    ``box_entries_distance`` refined everywhere."""
    return box_entries_distance(a, b, _ZERO, half, np.inf)


@dataclass(frozen=True)
class CylinderRows:
    """Vertical cylinders, one per row: centres (N, 3), radii and half heights (N,), mm (one
    search for segments against several cylinders at once)."""

    centre_mm: np.ndarray
    radius_mm: np.ndarray
    half_height_mm: np.ndarray

    @classmethod
    def of(cls, cylinder: Cylinder, n: int) -> CylinderRows:
        centre = np.broadcast_to(np.asarray(cylinder.center_mm, dtype=float), (n, 3))
        return cls(centre, np.full(n, cylinder.radius_mm), np.full(n, cylinder.height_mm / 2.0))

    @classmethod
    def stack(cls, parts: list[CylinderRows]) -> CylinderRows:
        return cls(
            np.concatenate([c.centre_mm for c in parts]),
            np.concatenate([c.radius_mm for c in parts]),
            np.concatenate([c.half_height_mm for c in parts]),
        )


def segment_cylinder_distance(
    cylinder: Cylinder | CylinderRows,
    p0: np.ndarray,
    seg: np.ndarray,
    tolerance_mm: float = CYLINDER_TOL_MM,
    decisions_mm: np.ndarray | None = None,
) -> np.ndarray:
    """Signed distance (mm) from segments p0 + t·seg, t in [0, 1] (N, 3), to a vertical
    cylinder: a certified lower bound within ``tolerance_mm`` of the true minimum, or, with
    ``decisions_mm`` (N, T), one that is on the same side of each threshold of its row as the
    true value (≥ it or below it), whichever comes first.

    The signed distance f(t) of a convex body is convex along a segment, and its slope g
    (the gradient's projection where f is smooth, one active piece's at a kink: a
    subgradient) bounds it from below on both sides of a bracket [a, b] with g(a) ≤ 0 < g(b)
    holding the minimiser (the first one: between two knots where g changes sign, the knots
    being the ends, the point nearest the axis and the cap planes' crossings, between which f
    is one closed form each; none: an end): the two
    tangents cross above no value of f, so their crossing L is a lower bound, and the least f
    evaluated, U, an upper one. The steps evaluate f where the secant of g crosses zero (regula
    falsi with the Illinois rule: fast where f is smooth), but every ``BISECT_EVERY``-th step at
    the midpoint (the bracket halves at least that often) and the step before it at the
    tangents' crossing (fast at a kink), and keeps the side whose slope changes sign, until
    U − L ≤ ``tolerance_mm``; as |g| ≤ |seg|, U − L ≤ |seg|·(b − a), which
    ``CYLINDER_STEPS`` steps bring below 2^-40 |seg|. Returns L. ``cylinder`` may be one per
    segment (``CylinderRows``). Compiled, segment by segment (``planner.kernels.cylinder_entries``):
    the lazy map searches a few segments at a time, thousands of times a plan.
    """
    if isinstance(cylinder, Cylinder):
        cylinder = CylinderRows.of(cylinder, len(p0))
    at = np.empty((len(p0), 0)) if decisions_mm is None else decisions_mm
    rows = (p0, seg, cylinder.centre_mm, cylinder.radius_mm, cylinder.half_height_mm, at)
    return cylinder_entries(
        *(np.require(x, float, "CW") for x in rows),  # the kernel's arrays: contiguous, writeable
        tolerance_mm,
        FLAT_MM,
        CYLINDER_STEPS,
        BISECT_EVERY,
    )


def box_entries_distance(
    p0: np.ndarray,
    seg: np.ndarray,
    centres: np.ndarray,
    halves: np.ndarray,
    refine_below_mm: float | np.ndarray = -np.inf,
    grown_mm: np.ndarray | None = None,
) -> np.ndarray:
    """Signed distance (mm) from segments p0 + t·seg (points where seg is zero) to axis-aligned
    boxes (centres, half extents, grown by ``grown_mm``: the gap to boxes of those half extents
    centred at p0), broadcast (..., 3) each: ``segment_signed_distance``'s midpoint bound,
    refined where it is below ``refine_below_mm`` (one, or (...)) to the exact distance.

    Exact: the square root of min over t of D²(t), the squared distance from p0 + t·seg to the
    box. Axis j is inside its slab while t is in [lo_j, hi_j], so D²(t) = Σ_j seg_j²·dist(t,
    [lo_j, hi_j])² (+ a constant for axes along which the segment moves less than FLAT_MM:
    dividing by so small a seg_j would lose D²'s precision; their excess is at most FLAT_MM
    low). D² is convex, with a derivative that is monotone and piecewise linear between the six
    slab crossings; the minimiser is its root, found by one linear interpolation between the
    crossings (or ends) that bracket it. A segment that touches the box gets its penetration,
    min over t of max_i |a_i + seg_i·t| − h_i (a = p0 − centre): the max of three rising lines
    and three falling ones, whose minimum is, by Helly's theorem in one dimension, the largest
    of the nine pairwise minima of max(rise_i, fall_j), each at the pair's crossing clipped
    into [0, 1]. Compiled (``planner.kernels.box_entries``): the lazy map measures a few
    entries at a time, thousands of times a plan, and every box distance is this one.
    """
    parts = [np.asarray(x, dtype=float) for x in (p0, seg, centres, halves)]
    parts.append(_ZERO if grown_mm is None else np.asarray(grown_mm, dtype=float))
    below = np.asarray(refine_below_mm, dtype=float)
    shape = np.broadcast_shapes(*(x.shape for x in parts), (*below.shape, 3))
    rows = [_entries(x, shape, 2) for x in parts]
    out = box_entries(*rows, _entries(below, shape[:-1], 1), FLAT_MM)
    return out.reshape(shape[:-1])


def _entries(x: np.ndarray, shape: tuple[int, ...], ndim: int) -> np.ndarray:
    """x broadcast to ``shape``, flat over its leading axes to ``ndim`` axes (the compiled
    kernel's arrays: contiguous, writeable), without a copy when it is so already (the lazy
    map's entries)."""
    if x.shape != shape or not (x.flags.c_contiguous and x.flags.writeable):
        x = np.array(np.broadcast_to(x, shape), order="C")
    return x.reshape(-1, 3) if ndim == 2 else x.reshape(-1)


_ZERO = np.zeros(3)


@dataclass(frozen=True)
class Bounds:
    """A link whose core is an axis-aligned box (the carried box's bounds), (N, 3) each."""

    centre_mm: np.ndarray
    half_mm: np.ndarray


Core = tuple[np.ndarray, np.ndarray | None, float] | Bounds


def _core_arrays(
    cores: list[Core],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every core as a segment with a radius, grown by a box: starts, displacements (zero for a
    point or a carried box's bounds) and the bounds' half extents (zero for the others), each
    (links, rows, 3), the radii (links,) and whether each is a segment (links,)."""
    starts, segs, grown, radii, moving = [], [], [], [], []
    for core in cores:
        if isinstance(core, Bounds):
            start, seg, half, radius = core.centre_mm, None, core.half_mm, 0.0
        else:
            start, end, radius = core
            seg, half = (None if end is None else end - start), None
        zeros = np.zeros_like(start)
        starts.append(start)
        segs.append(zeros if seg is None else seg)
        grown.append(zeros if half is None else half)
        radii.append(radius)
        moving.append(seg is not None)
    return np.stack(starts), np.stack(segs), np.stack(grown), np.array(radii), np.array(moving)


@dataclass(frozen=True)
class _CylinderSearch:
    """One pair's segments still to search against its cylinder: column, rows, segments."""

    col: int
    rows: np.ndarray
    p0: np.ndarray
    seg: np.ndarray
    cylinders: CylinderRows
    radius_mm: float
    decisions_mm: np.ndarray | None = None  # (rows, T) thresholds on the distance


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
        payload = self.robot.payload
        if payload is None or self.model == "ee":
            return self._arm_lipschitz_mm_per_rad
        turn = np.sqrt(2.0) * payload.half_diagonal_mm
        return self._arm_lipschitz_mm_per_rad + np.array([turn, 0.0, 0.0])

    @property
    def _arm_lipschitz_mm_per_rad(self) -> np.ndarray:
        reach = self.robot.l2_mm + self.robot.l3_mm
        return np.array([reach, reach, self.robot.l3_mm])

    @property
    def pair_lipschitz_mm_per_rad(self) -> np.ndarray:
        """Per pair (P, 3): the bound of ``lipschitz_mm_per_rad`` for that pair's link alone.

        A frame-2 link (the upper arm) does not move with joint 3 and lies within l2 of the
        shoulder; links on frame 3 get the bare arm's bound, a carried box the whole bound.
        """
        if self.model == "ee":
            per_link = [self.lipschitz_mm_per_rad]
        else:
            l2, arm = self.robot.l2_mm, self._arm_lipschitz_mm_per_rad
            per_link = [
                np.array([l2, l2, 0.0]) if s.frame == 2 else arm for s in self.robot.link_shapes()
            ]
            if self.robot.payload is not None:
                per_link.append(self.lipschitz_mm_per_rad)
        return np.repeat(np.array(per_link), len(self.obstacles), axis=0)

    def displacement_bound_mm(self, dq_deg: np.ndarray) -> np.ndarray:
        """Upper bound on any arm point's travel for joint changes dq (degrees), shape (...,)."""
        return np.abs(np.radians(np.asarray(dq_deg, dtype=float))) @ self.lipschitz_mm_per_rad

    def pair_clearances(self, q_deg: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """Clearance (mm) per (link, obstacle) pair, shape (..., len(pairs)); margin included.

        ``pairs`` selects pair indices (into ``self.pairs``) to evaluate; default all of them.
        """
        q = np.asarray(q_deg, dtype=float)
        lead = q.shape[:-1]
        flat = q.reshape(-1, 3)
        chosen = np.arange(len(self.pairs)) if pairs is None else np.asarray(pairs, dtype=int)
        out = np.empty((len(flat), len(chosen)))
        for start in range(0, len(flat), CHUNK):
            out[start : start + CHUNK] = self._pairs_chunk(flat[start : start + CHUNK], chosen)
        return out.reshape(*lead, len(chosen))

    def cores(self, q_deg: np.ndarray) -> list[Core]:
        """Per link: the core segment (p0, p1) or point (p0, None) in mm, and its radius; a
        carried box's ``Bounds``.

        Generic over ``robot.link_shapes()``: a capsule of length L on D-H frame f runs along
        that frame's x axis back from its origin (frames 2 and 3: the upper arm and forearm).
        """
        q_deg = np.asarray(q_deg, dtype=float)
        pts = self.robot.link_points(np.radians(q_deg))
        if self.model == "ee":
            return [(pts[:, 2], None, 0.0)]
        lengths = {2: self.robot.l2_mm, 3: self.robot.l3_mm}
        out: list[Core] = []
        for shape in self.robot.link_shapes():
            end = pts[:, shape.frame - 1]
            if shape.length_mm == 0.0:
                out.append((end, None, shape.radius_mm))
                continue
            back = (end - pts[:, shape.frame - 2]) * (shape.length_mm / lengths[shape.frame])
            out.append((end - back, end, shape.radius_mm))
        if self.robot.payload is not None:
            out.append(Bounds(*self.robot.payload.bounds(pts[:, 2], np.radians(q_deg[:, 0]))))
        return out

    def _pairs_chunk(self, q_deg: np.ndarray, chosen: np.ndarray) -> np.ndarray:
        if len(chosen) == 0:
            return np.full((len(q_deg), 0), np.inf)
        return self.core_clearances(self.cores(q_deg), chosen)

    def core_clearances(
        self,
        cores: list[Core],
        pairs: np.ndarray,
        needed: np.ndarray | None = None,
        refine_below_mm: np.ndarray | None = None,
        decisions_mm: np.ndarray | None = None,
    ) -> np.ndarray:
        """Clearances (mm) of several pairs (indices into ``pairs``) from precomputed
        ``cores``, shape (rows, len(pairs)): ``core_clearance`` of each, with the Box pairs of
        every link measured at once (``_boxes_where``; without ``needed``, for at most
        BATCH_BOXES_BELOW rows, else pair by pair). ``needed`` (rows, len(pairs)): the entries
        wanted, the only ones measured (+inf elsewhere): the lazy map asks for its few
        undecided pairs of many, and a batch of boxes then costs what its needed entries do.
        ``refine_below_mm`` (rows, len(pairs)): ``core_clearance``'s, per entry (default: its
        own). With
        ``decisions_mm`` (rows, len(pairs), T), a cylinder's search stops as soon as its lower
        bound is on the same side of each of its entry's T thresholds as the true clearance
        (``segment_cylinder_distance``): values that decide those, not exact ones."""
        pairs = np.asarray(pairs, dtype=int)
        n_obs = len(self.obstacles)
        first = cores[0]
        n_rows = len(first.centre_mm if isinstance(first, Bounds) else first[0])
        out = np.empty((n_rows, len(pairs)))
        searches: list[_CylinderSearch] = []  # the cylinder pairs' searches, run as one
        is_box = self._is_box[pairs % n_obs]
        links = pairs // n_obs
        if needed is None and n_rows <= BATCH_BOXES_BELOW:
            needed = np.ones((n_rows, len(pairs)), dtype=bool)
        boxed = is_box & (needed is not None)
        if boxed.any():  # every link's boxes at once, where needed
            self._boxes_where(out, cores, pairs, np.flatnonzero(boxed), needed, refine_below_mm)
            if boxed.all():
                return out
        for col in np.flatnonzero(~boxed):
            want = slice(None) if needed is None else np.flatnonzero(needed[:, col])
            below = None if refine_below_mm is None else refine_below_mm[want, col]
            out[:, col] = np.inf
            core, obstacle = cores[links[col]], self.obstacles[int(pairs[col]) % n_obs]
            if isinstance(obstacle, Cylinder) and isinstance(core, tuple) and core[1] is not None:
                at = None if decisions_mm is None else decisions_mm[want, col]
                rows = np.arange(n_rows) if needed is None else want
                searches.append(self._cylinder_bound(out, col, core, obstacle, rows, below, at))
                continue
            out[want, col] = self.core_clearance(
                cores, int(pairs[col]), want, refine_below_mm=below
            )
        self._search_cylinders(out, searches)
        return out

    def _cylinder_bound(
        self,
        out: np.ndarray,
        col: int,
        core: tuple[np.ndarray, np.ndarray | None, float],
        cylinder: Cylinder,
        rows: np.ndarray,
        refine_below_mm: np.ndarray | None,
        decisions_mm: np.ndarray | None,
    ) -> _CylinderSearch:
        """``core_clearance`` of a segment core and a cylinder, but for the search: out[rows,
        col] gets the midpoint bound, and the rows it is too low for are returned to search
        (with their thresholds, if any)."""
        p0, p1, radius = core
        assert p1 is not None
        a, seg = p0[rows], p1[rows] - p0[rows]
        bound = _midpoint_bound(cylinder, a, seg)
        below = self._refine_distance_mm(refine_below_mm, radius)
        out[rows, col] = bound - radius - self.margin_mm
        near = np.flatnonzero(bound < below)
        at = None
        if decisions_mm is not None:  # the thresholds on the distance, not the clearance
            at = decisions_mm[near] + radius + self.margin_mm
        cylinders = CylinderRows.of(cylinder, len(near))
        return _CylinderSearch(col, rows[near], a[near], seg[near], cylinders, radius, at)

    def _search_cylinders(self, out: np.ndarray, searches: list[_CylinderSearch]) -> None:
        """Run the segment-cylinder searches of several pairs as one (``out`` in place)."""
        searches = [c for c in searches if len(c.rows)]
        if not searches:
            return
        thresholds = [c.decisions_mm for c in searches]
        decisions = None
        if all(t is not None for t in thresholds):
            decisions = np.concatenate(thresholds)  # type: ignore[arg-type]
        d = segment_cylinder_distance(
            CylinderRows.stack([c.cylinders for c in searches]),
            np.concatenate([c.p0 for c in searches]),
            np.concatenate([c.seg for c in searches]),
            decisions_mm=decisions,
        )
        at = np.cumsum([0] + [len(c.rows) for c in searches])
        for k, c in enumerate(searches):
            out[c.rows, c.col] = d[at[k] : at[k + 1]] - c.radius_mm - self.margin_mm

    def _boxes_where(
        self,
        out: np.ndarray,
        cores: list[Core],
        pairs: np.ndarray,
        cols: np.ndarray,
        needed: np.ndarray,
        refine_below_mm: np.ndarray | None,
    ) -> None:
        """``out[:, cols]`` for the Box pairs ``pairs[cols]`` of any links: their clearances
        where ``needed`` (as ``core_clearance``'s), +inf elsewhere; every link's entries
        measured at once."""
        n_obs = len(self.obstacles)
        out[:, cols] = np.inf
        rows, k = np.nonzero(needed[:, cols])
        col = cols[k]
        link, obstacle = pairs[col] // n_obs, pairs[col] % n_obs
        start, seg, grown, radius, moving = _core_arrays(cores)
        below = None if refine_below_mm is None else refine_below_mm[rows, col]
        refine = np.where(moving[link], self._refine_distance_mm(below, radius[link]), -np.inf)
        d = box_entries_distance(
            start[link, rows],
            seg[link, rows],
            self._box_centres_mm[obstacle],
            self._box_halves_mm[obstacle],
            refine,
            grown[link, rows],
        )
        out[rows, col] = d - radius[link] - self.margin_mm

    @cached_property
    def _is_box(self) -> np.ndarray:
        """Whether each obstacle is a Box (K,)."""
        return np.array([isinstance(obstacle, Box) for obstacle in self.obstacles], dtype=bool)

    @cached_property
    def _box_centres_mm(self) -> np.ndarray:
        """Centre (mm) of each obstacle (K, 3), for the boxes measured at once."""
        return np.array([obstacle.center_mm for obstacle in self.obstacles], dtype=float)

    @cached_property
    def _box_halves_mm(self) -> np.ndarray:
        """Half extents (mm) of each Box obstacle (K, 3); zeros for the other kinds."""
        return np.array(
            [
                np.array(o.size_mm) / 2.0 if isinstance(o, Box) else np.zeros(3)
                for o in self.obstacles
            ]
        )

    def _refine_distance_mm(
        self, refine_below_mm: float | np.ndarray | None, radius_mm: float
    ) -> float | np.ndarray:
        """The segment distance below which a cheap bound is refined: REFINE_BELOW_MM, or less
        where a clearance of ``refine_below_mm`` (a link of ``radius_mm``) is all that is asked."""
        if refine_below_mm is None:
            return REFINE_BELOW_MM
        return np.minimum(REFINE_BELOW_MM, np.asarray(refine_below_mm) + radius_mm + self.margin_mm)

    def core_clearance(
        self,
        cores: list[Core],
        pair: int,
        rows: np.ndarray | slice = slice(None),
        tolerance_mm: float = CYLINDER_TOL_MM,
        refine_below_mm: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """One pair's clearance (mm) from precomputed ``cores`` (optionally some rows only);
        a cylinder's within ``tolerance_mm`` below the truth (a larger one: a looser lower
        bound, sooner); where a cheap lower bound of the clearance is ≥ ``refine_below_mm`` (or
        its distance is ≥ REFINE_BELOW_MM), that bound."""
        n_obs = len(self.obstacles)
        core, obs = cores[pair // n_obs], self.obstacles[pair % n_obs]
        if isinstance(core, Bounds):
            d = bounds_signed_distance(obs, core.centre_mm[rows], core.half_mm[rows])
            return d - self.margin_mm
        p0, p1, radius = core
        if p1 is None:
            d = point_signed_distance(obs, p0[rows])
        else:
            below = self._refine_distance_mm(refine_below_mm, radius)
            d = segment_signed_distance(obs, p0[rows], p1[rows], tolerance_mm, below)
        return d - radius - self.margin_mm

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

    def move_is_clear(
        self,
        qa_deg: np.ndarray,
        qb_deg: np.ndarray,
        depth: int = 14,
        ends_clearance: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Whether each straight joint move a→b (M, 3) is collision-free at every point.

        Certified by the Lipschitz bound, bisecting the parts it cannot certify, up to ``depth``
        halvings (then the move is refused: conservative). ``ends_clearance``: this checker's
        ``clearance`` at a and at b (M,) when the caller has it already.
        """
        qa = np.atleast_2d(np.asarray(qa_deg, dtype=float))
        qb = np.atleast_2d(np.asarray(qb_deg, dtype=float))
        ok = np.ones(len(qa), dtype=bool)
        owner = np.arange(len(qa))
        if ends_clearance is None:
            ca, cb = self.clearance(qa), self.clearance(qb)
        else:
            ca, cb = (np.asarray(c, dtype=float).reshape(len(qa)) for c in ends_clearance)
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
