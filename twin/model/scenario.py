"""Scenarios: start, goal, obstacles and margin, from TOML files (stdlib ``tomllib``).

Built-in scenarios ship inside the package (``twin/scenarios/*.toml``); a user's own file is
accepted wherever a built-in name is. Start and goal are given in joint degrees
(``joints_deg``) or as a point-A position in mm (``position_mm``; inverse kinematics picks the
solution and says which). A position up to ``IK_SNAP_TOL_MM`` outside the reachable workspace
(e.g. a value rounded to whole mm on a joint limit) is snapped onto its boundary, and the note
says by how much. Every problem is reported on one line naming the file, the field and the
allowed range; all problems in a file are collected before raising. ``from_dict`` validates the
same tables built in Python.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere
from twin.errors import ScenarioError

COLLISION_MODELS = ("body", "ee")
MAX_MARGIN_MM = 1000.0
MAX_EXTENT_MM = 20000.0
IK_SNAP_TOL_MM = 5.0  # a position_mm this close to the reachable workspace is snapped onto it
TOP_KEYS = {"name", "description", "collision", "margin_mm", "start", "goal", "obstacles"}
POSE_KEYS = {"joints_deg", "position_mm"}
OBSTACLE_KEYS = {
    "sphere": {"type", "name", "center_mm", "radius_mm"},
    "box": {"type", "name", "center_mm", "size_mm"},
    "cylinder": {"type", "name", "center_mm", "radius_mm", "height_mm"},
}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Angles in degrees, positions in mm, in the robot's base frame."""

    name: str
    description: str
    path: Path
    text: str
    robot: Palletizer
    obstacles: tuple[Obstacle, ...]
    margin_mm: float
    start_deg: np.ndarray
    goal_deg: np.ndarray
    collision: str = "body"
    ik_notes: tuple[str, ...] = field(default=())

    @property
    def start_mm(self) -> np.ndarray:
        return self.robot.forward_deg(self.start_deg)

    @property
    def goal_mm(self) -> np.ndarray:
        return self.robot.forward_deg(self.goal_deg)

    @property
    def has_obstacles(self) -> bool:
        return bool(self.obstacles)


def builtin_names(package: str = "twin.scenarios") -> list[str]:
    """Names of the TOML files shipped in ``package`` (scenarios, or ``twin.jobs``), sorted."""
    files = resources.files(package).iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def resolve(name_or_path: str, package: str = "twin.scenarios", kind: str = "scenario") -> Path:
    """A built-in name (a TOML file of ``package``), or a path to a TOML file."""
    builtin = resources.files(package) / f"{name_or_path}.toml"
    if builtin.is_file():
        return Path(str(builtin))
    path = Path(name_or_path)
    if path.is_file():
        return path
    raise ScenarioError(
        f"{name_or_path}: no such {kind} file, and not a built-in {kind} "
        f"(built-in: {', '.join(builtin_names(package))})"
    )


