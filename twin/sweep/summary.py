"""The sweep's summary: per-parameter distributions, the failure list and PNG plots."""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twin.jsonable import to_jsonable
from twin.sweep.engine import is_failure

MAX_LEVELS = 12  # a parameter with more distinct values is summarised in bins
METRICS = ("final_error_mm", "path_cost_mm", "planning_time_s", "min_clearance_mm")


def _stats(values: Sequence[float | None]) -> dict[str, float | int] | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return None
    return {
        "n": len(v),
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
    }


def _levels(rows: list[dict[str, Any]], key: str) -> list[tuple[str, list[dict[str, Any]]]]:
    values = [r.get(key) for r in rows]
    distinct = sorted({v for v in values if v is not None}, key=lambda v: (str(type(v)), v))
    numeric = all(isinstance(v, (int, float)) for v in distinct)
    if len(distinct) <= MAX_LEVELS or not numeric:
        return [(str(d), [r for r in rows if r.get(key) == d]) for d in distinct]
    edges = np.linspace(min(distinct), max(distinct), 6)
    out = []
    for lo, hi in itertools.pairwise(edges):
        last = hi == edges[-1]
        group = [r for r in rows if lo <= r[key] < hi or (last and r[key] == hi)]
        out.append((f"[{lo:g}, {hi:g}{']' if last else ')'}", group))
    return out


def summarize(rows: list[dict[str, Any]], param_keys: Sequence[str]) -> dict[str, Any]:
    """Counts, metric distributions overall and per parameter value, and every failure."""
    per_param = {}
    for key in param_keys:
        levels = _levels(rows, key)
        if len(levels) < 2:
            continue
        per_param[key] = {
            label: {
                "runs": len(group),
                "failures": sum(is_failure(r) for r in group),
                "feasible": sum(r.get("feasible") is True for r in group),
                **{m: _stats([r.get(m) for r in group]) for m in METRICS},
            }
            for label, group in levels
        }
    failures = [
        {
            "run_id": r["run_id"],
            "index": r["index"],
            "params": {k: r.get(k) for k in param_keys},
            "why": r.get("error") or r.get("stopped"),
            "log": r.get("log"),
        }
        for r in sorted(rows, key=lambda r: r["index"])
        if is_failure(r)
    ]
    return {
        "runs": len(rows),
        "feasible": sum(r.get("feasible") is True for r in rows),
        "no_path": sum(r.get("feasible") is False for r in rows),
        "failures": len(failures),
        "overall": {m: _stats([r.get(m) for r in rows]) for m in METRICS},
        "per_parameter": per_param,
        "failure_list": failures,
    }


def write_summary(
    rows: list[dict[str, Any]], param_keys: Sequence[str], varied: Sequence[str], out_dir: Path
) -> tuple[dict[str, Any], list[Path]]:
    """``summary.json`` and the plots in ``out_dir``; returns the summary and the PNG paths."""
    summary = summarize(rows, param_keys)
    figures = plot_summary(rows, varied, out_dir)
    summary["figures"] = [str(p) for p in figures]
    (out_dir / "summary.json").write_text(
        json.dumps(to_jsonable(summary), indent=2, allow_nan=False) + "\n"
    )
    return summary, figures


def plot_summary(rows: list[dict[str, Any]], varied: Sequence[str], out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.get("final_error_mm") is not None]
    figures = []

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter([r.get("servo_noise_deg") or 0.0 for r in ok], [r["final_error_mm"] for r in ok])
    ax.set(xlabel="servo noise (deg, std. dev.)", ylabel="final error (mm)")
    ax.set_title(f"final error against servo noise ({len(ok)} runs)")
    figures.append(_save(fig, out_dir / "error_vs_noise.png"))

    planned = [r for r in rows if r.get("planning_time_s") is not None]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(
        [r["obstacle_count"] for r in planned], [1000 * r["planning_time_s"] for r in planned]
    )
    ax.set(xlabel="obstacles in the scenario", ylabel="planning time (ms)")
    counts = sorted({r["obstacle_count"] for r in planned})
    if counts:
        ax.set_xticks(counts)
        ax.set_xlim(counts[0] - 0.5, counts[-1] + 0.5)
    ax.set_title(f"planning time against obstacle count ({len(planned)} runs)")
    figures.append(_save(fig, out_dir / "planning_time_vs_obstacles.png"))

    axes = [
        k
        for k in varied
        if len({r.get(k) for r in rows}) > 1
        and all(isinstance(r.get(k), (int, float)) for r in rows)
        and k != "seed"
    ][:2]
    if len(axes) == 2:
        figures.append(_cost_map(plt, rows, axes, out_dir / "path_cost_map.png"))
    return figures


def _cost_map(plt: Any, rows: list[dict[str, Any]], axes: list[str], out: Path) -> Path:
    """Mean path cost over the two varied parameters; a red cross where a run failed."""
    kx, ky = axes
    cells: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault((r[kx], r[ky]), []).append(r)
    fig, ax = plt.subplots(figsize=(7, 5))
    costs = {k: [r["path_cost_mm"] for r in g if r.get("path_cost_mm")] for k, g in cells.items()}
    feasible = [k for k, c in costs.items() if c]
    if feasible:
        points = ax.scatter(
            [k[0] for k in feasible],
            [k[1] for k in feasible],
            c=[np.mean(costs[k]) for k in feasible],
            s=90,
            cmap="viridis",
        )
        fig.colorbar(points, ax=ax, label="path cost (mm), mean over the cell's runs")
    failed = [k for k, g in cells.items() if any(is_failure(r) for r in g)]
    if failed:
        ax.scatter(*zip(*failed, strict=True), marker="x", c="red", s=60)
    ax.set(xlabel=kx, ylabel=ky)
    ax.set_title(
        f"{len(rows)} runs: path cost; red ×: {sum(map(is_failure, rows))} runs failed "
        "(summary.json says why)",
        fontsize=10,
    )
    return _save(fig, out)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
