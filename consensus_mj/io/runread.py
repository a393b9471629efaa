"""Reading run directories back (plot, render, tools): refuse what is corrupt or foreign in one line.

A run directory holds ``metrics.json`` (a single run, or ``runs`` of a
comparison) and ``trajectory.npz`` / ``trajectory_<label>.npz``. Everything
read is checked against what consensus_mj writes: the JSON is an object with
the expected fields and types, each archive opens, holds the documented
arrays with consistent shapes and finite times, and at least one sample.
Anything else is an :class:`~consensus_mj.io.outputs.OutputError` naming the
file and what is wrong (the command line turns it into one line, exit 2).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .outputs import OutputError

__all__ = ["StoredRun", "load_run_dir", "MAX_METRICS_BYTES"]

MAX_METRICS_BYTES = 64 * 2**20
_RUN_FIELDS = {"scenario": str, "plant": str, "dobc": bool, "axes": list, "status": str, "transient_s": (int, float),
               "duration": (int, float), "agents": int}
_ARRAYS = ("t", "x", "x_ref", "v", "u", "d", "d_hat", "mode")


@dataclass(frozen=True)
class StoredRun:
    """One run read back: ``label`` ("" for a single run, "dobc"/"open" in a comparison)."""

    label: str
    metrics: dict
    arrays: dict[str, np.ndarray]
    trajectory: Path


def _metrics(run_dir: Path) -> dict:
    path = run_dir / "metrics.json"
    if not run_dir.is_dir():
        raise OutputError(f"{run_dir}: not a run directory (no such directory)")
    if not path.is_file():
        raise OutputError(f"{path}: cannot read run metrics (no such file: not a consensus-mj run directory?)")
    if path.stat().st_size > MAX_METRICS_BYTES:
        raise OutputError(f"{path}: cannot read run metrics (larger than {MAX_METRICS_BYTES // 2**20} MiB)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as error:
        raise OutputError(f"{path}: cannot read run metrics ({' '.join(str(error).split())[:200]})") from None
    if not isinstance(data, dict):
        raise OutputError(f"{path}: not consensus-mj run metrics (expected a JSON object)")
    return data


def _check_fields(path: Path, metrics: object, where: str) -> dict:
    if not isinstance(metrics, dict):
        raise OutputError(f"{path}: {where}: expected an object of run metrics")
    for key, kind in _RUN_FIELDS.items():
        if key not in metrics:
            raise OutputError(f"{path}: {where}{key}: missing (not consensus-mj run metrics?)")
        if not isinstance(metrics[key], kind) or (kind is int and isinstance(metrics[key], bool)):
            raise OutputError(f"{path}: {where}{key}: expected {getattr(kind, '__name__', 'a number')}, got {type(metrics[key]).__name__}")
    if not metrics["axes"] or not all(isinstance(a, str) for a in metrics["axes"]):
        raise OutputError(f"{path}: {where}axes: expected a non-empty list of axis names")
    return metrics


def _arrays(path: Path, metrics: dict) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise ValueError("not an .npz archive")
            missing = [key for key in _ARRAYS if key not in data.files]
            if missing:
                raise OutputError(f"{path}: not a consensus-mj trajectory (missing {', '.join(missing)})")
            arrays = {key: data[key] for key in data.files}
    except OutputError:
        raise
    except FileNotFoundError:
        raise OutputError(f"{path}: cannot read trajectory (no such file)") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise OutputError(f"{path}: cannot read trajectory ({' '.join(str(error).split())[:200]})") from None
    t = arrays["t"]
    n, A = metrics["agents"], len(metrics["axes"])
    T = t.shape[0] if t.ndim == 1 else -1
    if T < 1:
        raise OutputError(f"{path}: the run stored no samples (status {metrics['status']}): nothing to draw")
    shapes = {"x": (T, n, A), "v": (T, n, A), "u": (T, n, A), "d": (T, n, A), "d_hat": (T, n, A), "x_ref": (T, A), "mode": (T,)}
    for key, shape in shapes.items():
        if arrays[key].shape != shape:
            raise OutputError(f"{path}: {key}: expected shape {shape} for {n} agents on {A} axes, got {arrays[key].shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise OutputError(f"{path}: t: expected finite, increasing sample times")
    return arrays


def load_run_dir(run_dir: Path) -> list[StoredRun]:
    """The runs of a run or compare directory, checked.

    Raises
    ------
    OutputError
        One line naming the file and what is wrong.
    """
    run_dir = Path(run_dir)
    metrics = _metrics(run_dir)
    path = run_dir / "metrics.json"
    if "runs" in metrics:  # consensus-mj compare
        runs = metrics["runs"]
        if not isinstance(runs, dict) or not runs or not all(label in ("dobc", "open") for label in runs):
            raise OutputError(f"{path}: runs: expected the runs 'dobc' and 'open' of a comparison")
        items = [(label, _check_fields(path, m, f"runs.{label}."), run_dir / f"trajectory_{label}.npz") for label, m in runs.items()]
    else:
        items = [("", _check_fields(path, metrics, ""), run_dir / "trajectory.npz")]
    return [StoredRun(label, m, _arrays(trajectory, m), trajectory) for label, m, trajectory in items]