class _Problems:
    """Collects one line per problem, each prefixed with the file name."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines: list[str] = []

    def add(self, field_name: str, message: str) -> None:
        self.lines.append(f"{self.path}: {field_name}: {message}")

    def raise_if_any(self) -> None:
        if self.lines:
            raise ScenarioError("\n".join(self.lines))


def _number(problems: _Problems, name: str, value: Any, lo: float, hi: float) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        problems.add(name, f"must be a number in [{lo:g}, {hi:g}], got {value!r}")
        return None
    if not (lo <= value <= hi) or not math.isfinite(value):
        problems.add(name, f"{value!r} is outside the allowed range [{lo:g}, {hi:g}]")
        return None
    return float(value)


def _vector(problems: _Problems, name: str, value: Any, lo: float, hi: float) -> np.ndarray | None:
    if not isinstance(value, list) or len(value) != 3:
        problems.add(name, f"must be a list of 3 numbers in [{lo:g}, {hi:g}], got {value!r}")
        return None
    items = [_number(problems, f"{name}[{i}]", v, lo, hi) for i, v in enumerate(value)]
    return None if any(v is None for v in items) else np.array(items, dtype=float)


def _unknown_keys(
    problems: _Problems, where: str, table: dict[str, Any], allowed: set[str]
) -> None:
    for key in sorted(set(table) - allowed):
        problems.add(f"{where}{key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _pose(
    problems: _Problems, robot: Palletizer, which: str, table: Any, prefer: np.ndarray | None
) -> tuple[np.ndarray | None, str | None]:
    """Joint angles (deg) for the start or goal table, and an IK note if IK chose them."""
    if not isinstance(table, dict):
        problems.add(
            which, "must be a table with joints_deg = [θ1, θ2, θ3] or position_mm = [x, y, z]"
        )
        return None, None
    _unknown_keys(problems, f"{which}.", table, POSE_KEYS)
    if ("joints_deg" in table) == ("position_mm" in table):
        problems.add(which, "give exactly one of joints_deg or position_mm")
        return None, None
    if "joints_deg" in table:
        q = _vector(problems, f"{which}.joints_deg", table["joints_deg"], -360.0, 360.0)
        if q is None:
            return None, None
        for j in range(3):
            lo, hi = robot.lower_deg[j], robot.upper_deg[j]
            if not lo <= q[j] <= hi:
                problems.add(
                    f"{which}.joints_deg[{j}]",
                    f"{q[j]:g}° is outside joint {j + 1}'s range [{lo:g}, {hi:g}]°",
                )
                return None, None
        return q, None
    p = _vector(
        problems, f"{which}.position_mm", table["position_mm"], -MAX_EXTENT_MM, MAX_EXTENT_MM
    )
    if p is None:
        return None, None
    solutions = robot.inverse(p)
    if not solutions:
        q, gap_mm = nearest_reachable(robot, p)
        reach = ", ".join(f"{v:.1f}" for v in robot.forward_deg(q))
        if gap_mm > IK_SNAP_TOL_MM:
            limits = list(zip(robot.lower_deg, robot.upper_deg, strict=True))
            problems.add(
                f"{which}.position_mm",
                f"{p.tolist()} mm is out of reach inside the joint limits {limits}°: "
                f"{gap_mm:.1f} mm from the nearest reachable point ({reach}) mm, more than "
                f"the {IK_SNAP_TOL_MM:g} mm tolerance",
            )
            return None, None
        note = (
            f"{which}: {p.tolist()} mm is {gap_mm:.2f} mm outside the reachable workspace "
            f"(tolerance {IK_SNAP_TOL_MM:g} mm): snapped onto its boundary at ({reach}) mm, "
            f"θ = ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f})°"
        )
        return q, note
    if prefer is not None:
        solutions.sort(key=lambda s: float(np.abs(s - prefer).sum()))
    q = solutions[0]
    note = (
        f"{which}: inverse kinematics gave {len(solutions)} solution(s) inside the limits; "
        f"using θ = ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f})°"
        + (" (closest to the start)" if prefer is not None and len(solutions) > 1 else "")
    )
    return q, note


def nearest_reachable(robot: Palletizer, p_mm: np.ndarray) -> tuple[np.ndarray, float]:
    """The joint angles (deg, inside the limits) whose point A is nearest p_mm, and the gap (mm).

    A coarse grid over the joint ranges picks the starting points of a bounded least-squares fit.
    """
    from scipy.optimize import least_squares

    lo, hi = np.asarray(robot.lower_deg, float), np.asarray(robot.upper_deg, float)
    axes = [np.linspace(a, b, 13) for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    gaps = np.linalg.norm(robot.forward_deg(grid) - p_mm, axis=1)
    best_q, best_gap = grid[int(np.argmin(gaps))], float(np.min(gaps))
    for q0 in grid[np.argsort(gaps)[:4]]:
        fit = least_squares(lambda q: robot.forward_deg(q) - p_mm, q0, bounds=(lo, hi), xtol=1e-12)
        gap = float(np.linalg.norm(robot.forward_deg(fit.x) - p_mm))
        if gap < best_gap:
            best_q, best_gap = fit.x, gap
    return np.clip(best_q, lo, hi), best_gap


def _obstacle(problems: _Problems, index: int, table: Any) -> Obstacle | None:
    where = f"obstacles[{index}]"
    if not isinstance(table, dict):
        problems.add(where, "must be a table")
        return None
    kind = table.get("type")
    if kind not in OBSTACLE_KEYS:
        problems.add(f"{where}.type", f"must be one of {', '.join(OBSTACLE_KEYS)}, got {kind!r}")
        return None
    _unknown_keys(problems, f"{where}.", table, OBSTACLE_KEYS[kind])
    name = table.get("name", f"{kind}{index}")
    if not isinstance(name, str) or not name:
        problems.add(f"{where}.name", f"must be a non-empty string, got {name!r}")
        return None
    for key in sorted(OBSTACLE_KEYS[kind] - {"type", "name"} - set(table)):
        problems.add(f"{where}.{key}", "missing")
    if any(key not in table for key in OBSTACLE_KEYS[kind] - {"type", "name"}):
        return None
    center = _vector(
        problems, f"{where}.center_mm", table["center_mm"], -MAX_EXTENT_MM, MAX_EXTENT_MM
    )
    if kind == "sphere":
        radius = _number(problems, f"{where}.radius_mm", table["radius_mm"], 1.0, MAX_EXTENT_MM)
        return None if center is None or radius is None else Sphere(name, tuple(center), radius)
    if kind == "box":
        size = _vector(problems, f"{where}.size_mm", table["size_mm"], 1.0, MAX_EXTENT_MM)
        return None if center is None or size is None else Box(name, tuple(center), tuple(size))
    radius = _number(problems, f"{where}.radius_mm", table["radius_mm"], 1.0, MAX_EXTENT_MM)
    height = _number(problems, f"{where}.height_mm", table["height_mm"], 1.0, MAX_EXTENT_MM)
    if center is None or radius is None or height is None:
        return None
    return Cylinder(name, tuple(center), radius, height)


def parse(path: Path, text: str, robot: Palletizer | None = None) -> Scenario:
    """Validate a scenario's TOML text; raises ScenarioError listing every problem."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return _validate(path, text, data, robot or Palletizer())


