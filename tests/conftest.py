"""Shared fixtures: run the real ``twin`` command line in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def strict_json(text: str) -> object:
    """json.loads refusing NaN and infinity (not JSON, though Python's json reads them)."""

    def refuse(name: str) -> None:
        raise ValueError(f"non-JSON constant {name} in the output")

    return json.loads(text, parse_constant=refuse)


@dataclass(frozen=True)
class CliResult:
    returncode: int
    stdout: str
    stderr: str

    def json(self) -> object:
        return strict_json(self.stdout)


@pytest.fixture
def twin_cli() -> Callable[..., CliResult]:
    """Run ``python -m twin ARGS`` as a user would; returns code, stdout and stderr."""

    def run(*args: str, timeout_s: float = 120.0, cwd: Path | None = None) -> CliResult:
        proc = subprocess.run(
            [sys.executable, "-m", "twin", *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            cwd=cwd or REPO,
        )
        return CliResult(proc.returncode, proc.stdout, proc.stderr)

    return run
