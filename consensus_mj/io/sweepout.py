"""Sweep files: ``runs.csv`` (typed rows, rewritten atomically) and the statistics of ``summary.json``.

``runs.csv`` has the columns :func:`columns`: the swept keys, ``seed``,
``status``, ``proven`` (``yes``, or ``no`` for a point run with
``--allow-unproven``), the metrics (:data:`~consensus_mj.sim.sweep.METRICS`),
``dobc_improvement`` with ``--compare``, ``wall_time_share_s``. Metrics are written
with :data:`METRIC_DIGITS` significant digits, wall times with
:data:`WALL_DIGITS`; an undefined value is an empty cell. :func:`as_written`
rounds a row the same way, so rows kept in memory and rows read back by
``--resume`` are equal.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..core.enums import RunStatus
from ..core.errors import BadInput
from ..sim.sweep import BODY_METRICS, METRICS, SweepRow
from .outputs import write_text

__all__ = ["STATS", "METRIC_DIGITS", "WALL_DIGITS", "RESULT_STATUSES", "columns", "metric_columns", "as_written",
           "format_runs_csv", "format_runs_row", "runs_csv_header", "write_runs_csv", "read_runs_csv", "read_sweep_rows", "summary",
           "window_summary", "window_line", "ADDED_0_4"]

STATS = ("mean", "std", "min", "p50", "p95", "max")
METRIC_DIGITS = 12  # significant digits of a metric in runs.csv
WALL_DIGITS = 4  # of a wall time
# The statuses a finished run can have (an interrupted run is never a row).
RESULT_STATUSES = (RunStatus.OK, RunStatus.DIVERGED, RunStatus.ERROR)


def metric_columns(compare: bool) -> list[str]:
    """The metric columns of a sweep (those ``summary.json`` gives statistics of)."""
    return [*METRICS, *(["dobc_improvement"] if compare else [])]


def columns(keys: Sequence[str], compare: bool) -> list[str]:
    """The header of ``runs.csv``: swept keys, ``seed``, ``status``, ``proven``, metrics, ``wall_time_share_s``."""
    return [*keys, "seed", "status", "proven", *metric_columns(compare), "wall_time_share_s"]


# Columns added in 0.4: a runs.csv written before has none of them (its rows read back as proven, without them).
ADDED_0_4 = ("proven", "rms_after_settling", *BODY_METRICS)


def _rounded(value: float | None, digits: int) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(f"{value:.{digits}g}")


def as_written(row: SweepRow) -> SweepRow:
    """``row`` with its numbers rounded as ``runs.csv`` writes them (non-finite values become None)."""
    def metric(name: str) -> float | None:
        return _rounded(row.metric(name), METRIC_DIGITS)

    wall = _rounded(row.wall_time_share_s, WALL_DIGITS)
    numbers: dict[str, Any] = {name: metric(name) for name in (*METRICS, "dobc_improvement")}
    return replace(row, **numbers, wall_time_share_s=0.0 if wall is None else wall)


def _cell(value: float | None, digits: int) -> str:
    rounded = _rounded(value, digits)
    return "" if rounded is None else repr(rounded)


def _csv_line(cells: Sequence[str]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    return buffer.getvalue()


def runs_csv_header(keys: Sequence[str], *, compare: bool) -> str:
    """The first line of ``runs.csv`` (with its newline)."""
    return _csv_line(columns(keys, compare))


def format_runs_row(row: SweepRow, *, compare: bool) -> str:
    """One row's line of ``runs.csv`` (with its newline)."""
    cells = [*row.values, str(row.seed), row.status.value, "yes" if row.proven else "no"]
    cells += [_cell(row.metric(name), METRIC_DIGITS) for name in metric_columns(compare)]
    cells.append(_cell(row.wall_time_share_s, WALL_DIGITS))
    return _csv_line(cells)


def format_runs_csv(keys: Sequence[str], rows: Sequence[SweepRow], *, compare: bool) -> str:
    """The text of ``runs.csv`` for ``rows`` (in the given order)."""
    return runs_csv_header(keys, compare=compare) + "".join(format_runs_row(row, compare=compare) for row in rows)


