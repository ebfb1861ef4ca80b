"""The sweep's table: ``results.csv`` grows a row per finished run (the journal a resumed
sweep reads), ``results.parquet`` is written from it when the sweep ends or is interrupted.

CSV cells: empty = null (not computed, or not applicable: the ``error`` column says why),
booleans ``true``/``false``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from twin.errors import InputError

CSV_NAME = "results.csv"
PARQUET_NAME = "results.parquet"


def columns(param_keys: Sequence[str], result_columns: Sequence[str]) -> list[str]:
    return ["run_id", "index", *param_keys, *result_columns]


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class ResultsTable:
    """Appends rows to ``DIR/results.csv``, flushed per row so an interrupt keeps them."""

    def __init__(self, out_dir: Path, header: list[str], *, resume: bool) -> None:
        self.path = out_dir / CSV_NAME
        self.header = header
        self.done_ids: set[str] = set()
        self.check_free(out_dir, resume=resume)
        out_dir.mkdir(parents=True, exist_ok=True)
        if resume and self.path.exists():
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                if reader.fieldnames != header:
                    raise InputError(
                        f"{self.path}: its columns differ from this spec's; "
                        "resume with the spec that started it"
                    )
                self.done_ids = {r["run_id"] for r in reader}
            self._file: TextIO = open(self.path, "a", newline="")  # noqa: SIM115
        else:
            self._file = open(self.path, "w", newline="")  # noqa: SIM115
            csv.writer(self._file).writerow(header)
        self._writer = csv.writer(self._file)

    @staticmethod
    def check_free(out_dir: Path, *, resume: bool) -> None:
        """A table already in ``out_dir`` is only continued with ``resume``."""
        path = out_dir / CSV_NAME
        if path.exists() and not resume:
            raise InputError(
                f"{path}: a sweep table is already there; pass --resume to continue it, "
                "or choose another --out"
            )

    def append(self, row: dict[str, Any]) -> None:
        self._writer.writerow([_cell(row.get(c)) for c in self.header])
        self._file.flush()
        self.done_ids.add(str(row["run_id"]))

    def close(self) -> Path | None:
        """Close the CSV and write ``results.parquet`` from it (None: pyarrow is missing)."""
        self._file.close()
        return write_parquet(self.path)


def write_parquet(csv_path: Path) -> Path | None:
    """``results.parquet`` beside the CSV, typed by pyarrow; None if pyarrow is not installed."""
    try:
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
    except ImportError:
        return None

    table = pacsv.read_csv(
        csv_path,
        convert_options=pacsv.ConvertOptions(
            strings_can_be_null=True, column_types={"run_id": "string"}
        ),
    )
    out = csv_path.with_name(PARQUET_NAME)
    pq.write_table(table, out)
    return out


def read_rows(csv_path: Path) -> list[dict[str, Any]]:
    """The table's rows with numbers, booleans and nulls restored (for the summary)."""
    with open(csv_path, newline="") as f:
        return [
            {k: v if k == "run_id" else _parse(v) for k, v in r.items()} for r in csv.DictReader(f)
        ]


def _parse(text: str) -> Any:
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text
