"""The compiled kernels load where numba can write no cache (a read-only install, no home).

Root ignores permission bits, so the unwritable places are made so by a regular file standing
where numba would create its directories: ``__pycache__`` beside the module, and the home and
cache directories it falls back to. A real import in a subprocess, a real compilation.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

PROBE = """
import numpy as np
from planner.kernels import box_entries
p0 = np.array([[0.0, 0.0, 500.0]])
seg = np.array([[0.0, 0.0, 0.0]])
zero = np.zeros((1, 3))
half = np.full((1, 3), 100.0)
print(box_entries(p0, seg, zero, half, zero, np.array([np.inf]), 1e-9)[0])
"""


def test_the_kernels_compile_in_memory_with_a_warning_where_no_cache_can_be_written(
    tmp_path: Path,
) -> None:
    package = tmp_path / "planner"
    package.mkdir()
    (package / "__init__.py").write_text("")
    shutil.copy(REPO / "planner" / "kernels.py", package / "kernels.py")
    (package / "__pycache__").write_text("a file where numba would cache")
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(HOME=str(blocker), XDG_CACHE_HOME=str(blocker), PYTHONPATH=str(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert abs(float(proc.stdout) - 400.0) < 1e-6  # the point is 400 mm above the top face
    assert proc.stderr.count("RuntimeWarning") == 1  # once, not once per kernel
    assert "NUMBA_CACHE_DIR" in proc.stderr
    assert not any(tmp_path.rglob("*.nbi"))  # and nothing was cached
