"""Load a recording, print its Table 4 row and plot it to PNG.

    python examples/load_and_plot.py [RECORDING.mcap]

Without an argument it first records a quick run on the mock driver (no physics) as
``mock.mcap``. Writes ``figures/`` (``twin plot``'s figures) and ``joints.png`` (drawn here
from the recording's arrays) in the current folder.
"""

from __future__ import annotations

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import twin


def main(path: str | None = None) -> int:
    if path is None:
        path = twin.run("paper-free", driver="mock", log="mock.mcap").log
    figures = twin.replay(path)  # Table 4's figures, from the file alone
    print(f"{figures.label}: final error {figures.final_error_mm:.3f} mm, met: {figures.met}")
    for png in twin.plot([path], "figures"):
        print(png)
    rec = twin.load_recording(path)  # arrays: t_s, measured_rad, commanded_rad, ee_mm, ...
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for j, name in enumerate(rec.joint_names):
        ax.plot(rec.t_s, np.degrees(rec.measured_rad[:, j]), label=f"{name} measured")
    ax.set(xlabel="time (s)", ylabel="angle (°)", title=rec.label)
    ax.legend()
    fig.savefig("joints.png", dpi=100)
    print("joints.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
