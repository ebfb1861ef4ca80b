"""The palletizer's digital twin: plan, run on the sim or the drives, record, replay.

``twin`` is the composition root: it imports ``planner`` and ``drivers``; neither imports it.
The library's names (docs/API.md) are importable from here, loaded on first use so that
``import twin`` (and ``twin --help``) stays quick::

    from twin import load_scenario, plan, run, replay, RunOptions
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> the module that defines it
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(
        (
            "LiveOptions",
            "PlanOptions",
            "PoseCheck",
            "ScenarioCheck",
            "check",
            "compare",
            "RunOptions",
            "RunReport",
            "build_trajectory",
            "joint_limits",
            "load_recording",
            "load_scenario",
            "log_plan",
            "make_driver",
            "make_scenario",
            "plan",
            "plan_summary",
            "plot",
            "record_run",
            "replay",
            "replay_live",
            "run",
            "run_plan",
        ),
        "twin.pipeline",
    ),
    **dict.fromkeys(
        (
            "DriverFailure",
            "InputError",
            "NoPathError",
            "RecordingError",
            "SafetyStopError",
            "ScenarioError",
            "TwinError",
        ),
        "twin.errors",
    ),
    "Scenario": "twin.model.scenario",
    "builtin_scenarios": "twin.model.scenario",
    "Figures": "twin.analysis.replay",
    "Comparison": "twin.analysis.compare",
    "Recording": "twin.recording.reader",
    "PlanResult": "planner.problem",
    "logs_dir": "twin.paths",
}
_RENAMED = {"builtin_scenarios": "builtin_names"}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'twin' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), _RENAMED.get(name, name))
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
