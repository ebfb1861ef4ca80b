"""Table 4 of the paper from a recording alone: target against the actual final position.

The actual final position is the last *measured* joint state put through the recording's
own kinematic model (``planner.kinematics``, parameters from the metadata); nothing is
re-planned and no scenario is looked up. A plan-only recording gives its plan's figures.
``resimulate`` re-drives a PyBullet ``World`` through the measured joints and reports every
collision it sees, and how far the recorded clearances and end-effector poses disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from twin.recording.reader import Recording

REQUIREMENT_FREE_MM = 3.0  # the paper's Table 4: error without obstacles
REQUIREMENT_OBSTACLES_MM = 6.0  # and with


def _optional(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if math.isinf(value) or math.isnan(value) else value


# What a replay concludes, and the exit code ``twin replay`` gives for it.
MET, NOT_MET, STOPPED, UNJUDGED = "met", "not met", "stopped", "cannot be judged"


def requirement_mm(has_obstacles: bool) -> float:
    """The paper's Table 4 bound on the final error: 3 mm without obstacles, 6 mm with."""
    return REQUIREMENT_OBSTACLES_MM if has_obstacles else REQUIREMENT_FREE_MM


def requirement_text(requirement_mm: float, verdict: str, reason: str | None = None) -> str:
    """The requirement and its verdict (``MET`` …) as ``twin replay`` and ``twin run`` print it."""
    text = f"≤ {requirement_mm:g} mm: {verdict if verdict == MET else verdict.upper()}"
    return text if verdict == MET or not reason else f"{text} ({reason})"


# Sample tolerance for "the arm is at the scenario's start" (approach detection), degrees.
START_TOL_DEG = 0.05


@dataclass
class Phase:
    """One part of the executed motion: the approach to the start, or the planned path."""

    name: str  # "approach" or "plan"
    start_s: float  # trajectory time (0 = the trajectory's start)
    end_s: float
    samples: int
    start_position_mm: np.ndarray | None
    end_position_mm: np.ndarray | None
    ee_travel_mm: float | None  # measured end-effector path length
    max_tracking_error_mm: float | None
    min_clearance_mm: float | None

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "duration_s": self.duration_s}


@dataclass
class Figures:
    """One Table 4 row plus the run's other figures; ``as_dict`` uses ``twin run --json`` keys.

    A figure the recording cannot give is None, and ``verdict_reason`` (or ``final_reason``
    for the final position) says why: nothing is taken from the plan as if it had been run.
    """

    label: str
    kind: str
    scenario: str | None
    planner: str | None
    driver: str | None
    complete: bool
    outcome: str | None
    start_mm: np.ndarray | None  # the scenario's start
    initial_position_mm: np.ndarray | None  # the first measured sample
    initial_joints_deg: np.ndarray | None
    target_mm: np.ndarray | None
    final_position_mm: np.ndarray | None
    final_joints_deg: np.ndarray | None
    final_error_mm: float | None
    final_reason: str | None  # why there is no final position
    last_position_mm: np.ndarray | None  # the last measured sample (= final when complete)
    last_error_mm: float | None
    last_s: float | None  # its trajectory time
    cut_at_s: float | None  # trajectory time of the last message of an incomplete recording
    planned_error_mm: float | None  # the plan's end against the target
    requirement_mm: float
    met: bool | None
    verdict: str
    verdict_reason: str
    max_tracking_error_mm: float | None
    min_clearance_mm: float | None
    planning_time_s: float | None
    path_cost_mm: float | None
    duration_s: float | None
    cycles: int
    stopped: str | None
    phases: list[Phase]
    lost: list[dict[str, Any]] | None  # what recovery reported lost, for a recovered file

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k not in ("label", "phases")}
        return {"log": self.label, **out, "phases": [p.as_dict() for p in self.phases]}


def _stop_reason(rec: Recording) -> str | None:
    planned = rec.metadata.get("plan_summary")
    if isinstance(planned, dict) and planned.get("feasible") is False:
        return f"no path: {planned.get('reason')}"
    for event in rec.events:
        if event.kind == "safety_stop":
            return str(event.fields.get("message") or event.fields.get("reason"))
    for event in rec.events:
        if event.kind == "signal":
            return f"signal {event.fields.get('signal')}"
    return None if rec.result is None else rec.result.get("stopped")


