"""The report of ``twin paper``: Tables 3 and 4, Figures 3 and 4, and what differs, from recordings.

Every number in the tables is read from the MCAP files in the folder (through
``twin.recording.reader`` and ``twin.analysis.replay``, the same code as ``twin replay``); the
section on what differs from the paper adds the geometric checks of ``twin.paper.facts``.
"""

from __future__ import annotations

import os
import platform
import shutil
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from planner.obstacles import Sphere
from twin.analysis.replay import Figures, figures
from twin.errors import InputError
from twin.paper import facts as paper_facts
from twin.paper.experiments import PLAN_CASES, PLANNERS, RUN_SCENARIOS, case_of
from twin.recording.reader import Recording, load

# The paper's Table 3: (combination states, planning time ms, path cost).
PAPER_TABLE3 = {
    ("free", "mdp"): (3, 64, 7500),
    ("free", "hmdp"): (3, 64, 7500),
    ("obstacle", "mdp"): (5, 92, 8943),
    ("obstacle", "hmdp"): (4, 65, 7515),
}
# The paper's Table 4: (obstacle, actual position mm, error mm).
PAPER_TABLE4 = (
    (False, (-1849, 3200, 751), 1.4),
    (False, (-1851, 3202, 749), 2.4),
    (True, (-1853, 3200, 746), 5.0),
    (True, (-1854, 3198, 754), 6.0),
)


@dataclass(frozen=True)
class PlanRow:
    planner: str
    figures: Figures
    metadata: dict[str, Any]

    @property
    def summary(self) -> dict[str, Any]:
        """``twin plan --json``'s object, stored in the recording's metadata."""
        return dict(self.metadata.get("plan_summary") or {})

    @property
    def feasible(self) -> bool:
        return bool(self.summary.get("feasible"))

    @property
    def reason(self) -> str:
        return str(self.summary.get("reason") or "no path")

    @property
    def combination_states(self) -> int | None:
        """Distinct combined joint moves (§4.2's "combination actions") used along the path."""
        if not self.feasible:
            return None
        path = np.asarray(self.metadata.get("grid_path_deg") or [], dtype=float)
        moves = np.sign(np.round(np.diff(path, axis=0), 6)) if len(path) > 1 else np.zeros((0, 3))
        return len({tuple(m) for m in moves.astype(int)})

    @property
    def route_clusters(self) -> int | None:
        """HMDP: the clusters on the chosen route (its cluster sequence)."""
        if not self.feasible or self.planner != "hmdp":
            return None
        return len(self.summary.get("cluster_sequence") or [])


def _load_all(out: Path) -> tuple[dict[tuple[str, str], PlanRow], list[tuple[str, str, Figures]]]:
    logs = sorted(out.glob("*.mcap"))
    if not logs:
        raise InputError(f"{out}: no .mcap recordings (run `twin paper --out {out}` first)")
    plans: dict[tuple[str, str], PlanRow] = {}
    runs: list[tuple[str, str, Figures]] = []
    for log in logs:
        kind, key, tag = case_of(log)
        rec: Recording = load(log)
        if kind == "plan":
            plans[(key, tag)] = PlanRow(tag, figures(rec), rec.metadata)
        else:
            runs.append((key, tag, figures(rec)))
    order = [f"{key}-{d}" for d in ("sim", "modbus") for key, *_ in RUN_SCENARIOS]
    runs.sort(key=lambda r: (order.index(r[0]) if r[0] in order else len(order), int(r[1])))
    return plans, runs


def _ms(seconds: float | None) -> str:
    return "—" if seconds is None else f"{seconds * 1000:.1f}"


def _mm(value: float | None, digits: int = 0) -> str:
    return "—" if value is None else f"{value:,.{digits}f}"


def _count(value: Any) -> str:
    return "—" if value is None else f"{int(value):,}"


def _xyz(v: np.ndarray | None) -> str:
    return "—" if v is None else "(" + ", ".join(f"{x:.1f}" for x in v) + ")"


def _reduction(base: float | None, new: float | None) -> str:
    if base in (None, 0) or new is None:
        return "—"
    return f"{100.0 * (base - new) / base:.1f}%"


PLANNER_NAMES = {"mdp": "MDP, sweeps", "mdp-label": "MDP, label-setting", "hmdp": "HMDP"}
TABLE3_NOTE = (
    "MDP, sweeps: the flat model solved by value-iteration sweeps over the whole grid (the"
    " paper's way). MDP, label-setting: the same flat model on the same full-grid map solved by"
    " label-setting (Dijkstra's order, in C), the solver the HMDP uses on its levels. The HMDP's"
    " gain over the first mixes the hierarchy's effect with the solver's; over the second it is"
    " the hierarchy's alone."
)


