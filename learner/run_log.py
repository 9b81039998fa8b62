"""A run's figure logs: CSV files of one row per logged step (``metrics.csv``, ``validation.csv``)
and the flattening of a source's nested stats into named figures."""
from __future__ import annotations

import csv
import math
from pathlib import Path


class CsvLog:
    """Rows of figures in a CSV; columns fixed by the first row. On resume, rows after the resumed
    step are dropped so the file matches the restored run."""

    def __init__(self, path: Path, resume_step: int | None):
        self.path = path
        self.columns: list[str] | None = None
        if path.exists() and resume_step is not None:
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))
            if rows:
                self.columns = list(rows[0])
                kept = [r for r in rows if int(r["step"]) <= resume_step]
                self._write(kept, mode="w")

    def _write(self, rows: list[dict], mode: str) -> None:
        with self.path.open(mode, newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
            if mode == "w":
                writer.writeheader()
            writer.writerows(rows)

    def append(self, step: int, figures: dict) -> None:
        row = {"step": step, **figures}
        if self.columns is None:
            self.columns = list(row)
            self._write([row], mode="w")
        else:
            self._write([row], mode="a")


def numeric_figures(stats: dict, prefix: str = "buffer/") -> dict[str, float]:
    """The finite numbers (booleans as 0/1) of a nested stats dict, flattened to "buffer/a/b" keys."""
    out = {}
    for key, value in stats.items():
        if isinstance(value, bool):
            value = float(value)
        if isinstance(value, (int, float)) and math.isfinite(value):
            out[f"{prefix}{key}"] = float(value)
        elif isinstance(value, dict):
            out.update(numeric_figures(value, f"{prefix}{key}/"))
    return out
