"""Dependency direction: planner and drivers know nothing of twin; planner uses numpy/scipy
(and numba, behind one module)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
STDLIB_OK = {"__future__"}
RULES = {
    # package: third-party/top-level modules it may import (plus the standard library)
    "planner": {"numpy", "scipy", "numba", "ompl", "planner"},
    "drivers": {"numpy", "pybullet", "pybullet_utils", "pymodbus", "serial", "drivers"},
}
# pymodbus and pybullet each stay behind one module of drivers, numba behind one of planner.
SINGLE_HOME = {
    "pymodbus": "drivers/modbus_link.py",
    "pybullet": "drivers/sim.py",
    "numba": "planner/kernels.py",
}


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
        for p in sorted((REPO / home.split("/")[0]).rglob("*.py"))
        if module in imported_top_levels(p)
    ]
    assert users in ([], [home]), f"{module} imported by {users}, expected only {home}"


def test_nothing_outside_twin_and_tests_imports_twin() -> None:
    for package in ("planner", "drivers"):
        for path in (REPO / package).rglob("*.py"):
            assert "twin" not in imported_top_levels(path), path


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name a file imports (``from a.b import c`` gives ``a.b``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


# Inside twin, data flows model → execution → recording → live → job → analysis → paper → sweep →
# bench → cli; a package may import those before it and the top-level library modules, never
# those after.
TWIN_LAYERS = (
    "model", "execution", "recording", "live", "job", "analysis", "paper", "sweep", "bench", "cli"
)  # fmt: skip


def twin_package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "twin" and len(parts) > 1 and parts[1] in TWIN_LAYERS else None


def test_nothing_outside_the_cli_imports_it() -> None:
    offenders = [
        str(p.relative_to(REPO))
        for root in ("twin", "tests", "examples")
        for p in sorted((REPO / root).rglob("*.py"))
        if "cli" not in p.relative_to(REPO).parts
        and p.name != "__main__.py"
        and any(m == "twin.cli" or m.startswith("twin.cli.") for m in imported_modules(p))
        and not p.name.startswith("test_cli")
    ]
    assert not offenders, f"these import the CLI: {offenders}"


@pytest.mark.parametrize("package", TWIN_LAYERS[:-1])
def test_twin_packages_import_only_earlier_layers(package: str) -> None:
    rank = TWIN_LAYERS.index(package)
    later = set(TWIN_LAYERS[rank + 1 :])
    offenders = {}
    for path in sorted((REPO / "twin" / package).rglob("*.py")):
        bad = {m for m in imported_modules(path) if twin_package_of(m) in later}
        if bad:
            offenders[str(path.relative_to(REPO))] = sorted(bad)
    assert not offenders, f"{package} imports a later layer: {offenders}"


# twin's top-level modules: the leaves every layer may use, and the pipeline that composes them.
LEAVES = ("twin.errors", "twin.jsonable", "twin.paths")


def module_level_imports(path: Path) -> set[str]:
    """Absolute module names imported at module level (not inside functions or TYPE_CHECKING)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("leaf", LEAVES)
def test_the_leaf_modules_import_nothing_of_twin(leaf: str) -> None:
    path = REPO / (leaf.replace(".", "/") + ".py")
    assert not {m for m in imported_modules(path) if m.split(".")[0] == "twin"}, path


@pytest.mark.parametrize("package", ("model", "execution", "recording", "live", "analysis"))
def test_the_layers_the_pipeline_composes_do_not_import_it(package: str) -> None:
    offenders = [
        str(p.relative_to(REPO))
        for p in sorted((REPO / "twin" / package).rglob("*.py"))
        if "twin.pipeline" in imported_modules(p) or "twin" in imported_modules(p)
    ]
    assert not offenders, f"import twin.pipeline (or twin): {offenders}"


def test_the_pipeline_and_the_package_load_their_layers_lazily() -> None:
    """``import twin`` and ``twin --help`` stay quick: layers are imported inside functions."""
    for path in (REPO / "twin" / "pipeline.py", REPO / "twin" / "__init__.py"):
        eager = {m for m in module_level_imports(path) if m.split(".")[0] == "twin"}
        assert eager <= set(LEAVES), f"{path.name} imports {sorted(eager - set(LEAVES))} eagerly"


def test_examples_use_only_the_public_api() -> None:
    for path in sorted((REPO / "examples").glob("*.py")):
        internal = {m for m in imported_modules(path) if m.startswith("twin.")}
        assert not internal, f"{path.relative_to(REPO)} imports {sorted(internal)}; use `twin`"