def from_dict(data: dict[str, Any], robot: Palletizer | None = None) -> Scenario:
    """A scenario from the tables of a scenario file built in Python, validated the same way.

    Its ``text`` is the equivalent TOML (recordings attach it); ``path`` is ``<python>``.
    """
    text = to_toml(data)
    return _validate(Path("<python>"), text, tomllib.loads(text), robot or Palletizer())


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, int | float | np.integer | np.floating):
        return repr(float(value)) if isinstance(value, float | np.floating) else str(int(value))
    raise ScenarioError(f"<python>: cannot write {value!r} into a scenario")


def to_toml(data: dict[str, Any]) -> str:
    """A scenario's tables as TOML text (plain keys, tables, arrays of tables)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict | list)]
    lines += [f"{k} = {_toml_value(v)}" for k, v in data.items() if _is_array(v)]
    for key, value in data.items():
        tables = [value] if isinstance(value, dict) else value if isinstance(value, list) else []
        if _is_array(value) or not all(isinstance(t, dict) for t in tables):
            continue
        for table in tables:
            lines.append(f"\n[{key}]" if isinstance(value, dict) else f"\n[[{key}]]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _is_array(value: Any) -> bool:
    return isinstance(value, list) and not any(isinstance(v, dict) for v in value)


def _validate(path: Path, text: str, data: dict[str, Any], robot: Palletizer) -> Scenario:
    problems = _Problems(path)
    _unknown_keys(problems, "", data, TOP_KEYS)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name:
        problems.add("name", f"must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        problems.add("description", f"must be a string, got {description!r}")
    collision = data.get("collision", "body")
    if collision not in COLLISION_MODELS:
        problems.add(
            "collision", f"must be one of {', '.join(COLLISION_MODELS)}, got {collision!r}"
        )
    margin = _number(problems, "margin_mm", data.get("margin_mm", 0.0), 0.0, MAX_MARGIN_MM)
    for required in ("start", "goal"):
        if required not in data:
            problems.add(required, "missing (a table with joints_deg or position_mm)")
    start, start_note = _pose(problems, robot, "start", data.get("start", {}), None)
    goal, goal_note = _pose(problems, robot, "goal", data.get("goal", {}), start)
    raw_obstacles = data.get("obstacles", [])
    obstacles: list[Obstacle] = []
    if not isinstance(raw_obstacles, list):
        problems.add("obstacles", "must be an array of tables ([[obstacles]])")
    else:
        for i, table in enumerate(raw_obstacles):
            obstacle = _obstacle(problems, i, table)
            if obstacle is not None:
                obstacles.append(obstacle)
        names = [o.name for o in obstacles]
        for dup in sorted({n for n in names if names.count(n) > 1}):
            problems.add("obstacles", f"name {dup!r} is used more than once")
    problems.raise_if_any()
    assert start is not None and goal is not None and margin is not None
    return Scenario(
        name=str(name),
        description=str(description),
        path=path,
        text=text,
        robot=robot,
        obstacles=tuple(obstacles),
        margin_mm=margin,
        start_deg=start,
        goal_deg=goal,
        collision=str(collision),
        ik_notes=tuple(n for n in (start_note, goal_note) if n),
    )


def load_scenario(name_or_path: str, *, check_collisions: bool = True) -> Scenario:
    """Load, validate and (by default) check that start and goal are collision-free.

    The collision check uses the PyBullet world under the scenario's collision model.
    """
    path = resolve(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    scenario = parse(path, text)
    if check_collisions:
        check_start_goal_clear(scenario)
    return scenario


def check_start_goal_clear(scenario: Scenario, model: str | None = None) -> None:
    """ScenarioError naming the link and obstacle if the start or goal is in collision."""
    from twin.model.world import World

    model = model or scenario.collision
    problems = _Problems(scenario.path)
    with World(scenario.robot, scenario.obstacles, scenario.margin_mm) as world:
        for which, q in (("start", scenario.start_deg), ("goal", scenario.goal_deg)):
            world.set_joint_positions_deg(q)
            closest = world.min_clearance(model)  # type: ignore[arg-type]
            if closest is not None and closest.clearance_mm < 0:
                problems.add(
                    which,
                    f"in collision under the {model} model: {closest.link} is "
                    f"{-closest.clearance_mm:.1f} mm inside {closest.obstacle} "
                    f"(margin {scenario.margin_mm:g} mm included); clearance must be ≥ 0",
                )
    problems.raise_if_any()
