"""Sweep outputs: ``runs.csv`` (rewritten atomically as batches complete) and ``summary.json``.

Rows are keyed by their swept values and seed, written as text
(:func:`value_text`), so ``--resume`` matches them exactly.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .outputs import OutputError, write_text

__all__ = ["value_text", "columns", "write_runs_csv", "read_runs_csv", "summary", "STATS"]

STATS = ("mean", "std", "min", "p50", "p95", "max")


def value_text(value) -> str:
    """A swept value as written in runs.csv: numbers as TOML writes them, strings bare."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        from ..spec.points import _value

        return _value(value)
    return str(value)


def columns(keys: tuple[str, ...], metrics: tuple[str, ...], compare: bool) -> list[str]:
    return [*keys, "seed", "status", *metrics, *(["dobc_improvement"] if compare else []), "wall_time_s"]


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def write_runs_csv(path: Path, header: list[str], rows: list[dict]) -> None:
    """``rows`` (dicts by column) as CSV, atomically: a reader sees complete rows only."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(row.get(column)) for column in header])
    write_text(Path(path), buffer.getvalue())


def read_runs_csv(path: Path) -> tuple[list[str], list[dict]]:
    """Header and rows (strings) of a runs.csv."""
    try:
        with open(path, newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader, [])
            return header, [dict(zip(header, line)) for line in reader if len(line) == len(header)]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise OutputError(f"{path}: cannot read ({error})") from None


def _number(text) -> float | None:
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _stats(values: list[float]) -> dict:
    if not values:
        return {"count": 0, **{k: None for k in STATS}}
    a = np.asarray(values, dtype=float)
    return {
        "count": int(a.size), "mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
        "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
    }


def summary(rows: list[dict], keys: tuple[str, ...], metrics: list[str]) -> dict:
    """``mean, std, min, p50, p95, max`` per metric over the ``ok`` runs, overall and per value of each swept key."""

    def block(selected: list[dict]) -> dict:
        ok = [r for r in selected if r.get("status") == "ok"]
        return {
            "runs": len(selected),
            "failed": len(selected) - len(ok),
            "metrics": {m: _stats([v for v in (_number(r.get(m)) for r in ok) if v is not None]) for m in metrics},
        }

    out = {"overall": block(rows), "by": {}}
    for key in keys:
        values = list(dict.fromkeys(str(r.get(key)) for r in rows))
        out["by"][key] = {v: block([r for r in rows if str(r.get(key)) == v]) for v in values}
    return out


