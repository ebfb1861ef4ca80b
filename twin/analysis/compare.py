"""Compares recordings: their Table 4 figures side by side, and how their joint motions differ.

Each trajectory is put on its own run's clock (0 = the trajectory's start), so a sim run and
a hardware run of the same plan line up. The measured joints (or, for a plan-only recording,
the plan) of each recording are interpolated onto the first one's sample times over the
time both cover, and the difference is summarised per joint as max |Δ| and RMS (degrees).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from twin.analysis.replay import Figures, figures, table_rows
from twin.recording.reader import Recording

MAX_SAMPLES = 200_000


def trajectory_start_s(rec: Recording) -> float:
    """Run time the trajectory started at: the plan's start, else the first cycle."""
    if rec.plan is not None:
        return rec.plan.start_s
    return float(rec.t_s[0]) if len(rec.t_s) else 0.0


def joint_trajectory_deg(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """(times from the trajectory's start in s, joint angles in deg): measured, else planned."""
    start = trajectory_start_s(rec)
    if len(rec.t_s):
        return rec.t_s - start, np.degrees(rec.measured_rad)
    if rec.plan is not None:
        return rec.plan.times_s - start, rec.plan.path_deg
    return np.zeros(0), np.zeros((0, 3))


@dataclass
class JointDifference:
    """B − A on A's sample times within the overlap, per joint, in degrees."""

    a: str
    b: str
    overlap_s: tuple[float, float] | None
    samples: int
    max_abs_deg: np.ndarray | None
    rms_deg: np.ndarray | None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def joint_difference(a: Recording, b: Recording) -> JointDifference:
    ta, qa = joint_trajectory_deg(a)
    tb, qb = joint_trajectory_deg(b)
    names = str(a.path), str(b.path)
    if len(ta) < 1 or len(tb) < 1:
        return JointDifference(*names, None, 0, None, None)
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    keep = (ta >= lo) & (ta <= hi)
    if hi < lo or not keep.any():
        return JointDifference(*names, None, 0, None, None)
    t, q = ta[keep], qa[keep]
    if len(t) > MAX_SAMPLES:
        pick = np.linspace(0, len(t) - 1, MAX_SAMPLES).astype(int)
        t, q = t[pick], q[pick]
    qb_on_a = np.column_stack([np.interp(t, tb, qb[:, j]) for j in range(qb.shape[1])])
    delta = qb_on_a - q
    return JointDifference(
        *names,
        overlap_s=(float(lo), float(hi)),
        samples=len(t),
        max_abs_deg=np.max(np.abs(delta), axis=0),
        rms_deg=np.sqrt(np.mean(delta**2, axis=0)),
    )


@dataclass
class Comparison:
    figures: list[Figures]
    differences: list[JointDifference]  # each recording after the first against the first

    def as_dict(self) -> dict[str, Any]:
        return {
            "runs": [f.as_dict() for f in self.figures],
            "joint_differences": [d.as_dict() for d in self.differences],
        }

    def table(self) -> list[list[str]]:
        """Rows of text: a header row of run numbers, then one row per figure."""
        columns = [table_rows(f) for f in self.figures]
        rows = [["", *[f"#{i + 1}" for i in range(len(columns))]]]
        for k, (name, _) in enumerate(columns[0]):
            rows.append([name, *[col[k][1] for col in columns]])
        return rows


def compare(recordings: list[Recording], tolerance_mm: float | None = None) -> Comparison:
    first = recordings[0]
    return Comparison(
        figures=[figures(r, tolerance_mm) for r in recordings],
        differences=[joint_difference(first, r) for r in recordings[1:]],
    )