def _planning(rec: Recording, key: str) -> Any:
    """A planning figure: from the run metadata, else the ``planned`` event, else the result."""
    if rec.metadata.get(key) is not None:
        return rec.metadata[key]
    for event in rec.events:
        if event.kind == "planned":
            return event.fields.get(key)
    return (rec.result or {}).get(key)


def _trajectory_start_s(rec: Recording) -> float:
    if rec.plan is not None:
        return rec.plan.start_s
    return float(rec.t_s[0]) if len(rec.t_s) else 0.0


def _phase(rec: Recording, name: str, t0_s: float, lo_s: float, hi_s: float, last: bool) -> Phase:
    """Figures of the measured samples with trajectory time in [lo_s, hi_s) (] if ``last``)."""
    t = rec.t_s - t0_s
    keep = (t >= lo_s) & ((t <= hi_s) if last else (t < hi_s))
    points = rec.robot.forward(rec.measured_rad[keep]) if keep.any() else np.zeros((0, 3))
    travel = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))) if len(points) else None
    tm = rec.metrics_t_s - t0_s
    on = (tm >= lo_s) & ((tm <= hi_s) if last else (tm < hi_s))
    tracking = rec.tracking_error_mm[on][np.isfinite(rec.tracking_error_mm[on])]
    clearance = rec.clearance_mm[on]
    return Phase(
        name=name,
        start_s=float(lo_s),
        end_s=float(hi_s),
        samples=int(keep.sum()),
        start_position_mm=points[0] if len(points) else None,
        end_position_mm=points[-1] if len(points) else None,
        ee_travel_mm=travel,
        max_tracking_error_mm=float(np.max(tracking)) if len(tracking) else None,
        min_clearance_mm=_optional(np.min(clearance)) if len(clearance) else None,
    )


def _approach_end_s(rec: Recording, t0_s: float) -> float | None:
    """Trajectory time the commanded joints first reach the scenario's start, if the arm
    started elsewhere (the run then approaches the start first); None if it did not."""
    start = rec.metadata.get("start_deg")
    if start is None or not len(rec.t_s):
        return None
    start_deg = np.asarray(start, dtype=float)
    if np.max(np.abs(np.degrees(rec.measured_rad[0]) - start_deg)) <= START_TOL_DEG:
        return None
    times, q_deg = rec.command_t_s - t0_s, np.degrees(rec.commanded_rad)
    if not len(times) and rec.plan is not None:
        times, q_deg = rec.plan.times_s - t0_s, rec.plan.path_deg
    distance = np.max(np.abs(q_deg - start_deg), axis=1) if len(times) else np.zeros(0)
    reached = np.flatnonzero(distance <= START_TOL_DEG)
    return float(times[reached[0]]) if len(reached) else math.inf


def _phases(rec: Recording, t0_s: float, end_s: float) -> list[Phase]:
    if not len(rec.t_s):
        return []
    approach_end = _approach_end_s(rec, t0_s)
    if approach_end is None:
        return [_phase(rec, "plan", t0_s, 0.0, end_s, True)]
    if approach_end >= end_s:  # cut (or stopped) before the start was reached
        return [_phase(rec, "approach", t0_s, 0.0, end_s, True)]
    return [
        _phase(rec, "approach", t0_s, 0.0, approach_end, False),
        _phase(rec, "plan", t0_s, approach_end, end_s, True),
    ]


def _verdict(
    rec: Recording, error_mm: float | None, tolerance_mm: float, stopped: str | None, cut: str
) -> tuple[str, str]:
    """(verdict, one-line reason)."""
    outcome = (rec.result or {}).get("outcome")
    if rec.kind == "plan":
        return UNJUDGED, "a plan-only recording: nothing was executed"
    if not rec.complete:
        return UNJUDGED, cut
    if not len(rec.t_s):
        why = f": {stopped}" if stopped else ""
        return UNJUDGED, f"the run recorded no measured sample{why}"
    if rec.target_mm is None:
        return UNJUDGED, "the recording has no target"
    if outcome == "failed":
        return UNJUDGED, f"the run did not finish: {stopped or 'failed'}"
    if stopped:
        return STOPPED, f"stopped: {stopped}"
    assert error_mm is not None
    if error_mm <= tolerance_mm:
        return MET, f"final error {error_mm:.2f} mm ≤ {tolerance_mm:g} mm"
    return NOT_MET, f"final error {error_mm:.2f} mm > {tolerance_mm:g} mm"


