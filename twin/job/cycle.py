"""The pick-place cycle of one box as verified, timed motions.

descend (onto the carton, slower at the end) → grip → lift (straight up) → transfer (planned,
carrying the box) → approach (straight down onto the place, slower at the end) → release →
retreat (straight up) → return (planned, empty) to above the pick.

Straight moves are sampled every ``LINE_STEP_MM`` along the line, solved by IK on the branch of
the previous sample, and certified like the planner's moves (``CollisionChecker.move_is_clear``).
The transfers are planned by the chosen planner on the whole-arm model with the carried box as
one more link (``Palletizer.payload``) against the fixed obstacles and every box placed so far.
Collision checks: the arm against everything; the carried box against everything but what it
rests on while it is set down or picked up. Every motion is timed within the joint limits (and,
for straight moves, the job's end-effector speed) and verified again by its timing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import planner
from planner.growing import GrowingScene
from planner.kinematics import Palletizer
from planner.obstacles import Obstacle
from planner.problem import PlanningProblem
from planner.trajectory import Trajectory, TrajectoryError, retime
from twin.errors import NoPathError
from twin.job.checks import Checkers, carrier
from twin.job.layout import (
    Placement,
    box_obstacle,
    grip_point_mm,
    ik_near,
    pick_deg,
    stack_before,
    supports,
    up_mm,
)
from twin.job.spec import Job
from twin.pipeline import SHORTCUT_BUFFER_MM, ee_path_length, no_path_error

LINE_STEP_MM = 5.0
Known = tuple[Trajectory, frozenset[Obstacle]]
CHECK_STEP_DEG = 0.25  # retime's own sampling of a timed motion (planner.trajectory)


@dataclass(frozen=True)
class Segment:
    """One motion sent to the arm: a timed joint path, and what the arm holds meanwhile."""

    name: str
    path_deg: np.ndarray
    trajectory: Trajectory
    carrying: bool
    rest_on: tuple[str, ...]  # obstacles the carried box may touch during this motion
    planner: str | None = None  # the grid/sampling planner for transfers
    planning_time_s: float = 0.0
    path_cost_mm: float | None = None
    bound_s: float = 0.0  # the physical lower bound of its duration
    speed_scale: float = 1.0  # on the joints' speed limits: the job's speed at A (straight moves)


@dataclass(frozen=True)
class BoxCycle:
    """The segments of one box; the gripper closes after ``grip_after`` and opens after
    ``release_after`` (segment indices)."""

    placement: Placement
    segments: list[Segment]
    grip_after: int
    release_after: int

    @property
    def planning_time_s(self) -> float:
        return sum(s.planning_time_s for s in self.segments)


def transfer_problem(
    job: Job,
    q_from: np.ndarray,
    q_to: np.ndarray,
    obstacles: tuple[Obstacle, ...],
    carrying: bool,
    seed: int = 0,
) -> PlanningProblem:
    """The planning problem of a transfer (whole-arm model, the carried box as a link)."""
    return PlanningProblem(
        robot=carrier(job) if carrying else job.robot,
        obstacles=obstacles,
        margin_mm=job.margin_mm,
        start_deg=tuple(q_from),
        goal_deg=tuple(q_to),
        seed=seed,
    )


def motion_bound_s(robot: Palletizer, path_deg: np.ndarray) -> float:
    """Max over joints of the least time for its displacement at its speed and acceleration."""
    d = np.radians(np.abs(np.asarray(path_deg[-1]) - np.asarray(path_deg[0])))
    v = np.radians(robot.max_velocity_deg_s)
    a = np.radians(robot.max_acceleration_deg_s2)
    t = np.where(d >= v * v / a, d / v + v / a, 2.0 * np.sqrt(d / a))
    return float(t.max())


def line_path(robot: Palletizer, q_from_deg: np.ndarray, p_to_mm: np.ndarray) -> np.ndarray | None:
    """Joint path (N, 3) moving point A straight from FK(q_from) to p_to; None if out of reach."""
    p0 = robot.forward_deg(q_from_deg)
    n = max(1, math.ceil(float(np.linalg.norm(p_to_mm - p0)) / LINE_STEP_MM))
    path = [np.asarray(q_from_deg, dtype=float)]
    for t in np.arange(1, n + 1) / n:
        q = ik_near(robot, p0 + t * (p_to_mm - p0), path[-1])
        if q is None:
            return None
        path.append(q)
    return np.array(path)


def speed_scale(robot: Palletizer, path_deg: np.ndarray, speed_mm_s: float | None) -> float:
    """The factor on the joints' speed limits that keeps point A within ``speed_mm_s`` along
    the path (1 without a speed)."""
    if speed_mm_s is None or len(path_deg) < 2:
        return 1.0
    v = np.radians(robot.max_velocity_deg_s)
    chords = np.linalg.norm(np.diff(robot.forward_deg(path_deg), axis=0), axis=1)
    joint_s = np.max(np.radians(np.abs(np.diff(path_deg, axis=0))) / v, axis=1)
    peak = float(np.max(chords / np.maximum(joint_s, 1e-12)))
    return min(1.0, speed_mm_s / max(peak, 1e-9))


def timed(
    robot: Palletizer, path_deg: np.ndarray, checks: Checkers, speed_mm_s: float | None
) -> Trajectory:
    """Retime a verified path (shortcuts and blends checked; speed-limited at A if asked)."""
    v = np.radians(robot.max_velocity_deg_s) * speed_scale(robot, path_deg, speed_mm_s)
    a = np.radians(robot.max_acceleration_deg_s2)
    reason = ""
    for buffer_mm in (SHORTCUT_BUFFER_MM, 0.0):

        def free(q_deg: np.ndarray, buffer_mm: float = buffer_mm) -> bool:
            return bool(np.all(checks.clearance(np.atleast_2d(q_deg)) >= buffer_mm))

        try:
            return retime(path_deg, v, a, free, path_length=ee_path_length(robot))
        except TrajectoryError as exc:
            reason = str(exc)
    raise NoPathError(f"no executable motion: {reason}")


def trajectory_clear(traj: Trajectory, checks: Checkers, robot: Palletizer) -> bool:
    """The timed motion, sampled as its timing checked it, is clear of today's obstacles."""
    v_max = float(np.max(np.radians(robot.max_velocity_deg_s)))
    dt = math.radians(CHECK_STEP_DEG) / v_max
    times = np.append(np.arange(0.0, traj.duration_s, dt), traj.duration_s)
    return bool(np.all(checks.clearance(np.degrees(traj.sample(times))) >= 0))


