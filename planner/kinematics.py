"""The palletizer's D-H model (paper §3, eqs. 2-8): forward and inverse kinematics in mm.

Frames follow Table 1 of the paper: frame 0 is the base frame (its origin at shoulder height,
since l1 = 0), frame 1 the shoulder, frame 2 the elbow, frame 3 the end effector (point A).
Joint angles are the paper's θ1, θ2, θ3 with no offsets. Angles are radians unless a name
ends in ``_deg``; lengths are millimetres. Everything is vectorised over leading array axes,
so the planner can evaluate the whole 121³ grid at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

JOINT_NAMES: tuple[str, str, str] = ("joint1", "joint2", "joint3")

# Derived from the paper's start (0°, 150°, 210°) -> (1100, 0, 750) mm and target
# (120°, 30°, 330°) -> (-1850, 3200, 750) mm: both have a horizontal forearm, so
# l3 - l2·cos30° = 1100 and l3 + l2·cos30° = 3700 (see shared/notes/paper-analysis.md).
PAPER_L2_MM = 1300.0 / math.cos(math.radians(30.0))
PAPER_L3_MM = 2400.0
PAPER_L1_MM = 0.0


@dataclass(frozen=True)
class DHRow:
    """One D-H row (paper Table 1): link length a (the paper's q), twist α, offset d."""

    a_mm: float
    alpha_rad: float
    d_mm: float


@dataclass(frozen=True)
class LinkShape:
    """A link's collision volume: a capsule along the link frame's x axis from 0 to length_mm.

    The URDF writes it as a cylinder with a sphere on each end, and the planner's
    collision map uses the same segment and radius, so the two cannot disagree.
    """

    name: str
    frame: int  # D-H frame whose x axis the capsule lies on, ending at that frame's origin
    length_mm: float
    radius_mm: float
    mass_kg: float


@dataclass(frozen=True)
class Payload:
    """A carried box hanging level below point A, part of the arm while it is carried.

    The arm has no wrist: a palletizer's parallelogram keeps the tool level, so the box stays
    level and turns with θ1 (its first edge lies along the arm's radial direction).
    ``size_mm`` = (radial, tangential, height); ``hang_mm`` = from A down to the box's top face.
    """

    size_mm: tuple[float, float, float]
    hang_mm: float

    @property
    def half_diagonal_mm(self) -> float:
        """Half the footprint's diagonal: how far a corner is from the box's vertical axis."""
        return math.hypot(self.size_mm[0], self.size_mm[1]) / 2.0

    def bounds(self, tip_mm: np.ndarray, theta1_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (centre, half extents), shape (..., 3) each, in mm.

        ``tip_mm`` is point A (..., 3), ``theta1_rad`` the box's yaw (...,).
        """
        c, s = np.abs(np.cos(theta1_rad)), np.abs(np.sin(theta1_rad))
        radial, tangential, height = (v / 2.0 for v in self.size_mm)
        half = np.stack(
            np.broadcast_arrays(c * radial + s * tangential, s * radial + c * tangential, height),
            axis=-1,
        )
        centre = np.asarray(tip_mm, dtype=float) - np.array([0.0, 0.0, self.hang_mm + height])
        return centre, half


@dataclass(frozen=True)
class Palletizer:
    """The robot description: D-H lengths, inclusive joint limits and the link volumes.

    Defaults are the paper's arm (§3, §4.1); velocity, acceleration and effort limits are
    plausible values for 1.5 kW servos behind ~1:150 reducers (the paper gives none).
    """

    l1_mm: float = PAPER_L1_MM
    l2_mm: float = PAPER_L2_MM
    l3_mm: float = PAPER_L3_MM
    lower_deg: tuple[float, float, float] = (0.0, 30.0, 210.0)
    upper_deg: tuple[float, float, float] = (120.0, 150.0, 330.0)
    max_velocity_deg_s: tuple[float, float, float] = (60.0, 60.0, 60.0)
    max_acceleration_deg_s2: tuple[float, float, float] = (120.0, 120.0, 120.0)
    max_effort_nm: tuple[float, float, float] = (4000.0, 8000.0, 4000.0)
    upper_arm_radius_mm: float = 100.0
    forearm_radius_mm: float = 80.0
    end_effector_radius_mm: float = 120.0
    pedestal_radius_mm: float = 350.0
    floor_z_mm: float = -1800.0
    joint_names: tuple[str, str, str] = field(default=JOINT_NAMES)
    payload: Payload | None = None  # the box carried below A, if any (collision model only)

    # ---------------------------------------------------------------- description
    def dh_table(self) -> tuple[DHRow, DHRow, DHRow]:
        """Table 1 of the paper: (q_n, α_n, d_n) per link; θ_n is the joint variable."""
        return (
            DHRow(0.0, math.pi / 2, self.l1_mm),
            DHRow(self.l2_mm, 0.0, 0.0),
            DHRow(self.l3_mm, 0.0, 0.0),
        )

    def link_shapes(self) -> tuple[LinkShape, LinkShape, LinkShape]:
        """Moving links' capsules: upper arm (shoulder→elbow), forearm (elbow→A), end effector."""
        return (
            LinkShape("upper_arm", 2, self.l2_mm, self.upper_arm_radius_mm, 60.0),
            LinkShape("forearm", 3, self.l3_mm, self.forearm_radius_mm, 40.0),
            LinkShape("end_effector", 3, 0.0, self.end_effector_radius_mm, 20.0),
        )

    @property
    def lower_rad(self) -> np.ndarray:
        return np.radians(np.asarray(self.lower_deg, dtype=float))

    @property
    def upper_rad(self) -> np.ndarray:
        return np.radians(np.asarray(self.upper_deg, dtype=float))

    def within_limits(self, q_deg: np.ndarray, tol_deg: float = 1e-9) -> np.ndarray:
        """True where every joint lies inside its inclusive range (paper §4.1)."""
        q = np.asarray(q_deg, dtype=float)
        lo = np.asarray(self.lower_deg) - tol_deg
        hi = np.asarray(self.upper_deg) + tol_deg
        return np.all((q >= lo) & (q <= hi), axis=-1)

    # ---------------------------------------------------------------- forward kinematics
    def forward(self, q_rad: np.ndarray) -> np.ndarray:
        """End-effector position (eq. 8) in mm, shape (..., 3), for q of shape (..., 3)."""
        return self.link_points(q_rad)[..., 2, :]

    def link_points(self, q_rad: np.ndarray) -> np.ndarray:
        """Origins of the shoulder, elbow and end-effector frames, shape (..., 3, 3) in mm."""
        q = np.asarray(q_rad, dtype=float)
        t1, t2, t23 = q[..., 0], q[..., 1], q[..., 1] + q[..., 2]
        c1, s1 = np.cos(t1), np.sin(t1)
        r_elbow = self.l2_mm * np.cos(t2)
        z_elbow = self.l1_mm + self.l2_mm * np.sin(t2)
        r_ee = r_elbow + self.l3_mm * np.cos(t23)
        out = np.empty((*q.shape[:-1], 3, 3))  # filled in place: 2-2.4x faster than stacking
        out[..., 0, :2] = 0.0
        out[..., 0, 2] = self.l1_mm
        out[..., 1, 0] = r_elbow * c1
        out[..., 1, 1] = r_elbow * s1
        out[..., 1, 2] = z_elbow
        out[..., 2, 0] = r_ee * c1
        out[..., 2, 1] = r_ee * s1
        out[..., 2, 2] = z_elbow + self.l3_mm * np.sin(t23)
        return out

    def frames(self, q_rad: np.ndarray) -> np.ndarray:
        """Homogeneous transforms T_1^0, T_2^0, T_3^0 (eqs. 3-7), shape (..., 3, 4, 4), mm."""
        q = np.asarray(q_rad, dtype=float)
        out = []
        total = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4))
        for n, row in enumerate(self.dh_table()):
            total = total @ dh_transform(row, q[..., n])
            out.append(total)
        return np.stack(out, axis=-3)

    def transform(self, q_rad: np.ndarray) -> np.ndarray:
        """T_3^0, the end effector's pose in the base frame (eq. 7), shape (..., 4, 4)."""
        return self.frames(q_rad)[..., 2, :, :]

    def forward_deg(self, q_deg: np.ndarray) -> np.ndarray:
        """forward() for joint angles in degrees."""
        return self.forward(np.radians(np.asarray(q_deg, dtype=float)))

    # ---------------------------------------------------------------- inverse kinematics
    def inverse(
        self, p_mm: np.ndarray, tol_mm: float = 1e-6, limit_tol_deg: float = 1e-3
    ) -> list[np.ndarray]:
        """Every joint solution (degrees) inside the limits that puts point A at p_mm.

        Closed form: θ1 from the azimuth (either sign of the reach r), then the planar
        two-link problem in (r, z) for θ2 and θ3. Solutions are returned in a fixed order
        (reach positive first) and each is checked by forward kinematics. A solution up to
        ``limit_tol_deg`` outside a limit (a target given in rounded mm on a bound, like the
        paper's) is clamped onto the bound.
        """
        x, y, z = (float(v) for v in np.asarray(p_mm, dtype=float))
        rho = math.hypot(x, y)
        azimuth = math.atan2(y, x) if rho > 1e-9 else 0.0
        zp = z - self.l1_mm
        solutions: list[np.ndarray] = []
        for sign in (1.0, -1.0):
            r = sign * rho
            t1 = azimuth if sign > 0 else azimuth - math.pi
            c3 = (r * r + zp * zp - self.l2_mm**2 - self.l3_mm**2) / (2 * self.l2_mm * self.l3_mm)
            if abs(c3) > 1.0 + 1e-12:
                continue
            c3 = max(-1.0, min(1.0, c3))
            for t3 in {math.acos(c3), -math.acos(c3)}:
                t2 = math.atan2(zp, r) - math.atan2(
                    self.l3_mm * math.sin(t3), self.l2_mm + self.l3_mm * math.cos(t3)
                )
                exact = np.degrees([t1, t2, t3])
                if np.linalg.norm(self.forward_deg(exact) - (x, y, z)) > tol_mm * max(1.0, rho):
                    continue
                q = self._wrap_into_limits(exact, limit_tol_deg)
                if q is not None and not any(np.allclose(q, s, atol=1e-9) for s in solutions):
                    solutions.append(q)
        return solutions

    def _wrap_into_limits(self, q_deg: np.ndarray, tol_deg: float) -> np.ndarray | None:
        """Shift each angle by whole turns into its range (clamping up to tol_deg past a bound)."""
        out = np.empty(3)
        for j in range(3):
            lo, hi = self.lower_deg[j], self.upper_deg[j]
            v = lo + (q_deg[j] - lo) % 360.0
            if v > hi + tol_deg:
                if v - 360.0 < lo - tol_deg:
                    return None
                v = lo
            out[j] = min(v, hi)
        return out


def dh_transform(row: DHRow, theta_rad: np.ndarray) -> np.ndarray:
    """The D-H link transform T_n^{n-1} of eq. 2, vectorised over theta, shape (..., 4, 4)."""
    th = np.asarray(theta_rad, dtype=float)
    ct, st = np.cos(th), np.sin(th)
    ca, sa = math.cos(row.alpha_rad), math.sin(row.alpha_rad)
    zero, one = np.zeros_like(th), np.ones_like(th)
    return np.stack(
        (
            np.stack((ct, -st * ca, st * sa, row.a_mm * ct), axis=-1),
            np.stack((st, ct * ca, -ct * sa, row.a_mm * st), axis=-1),
            np.stack((zero, zero + sa, zero + ca, zero + row.d_mm), axis=-1),
            np.stack((zero, zero, zero, one), axis=-1),
        ),
        axis=-2,
    )