def table3(plans: dict[tuple[str, str], PlanRow]) -> list[str]:
    lines = [
        "| experiment | planner | combination states | reduction | planning time (ms) | "
        "reduction | path cost (mm) | reduction | × grid optimum | states evaluated | "
        "route clusters | paper: states / ms / cost |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case in PLAN_CASES:
        mdp, label, hmdp, optimum = (plans.get((case.key, p)) for p in PLANNERS)
        if mdp is None or hmdp is None:
            continue
        best = optimum.figures.path_cost_mm if optimum and optimum.feasible else None
        for row in (r for r in (mdp, label, hmdp) if r is not None):
            name = PLANNER_NAMES[row.planner]
            paper = PAPER_TABLE3.get((case.paper_row, row.planner)) if case.paper_row else None
            paper_cell = "—" if paper is None else f"{paper[0]} / {paper[1]} / {paper[2]:,}"
            if not row.feasible:
                lines.append(
                    f"| {case.label} | {name} | no path | | "
                    f"{_ms(row.figures.planning_time_s)} | | — ({row.reason}) | | | "
                    f"{_count(row.summary.get('states'))} | | {paper_cell} |"
                )
                continue
            cost = row.figures.path_cost_mm
            if row is mdp:
                states_cut = time_cut = cost_cut = "—"
            else:
                states_cut = _reduction(mdp.combination_states, hmdp.combination_states)
                time_cut = _reduction(mdp.figures.planning_time_s, hmdp.figures.planning_time_s)
                cost_cut = _reduction(mdp.figures.path_cost_mm, cost)
            ratio = "—" if best is None or cost is None else f"{cost / best:.3f}"
            lines.append(
                f"| {case.label} | {name} | {row.combination_states} | "
                f"{states_cut} | {_ms(row.figures.planning_time_s)} | {time_cut} | "
                f"{_mm(cost)} | {cost_cut} | {ratio} | {_count(row.summary.get('states'))} | "
                f"{_count(row.route_clusters)} | {paper_cell} |"
            )
        if optimum is not None and optimum.feasible:
            lines.append(
                f"| {case.label} | grid optimum (Dijkstra) | {optimum.combination_states} | | "
                f"{_ms(optimum.figures.planning_time_s)} | | "
                f"{_mm(optimum.figures.path_cost_mm)} | | 1.000 | "
                f"{_count(optimum.summary.get('states'))} | | |"
            )
    return lines


def table4(runs: list[tuple[str, str, Figures]]) -> list[str]:
    labels = {
        f"{key}-{driver}": (label, driver)
        for key, _, _, label, _ in RUN_SCENARIOS
        for driver in ("sim", "modbus")
    }
    lines = [
        "| # | case | driver | seed | initial position (mm) | target position (mm) | "
        "actual position (mm) | error (mm) | requirement | met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n, (key, seed, f) in enumerate(runs, start=1):
        label, driver = labels.get(key, (key, f.driver or "?"))
        met = "—" if f.met is None else ("meets" if f.met else "**fails**")
        if f.stopped:
            met = f"stopped: {f.stopped}"
        lines.append(
            f"| {n} | {label} | {driver} | {seed} | {_xyz(f.start_mm)} | {_xyz(f.target_mm)} | "
            f"{_xyz(f.final_position_mm)} | {_mm(f.final_error_mm, 2)} | "
            f"≤ {f.requirement_mm:g} | {met} |"
        )
    lines += ["", "The paper's Table 4 (hardware):", ""]
    lines += ["| # | obstacle | actual position (mm) | error (mm) |", "|---|---|---|---|"]
    for n, (obstacle, actual, error) in enumerate(PAPER_TABLE4, start=1):
        lines.append(f"| {n} | {'yes' if obstacle else 'no'} | {actual} | {error:g} |")
    return lines


def _figure(out: Path, logs: list[Path], name: str) -> str | None:
    from twin.analysis.plot import trajectory_3d

    recordings = [load(p) for p in logs if p.exists()]
    if not recordings:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        shutil.move(str(trajectory_3d(recordings, Path(tmp))), out / name)
    return name


def differences(plans: dict[tuple[str, str], PlanRow]) -> list[str]:
    from twin.model.scenario import load_scenario

    scenario = load_scenario("paper-sphere", check_collisions=False)
    sphere = next(o for o in scenario.obstacles if isinstance(o, Sphere))
    robot, margin = scenario.robot, scenario.margin_mm
    ee = paper_facts.end_effector_closest(robot, sphere, margin)
    arm = paper_facts.upper_arm_on_axis(robot, sphere, margin)
    direct = paper_facts.table2_reachability(scenario.start_deg, scenario.goal_deg, "direct")
    mirrored = paper_facts.table2_reachability(scenario.start_deg, scenario.goal_deg, "mirrored")
    lengths = paper_facts.reference_path_lengths(robot, scenario.start_deg, scenario.goal_deg)
    free, sphere_ee = plans.get(("free", "mdp")), plans.get(("sphere-ee", "mdp"))
    body = plans.get(("sphere-body", "hmdp"))
    optimum = plans.get(("free", "astar"))
    same = (
        free is not None
        and sphere_ee is not None
        and free.metadata.get("grid_path_deg") == sphere_ee.metadata.get("grid_path_deg")
    )
    blocked_reason = body.reason if body is not None else "not recorded"
    lines = [
        "- **The obstacle under the paper's end-effector model changes nothing.** Over all "
        f"{ee.states:,} grid states point A comes no closer than {ee.closest_mm:.0f} mm to the "
        f"sphere's centre; with the margin the sphere reaches {ee.inflated_radius_mm:.0f} mm, so "
        f"{ee.colliding_states} states collide. The flat MDP's path with the sphere is "
        + ("identical to" if same else "**not** identical to")
        + " the free one (recordings `plan_sphere-ee_mdp.mcap` and `plan_free_mdp.mcap`); the "
        "HMDP's can differ only because its clusters are refined near the obstacle's space. "
        "Executed on the arm, that path is refused by the whole-arm guard (Table 4's "
        "end-effector-model rows): the forearm enters the sphere's margin.",
        "- **Under the whole-arm model the paper's obstacle case has no collision-free path.** At "
        f"θ2 = 90° the upper arm lies on the base's z axis, {arm.axis_distance_mm:.0f} mm from the "
        f"sphere's centre; sphere radius + margin + arm radius is {arm.required_mm:.0f} mm, and θ2 "
        "must pass 90° to get from 150° to 30°. The planners say so: "
        f"“{blocked_reason}”. So the paper's obstacle rows cannot be reproduced as printed; "
        "the `detour-sphere` and `pallet` rows show MDP against HMDP where an obstacle forces "
        "a detour.",
        "- **Action set.** Table 2's seven moves all turn joint 1 counterclockwise. If "
        "counterclockwise is +θ for every joint, no sequence of them reaches the target "
        f"(checked: reachable = {direct.reachable}); with joint 2's sense mirrored the diagonal "
        f"(+1, −1, +1) is move 1 and the target is {mirrored.steps} moves away "
        f"(reachable = {mirrored.reachable}). The tables here use the 26 combined moves (each "
        "joint −1, 0 or +1 step); `twin plan --actions table2` uses Table 2 with joint 2 "
        "mirrored.",
        "- **Path cost** here is the end effector's path length in mm (the sum of its chords "
        "between grid states), which is what the MDP's step cost minimises. For reference, the "
        f"joint-space diagonal moves point A {lengths.joint_diagonal_mm:,.0f} mm, the straight "
        f"line is {lengths.straight_line_mm:,.0f} mm, and the grid optimum is "
        f"{_mm(optimum.figures.path_cost_mm) if optimum else '—'} mm. The paper's 7,500 matches "
        "none of them; its unit and definition are not given.",
        "- **Combination states.** For the HMDP, the number of clusters on the chosen route (its "
        "cluster sequence); for the flat planners, the number of path segments held on one "
        "combined move. The paper does not define the term.",
        f"- **The machine.** Planning times are wall-clock on {_machine()}, at "
        f"{_resolution(plans)}° resolution, one fresh process per plan (cold: nothing cached). "
        "The paper's 64–92 ms were measured on unknown hardware at an unknown resolution.",
        "- **Table 4.** The paper's errors come from its hardware; ours from the PyBullet arm "
        "(position motors, gravity, seeded servo lag and noise) and from the servo emulator over "
        "Modbus TCP on loopback. The bounds are the paper's: 3 mm without obstacles, 6 mm with.",
    ]
    return lines


def _resolution(plans: dict[tuple[str, str], PlanRow]) -> str:
    values = {float(row.metadata.get("resolution_deg", 0.0)) for row in plans.values()}
    return "/".join(f"{v:g}" for v in sorted(values))


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def build(out: Path) -> Path:
    """Write ``out/report.md`` and its figures from the recordings in ``out``; returns its path."""
    plans, runs = _load_all(out)
    free_runs = [*sorted(out.glob("run_free-sim_*.mcap"))[:1], out / "plan_free_hmdp.mcap"]
    obstacle_runs = [
        *sorted(out.glob("run_detour-sim_*.mcap"))[:1],
        out / "plan_detour_hmdp.mcap",
        out / "plan_detour_mdp.mcap",
    ]
    fig3 = _figure(out, free_runs, "figure3_free.png")
    fig4 = _figure(out, obstacle_runs, "figure4_obstacle.png")
    lines = [
        "# The paper's experiments, reproduced",
        "",
        f"Generated by `twin paper` on {datetime.now(UTC):%Y-%m-%d %H:%M} UTC from the "
        f"{len(plans) + len(runs)} recordings in this folder; `twin replay FILE` recomputes "
        "any row.",
        "",
        "## Table 3: MDP against HMDP",
        "",
        *table3(plans),
        "",
        TABLE3_NOTE,
        "",
        "## Table 4: target against actual position",
        "",
        *table4(runs),
        "",
        "## Figures 3 and 4: end-effector trajectories",
        "",
    ]
    if fig3:
        lines += [f"![Figure 3: without obstacles]({fig3})", ""]
    if fig4:
        lines += [f"![Figure 4: with an obstacle that forces a detour]({fig4})", ""]
    lines += ["## What differs from the paper, and why", "", *differences(plans), ""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report
