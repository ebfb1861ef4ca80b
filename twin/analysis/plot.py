"""PNG figures from recordings (matplotlib, Agg): the paper's Figures 3-4 and the run's signals.

- ``trajectory_3d.png``: end-effector paths of every recording (measured solid, planned
  dashed), start and target marked, and the obstacles drawn (margin as a faint shell).
- ``joints_<n>.png`` per recording: commanded and measured joint angles against time.
- ``tracking.png``: tracking error (and clearance, where there are obstacles) against time.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from planner.obstacles import Box, Cylinder, Obstacle, Sphere
from twin.analysis.compare import joint_trajectory_deg, trajectory_start_s
from twin.errors import InputError
from twin.recording.reader import Recording

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]
OBSTACLE_COLOR = "tab:red"


def _sphere(ax, ob: Sphere, grow_mm: float, alpha: float) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    r = ob.radius_mm + grow_mm
    c = ob.center_mm
    ax.plot_surface(
        c[0] + r * np.cos(u) * np.sin(v),
        c[1] + r * np.sin(u) * np.sin(v),
        c[2] + r * np.cos(v),
        color=OBSTACLE_COLOR,
        alpha=alpha,
        linewidth=0,
    )


def _cylinder(ax, ob: Cylinder, grow_mm: float, alpha: float) -> None:
    u, h = np.mgrid[0 : 2 * np.pi : 24j, -0.5:0.5:2j]
    r, c = ob.radius_mm + grow_mm, ob.center_mm
    ax.plot_surface(
        c[0] + r * np.cos(u),
        c[1] + r * np.sin(u),
        c[2] + h * (ob.height_mm + 2 * grow_mm),
        color=OBSTACLE_COLOR,
        alpha=alpha,
        linewidth=0,
    )


def _box(ax, ob: Box, grow_mm: float, alpha: float) -> None:
    half = np.asarray(ob.size_mm) / 2 + grow_mm
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    p = np.asarray(ob.center_mm) + corners * half
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    ax.add_collection3d(
        Poly3DCollection(
            [p[f] for f in faces],
            facecolor=OBSTACLE_COLOR,
            alpha=alpha,
            edgecolor="darkred",
            linewidth=0.3,
        )
    )


def draw_obstacle(ax, ob: Obstacle, margin_mm: float) -> None:
    draw = {Sphere: _sphere, Box: _box, Cylinder: _cylinder}[type(ob)]
    draw(ax, ob, 0.0, 0.45)
    if margin_mm > 0:
        draw(ax, ob, margin_mm, 0.08)


def _ee_path(rec: Recording) -> np.ndarray:
    if len(rec.ee_mm):
        return rec.ee_mm
    return rec.robot.forward(rec.measured_rad) if len(rec.measured_rad) else np.zeros((0, 3))


def trajectory_3d(recordings: list[Recording], out: Path) -> Path:
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    drawn: set[str] = set()
    points = [np.zeros((0, 3))]
    for i, rec in enumerate(recordings):
        color = COLORS[i % len(COLORS)]
        for ob in rec.obstacles:
            if ob.name not in drawn:
                draw_obstacle(ax, ob, rec.margin_mm)
                drawn.add(ob.name)
        path = _ee_path(rec)
        if len(path):
            ax.plot(*path.T, color=color, linewidth=2, label=f"#{i + 1} {rec.label} (measured)")
            points.append(path)
        if rec.plan is not None and len(rec.plan.ee_path_mm):
            ax.plot(
                *rec.plan.ee_path_mm.T,
                color=color,
                linestyle="--",
                linewidth=1,
                label=f"#{i + 1} plan" if len(path) else f"#{i + 1} {rec.label} (plan)",
            )
            points.append(rec.plan.ee_path_mm)
        for mark, where, name in (("o", rec.start_mm, "start"), ("*", rec.target_mm, "target")):
            if where is not None:
                ax.scatter(
                    *where,
                    color=color,
                    marker=mark,
                    s=80,
                    depthshade=False,
                    label=f"#{i + 1} {name}" if i == 0 else None,
                )
                points.append(where[None, :])
    cloud = np.vstack(points)
    if len(cloud):
        lo, hi = cloud.min(axis=0), cloud.max(axis=0)
        mid, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 500.0) * 1.1
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title("End-effector trajectory (base frame)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, out / "trajectory_3d.png")


def joints(rec: Recording, out: Path, index: int) -> Path:
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t, angles = joint_trajectory_deg(rec)
    t_cmd = rec.command_t_s - trajectory_start_s(rec)
    for j, ax in enumerate(axes):
        if len(rec.commanded_rad):
            ax.plot(
                t_cmd,
                np.degrees(rec.commanded_rad[:, j]),
                color="tab:blue",
                linewidth=1.2,
                linestyle="--",
                label="commanded",
                zorder=3,  # on top: the measured line usually covers it
            )
        if len(t):
            ax.plot(
                t,
                angles[:, j],
                color="tab:orange",
                linewidth=3,
                label="measured" if len(rec.t_s) else "planned",
            )
        ax.set_ylabel(f"{rec.joint_names[j]} (°)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time since trajectory start (s)")
    fig.suptitle(f"Joint angles — {rec.label}")
    return _save(fig, out / f"joints_{index}.png")


def tracking(recordings: list[Recording], out: Path) -> Path:
    with_obstacles = any(np.isfinite(r.clearance_mm).any() for r in recordings)
    rows = 2 if with_obstacles else 1
    fig, axes = plt.subplots(rows, 1, figsize=(9, 3.5 * rows), sharex=True, squeeze=False)
    for i, rec in enumerate(recordings):
        if not len(rec.metrics_t_s):
            continue
        t = rec.metrics_t_s - trajectory_start_s(rec)
        color = COLORS[i % len(COLORS)]
        axes[0, 0].plot(t, rec.tracking_error_mm, color=color, label=f"#{i + 1} {rec.label}")
        if with_obstacles:
            axes[1, 0].plot(t, rec.clearance_mm, color=color)
    axes[0, 0].set_ylabel("tracking error (mm)")
    axes[0, 0].set_title("Tracking error: |FK(commanded) − FK(measured)|")
    axes[0, 0].legend(loc="best", fontsize=8)
    if with_obstacles:
        axes[1, 0].axhline(0.0, color=OBSTACLE_COLOR, linewidth=1, linestyle=":")
        axes[1, 0].set_ylabel("clearance (mm, margin incl.)")
    for ax in axes[:, 0]:
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time since trajectory start (s)")
    return _save(fig, out / "tracking.png")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise InputError(f"{path}: cannot write the figure: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return path


def plot_all(recordings: list[Recording], out: Path) -> list[Path]:
    """Write every figure into ``out`` (created); returns the PNG paths."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the folder: {exc.strerror or exc}") from None
    paths = [trajectory_3d(recordings, out)]
    paths += [joints(rec, out, i + 1) for i, rec in enumerate(recordings)]
    if any(len(r.metrics_t_s) for r in recordings):
        paths.append(tracking(recordings, out))
    return paths
