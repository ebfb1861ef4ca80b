"""Dependency direction: planner and drivers know nothing of twin; planner uses numpy/scipy."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
STDLIB_OK = {"__future__"}
RULES = {
    # package: third-party/top-level modules it may import (plus the standard library)
    "planner": {"numpy", "scipy", "ompl", "planner"},
    "drivers": {"numpy", "pybullet", "pybullet_utils", "pymodbus", "serial", "drivers"},
}
# pymodbus and pybullet each stay behind one module of drivers.
SINGLE_HOME = {"pymodbus": "drivers/modbus_link.py", "pybullet": "drivers/sim.py"}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def stdlib() -> set[str]:
    import sys

    return set(sys.stdlib_module_names)


@pytest.mark.parametrize("package", sorted(RULES))
def test_package_imports_follow_the_rules(package: str) -> None:
    allowed = RULES[package] | stdlib() | STDLIB_OK
    offenders = {}
    for path in sorted((REPO / package).rglob("*.py")):
        bad = imported_top_levels(path) - allowed
        if bad:
            offenders[str(path.relative_to(REPO))] = sorted(bad)
    assert not offenders, f"forbidden imports: {offenders}"


@pytest.mark.parametrize(("module", "home"), sorted(SINGLE_HOME.items()))
def test_heavy_libraries_stay_behind_one_module(module: str, home: str) -> None:
    users = [
        str(p.relative_to(REPO))
        for p in sorted((REPO / "drivers").rglob("*.py"))
        if module in imported_top_levels(p)
    ]
    assert users in ([], [home]), f"{module} imported by {users}, expected only {home}"


def test_nothing_outside_twin_and_tests_imports_twin() -> None:
    for package in ("planner", "drivers"):
        for path in (REPO / package).rglob("*.py"):
            assert "twin" not in imported_top_levels(path), path
