"""Where every box goes, what the stack looks like before each pick, and the job check.

A box's target is the centre of the box; the arm holds it at point A = its top face's centre
plus ``hang_mm`` up. Its yaw is θ1 at that pose (no wrist), so its real footprint is the box's
(radial × tangential) rectangle turned by θ1. The planner and the twin take a placed box as an
obstacle through its axis-aligned bounds (the collision model's boxes are axis-aligned), which
is also what the carried box's bounds are at that pose.

The check (``check_job``) reports, per box named by (layer, index): no inverse kinematics for
the place or the pose above it (unreachable), the arm or the carried box in collision there,
a footprint past the pallet's edge, an overlap with a box of its layer, bounds closer than the
margin to a neighbour's (the carried box could not be set down beside it), and no support
under the box's centre. ``refuse_unbuildable`` raises a ScenarioError listing them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Box, Obstacle
from twin.errors import ScenarioError
from twin.job.checks import Checkers
from twin.job.footprint import Footprint, bounds_gap_mm, gap_mm, overhang_mm, overlap_mm
from twin.job.spec import Job

SUPPORT_TOL_MM = 1.0


@dataclass(frozen=True)
class Placement:
    """One box of the job: its number (1-based, in build order), layer and index (1-based)."""

    number: int
    layer: int
    index: int
    center_mm: tuple[float, float, float]
    place_deg: tuple[float, float, float] | None  # joints holding it there (None: unreachable)

    @property
    def label(self) -> str:
        return f"box {self.number} (layer {self.layer}, index {self.index})"

    @property
    def obstacle_name(self) -> str:
        return f"box_L{self.layer}_{self.index}"


@dataclass
class JobCheck:
    """The job check's findings: one line per problem, and figures per layer."""

    placements: list[Placement]
    problems: list[str] = field(default_factory=list)
    min_gap_mm: dict[int, float | None] = field(default_factory=dict)  # per layer, real footprints

    @property
    def ok(self) -> bool:
        return not self.problems


def up_mm(dz_mm: float) -> np.ndarray:
    """A vertical offset (mm)."""
    return np.array([0.0, 0.0, dz_mm])


def ik_near(robot: Palletizer, p_mm: np.ndarray, ref_deg: np.ndarray | None) -> np.ndarray | None:
    """The joint solution for point A at p_mm closest to ref_deg (first if no ref), or None."""
    solutions = robot.inverse(np.asarray(p_mm, dtype=float))
    if not solutions:
        return None
    if ref_deg is None:
        return solutions[0]
    return min(solutions, key=lambda s: float(np.abs(s - ref_deg).sum()))


def grip_point_mm(job: Job, box_center_mm: np.ndarray) -> np.ndarray:
    """Point A holding a box whose centre is box_center_mm."""
    return np.asarray(box_center_mm, dtype=float) + up_mm(job.box_size_mm[2] / 2 + job.hang_mm)


def pick_deg(job: Job) -> np.ndarray | None:
    return ik_near(job.robot, np.array(job.pick_mm) + up_mm(job.hang_mm), None)


def layer_bottoms_mm(job: Job) -> list[float]:
    """z of each layer's underside (slip sheets included)."""
    z, out = job.pallet.top_z_mm, []
    for layer in job.layers:
        z += layer.slip_sheet_mm
        out.append(z)
        z += job.box_size_mm[2]
    return out


def placements(job: Job) -> list[Placement]:
    """Every box in build order, with the joints that hold it at its target.

    Layer by layer; in a layer from the farthest from the arm's axis to the nearest, so the arm
    never reaches over a box of the layer it is building. ``index`` is the pattern's own.
    """
    ref = pick_deg(job)
    out = []
    cx, cy = job.pallet.center_mm
    for k, (layer, bottom) in enumerate(zip(job.layers, layer_bottoms_mm(job), strict=True)):
        order = sorted(
            enumerate(layer.positions_mm), key=lambda e: -math.hypot(cx + e[1][0], cy + e[1][1])
        )
        for i, (x, y) in order:
            centre = (cx + x, cy + y, bottom + job.box_size_mm[2] / 2.0)
            q = ik_near(job.robot, grip_point_mm(job, np.array(centre)), ref)
            place = None if q is None else tuple(float(v) for v in q)
            out.append(Placement(len(out) + 1, k + 1, i + 1, centre, place))  # type: ignore[arg-type]
    return out


def footprint(job: Job, p: Placement) -> Footprint:
    """The box's real footprint at its target (yaw = θ1 there; radial yaw if unreachable)."""
    yaw = (
        p.place_deg[0]
        if p.place_deg is not None
        else math.degrees(math.atan2(p.center_mm[1], p.center_mm[0]))
    )
    return Footprint(p.center_mm[:2], job.box_size_mm[:2], yaw)


def box_obstacle(job: Job, p: Placement) -> Box:
    """A placed box as the collision model sees it: its axis-aligned bounds."""
    half = footprint(job, p).half_bounds_mm()
    return Box(p.obstacle_name, p.center_mm, (2 * half[0], 2 * half[1], job.box_size_mm[2]))


def slip_sheet(job: Job, layer: int) -> Box | None:
    """The slip sheet under a layer (1-based), or None."""
    t = job.layers[layer - 1].slip_sheet_mm
    if t <= 0:
        return None
    z = layer_bottoms_mm(job)[layer - 1] - t / 2.0
    return Box(f"slip_sheet_L{layer}", (*job.pallet.center_mm, z), (*job.pallet.size_mm, t))