class CyclePlanner:
    """Builds each box's cycle against the stack as it is before that box.

    The straight moves at the pick are the same for every box: their timing is kept, and they
    are checked again (certified, and sampled as timed) against the obstacles they have not been
    checked against: the boxes placed since.
    """

    def __init__(
        self,
        job: Job,
        plan: list[Placement],
        method: str = "hmdp",
        seed: int = 0,
    ) -> None:
        self.job, self.plan, self.method, self.seed = job, plan, method, seed
        # the pick's moves recur per box: each timed move, and the obstacles it was verified
        # against (the stack only grows: the next box checks it against the new ones only)
        self._timed: dict[tuple[str, bytes, bool, tuple[str, ...]], Known] = {}
        # the transfers' growing scene: the lazy maps extended box by box, and the paths found
        # (a transfer starts from the nearest known one; planner.growing)
        self.scene = GrowingScene()
        q = pick_deg(job)
        if q is None:
            raise NoPathError("the pick is out of reach")
        self.grip_deg = q
        self.above_pick_deg = self._ik(
            grip_point_mm(job, _pick_centre(job)) + up_mm(job.motion.lift_mm), q, "above the pick"
        )

    def _ik(self, p_mm: np.ndarray, ref: np.ndarray, what: str) -> np.ndarray:
        q = ik_near(self.job.robot, p_mm, ref)
        if q is None:
            raise NoPathError(f"{what}: point A {np.round(p_mm, 1).tolist()} mm is out of reach")
        return q

    def straight(
        self,
        name: str,
        q_from: np.ndarray,
        p_to: np.ndarray,
        checks: Checkers,
        speed_mm_s: float,
        carrying: bool,
        rest_on: tuple[str, ...],
        who: str,
    ) -> Segment:
        robot = self.job.robot
        path = line_path(robot, q_from, p_to)
        if path is None:
            raise NoPathError(f"{who}: {name}: the straight move leaves the reach at some point")
        key = (name, path.tobytes(), carrying, rest_on)
        known = self._timed.get(key)
        if known is not None:  # the same move, verified against part of today's obstacles
            traj, seen = known
            new = checks.beyond(seen)
            if not new.moves_clear(path) or not trajectory_clear(traj, new, robot):
                known = None
        if known is None:
            if not checks.moves_clear(path):
                hit = checks.blocker(path)
                what = f"the {hit[0]} hits {hit[1]}" if hit else "a move is not certified clear"
                raise NoPathError(f"{who}: {name}: {what}")
            traj = timed(robot, path, checks, speed_mm_s)
        self._timed[key] = (traj, checks.obstacles)
        return Segment(
            name,
            path,
            traj,
            carrying,
            rest_on,
            bound_s=motion_bound_s(robot, path),
            speed_scale=speed_scale(robot, path, speed_mm_s),
        )

    def transfer(
        self,
        name: str,
        q_from: np.ndarray,
        q_to: np.ndarray,
        obstacles: tuple[Obstacle, ...],
        carrying: bool,
        who: str,
    ) -> Segment:
        job = self.job
        problem = transfer_problem(job, q_from, q_to, obstacles, carrying, self.seed)
        result = planner.plan(problem, self.method, scene=self.scene)
        if not result.feasible:
            error = no_path_error(result)
            raise type(error)(f"{who}: {name}: {error}")
        checks = Checkers.build(job, obstacles, carrying, ())
        traj = timed(job.robot, result.path_deg, checks, None)
        return Segment(
            name,
            result.path_deg,
            traj,
            carrying,
            (),
            planner=result.planner,
            planning_time_s=result.planning_time_s,
            path_cost_mm=result.path_cost_mm,
            bound_s=motion_bound_s(job.robot, result.path_deg),
        )

    def remember(self, cycle: BoxCycle) -> None:
        """Take the transfers of a cycle planned by another CyclePlanner of the same job (the
        other side of ``PlannedAhead``) into the known paths, as if planned here: both then
        start the next transfers from the same paths and plan the same cycles."""
        for seg in cycle.segments:
            if seg.planner is not None:
                q_from, q_to = seg.path_deg[0], seg.path_deg[-1]
                problem = transfer_problem(self.job, q_from, q_to, (), seg.carrying, self.seed)
                self.scene.paths.add(problem, seg.path_deg)

    def transfers(self, p: Placement) -> list[tuple[str, PlanningProblem]]:
        """Box p's two planning problems (carrying, then empty), as its cycle poses them."""
        job, m = self.job, self.job.motion
        before = stack_before(job, self.plan, p.number)
        grip_at = grip_point_mm(job, _pick_centre(job))
        lift = line_path(job.robot, self.grip_deg, grip_at + up_mm(m.lift_mm))
        place_at = grip_point_mm(job, np.array(p.center_mm))
        assert p.place_deg is not None and lift is not None
        above = self._ik(place_at + up_mm(m.approach_mm), np.array(p.place_deg), p.label)
        retreat = line_path(job.robot, np.array(p.place_deg), place_at + up_mm(m.retreat_mm))
        assert retreat is not None
        after = (*before, _placed(job, p))
        return [
            ("transfer", transfer_problem(job, lift[-1], above, before, True, self.seed)),
            ("return", transfer_problem(job, retreat[-1], self.above_pick_deg, after, False)),
        ]

    def job_cycles(self, boxes: list[Placement], q_start: np.ndarray) -> list[BoxCycle]:
        """Every box's cycle in build order: the first from q_start, each next from where the
        one before ends (above the pick)."""
        out: list[BoxCycle] = []
        for p in boxes:
            out.append(self.box_cycle(p, q_start))
            q_start = out[-1].segments[-1].path_deg[-1]
        return out

    def box_cycle(self, p: Placement, q_start: np.ndarray) -> BoxCycle:
        """Every segment of box p, from q_start (usually above the pick) back to above the pick."""
        job, m = self.job, self.job.motion
        who = p.label
        before = stack_before(job, self.plan, p.number)
        after = (*before, _placed(job, p))
        segments: list[Segment] = []
        if np.max(np.abs(q_start - self.above_pick_deg)) > 1e-6:
            segments.append(
                self.transfer("to_pick", q_start, self.above_pick_deg, before, False, who)
            )
        grip_at = grip_point_mm(job, _pick_centre(job))
        empty = Checkers.build(job, before, False, ())
        segments += self._descent("descend", self.above_pick_deg, grip_at, empty, False, (), who)
        grip_after = len(segments) - 1
        picked_from = ("conveyor",)
        lifting = Checkers.build(job, before, True, picked_from)
        lift = self.straight(
            "lift",
            self.grip_deg,
            grip_at + up_mm(m.lift_mm),
            lifting,
            m.speed_mm_s,
            True,
            picked_from,
            who,
        )
        segments.append(lift)
        assert p.place_deg is not None
        place_at = grip_point_mm(job, np.array(p.center_mm))
        above = self._ik(
            place_at + up_mm(m.approach_mm), np.array(p.place_deg), f"{who}: above its place"
        )
        segments.append(self.transfer("transfer", lift.path_deg[-1], above, before, True, who))
        rest = supports(job, p, before)
        setting = Checkers.build(job, before, True, rest)
        segments += self._descent("approach", above, place_at, setting, True, rest, who)
        release_after = len(segments) - 1
        leaving = Checkers.build(job, after, False, ())
        retreat = self.straight(
            "retreat",
            segments[-1].path_deg[-1],
            place_at + up_mm(m.retreat_mm),
            leaving,
            m.speed_mm_s,
            False,
            (),
            who,
        )
        segments.append(retreat)
        segments.append(
            self.transfer("return", retreat.path_deg[-1], self.above_pick_deg, after, False, who)
        )
        return BoxCycle(p, segments, grip_after, release_after)

    def _descent(
        self,
        name: str,
        q_from: np.ndarray,
        p_to: np.ndarray,
        checks: Checkers,
        carrying: bool,
        rest_on: tuple[str, ...],
        who: str,
    ) -> list[Segment]:
        """Straight down to p_to: at the job's speed, then its last slow_mm slowly."""
        m = self.job.motion
        out = []
        if m.slow_mm < m.approach_mm or name == "descend":
            p_slow = p_to + up_mm(m.slow_mm)
            out.append(
                self.straight(name, q_from, p_slow, checks, m.speed_mm_s, carrying, rest_on, who)
            )
            q_from = out[-1].path_deg[-1]
        out.append(
            self.straight(
                f"{name}_slow", q_from, p_to, checks, m.slow_speed_mm_s, carrying, rest_on, who
            )
        )
        return out


def _pick_centre(job: Job) -> np.ndarray:
    return np.array(job.pick_mm) - up_mm(job.box_size_mm[2] / 2.0)


def _placed(job: Job, p: Placement) -> Obstacle:
    return box_obstacle(job, p)
