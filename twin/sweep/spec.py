"""A sweep spec (TOML): a base scenario and run options, plus the variations to run.

```toml
name = "detour-grid"
scenario = "detour-sphere"      # built-in name, or a TOML file (relative to this spec)
sample = "grid"                 # "grid": every combination; "random": `samples` seeded draws
optimum = false                 # also plan Dijkstra on each run's grid for the cost ratio

[base]                          # run options every run shares (twin run's, in their units)
resolution_deg = 1.0
servo_noise_deg = 0.01

[vary]                          # a list of values, or a range {min, max, steps} (grid)
seed = [0, 1, 2, 3]             #   or {min, max} (random: uniform)
# scenario = ["detour-sphere", "pallet"]   # cells: a list of scenarios
"obstacles.sphere.center_x_mm" = { min = 700, max = 1100, steps = 5 }
```

Run options: ``planner``, ``collision``, ``driver`` (sim, or modbus on an emulator), ``seed``,
``rate_hz``, ``servo_noise_deg``, ``servo_lag_ms``, ``resolution_deg``. Scenario fields:
``margin_mm`` and ``obstacles.<name>.<field>`` with field ``center_x_mm``/``center_y_mm``/
``center_z_mm``, ``radius_mm``, ``size_x_mm``/``size_y_mm``/``size_z_mm``, ``height_mm`` or
``enabled``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import InputError

Value = float | int | str | bool
OPTION_KEYS = {
    "planner": str,
    "collision": str,
    "driver": str,
    "seed": int,
    "rate_hz": float,
    "servo_noise_deg": float,
    "servo_lag_ms": float,
    "resolution_deg": float,
}
OBSTACLE_FIELDS = {
    "center_x_mm": ("center_mm", 0),
    "center_y_mm": ("center_mm", 1),
    "center_z_mm": ("center_mm", 2),
    "size_x_mm": ("size_mm", 0),
    "size_y_mm": ("size_mm", 1),
    "size_z_mm": ("size_mm", 2),
    "radius_mm": ("radius_mm", None),
    "height_mm": ("height_mm", None),
    "enabled": ("enabled", None),
}
DRIVERS = ("sim", "modbus")  # modbus: the servo emulator, one per run (twin.sweep.worker)
SPEC_KEYS = {"name", "scenario", "sample", "samples", "sample_seed", "optimum", "base", "vary"}
MAX_RUNS = 100_000


@dataclass(frozen=True)
class RunJob:
    """One run of a sweep: its parameters (fixed and varied) and where it records."""

    index: int
    run_id: str  # a hash of the parameters: the same run has the same id in every sweep
    scenario: str
    params: dict[str, Value]
    log_path: Path
    optimum: bool = False


@dataclass(frozen=True)
class SweepSpec:
    name: str
    path: Path
    scenario: str
    sample: str
    base: dict[str, Value]
    vary: dict[str, list[Value] | dict[str, float]]
    samples: int = 0
    sample_seed: int = 0
    optimum: bool = False

    @property
    def varied(self) -> list[str]:
        return list(self.vary)

    @property
    def param_keys(self) -> list[str]:
        """The table's parameter columns: the base's, then the varied ones."""
        return [*(k for k in self.base if k not in self.vary), *self.vary]


def load_spec(path: Path | str) -> SweepSpec:
    """Read and check a sweep spec; InputError naming the file and the field otherwise."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the sweep spec: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - SPEC_KEYS)
    if unknown:
        raise InputError(f"{path}: unknown field {unknown[0]!r} (allowed: {sorted(SPEC_KEYS)})")
    scenario = data.get("scenario")
    if not isinstance(scenario, str):
        raise InputError(f"{path}: scenario: give a built-in scenario name or a TOML file")
    scenario = _scenario_source(path, scenario)
    sample = data.get("sample", "grid")
    if sample not in ("grid", "random"):
        raise InputError(f"{path}: sample: {sample!r} is neither 'grid' nor 'random'")
    samples = data.get("samples", 0)
    if sample == "random" and (not isinstance(samples, int) or not 1 <= samples <= MAX_RUNS):
        raise InputError(f"{path}: samples: random sampling needs an integer in [1, {MAX_RUNS}]")
    base = data.get("base", {})
    vary = _flatten(data.get("vary", {}))
    for key, value in base.items():
        _check_key(path, f"base.{key}", key)
        if isinstance(value, (dict, list)):
            raise InputError(f"{path}: base.{key}: one value (put variations under [vary])")
        _check_choice(path, f"base.{key}", key, [value])
    for key, value in vary.items():
        if key == "scenario":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise InputError(f"{path}: vary.scenario: give a list of scenario names or files")
            vary[key] = [_scenario_source(path, v) for v in value]
            continue
        _check_key(path, f"vary.{key}", key)
        _check_variation(path, key, value, sample)
        if isinstance(value, list):
            _check_choice(path, f"vary.{key}", key, value)
    spec = SweepSpec(
        name=str(data.get("name", path.stem)),
        path=path,
        scenario=scenario,
        sample=sample,
        base=dict(base),
        vary=vary,
        samples=int(samples),
        sample_seed=int(data.get("sample_seed", 0)),
        optimum=bool(data.get("optimum", False)),
    )
    count = run_count(spec)
    if count > MAX_RUNS:
        raise InputError(f"{path}: {count} runs; at most {MAX_RUNS} per sweep")
    return spec