def stack_before(job: Job, plan: list[Placement], number: int) -> tuple[Obstacle, ...]:
    """Fixed obstacles, slip sheets laid so far and the boxes placed before box ``number``.

    A finished layer is one obstacle, the bounds of its boxes' bounds (conservative: it covers
    the gaps between them, which no motion enters), so the collision model stays small.
    """
    layer = plan[number - 1].layer
    sheets = [s for k in range(1, layer + 1) if (s := slip_sheet(job, k)) is not None]
    done = [_layer_block(job, [p for p in plan if p.layer == k]) for k in range(1, layer)]
    boxes = [box_obstacle(job, p) for p in plan[: number - 1] if p.layer == layer]
    return (*job.fixed_obstacles(), *sheets, *done, *boxes)


def _layer_block(job: Job, layer: list[Placement]) -> Box:
    """One box covering a finished layer's boxes (their axis-aligned bounds)."""
    boxes = [box_obstacle(job, p) for p in layer]
    lo = np.min([np.subtract(b.center_mm, np.array(b.size_mm) / 2) for b in boxes], axis=0)
    hi = np.max([np.add(b.center_mm, np.array(b.size_mm) / 2) for b in boxes], axis=0)
    name = f"layer_L{layer[0].layer}"
    return Box(name, tuple((lo + hi) / 2), tuple(hi - lo))


def supports(job: Job, p: Placement, obstacles: tuple[Obstacle, ...]) -> tuple[str, ...]:
    """Names of the obstacles the box rests on at its target (top at its bottom, overlapping)."""
    bottom = p.center_mm[2] - job.box_size_mm[2] / 2.0
    half = footprint(job, p).half_bounds_mm()
    out = []
    for ob in obstacles:
        if not isinstance(ob, Box):
            continue
        top = ob.center_mm[2] + ob.size_mm[2] / 2.0
        gap = (
            np.abs(np.subtract(ob.center_mm[:2], p.center_mm[:2]))
            - half
            - np.array(ob.size_mm[:2]) / 2
        )
        if abs(top - bottom) <= SUPPORT_TOL_MM and np.all(gap < 0):
            out.append(ob.name)
    return tuple(out)


def check_job(job: Job) -> JobCheck:
    """Every finding of the job check (module docstring), in build order."""
    plan = placements(job)
    result = JobCheck(plan)
    margin = job.margin_mm
    if pick_deg(job) is None:
        result.problems.append(
            f"conveyor.pick_mm: point A {job.hang_mm:g} mm above {list(job.pick_mm)} mm"
            " is out of reach"
        )
    feet = [footprint(job, p) for p in plan]
    for k, p in enumerate(plan):
        _check_reach(job, plan, p, result)
        fp = feet[k]
        over = overhang_mm(fp, job.pallet.center_mm, job.pallet.size_mm)
        if over > 1e-6:
            result.problems.append(f"{p.label}: outside the pallet by {over:.1f} mm")
        for j in range(k):
            q = plan[j]
            if q.layer != p.layer:
                continue
            depth = overlap_mm(fp, feet[j])
            if depth > 1e-6:
                result.problems.append(f"{p.label}: overlaps {q.label} by {depth:.1f} mm")
            elif (g := bounds_gap_mm(fp, feet[j])) < margin:
                result.problems.append(
                    f"{p.label}: its bounds are {g:.1f} mm from those of {q.label}, less than the"
                    f" margin {margin:g} mm: the carried box cannot be set down beside it"
                )
        if p.layer > 1:
            below = [feet[j] for j, q in enumerate(plan) if q.layer == p.layer - 1]
            if not any(f.contains(np.array(p.center_mm[:2])) for f in below):
                result.problems.append(
                    f"{p.label}: nothing under its centre in layer {p.layer - 1}"
                )
    for layer in sorted({p.layer for p in plan}):
        same = [k for k, p in enumerate(plan) if p.layer == layer]
        gaps = [gap_mm(feet[a], feet[b]) for i, a in enumerate(same) for b in same[i + 1 :]]
        result.min_gap_mm[layer] = min(gaps) if gaps else None
    return result


def _check_reach(job: Job, plan: list[Placement], p: Placement, result: JobCheck) -> None:
    """IK at the place and above it, and the arm and the carried box clear there."""
    if p.place_deg is None:
        result.problems.append(
            f"{p.label}: unreachable: no joint solution holds it at"
            f" {np.round(p.center_mm, 1).tolist()} mm"
        )
        return
    above = grip_point_mm(job, np.array(p.center_mm)) + up_mm(job.motion.approach_mm)
    q_above = ik_near(job.robot, above, np.array(p.place_deg))
    if q_above is None:
        result.problems.append(
            f"{p.label}: unreachable: no joint solution"
            f" {job.motion.approach_mm:g} mm above its place"
        )
        return
    obstacles = stack_before(job, plan, p.number)
    rest = supports(job, p, obstacles)
    for q, where in ((np.array(p.place_deg), "at its place"), (q_above, "above its place")):
        hit = pose_collision(job, obstacles, rest, q)
        if hit is not None:
            result.problems.append(f"{p.label}: {where} the {hit[0]} hits {hit[1]}")


def pose_collision(
    job: Job, obstacles: tuple[Obstacle, ...], rest_on: tuple[str, ...], q_deg: np.ndarray
) -> tuple[str, str] | None:
    """The (link, obstacle) in collision for the arm carrying a box, or None.

    The arm is checked against everything; the carried box against all but ``rest_on``.
    """
    return Checkers.build(job, obstacles, True, rest_on).blocker(np.atleast_2d(q_deg))


def refuse_unbuildable(job: Job, check: JobCheck | None = None) -> JobCheck:
    """The check, or a ScenarioError with one line per problem naming the file and the box."""
    check = check or check_job(job)
    if not check.ok:
        raise ScenarioError("\n".join(f"{job.path}: {line}" for line in check.problems))
    return check