def _error(position_mm: np.ndarray | None, target_mm: np.ndarray | None) -> float | None:
    if position_mm is None or target_mm is None:
        return None
    return float(np.linalg.norm(position_mm - target_mm))


def figures(rec: Recording, tolerance_mm: float | None = None) -> Figures:
    """Table 4's figures for one recording; ``tolerance_mm`` overrides the 3 / 6 mm rule."""
    meta = rec.metadata
    if tolerance_mm is None:
        tolerance_mm = requirement_mm(rec.has_obstacles)
    t0_s = _trajectory_start_s(rec)
    target = rec.target_mm
    measured = len(rec.t_s) > 0
    initial_deg = np.degrees(rec.measured_rad[0]) if measured else None
    last_deg = np.degrees(rec.measured_rad[-1]) if measured else None
    last_mm = None if last_deg is None else rec.robot.forward_deg(last_deg)
    last_s = float(rec.t_s[-1] - t0_s) if measured else None
    ends = [x for x in (rec.end_t_s, rec.t_s[-1] if measured else None) if x is not None]
    cut_at_s = None if rec.complete or not ends else float(max(ends) - t0_s)
    cut = (
        "incomplete recording: the run was cut at t = "
        + ("?" if cut_at_s is None else f"{cut_at_s:.2f}")
        + " s (no result record: the writer never closed the file)"
    )
    stopped = _stop_reason(rec)
    if rec.kind == "plan":
        final_reason: str | None = "a plan-only recording: nothing was executed"
    elif not rec.complete:
        final_reason = cut
    elif not measured:
        final_reason = "the run recorded no measured sample"
    else:
        final_reason = None
    final_deg = last_deg if final_reason is None else None
    final_mm = last_mm if final_reason is None else None
    error = _error(final_mm, target)
    planned_error = None
    if rec.plan is not None and len(rec.plan.path_deg):
        planned_error = _error(rec.robot.forward_deg(rec.plan.path_deg[-1]), target)
    verdict, reason = _verdict(rec, error, tolerance_mm, stopped, cut)
    lost = None if rec.recovery is None else rec.recovery.get("lost")
    if lost:
        reason += f"; recovered file: {len(lost)} loss(es), the figures cover what remains"
    tracking = rec.tracking_error_mm[np.isfinite(rec.tracking_error_mm)]
    if measured:
        duration = last_s
    elif rec.plan is not None and len(rec.plan.times_s):
        duration = float(rec.plan.times_s[-1] - rec.plan.start_s)
    else:
        duration = None
    return Figures(
        label=str(rec.path),
        kind=rec.kind,
        scenario=meta.get("scenario"),
        planner=meta.get("planner"),
        driver=meta.get("driver"),
        complete=rec.complete,
        outcome=(rec.result or {}).get("outcome"),
        start_mm=rec.start_mm,
        initial_position_mm=None if initial_deg is None else rec.robot.forward_deg(initial_deg),
        initial_joints_deg=initial_deg,
        target_mm=target,
        final_position_mm=final_mm,
        final_joints_deg=final_deg,
        final_error_mm=error,
        final_reason=final_reason,
        last_position_mm=last_mm,
        last_error_mm=_error(last_mm, target),
        last_s=last_s,
        cut_at_s=cut_at_s,
        planned_error_mm=planned_error,
        requirement_mm=float(tolerance_mm),
        met=None if error is None else error <= tolerance_mm,
        verdict=verdict,
        verdict_reason=reason,
        max_tracking_error_mm=float(np.max(tracking)) if len(tracking) else None,
        min_clearance_mm=_optional(np.min(rec.clearance_mm)) if len(rec.clearance_mm) else None,
        planning_time_s=_optional(_planning(rec, "planning_time_s")),
        path_cost_mm=_optional(_planning(rec, "path_cost_mm")),
        duration_s=duration,
        cycles=len(rec.t_s),
        stopped=stopped,
        phases=_phases(rec, t0_s, last_s) if last_s is not None else [],
        lost=lost,
    )