def _scenario_source(spec_path: Path, name: str) -> str:
    """A built-in name as it is; a TOML file relative to the spec made absolute."""
    local = spec_path.parent / name
    return str(local.resolve()) if local.suffix == ".toml" and local.is_file() else name


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables to dotted keys; a table with ``min``/``max`` is a range (a leaf)."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and not {"min", "max"} & set(value):
            out.update(_flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _check_key(path: Path, where: str, key: str) -> None:
    if key in OPTION_KEYS or key == "margin_mm":
        return
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "obstacles" and parts[2] in OBSTACLE_FIELDS:
        return
    raise InputError(
        f"{path}: {where}: unknown parameter (run options {sorted(OPTION_KEYS)}, margin_mm, "
        f"or obstacles.<name>.<{'|'.join(OBSTACLE_FIELDS)}>)"
    )


def _check_choice(path: Path, where: str, key: str, values: list[Any]) -> None:
    from twin.pipeline import PLANNERS

    allowed = {"planner": PLANNERS, "collision": ("body", "ee"), "driver": DRIVERS}.get(key)
    for value in values:
        if allowed is not None and value not in allowed:
            raise InputError(f"{path}: {where}: {value!r} is not one of {list(allowed)}")
        if allowed is None and not isinstance(value, (int, float)):
            raise InputError(f"{path}: {where}: {value!r} is not a number")


def _check_variation(path: Path, key: str, value: Any, sample: str) -> None:
    where = f"{path}: vary.{key}"
    if isinstance(value, list):
        if not value:
            raise InputError(f"{where}: an empty list")
        return
    if not isinstance(value, dict):
        raise InputError(f"{where}: give a list of values or a range {{min, max, steps}}")
    lo, hi = value.get("min"), value.get("max")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (lo, hi)):
        raise InputError(f"{where}: min and max must be numbers")
    if lo > hi:
        raise InputError(f"{where}: min {lo} is above max {hi}")
    steps = value.get("steps")
    if sample == "grid" and (not isinstance(steps, int) or steps < 1):
        raise InputError(f"{where}: a grid range needs steps (an integer ≥ 1)")
    extra = set(value) - {"min", "max", "steps"}
    if extra:
        raise InputError(f"{where}: unknown range field {sorted(extra)[0]!r}")


def run_count(spec: SweepSpec) -> int:
    if spec.sample == "random":
        return spec.samples
    sizes = [len(v) if isinstance(v, list) else int(v["steps"]) for v in spec.vary.values()]
    return int(np.prod(sizes)) if sizes else 1


def grid_values(variation: list[Value] | dict[str, float]) -> list[Value]:
    if isinstance(variation, list):
        return list(variation)
    lo, hi, steps = variation["min"], variation["max"], int(variation["steps"])
    values = np.linspace(lo, hi, steps) if steps > 1 else np.array([lo])
    return [round(float(v), 9) for v in values]


def expand(spec: SweepSpec, out_dir: Path) -> list[RunJob]:
    """Every run of the sweep, in a fixed order (the same spec gives the same jobs)."""
    keys = spec.varied
    if spec.sample == "grid":
        combos = list(itertools.product(*(grid_values(spec.vary[k]) for k in keys)))
    else:
        rng = np.random.default_rng(spec.sample_seed)
        combos = [tuple(_draw(rng, spec.vary[k]) for k in keys) for _ in range(spec.samples)]
    jobs = []
    for index, combo in enumerate(combos):
        params = {**spec.base, **dict(zip(keys, combo, strict=True))}
        scenario = str(params.pop("scenario", spec.scenario))
        run_id = run_key(scenario, params, spec.optimum)
        if "scenario" in spec.vary:
            params = {"scenario": scenario, **params}
        log = out_dir / "runs" / f"{index:05d}_{run_id}.mcap"
        jobs.append(RunJob(index, run_id, scenario, params, log, spec.optimum))
    return jobs


def _draw(rng: np.random.Generator, variation: list[Value] | dict[str, float]) -> Value:
    if isinstance(variation, list):
        return variation[int(rng.integers(len(variation)))]
    return round(float(rng.uniform(variation["min"], variation["max"])), 6)


def run_key(scenario: str, params: dict[str, Value], optimum: bool) -> str:
    text = json.dumps(
        {"scenario": Path(scenario).name, "params": params, "optimum": optimum}, sort_keys=True
    )
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def apply_scenario_params(scenario: Any, params: dict[str, Value]) -> Any:
    """The scenario with the run's ``margin_mm`` and ``obstacles.*`` values applied."""
    obstacles = {ob.name: ob for ob in scenario.obstacles}
    enabled = dict.fromkeys(obstacles, True)
    for key, value in params.items():
        if not key.startswith("obstacles."):
            continue
        _, name, field = key.split(".")
        if name not in obstacles:
            raise InputError(
                f"{key}: the scenario {scenario.name!r} has no obstacle {name!r} "
                f"(it has {sorted(obstacles) or 'none'})"
            )
        attr, axis = OBSTACLE_FIELDS[field]
        if attr == "enabled":
            enabled[name] = bool(value)
            continue
        ob = obstacles[name]
        if not hasattr(ob, attr):
            raise InputError(f"{key}: a {type(ob).__name__.lower()} has no {attr}")
        if axis is None:
            obstacles[name] = dataclasses.replace(ob, **{attr: float(value)})
        else:
            vec = list(getattr(ob, attr))
            vec[axis] = float(value)
            obstacles[name] = dataclasses.replace(ob, **{attr: tuple(vec)})
    kept = tuple(ob for name, ob in obstacles.items() if enabled[name])
    margin = float(params.get("margin_mm", scenario.margin_mm))
    return dataclasses.replace(scenario, obstacles=kept, margin_mm=margin)


def run_options(params: dict[str, Value], **fields: Any) -> Any:
    """The ``RunOptions`` of a run: its run-option parameters, typed, and ``fields`` (where the
    drives are, for a modbus run)."""
    from twin.pipeline import RunOptions

    typed = {k: OPTION_KEYS[k](v) for k, v in params.items() if k in OPTION_KEYS}
    return RunOptions(**typed, **fields)