def write_runs_csv(path: Path, keys: Sequence[str], rows: Sequence[SweepRow], *, compare: bool) -> None:
    """Write ``runs.csv`` atomically: a reader sees complete rows only.

    Raises
    ------
    WriteFault
        One line naming the file.
    """
    write_text(Path(path), format_runs_csv(keys, rows, compare=compare))


def read_runs_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """Header and rows (cells as text, by column) of a ``runs.csv``; rows of another length are skipped.

    Raises
    ------
    BadInput
        The file cannot be read or is not CSV (one line naming it).
    """
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            header = next(reader, [])
            return header, [dict(zip(header, line)) for line in reader if len(line) == len(header)]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise BadInput(f"{path}: cannot read ({error})") from None


def _number(text: str, *, where: str) -> float | None:
    if text == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise BadInput(f"{where}: expected a number or nothing, got {text!r}") from None
    if not math.isfinite(value):
        raise BadInput(f"{where}: expected a finite number, got {text!r}")
    if value < 0 and not where.endswith(": min_clearance"):  # the others are rms, peaks, times, ratios, energies, counts
        raise BadInput(f"{where}: expected a number >= 0, got {text!r}")
    return value


def _parse_row(cells: list[str], header: Sequence[str], keys: Sequence[str], where: str) -> SweepRow:
    """One line of ``runs.csv`` (already checked to have the ``header``'s length) as a row."""
    by = dict(zip(header, cells))
    if "wall_time_s" in by:  # 0.2's name
        by["wall_time_share_s"] = by.pop("wall_time_s")
    seed = by["seed"]
    if not seed.isdigit() or int(seed) >= 2**63:
        raise BadInput(f"{where}: seed: expected an integer in [0, 2^63), got {seed!r}")
    try:
        status = RunStatus(by["status"])
    except ValueError:
        status = None
    if status not in RESULT_STATUSES:
        shown = ", ".join(s.value for s in RESULT_STATUSES)
        raise BadInput(f"{where}: status: expected one of {shown}, got {by['status']!r}")
    def metric(name: str) -> float | None:
        return _number(by[name], where=f"{where}: {name}") if name in by else None

    proven = by.get("proven", "yes")
    if proven not in ("yes", "no"):
        raise BadInput(f"{where}: proven: expected yes or no, got {proven!r}")
    wall = metric("wall_time_share_s")
    if status is RunStatus.OK and metric("rms_after_transient") is None:
        raise BadInput(f"{where}: rms_after_transient: expected a number for a run that ended ok, got nothing")
    return SweepRow(values=tuple(by[k] for k in keys), seed=int(seed), status=status,
                    **{name: metric(name) for name in (*METRICS, "dobc_improvement")},
                    proven=proven == "yes", wall_time_share_s=0.0 if wall is None else wall)


def _before_0_4(columns_now: Sequence[str]) -> list[str]:
    """The same columns as consensus_mj 0.3 wrote them (none of :data:`ADDED_0_4`)."""
    return [c for c in columns_now if c not in ADDED_0_4]


def _before_0_3(columns_now: Sequence[str]) -> list[str]:
    """The same columns as consensus_mj 0.2 wrote them (``wall_time_s``, renamed ``wall_time_share_s`` in 0.3)."""
    return ["wall_time_s" if c == "wall_time_share_s" else c for c in _before_0_4(columns_now)]


