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


def requirement_mm(has_obstacles: bool) -> float:
    """The paper's Table 4 bound on the final error: 3 mm without obstacles, 6 mm with."""
    return REQUIREMENT_OBSTACLES_MM if has_obstacles else REQUIREMENT_FREE_MM


def requirement_text(requirement_mm: float, met: bool | None) -> str:
    """The requirement and its verdict as ``twin replay`` and ``twin run`` print it."""
    verdict = "—" if met is None else ("met" if met else "NOT met")
    return f"≤ {requirement_mm:g} mm: {verdict}"


def _optional(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if math.isinf(value) or math.isnan(value) else value


@dataclass
class Figures:
    """One Table 4 row plus the run's other figures; ``as_dict`` uses ``twin run --json`` keys."""

    label: str
    kind: str
    scenario: str | None
    planner: str | None
    driver: str | None
    start_mm: np.ndarray | None
    target_mm: np.ndarray | None
    final_position_mm: np.ndarray | None
    final_joints_deg: np.ndarray | None
    final_error_mm: float | None
    requirement_mm: float
    met: bool | None
    max_tracking_error_mm: float | None
    min_clearance_mm: float | None
    planning_time_s: float | None
    path_cost_mm: float | None
    duration_s: float | None
    cycles: int
    stopped: str | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": self.label,
            "kind": self.kind,
            "scenario": self.scenario,
            "planner": self.planner,
            "driver": self.driver,
            "start_mm": self.start_mm,
            "target_mm": self.target_mm,
            "final_position_mm": self.final_position_mm,
            "final_joints_deg": self.final_joints_deg,
            "final_error_mm": self.final_error_mm,
            "requirement_mm": self.requirement_mm,
            "met": self.met,
            "max_tracking_error_mm": self.max_tracking_error_mm,
            "min_clearance_mm": self.min_clearance_mm,
            "planning_time_s": self.planning_time_s,
            "path_cost_mm": self.path_cost_mm,
            "duration_s": self.duration_s,
            "cycles": self.cycles,
            "stopped": self.stopped,
        }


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


def figures(rec: Recording, tolerance_mm: float | None = None) -> Figures:
    """Table 4's figures for one recording; ``tolerance_mm`` overrides the 3 / 6 mm rule."""
    meta = rec.metadata
    if tolerance_mm is None:
        tolerance_mm = requirement_mm(rec.has_obstacles)
    final_deg = duration = None
    if len(rec.t_s):
        final_deg = np.degrees(rec.measured_rad[-1])
        start_s = rec.plan.start_s if rec.plan is not None else rec.t_s[0]
        duration = float(rec.t_s[-1] - start_s)
    elif rec.plan is not None and len(rec.plan.path_deg):
        final_deg = rec.plan.path_deg[-1]
        duration = float(rec.plan.times_s[-1] - rec.plan.start_s)
    final = None if final_deg is None else rec.robot.forward_deg(final_deg)
    target = rec.target_mm
    error = None
    if final is not None and target is not None:
        error = float(np.linalg.norm(final - target))
    tracking = rec.tracking_error_mm[np.isfinite(rec.tracking_error_mm)]
    return Figures(
        label=str(rec.path),
        kind=rec.kind,
        scenario=meta.get("scenario"),
        planner=meta.get("planner"),
        driver=meta.get("driver"),
        start_mm=rec.start_mm,
        target_mm=target,
        final_position_mm=final,
        final_joints_deg=final_deg,
        final_error_mm=error,
        requirement_mm=float(tolerance_mm),
        met=None if error is None else error <= tolerance_mm,
        max_tracking_error_mm=float(np.max(tracking)) if len(tracking) else None,
        min_clearance_mm=_optional(np.min(rec.clearance_mm)) if len(rec.clearance_mm) else None,
        planning_time_s=_optional(_planning(rec, "planning_time_s")),
        path_cost_mm=_optional(_planning(rec, "path_cost_mm")),
        duration_s=duration,
        cycles=len(rec.t_s),
        stopped=_stop_reason(rec),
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


def table_rows(f: Figures) -> list[tuple[str, str]]:
    """The figures as (name, value) text rows, in Table 4's order first."""
    return [
        (
            "recording",
            f"{f.kind}: " + " / ".join(str(x) for x in (f.scenario, f.planner, f.driver) if x),
        ),
        ("initial position", _xyz(f.start_mm)),
        ("target", _xyz(f.target_mm)),
        ("actual final position", _xyz(f.final_position_mm)),
        ("error", _num(f.final_error_mm, "mm")),
        ("requirement", requirement_text(f.requirement_mm, f.met)),
        ("max tracking error", _num(f.max_tracking_error_mm, "mm")),
        ("min clearance", _num(f.min_clearance_mm, "mm", 1)),
        ("planning time", _num(f.planning_time_s, "s", 3)),
        ("path cost", _num(f.path_cost_mm, "mm", 0)),
        ("duration", _num(f.duration_s, "s")),
        ("cycles", str(f.cycles)),
        ("stopped", f.stopped or "no"),
    ]
