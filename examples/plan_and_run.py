"""Plan a scenario with the HMDP and run the plan on the simulated arm (PyBullet).

    python examples/plan_and_run.py [SCENARIO]      # default: detour-sphere

Writes ``run.mcap`` in the current folder: open it in Foxglove, or ``twin replay run.mcap``.
"""

from __future__ import annotations

import sys

import twin


def main(name: str = "detour-sphere") -> int:
    scenario = twin.load_scenario(name)  # a built-in name or a TOML file
    result = twin.plan(scenario, planner="hmdp")
    if not result.feasible:
        print(f"no path: {result.reason}")
        return 3
    print(
        f"{scenario.name}: {result.steps} grid steps, end-effector path "
        f"{result.path_cost_mm:,.0f} mm, planned in {result.planning_time_s * 1e3:.0f} ms"
    )
    report = twin.run_plan(scenario, result, driver="sim", log="run.mcap")
    verdict = "met" if report.met else "NOT met"
    print(
        f"sim: final error {report.final_error_mm:.2f} mm "
        f"(requirement ≤ {report.requirement_mm:g} mm: {verdict}), "
        f"max tracking error {report.max_tracking_error_mm:.2f} mm, recorded to {report.log}"
    )
    return 0 if report.met and report.stopped is None else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