def read_sweep_rows(path: Path, keys: Sequence[str], *, compare: bool) -> list[SweepRow]:
    """The rows of a ``runs.csv`` written by a sweep with these swept ``keys`` and ``compare``, checked.

    Raises
    ------
    BadInput
        One line naming the file (and line): other columns, a line of another
        length, a malformed cell, or a point given twice.
    """
    header, expected = None, columns(keys, compare)
    rows: list[SweepRow] = []
    seen: set = set()
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            for number, cells in enumerate(csv.reader(handle), start=1):
                if header is None:
                    header = cells
                    if header not in (expected, _before_0_4(expected), _before_0_3(expected)):
                        raise BadInput(f"{path}: its columns {header} are not this sweep's {expected} "
                                       "(same --set keys and --compare?)")
                    continue
                where = f"{path}:{number}"
                if len(cells) != len(header):
                    raise BadInput(f"{where}: expected {len(header)} cells, got {len(cells)}")
                row = _parse_row(cells, header, keys, where)
                if row.key in seen:
                    raise BadInput(f"{where}: the point {', '.join(row.values + (f'seed {row.seed}',))} is there twice")
                seen.add(row.key)
                rows.append(row)
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise BadInput(f"{path}: cannot read ({error})") from None
    if header is None:
        raise BadInput(f"{path}: empty (expected the columns {expected})")
    return rows


def _stats(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"count": 0, **{k: None for k in STATS}}
    a = np.asarray(values, dtype=float)
    return {
        "count": int(a.size), "mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
        "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
    }


def _block(rows: Sequence[SweepRow], metrics: Sequence[str]) -> dict[str, Any]:
    ok = [r for r in rows if r.status == RunStatus.OK]
    proven = [r for r in ok if r.proven]
    return {
        "runs": len(rows),
        "failed": len(rows) - len(ok),
        "unproven": sum(not r.proven for r in rows),
        "metrics": {m: _stats([v for v in (r.metric(m) for r in proven) if v is not None]) for m in metrics},
    }


def summary(rows: Sequence[SweepRow], keys: Sequence[str], *, compare: bool) -> dict[str, Any]:
    """``count, mean, std, min, p50, p95, max`` per metric over the proven ``ok`` runs, overall and per value of each key.

    Runs of unproven points (``--allow-unproven``) are counted (``unproven``), never pooled with the proven ones.

    Returns
    -------
    dict
        ``{"overall": block, "by": {key: {value text: block}}}``, a block being
        ``{"runs", "failed", "unproven", "metrics": {metric: stats}}``.
    """
    metrics = metric_columns(compare)
    out: dict[str, Any] = {"overall": _block(rows, metrics), "by": {}}
    for i, key in enumerate(keys):
        levels = list(dict.fromkeys(r.values[i] for r in rows))
        out["by"][key] = {level: _block([r for r in rows if r.values[i] == level], metrics) for level in levels}
    return out


def window_summary(rows: Sequence[SweepRow], start: float | None) -> dict[str, Any]:
    """The evaluation window against the settling times of the proven ``ok`` runs (``window`` in ``summary.json``).

    Parameters
    ----------
    start : float or None
        Where every run's window starts [s]; None when it differs between points (``transient`` or
        ``duration`` swept).

    Returns
    -------
    dict
        ``start_s``, ``slowest_settling_s`` (None: no run settled), ``settled_after_start`` (runs whose rms
        after the transient holds the end of their transient; None without one ``start``), ``never_settled``.
    """
    runs = [r for r in rows if r.status == RunStatus.OK and r.proven]
    settled = [r.settling_time for r in runs if r.settling_time is not None]
    slowest = max(settled) if settled else None
    after = None if start is None else sum(1 for v in settled if v > start + 1e-9)
    return {"start_s": start, "slowest_settling_s": slowest, "settled_after_start": after,
            "never_settled": len(runs) - len(settled)}


def window_line(window: dict[str, Any], *, runs: int, flag: str = "--set transient=") -> str:
    """One line: which window the statistics used, and whether every run had settled when it starts."""
    start, slowest, after = window["start_s"], window["slowest_settling_s"], window["settled_after_start"]
    never = f"; {window['never_settled']} never settled" if window["never_settled"] else ""
    if start is None:
        return f"  window: each point's own transient (swept){never}"
    if slowest is None:
        return f"  window from {start:g} s; no run settled{never}"
    if not after:
        return f"  window from {start:g} s, after every run settled (slowest at {slowest:.2f} s){never}"
    return (f"  window from {start:g} s: {after} of {runs} run(s) settle after it (slowest at {slowest:.2f} s), their rms "
            f"holds the end of their transient; {flag}{math.ceil(slowest):g} starts it after every run settled{never}")