@dataclass
class Resimulation:
    """What the PyBullet twin sees when it follows the recorded measured joints."""

    model: str
    samples: int
    min_clearance_mm: float | None
    collisions: int
    first_collision_s: float | None
    first_collision: str | None
    max_clearance_mismatch_mm: float | None
    max_ee_mismatch_mm: float | None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def resimulate(rec: Recording, model: str | None = None) -> Resimulation:
    """Set the twin to every recorded measured state; collisions use the run's model."""
    from twin.model.world import World

    model = model or str(rec.metadata.get("collision", "body"))
    times, q_rad = rec.t_s, rec.measured_rad
    if not len(times) and rec.plan is not None:
        times, q_rad = rec.plan.times_s, np.radians(rec.plan.path_deg)
    clearances = np.full(len(times), np.inf)
    ee_mm = np.zeros((len(times), 3))
    first: tuple[float, str] | None = None
    with World(rec.robot, rec.obstacles, rec.margin_mm) as world:
        for k, q in enumerate(q_rad):
            world.set_joint_positions(q)
            ee_mm[k] = world.ee_position_mm()
            closest = world.min_clearance(model)
            if closest is None:
                continue
            clearances[k] = closest.clearance_mm
            if first is None and closest.clearance_mm < 0.0:
                first = (float(times[k]), f"{closest.link} / {closest.obstacle}")
    recorded = rec.clearance_mm if len(rec.clearance_mm) == len(times) else None
    both = None if recorded is None else np.isfinite(recorded) & np.isfinite(clearances)
    ee_ref = rec.ee_mm if len(rec.ee_mm) == len(times) else None
    return Resimulation(
        model=model,
        samples=len(times),
        min_clearance_mm=_optional(np.min(clearances)) if len(times) else None,
        collisions=int(np.sum(clearances < 0.0)),
        first_collision_s=None if first is None else first[0],
        first_collision=None if first is None else first[1],
        max_clearance_mismatch_mm=(
            float(np.max(np.abs(recorded[both] - clearances[both])))
            if both is not None and both.any()
            else None
        ),
        max_ee_mismatch_mm=(
            float(np.max(np.linalg.norm(ee_ref - ee_mm, axis=1)))
            if ee_ref is not None and len(times)
            else None
        ),
    )


def _xyz(v: np.ndarray | None) -> str:
    return "—" if v is None else "(" + ", ".join(f"{x:.1f}" for x in v) + ") mm"


def _num(v: float | None, unit: str, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f} {unit}"


def _phase_text(p: Phase | None) -> str:
    if p is None:
        return "—"
    travel = _num(p.ee_travel_mm, "mm", 0)
    return (
        f"{p.start_s:.2f}–{p.end_s:.2f} s, {_xyz(p.start_position_mm)} → "
        f"{_xyz(p.end_position_mm)}, {travel} travelled, "
        f"max tracking {_num(p.max_tracking_error_mm, 'mm')}"
    )


def table_rows(f: Figures) -> list[tuple[str, str]]:
    """The figures as (name, value) text rows, in Table 4's order first; the same rows for
    every recording (``twin compare`` puts them side by side)."""
    phases = {p.name: p for p in f.phases}
    state = "complete" if f.complete else "INCOMPLETE"
    if f.outcome:
        state += f", {f.outcome}"
    final = _xyz(f.final_position_mm) if f.final_reason is None else f"— ({f.final_reason})"
    last = "—"
    if f.last_position_mm is not None and f.final_reason is not None:
        last = f"{_xyz(f.last_position_mm)} at t = {f.last_s:.2f} s, {f.last_error_mm:.2f} mm off"
    requirement = requirement_text(f.requirement_mm, f.verdict, f.verdict_reason)
    return [
        (
            "recording",
            f"{f.kind} ({state}): "
            + " / ".join(str(x) for x in (f.scenario, f.planner, f.driver) if x),
        ),
        ("scenario start", _xyz(f.start_mm)),
        ("initial position", _xyz(f.initial_position_mm) + (" measured" if f.cycles else "")),
        ("target", _xyz(f.target_mm)),
        ("actual final position", final),
        ("last measured", last),
        ("error", _num(f.final_error_mm, "mm")),
        ("requirement", requirement),
        ("approach", _phase_text(phases.get("approach"))),
        ("planned path", _phase_text(phases.get("plan"))),
        ("max tracking error", _num(f.max_tracking_error_mm, "mm")),
        ("min clearance", _num(f.min_clearance_mm, "mm", 1)),
        ("planning time", _num(f.planning_time_s, "s", 3)),
        ("path cost", _num(f.path_cost_mm, "mm", 0)),
        ("plan's end error", _num(f.planned_error_mm, "mm")),
        ("duration", _num(f.duration_s, "s")),
        ("cycles", str(f.cycles)),
        ("stopped", f.stopped or ("no" if f.complete else "unknown (incomplete recording)")),
        ("lost in recovery", "—" if f.lost is None else _lost_text(f.lost)),
    ]


