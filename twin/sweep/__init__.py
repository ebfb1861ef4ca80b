"""Sweeps: many variations of a scenario, each run as ``twin run`` runs it, on Ray or a pool.

``load_spec`` reads a spec (``twin.sweep.spec``), ``run_sweep`` runs it into ``DIR/results.csv``
and ``DIR/results.parquet`` (``twin.sweep.engine``), ``write_summary`` adds ``summary.json``
and the plots (``twin.sweep.summary``).
"""

from twin.sweep.engine import SweepOutcome, run_sweep
from twin.sweep.spec import SweepSpec, expand, load_spec
from twin.sweep.summary import write_summary
from twin.sweep.worker import run_one

__all__ = [
    "SweepOutcome",
    "SweepSpec",
    "expand",
    "load_spec",
    "run_one",
    "run_sweep",
    "write_summary",
]
