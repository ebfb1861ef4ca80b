"""Job files (TOML): read, validate (one line per problem: file, field, range), build a ``Job``.

See ``twin/jobs/eur-4x3.toml`` for the format. The obstacle tables are the scenarios' own.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Box
from twin.errors import ScenarioError
from twin.job.spec import PALLETS, Job, Layer, Motion, Pallet
from twin.model import scenario as scenario_files
from twin.model.scenario import (
    MAX_EXTENT_MM,
    MAX_MARGIN_MM,
    _number,
    _obstacle,
    _Problems,
    _unknown_keys,
    _vector,
)

JOBS_PACKAGE = "twin.jobs"

TOP_KEYS = {
    "name",
    "description",
    "margin_mm",
    "home_deg",
    "conveyor",
    "pallet",
    "box",
    "gripper",
    "motion",
    "layers",
    "obstacles",
}
TABLE_KEYS = {
    "conveyor": {"pick_mm", "size_mm"},
    "pallet": {"type", "center_mm", "rotated", "size_mm"},
    "box": {"size_mm", "mass_kg"},
    "gripper": {"pad_mm", "hang_mm"},
    "motion": {"lift_mm", "approach_mm", "slow_mm", "retreat_mm", "speed_mm_s", "slow_speed_mm_s"},
}
LAYER_KEYS = {
    "columns": {"kind", "rows", "columns", "pitch_mm", "count", "slip_sheet_mm"},
    "list": {"kind", "boxes_mm", "count", "slip_sheet_mm"},
}
MAX_BOX_MM = 2000.0
MAX_MASS_KG = 200.0
MAX_PER_LAYER = 100
MAX_LAYERS = 50
MAX_SPEED_MM_S = 5000.0


def builtin_names() -> list[str]:
    """The built-in jobs (``twin/jobs/*.toml``), sorted."""
    return scenario_files.builtin_names(JOBS_PACKAGE)


def resolve(name_or_path: str) -> Path:
    """A built-in job's name, or a path to a job file."""
    return scenario_files.resolve(name_or_path, JOBS_PACKAGE, "job")


def load_job(name_or_path: str, robot: Palletizer | None = None) -> Job:
    """Read and validate a job file; ScenarioError lists every problem, one per line."""
    path = resolve(name_or_path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    return parse_job(path, text, robot)


def _vec(problems: _Problems, name: str, value: Any, n: int, lo: float, hi: float) -> Any:
    """n numbers in [lo, hi] as a tuple, or None (the problem is recorded)."""
    if n == 3:
        v = _vector(problems, name, value, lo, hi)
        return None if v is None else tuple(float(x) for x in v)
    if not isinstance(value, list) or len(value) != n:
        problems.add(name, f"must be a list of {n} numbers in [{lo:g}, {hi:g}], got {value!r}")
        return None
    items = [_number(problems, f"{name}[{i}]", v, lo, hi) for i, v in enumerate(value)]
    return None if any(v is None for v in items) else tuple(items)


def _table(problems: _Problems, doc: dict[str, Any], key: str) -> dict[str, Any]:
    table = doc.get(key)
    if not isinstance(table, dict):
        problems.add(key, f"missing table [{key}] (keys: {', '.join(sorted(TABLE_KEYS[key]))})")
        return {}
    _unknown_keys(problems, f"{key}.", table, TABLE_KEYS[key])
    for k in sorted(TABLE_KEYS[key] - {"rotated", "size_mm", "type"} - set(table)):
        if key != "pallet" or k != "center_mm":
            problems.add(f"{key}.{k}", "missing")
    return table


def parse_job(path: Path, text: str, robot: Palletizer | None = None) -> Job:
    robot = robot or Palletizer()
    problems = _Problems(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    _unknown_keys(problems, "", doc, TOP_KEYS)
    name = doc.get("name", path.stem)
    if not isinstance(name, str) or not name:
        problems.add("name", f"must be a non-empty string, got {name!r}")
    margin = _number(problems, "margin_mm", doc.get("margin_mm", 20.0), 0.0, MAX_MARGIN_MM)
    home = None
    if "home_deg" in doc:
        home = _vec(problems, "home_deg", doc["home_deg"], 3, -360.0, 360.0)
        if home is not None and not robot.within_limits(np.array(home)):
            problems.add("home_deg", f"{list(home)} is outside the joint limits")
    ext = MAX_EXTENT_MM

    conveyor_t = _table(problems, doc, "conveyor")
    pick = _vec(problems, "conveyor.pick_mm", conveyor_t.get("pick_mm"), 3, -ext, ext)
    belt = _vec(problems, "conveyor.size_mm", conveyor_t.get("size_mm"), 2, 10.0, ext)

    box_t = _table(problems, doc, "box")
    box = _vec(problems, "box.size_mm", box_t.get("size_mm"), 3, 10.0, MAX_BOX_MM)
    mass = _number(problems, "box.mass_kg", box_t.get("mass_kg"), 0.0, MAX_MASS_KG)

    grip_t = _table(problems, doc, "gripper")
    pad = _vec(problems, "gripper.pad_mm", grip_t.get("pad_mm"), 2, 10.0, MAX_BOX_MM)
    hang = _number(problems, "gripper.hang_mm", grip_t.get("hang_mm"), 0.0, MAX_BOX_MM)
    if pad is not None and box is not None and (pad[0] > box[0] or pad[1] > box[1]):
        problems.add(
            "gripper.pad_mm", f"{list(pad)} mm is larger than the box's top {list(box[:2])} mm"
        )

    motion_t = _table(problems, doc, "motion")
    lengths = {
        k: _number(problems, f"motion.{k}", motion_t.get(k), 0.0, 2000.0)
        for k in ("lift_mm", "approach_mm", "slow_mm", "retreat_mm")
    }
    speeds = {
        k: _number(problems, f"motion.{k}", motion_t.get(k), 1.0, MAX_SPEED_MM_S)
        for k in ("speed_mm_s", "slow_speed_mm_s")
    }
    if None not in (lengths["slow_mm"], lengths["approach_mm"]) and (
        lengths["slow_mm"] > lengths["approach_mm"]  # type: ignore[operator]
    ):
        problems.add("motion.slow_mm", "must not exceed motion.approach_mm")

    pallet = _pallet(problems, doc, robot)
    layers = _layers(problems, doc.get("layers"), pallet)
    obstacles = []
    raw_obstacles = doc.get("obstacles", [])
    if not isinstance(raw_obstacles, list):
        problems.add("obstacles", "must be an array of tables [[obstacles]]")
        raw_obstacles = []
    for i, table in enumerate(raw_obstacles):
        ob = _obstacle(problems, i, table)
        if ob is not None:
            obstacles.append(ob)
    problems.raise_if_any()
    assert pick is not None and belt is not None and box is not None and pallet is not None
    belt_top = pick[2] - box[2]
    if belt_top <= robot.floor_z_mm:
        raise ScenarioError(
            f"{path}: conveyor.pick_mm: the box's bottom z = {belt_top:g} mm is below the floor "
            f"({robot.floor_z_mm:g} mm)"
        )
    height = belt_top - robot.floor_z_mm
    conveyor = Box("conveyor", (pick[0], pick[1], robot.floor_z_mm + height / 2.0), (*belt, height))
    return Job(
        name=str(name),
        description=str(doc.get("description", "")),
        path=path,
        text=text,
        robot=robot,
        margin_mm=float(margin),  # type: ignore[arg-type]
        pick_mm=pick,
        conveyor=conveyor,
        pallet=pallet,
        obstacles=tuple(obstacles),
        box_size_mm=box,
        box_mass_kg=float(mass),  # type: ignore[arg-type]
        pad_mm=pad,  # type: ignore[arg-type]
        hang_mm=float(hang),  # type: ignore[arg-type]
        layers=layers,
        motion=Motion(**lengths, **speeds),  # type: ignore[arg-type]
        home_deg=home,
    )


def _pallet(problems: _Problems, doc: dict[str, Any], robot: Palletizer) -> Pallet | None:
    table = _table(problems, doc, "pallet")
    if not table:
        return None
    kind = table.get("type", "EUR")
    if kind not in (*PALLETS, "custom"):
        problems.add("pallet.type", f"must be one of {', '.join(PALLETS)}, custom; got {kind!r}")
        return None
    center = _vec(
        problems, "pallet.center_mm", table.get("center_mm"), 2, -MAX_EXTENT_MM, MAX_EXTENT_MM
    )
    rotated = table.get("rotated", False)
    if not isinstance(rotated, bool):
        problems.add("pallet.rotated", f"must be true or false, got {rotated!r}")
        return None
    if kind == "custom":
        size = _vec(problems, "pallet.size_mm", table.get("size_mm"), 3, 10.0, 5000.0)
    else:
        if "size_mm" in table:
            problems.add("pallet.size_mm", f'only for type = "custom" ({kind} is built in)')
        size = PALLETS[kind]
    if center is None or size is None:
        return None
    footprint = (size[1], size[0]) if rotated else (size[0], size[1])
    return Pallet(kind, center, footprint, float(size[2]), robot.floor_z_mm)


def _layers(problems: _Problems, raw: Any, pallet: Pallet | None) -> tuple[Layer, ...]:
    if not isinstance(raw, list) or not raw:
        problems.add("layers", "must be a non-empty array of tables [[layers]]")
        return ()
    out: list[Layer] = []
    for i, table in enumerate(raw):
        where = f"layers[{i}]"
        if not isinstance(table, dict) or table.get("kind") not in LAYER_KEYS:
            problems.add(f"{where}.kind", f"must be one of {', '.join(LAYER_KEYS)}")
            continue
        kind = table["kind"]
        _unknown_keys(problems, f"{where}.", table, LAYER_KEYS[kind])
        count = _integer(problems, f"{where}.count", table.get("count", 1), 1, MAX_LAYERS)
        sheet = _number(problems, f"{where}.slip_sheet_mm", table.get("slip_sheet_mm", 0.0), 0, 50)
        if kind == "columns":
            positions = _columns(problems, where, table, pallet)
        else:
            positions = _listed(problems, where, table.get("boxes_mm"))
        if positions is None or count is None or sheet is None:
            continue
        out.extend(Layer(kind, positions, sheet) for _ in range(count))
    if len(out) > MAX_LAYERS:
        problems.add("layers", f"{len(out)} layers, more than {MAX_LAYERS}")
    return tuple(out)


def _integer(problems: _Problems, name: str, value: Any, lo: int, hi: int) -> int | None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        problems.add(name, f"must be a whole number in [{lo}, {hi}], got {value!r}")
        return None
    return value


def _columns(
    problems: _Problems, where: str, table: dict[str, Any], pallet: Pallet | None
) -> tuple[tuple[float, float], ...] | None:
    """rows (along the pallet's y) × columns (along x), centred, at ``pitch_mm`` or spread out."""
    rows = _integer(problems, f"{where}.rows", table.get("rows"), 1, MAX_PER_LAYER)
    cols = _integer(problems, f"{where}.columns", table.get("columns"), 1, MAX_PER_LAYER)
    if rows is None or cols is None or pallet is None:
        return None
    if "pitch_mm" in table:
        pitch = _vec(problems, f"{where}.pitch_mm", table["pitch_mm"], 2, 1.0, MAX_BOX_MM)
        if pitch is None:
            return None
    else:
        pitch = (pallet.size_mm[0] / cols, pallet.size_mm[1] / rows)
    xs = (np.arange(cols) - (cols - 1) / 2.0) * pitch[0]
    ys = (np.arange(rows) - (rows - 1) / 2.0) * pitch[1]
    return tuple((float(x), float(y)) for y in ys for x in xs)


def _listed(problems: _Problems, where: str, raw: Any) -> tuple[tuple[float, float], ...] | None:
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_PER_LAYER:
        problems.add(f"{where}.boxes_mm", f"must list 1 to {MAX_PER_LAYER} box centres [x, y] (mm)")
        return None
    items = [
        _vec(problems, f"{where}.boxes_mm[{k}]", v, 2, -MAX_BOX_MM * 5, MAX_BOX_MM * 5)
        for k, v in enumerate(raw)
    ]
    return None if any(v is None for v in items) else tuple(items)  # type: ignore[arg-type]