def _lost_text(lost: list[dict[str, Any]]) -> str:
    if not lost:
        return "nothing"
    return "; ".join(str(item.get("summary", item)) for item in lost)


# A job's boxes must each be placed this close to their targets (issue 12's "within 2 mm").
PLACEMENT_TOLERANCE_MM = 2.0


@dataclass
class JobFigures:
    """A job recording's per-box table and its verdict, from the recording alone.

    ``boxes_total`` is None for a recording that does not say (older files); a box that was not
    placed has no measured position. A killed job's recovered file holds the boxes it completed.
    """

    label: str
    job: str | None
    boxes_total: int | None
    from_box: int
    boxes: list[dict[str, Any]]
    boxes_placed: int
    max_placement_error_mm: float | None
    finished: bool
    complete: bool
    stopped: str | None
    resume_from: int
    requirement_mm: float
    verdict: str
    verdict_reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"log": self.label, **{k: v for k, v in self.__dict__.items() if k != "label"}}


def job_figures(path: Any, tolerance_mm: float | None = None) -> JobFigures:
    """The per-box table of a job recording (``/job/events``) and whether every box is placed
    within ``tolerance_mm`` (default ``PLACEMENT_TOLERANCE_MM``)."""
    from twin.job.replay import read_job

    tol = PLACEMENT_TOLERANCE_MM if tolerance_mm is None else float(tolerance_mm)
    record = read_job(path)
    started = next((e for e in record.events if e["kind"] == "job_started"), {})
    ended = next((e for e in record.events if e["kind"] == "job_stopped"), {})
    placed = [b for b in record.boxes if b.get("placed")]
    errors = [float(b["error_mm"]) for b in placed if b.get("error_mm") is not None]
    total = started.get("boxes_total")
    from_box = int(started.get("from_box", 1))
    stopped = ended.get("stopped")
    worst = max(errors) if errors else None
    verdict, reason = _job_verdict(record, placed, worst, tol, stopped, total, from_box)
    return JobFigures(
        label=str(path),
        job=started.get("job"),
        boxes_total=None if total is None else int(total),
        from_box=from_box,
        boxes=record.boxes,
        boxes_placed=len(placed),
        max_placement_error_mm=worst,
        finished=record.finished,
        complete=record.complete,
        stopped=stopped,
        resume_from=record.resume_from,
        requirement_mm=tol,
        verdict=verdict,
        verdict_reason=reason,
    )


def _job_verdict(
    record: Any,
    placed: list[dict[str, Any]],
    worst_mm: float | None,
    tolerance_mm: float,
    stopped: str | None,
    total: int | None,
    from_box: int,
) -> tuple[str, str]:
    """(verdict, one-line reason): a misplaced box fails the job whatever else happened."""
    if worst_mm is not None and worst_mm > tolerance_mm:
        bad = next(b for b in placed if float(b["error_mm"]) == worst_mm)
        return NOT_MET, (
            f"box {bad['number']} (layer {bad['layer']}, index {bad['index']}) placed"
            f" {worst_mm:.2f} mm from its target > {tolerance_mm:g} mm"
        )
    if stopped:
        return STOPPED, f"stopped after {len(placed)} box(es) placed: {stopped}"
    if not record.finished:
        return UNJUDGED, (
            f"the job did not finish (killed?): {len(placed)} box(es) placed, resume from box"
            f" {record.resume_from}"
        )
    expected = None if total is None else total - from_box + 1
    if expected is not None and len(placed) < expected:
        return NOT_MET, f"{len(placed)} of {expected} boxes placed"
    if worst_mm is None:
        return UNJUDGED, "the job placed no box"
    return (
        MET,
        f"{len(placed)} boxes, worst placement error {worst_mm:.2f} mm ≤ {tolerance_mm:g} mm",
    )
