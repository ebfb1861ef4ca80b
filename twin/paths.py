"""Where the twin keeps files: the checkout it runs from, and the default folder for recordings.

``$TWIN_LOGS_DIR`` when set; else, in a source checkout (``pyproject.toml`` beside the
``twin`` package), the project's ``logs/``, wherever the command runs; an installed package has
no project folder and uses the user's data folder, ``$XDG_DATA_HOME/palletizer-twin/logs``
(``~/.local/share/...``).
"""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_DIR = Path(__file__).resolve().parents[1]


def checkout_root() -> Path | None:
    """The source checkout this package runs from, or None for an installed package."""
    is_checkout = (PROJECT_DIR / "pyproject.toml").is_file() and (PROJECT_DIR / "twin").is_dir()
    return PROJECT_DIR if is_checkout else None


def logs_dir() -> Path:
    """The default folder for recordings (see the module docstring); not created here."""
    chosen = os.environ.get("TWIN_LOGS_DIR")
    if chosen:
        return Path(chosen)
    root = checkout_root()
    if root is not None:
        return root / "logs"
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "palletizer-twin" / "logs"
