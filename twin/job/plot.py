"""The pallet in 3D from a job recording: each box where the measured joints put it, the
fixed obstacles, and the carried transfers' end-effector path (PNG, matplotlib Agg)."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib
import numpy as np

from twin.errors import RecordingError
from twin.job.replay import read_job
from twin.recording.reader import load

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

# The six faces of a box as corner indices (corners ordered by itertools.product over ±).
FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def cuboid(center_mm: np.ndarray, size_mm: np.ndarray, yaw_rad: float = 0.0) -> list[np.ndarray]:
    """The faces (each (4, 3), mm) of a box turned by yaw about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    corners = np.array(list(itertools.product((-0.5, 0.5), repeat=3))) * size_mm
    corners = corners @ turn.T + center_mm
    return [corners[list(face)] for face in FACES]


def plot_pallet(log: Path | str, out: Path | str) -> Path:
    """Draw the job recording's placed boxes and transfers; returns the PNG's path."""
    record, rec = read_job(log), load(log)
    size = np.array(_box_size(rec))
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    for ob in rec.obstacles:
        if hasattr(ob, "size_mm"):
            ax.add_collection3d(
                Poly3DCollection(
                    cuboid(np.array(ob.center_mm), np.array(ob.size_mm)),
                    facecolor=(0.6, 0.6, 0.6, 0.25),
                    edgecolor="0.4",
                )
            )
    for b in record.boxes:
        if b.get("measured_mm") is None:
            continue
        centre = np.array(b["measured_mm"])
        yaw = np.arctan2(centre[1], centre[0])
        ax.add_collection3d(
            Poly3DCollection(
                cuboid(centre, size, float(yaw)), facecolor=(0.85, 0.6, 0.3, 0.8), edgecolor="0.2"
            )
        )
    if len(rec.ee_mm):
        ax.plot(*rec.ee_mm.T, color="tab:blue", lw=0.6, label="end effector (measured)")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"{rec.metadata.get('scenario', 'job')}: {len(record.boxes)} boxes placed")
    ax.legend(loc="upper left")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def _box_size(rec: object) -> tuple[float, float, float]:
    """The job's box size from the job file attached to the recording."""
    import tomllib

    for name, data in rec.attachments.items():  # type: ignore[attr-defined]
        if name.startswith("scenario/"):
            size = tomllib.loads(data.decode()).get("box", {}).get("size_mm")
            if size:
                return tuple(float(v) for v in size)  # type: ignore[return-value]
    raise RecordingError("the job file is not attached to the recording")
