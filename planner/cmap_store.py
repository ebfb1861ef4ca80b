"""Collision maps on disk: one file per scene and obstacle set, opt-in.

Enabled by the environment variable ``PALLETIZER_MAP_CACHE``: ``on`` (maps go to
``$XDG_CACHE_HOME/palletizer-twin/cmap``, default ``~/.cache/...``) or a directory; unset,
empty or ``off``: nothing is read or written (so cold benchmarks stay cold).

A file is named by a SHA-256 over what the map depends on (``planner.cmap.cache_key``: the robot
model and its link shapes, the obstacles, the margin, the collision model, the grid and action
set, and the map's kind) and over the source of the modules that compute it, so a code change
never serves a stale map. The file holds that key text too and is served only if it matches and
its array has the grid's shape. Writers write a temporary file in the same folder and rename it
into place (atomic: concurrent writers of the same map race harmlessly); a corrupt or foreign
file is ignored (and replaced by the next write).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import zipfile
from functools import cache
from pathlib import Path

import numpy as np

ENV = "PALLETIZER_MAP_CACHE"
_SOURCES = ("cmap.py", "collision.py", "kinematics.py", "grid.py")


def cache_dir() -> Path | None:
    """The folder maps are stored in, or None while the disk cache is off."""
    value = os.environ.get(ENV, "").strip()
    if value in ("", "off", "0"):
        return None
    if value in ("on", "1"):
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return Path(base) / "palletizer-twin" / "cmap"
    return Path(value)


def key_text(key: tuple[object, ...]) -> str:
    """A canonical text of a map's cache key (dataclasses as dicts, numpy floats as floats)."""

    def plain(value: object) -> object:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return json.dumps([_code_digest(), plain(key)], sort_keys=True, default=float)


@cache
def _code_digest() -> str:
    here = Path(__file__).parent
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update((here / name).read_bytes())
    return digest.hexdigest()


def _path(folder: Path, text: str) -> Path:
    return folder / f"{hashlib.sha256(text.encode()).hexdigest()}.npz"


def load(key: tuple[object, ...], shape: tuple[int, ...]) -> tuple[np.ndarray, dict] | None:
    """The stored map values ``v`` and build figures for a key, or None (off, absent, corrupt,
    or not this key's)."""
    folder = cache_dir()
    if folder is None:
        return None
    text = key_text(key)
    try:
        with np.load(_path(folder, text), allow_pickle=False) as data:
            if str(data["key"]) != text or data["v"].shape != tuple(shape):
                return None
            return data["v"], json.loads(str(data["figures"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None


def save(key: tuple[object, ...], v: np.ndarray, figures: dict) -> None:
    """Store a map's values and build figures under its key (no-op while the cache is off;
    a folder that cannot be written is skipped silently: the cache is an optimisation)."""
    folder = cache_dir()
    if folder is None:
        return
    text = key_text(key)
    tmp: Path | None = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=folder, suffix=".tmp")
        tmp = Path(name)
        with os.fdopen(fd, "wb") as out:
            np.savez(out, key=np.array(text), v=v, figures=np.array(json.dumps(figures)))
        os.replace(tmp, _path(folder, text))
    except OSError:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
