"""The sweep directory: validate every point, then run the batches and keep ``runs.csv`` complete after each.

:func:`run_sweep` is what ``consensus-mj sweep`` calls. In order:

1. local worker processes start (in the background), every point is
   validated, realized and gated (:func:`~consensus_mj.sim.sweep.check_plan`:
   a few bytes kept per point) and a Dask scheduler is connected: bad input
   or a missing scheduler stops here with nothing written;
2. the directory is created and locked (``.<DIR name>.lock`` beside it, the
   lock a run into the same directory takes: one writer); an existing
   ``runs.csv`` is refused unless ``resume``, which keeps its rows (same
   scenario file, swept keys, ``--plant`` and ``--compare``; every row read is
   checked; rows of points this plan does not name stay after its rows), or
   ``force``, which replaces them;
3. ``scenario.toml`` (the file's bytes) and ``provenance.json`` are written,
   the batches are cut from the plan as workers free up
   (:func:`~consensus_mj.sim.sweep.plan_batches`) and run, and ``runs.csv``
   is rewritten atomically after every batch (complete rows only, in plan
   order);
4. ``summary.json`` is written, also when a signal stopped the batches.

The outcome (:class:`SweepOutcome`) says what the CLI maps to an exit code:
complete, or interrupted by a signal. :func:`worst_point` picks the point
``--record-worst`` records again as a full run directory.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import json
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import BadInput, UserCodeError, WorkerLost, WriteFault
from ..sim import sweep as sweep_module
from ..sim.sweep import CheckedPlan, Executor, SweepRow, check_plan, make_executor, plan_batches, run_batches
from ..spec.points import SweepPlan, SweepPoint
from ..spec.schema import Scenario
from .markdown import SweepRank
from .outputs import make_directories, write_bytes, write_json, write_text
from .provenance import provenance
from .rundir import lock_directory
from .sweepout import as_written, format_runs_row, read_sweep_rows, runs_csv_header, summary, window_summary

__all__ = ["SweepRefused", "SweepOutcome", "claimed_directory", "WorstPoint", "run_sweep", "worst_point", "worst_rank", "default_sweep_dir",
           "RUNS_CSV", "SUMMARY_JSON"]

_logger = logging.getLogger(__name__)

RUNS_CSV = "runs.csv"
SUMMARY_JSON = "summary.json"
PROVENANCE_JSON = "provenance.json"
SCENARIO_TOML = "scenario.toml"


class SweepRefused(BadInput):
    """The output directory cannot take this sweep (nothing was written): one line naming it."""


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep did.

    Attributes
    ----------
    directory : Path
    keys : tuple of str
        The swept keys (the first columns of ``runs.csv``).
    rows : tuple of SweepRow
        The rows of this plan's points (kept and new), in plan order, as written; ``runs.csv``
        also keeps, after them, rows of points an earlier plan of the same study named
        (``summary["rows_outside_plan"]`` of them).
    planned : int
        Points of the plan.
    resumed : int
        Rows kept from an earlier sweep (``resume``).
    interrupted_by : str or None
        ``"SIGINT"`` / ``"SIGTERM"`` when a signal stopped the batches.
    worker_lost : str or None
        What happened when a worker process died (or Dask gave a batch up) and stopped the batches.
    wall_time_s : float
        From the call to the end (validation, runs and files).
    summary : dict
        What ``summary.json`` holds.
    """

    directory: Path
    keys: tuple[str, ...]
    rows: tuple[SweepRow, ...]
    planned: int
    resumed: int
    interrupted_by: str | None
    wall_time_s: float
    summary: dict[str, Any] = field(repr=False)
    worker_lost: str | None = None

    @property
    def complete(self) -> bool:
        """Every point of the plan has its row."""
        return len(self.rows) == self.planned

    @property
    def ran(self) -> int:
        """Rows made by this call."""
        return len(self.rows) - self.resumed

    @property
    def failed(self) -> int:
        """Rows whose run did not end ``ok``."""
        return int(self.summary["overall"]["failed"])


def default_sweep_dir(scenario: Scenario) -> Path:
    """``runs/<scenario name>-sweep`` (relative to the working directory)."""
    return Path("runs") / f"{scenario.name}-sweep"


def _identity(scenario: Scenario, plan: SweepPlan, compare: bool) -> dict[str, Any]:
    """What rows of two sweeps must share to be rows of one plan (kept in ``provenance.json``, checked on resume)."""
    return {
        "scenario_sha256": hashlib.sha256(scenario.source_bytes).hexdigest(),
        "keys": list(plan.keys),
        "plant": None if plan.plant is None else plan.plant.value,
        "compare": bool(compare),
    }


def _refuse_target(target: Path, *, resume: bool, force: bool) -> None:
    """Refuse a target that cannot take this sweep (before anything is written)."""
    if resume and force:
        raise SweepRefused("--resume and --force: expected one of them (resume keeps the rows, force replaces them)")
    if target.is_symlink():
        raise SweepRefused(f"{target}: is a symlink: refusing to write a sweep there (give the directory it points to)")
    if target.exists() and not target.is_dir():
        raise SweepRefused(f"{target}: exists and is not a directory")
    for ancestor in target.parents:  # FILE/sub: refused here, not as a write fault once the work is done
        if ancestor.exists():
            if not ancestor.is_dir():
                raise SweepRefused(f"{target}: {ancestor} is not a directory")
            break
    if (target / RUNS_CSV).exists() and not (resume or force):
        raise SweepRefused(f"{target}: a sweep is there already (pass --resume to finish it, --force to replace it, "
                           "or --out DIR)")
    if not force and _foreign(target):  # --resume too: there is no sweep there to resume
        raise SweepRefused(f"{target}: exists and is not a sweep directory (pass --force to write the sweep's files "
                           "into it, or --out DIR)")


@contextlib.contextmanager
def claimed_directory(target: Path, *, resume: bool, force: bool) -> Iterator[Path]:
    """``target`` checked as a sweep's directory would be, created and locked (for a caller that runs no sweep)."""
    _refuse_target(target, resume=resume, force=force)
    _make_directory(target)
    lock = lock_directory(target, writer="sweep")
    try:
        yield target
    finally:
        os.close(lock)


def _foreign(target: Path) -> bool:
    """A directory that holds files but no sweep: a run directory (its provenance has no plan), or someone's own."""
    try:
        return target.is_dir() and any(target.iterdir()) and not _is_sweep(target)
    except OSError as error:
        raise SweepRefused(f"{target}: cannot use as the sweep directory ({error.strerror or error})") from None


def _is_sweep(target: Path) -> bool:
    """A sweep wrote here: its rows, or a provenance that records a sweep's plan."""
    if (target / RUNS_CSV).exists():
        return True
    try:
        data = json.loads((target / PROVENANCE_JSON).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(data, dict) and "sweep" in data


def _make_directory(target: Path) -> None:
    try:
        make_directories(target)
    except OSError as error:
        raise WriteFault(f"{target}: cannot create output directory ({error.strerror or error})") from None


def _clear(target: Path, names: Sequence[str] = (RUNS_CSV, SUMMARY_JSON)) -> None:
    """``force``: remove the files of an earlier sweep (rows and summary) before the first new row is written."""
    for name in names:
        try:
            (target / name).unlink(missing_ok=True)
        except OSError as error:
            raise WriteFault(f"{target / name}: cannot remove ({error.strerror or error})") from None


def _stored_identity(target: Path) -> Any:
    path = target / PROVENANCE_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        reason = " ".join(reason.split())
        raise SweepRefused(f"{path}: cannot resume: cannot read the plan of the sweep there ({reason})") from None
    return data.get("sweep") if isinstance(data, dict) else None


def _resumed_rows(target: Path, plan: SweepPlan, identity: dict[str, Any],
                  *, compare: bool) -> tuple[dict[int, SweepRow], tuple[SweepRow, ...]]:
    """The rows of ``target/runs.csv`` (checked): those that are points of this plan, by point index, and the others.

    The others (seeds or values this plan does not name) are rows of the same
    study and stay in ``runs.csv``: a resume with fewer seeds never deletes work.
    """
    csv_path = target / RUNS_CSV
    if not csv_path.exists():
        return {}, ()
    stored = _stored_identity(target)
    if stored != identity:
        differ = [k for k in identity if not isinstance(stored, dict) or stored.get(k) != identity[k]]
        raise SweepRefused(f"{target}: cannot resume: the sweep there is another plan ({', '.join(differ)} differ; "
                           "the scenario file, the --set keys, --plant and --compare must be the same), "
                           "or use --out DIR")
    rows = {row.key: row for row in read_sweep_rows(csv_path, identity["keys"], compare=compare)}
    kept = {}
    for point in plan.iter_points():  # the plan read again: nothing per point is held but the rows read
        row = rows.pop((point.texts, point.seed), None)
        if row is not None:
            kept[point.index] = row
    return kept, tuple(rows.values())  # what is left: rows outside the plan, in file order


def _where(executor: Executor, scheduler: str | None) -> str:
    return scheduler if scheduler else f"{executor.slots} worker(s)"


@dataclass
class _Progress:
    """The rows of a sweep as they arrive, written after each batch (each row formatted once, when it arrives)."""

    target: Path
    keys: tuple[str, ...]
    compare: bool
    planned: int
    rows: dict[int, SweepRow]
    on_progress: Callable[[int, int], None] | None
    outside: tuple[SweepRow, ...] = ()  # rows of an earlier plan of the same study, kept after this plan's
    lines: dict[int, str] = field(default_factory=dict)
    tail: str = ""

    def __post_init__(self) -> None:
        self.lines = {index: format_runs_row(row, compare=self.compare) for index, row in self.rows.items()}
        self.tail = "".join(format_runs_row(row, compare=self.compare) for row in self.outside)

    def ordered(self) -> tuple[SweepRow, ...]:
        return tuple(self.rows[i] for i in sorted(self.rows))

    def flush(self) -> None:
        text = runs_csv_header(self.keys, compare=self.compare) + "".join(self.lines[i] for i in sorted(self.lines))
        write_text(self.target / RUNS_CSV, text + self.tail)
        if self.on_progress is not None:
            self.on_progress(len(self.rows), self.planned)

    def add(self, batch: Sequence[tuple[int, SweepRow]]) -> None:
        for index, row in batch:
            written = self.rows[index] = as_written(row)
            self.lines[index] = format_runs_row(written, compare=self.compare)
        self.flush()


def run_sweep(scenario: Scenario, plan: SweepPlan, *, out: Path | None = None, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, force: bool = False, compare: bool = False,
              allow_unproven: bool = False, argv: Sequence[str] | None = None,
              agents_per_batch: int | None = None, should_stop: Callable[[], str | None] | None = None,
              interruptible: Callable[[], AbstractContextManager[Any]] | None = None,
              on_progress: Callable[[int, int], None] | None = None,
              on_check: Callable[[int, int], None] | None = None,
              log: Callable[[str], None] | None = None, owned: Sequence[str] = (),
              on_done: Callable[[SweepOutcome], None] | None = None) -> SweepOutcome:
    """Run the sweep ``plan`` of ``scenario`` into a sweep directory (module docstring).

    Parameters
    ----------
    scenario, plan : as loaded (its file's bytes become ``scenario.toml``); seeds, swept keys, ``--plant``
    out : Path, optional
        The directory (default :func:`default_sweep_dir`).
    workers : int, optional
        Local worker processes (default the CPU count; 1 runs in this process).
    scheduler : str, optional
        A Dask scheduler address: the batches run there instead.
    resume : bool
        Keep the rows of ``out/runs.csv`` of the same plan and run only the missing points.
    force : bool
        Replace the rows and summary of an earlier sweep in ``out`` (other files there are left alone).
    compare : bool
        Also run law (7) for every point (gated on its own certificate): column ``dobc_improvement``.
    allow_unproven : bool
        Run points whose laws the gate refuses.
    argv : sequence of str, optional
        The command line, for ``provenance.json``.
    agents_per_batch : int, optional
        At most this many agents per packed simulation (default
        :data:`consensus_mj.sim.sweep.AGENTS_PER_BATCH`, read when called).
    should_stop : callable, optional
        Polled during validation and the runs; a signal name stops the sweep
        (during validation: :class:`~consensus_mj.core.errors.Interrupted`, nothing written).
    interruptible : callable, optional
        A context manager entered around the validation (start-up: a signal raises there).
    on_progress : callable, optional
        ``on_progress(rows done, planned)`` at the start and after each batch.
    on_check : callable, optional
        ``on_check(points checked, planned)`` while the plan is validated (before anything is written).
    log : callable, optional
        Receives one-line notes (what runs where).
    owned, on_done : the caller's own file names (removed when the sweep starts) and a callable given the outcome
        while the directory is still locked (the caller writes those files there: the scorecard)

    Raises
    ------
    BadInput
        A bad point or refused law (nothing written), or a directory that cannot take this sweep.
    MissingEnvironment
        The Dask scheduler cannot be used.
    WriteFault
        A file could not be written (the rows written so far stay).
    Interrupted
        A signal during validation.
    """
    started = time.perf_counter()
    target = Path(out) if out is not None else default_sweep_dir(scenario)
    with (interruptible or contextlib.nullcontext)():
        checked, executor = _check_and_start(scenario, plan, target, workers=workers, scheduler=scheduler,
                                             resume=resume, force=force, compare=compare,
                                             allow_unproven=allow_unproven, should_stop=should_stop,
                                             on_check=on_check)
    options = _Options(resume=resume, force=force, compare=compare, allow_unproven=allow_unproven, argv=argv,
                       agents_per_batch=agents_per_batch if agents_per_batch is not None else sweep_module.AGENTS_PER_BATCH,
                       scheduler=scheduler, owned=tuple(owned))
    try:
        lock = lock_directory(target, writer="sweep")  # rundir.lock_name: the lock a run takes too
        try:
            outcome = _sweep_locked(target, scenario, checked, executor, options, started=started,
                                    on_progress=on_progress, log=log)
            if on_done is not None:
                on_done(outcome)
            return outcome
        finally:
            os.close(lock)
    finally:
        executor.close()


def _check_and_start(scenario: Scenario, plan: SweepPlan, target: Path, *, workers: int | None, scheduler: str | None,
                     resume: bool, force: bool, compare: bool, allow_unproven: bool,
                     should_stop: Callable[[], str | None] | None,
                     on_check: Callable[[int, int], None] | None = None) -> tuple[CheckedPlan, Executor]:
    """Check the plan and the target while local workers start; then connect a Dask scheduler (nothing written)."""
    # Local workers start now (a forkserver imports the package once), while this process checks the plan.
    executor = None if scheduler else make_executor(workers=workers, should_stop=should_stop)
    try:
        began = time.perf_counter()
        checked = check_plan(scenario, plan, compare=compare, allow_unproven=allow_unproven, should_stop=should_stop,
                             on_check=on_check)
        _logger.info("validation and gate of %d points %.2f s", len(checked), time.perf_counter() - began)
        _refuse_target(target, resume=resume, force=force)
        if executor is None:
            executor = make_executor(workers=workers, scheduler=scheduler, should_stop=should_stop)
    except BaseException:
        if executor is not None:
            executor.close()
        raise
    return checked, executor


@dataclass(frozen=True)
class _Options:
    resume: bool
    force: bool
    compare: bool
    allow_unproven: bool
    argv: Sequence[str] | None
    agents_per_batch: int
    scheduler: str | None
    owned: tuple[str, ...] = ()


def _sweep_locked(target: Path, scenario: Scenario, checked: CheckedPlan, executor: Executor, options: _Options, *,
                  started: float, on_progress, log) -> SweepOutcome:
    """Under the directory lock: keep or replace earlier rows, run the batches, write the summary."""
    plan = checked.plan
    progress, info = _open_directory(target, scenario, plan, len(checked), resume=options.resume, force=options.force,
                                     compare=options.compare, allow_unproven=options.allow_unproven, argv=options.argv,
                                     on_progress=on_progress, owned=options.owned)
    kept = set(progress.rows)
    if log is not None:
        log(f"{scenario.name}: sweeping {len(checked)} run(s) ({len(checked) - len(kept)} to do) on "
            f"{_where(executor, options.scheduler)} -> {target}/")
    tasks = plan_batches(scenario, checked, workers=executor.slots, todo=lambda index: index not in kept,
                         compare=options.compare, allow_unproven=options.allow_unproven,
                         agents_per_batch=options.agents_per_batch)
    resumed = len(progress.rows)
    ran = time.perf_counter()
    lost = None
    try:
        stopped = run_batches(tasks, executor, on_batch=progress.add)
    except WorkerLost as error:  # the rows of the batches done are in runs.csv: the summary says what is missing
        stopped, lost = None, str(error)
    except UserCodeError as error:  # the user's law failed in a run: the rows done stay, the sweep stops (exit 2)
        done = _finish(scenario, plan, progress, info, resumed=resumed, stopped=None, started=started, failed=str(error))
        raise UserCodeError(f"{error} (sweep stopped: {len(done.rows)} of {done.planned} rows in "
                            f"{target / 'runs.csv'})") from None
    _logger.info("runs %.2f s (%d runs)", time.perf_counter() - ran, len(progress.rows) - resumed)
    return _finish(scenario, plan, progress, info, resumed=resumed, stopped=stopped, started=started, lost=lost)


def _open_directory(target: Path, scenario: Scenario, plan: SweepPlan, planned: int, *,
                    resume: bool, force: bool, compare: bool, allow_unproven: bool, argv: Sequence[str] | None,
                    on_progress: Callable[[int, int], None] | None,
                    owned: tuple[str, ...] = ()) -> tuple[_Progress, dict[str, Any]]:
    """Under the lock: check the target again, keep the rows of a resumed sweep, write the sweep's first files.

    Returns
    -------
    progress : _Progress
        Holding the kept rows (``runs.csv`` written with them).
    info : dict
        The provenance written to ``provenance.json``.
    """
    _refuse_target(target, resume=resume, force=force)
    _make_directory(target)
    identity = _identity(scenario, plan, compare)
    kept, outside = _resumed_rows(target, plan, identity, compare=compare) if resume else ({}, ())
    if force:
        _clear(target)
    _clear(target, owned)  # the caller's files of an earlier sweep: written again when this one completes
    info = provenance(argv=list(argv) if argv is not None else None,
                      overrides={**plan.describe(), "compare": compare, "allow_unproven": allow_unproven})
    write_bytes(target / SCENARIO_TOML, scenario.source_bytes)
    write_json(target / PROVENANCE_JSON, {**info, "sweep": identity})
    progress = _Progress(target, plan.keys, compare, planned, dict(kept), on_progress, outside)
    progress.flush()
    return progress, info


def _finish(scenario: Scenario, plan: SweepPlan, progress: _Progress, info: dict[str, Any], *, resumed: int,
            stopped: str | None, started: float, lost: str | None = None, failed: str | None = None) -> SweepOutcome:
    """Write ``summary.json`` (``runs.csv`` is complete: it was written after each batch); the outcome."""
    rows = progress.ordered()
    data = summary(rows, plan.keys, compare=progress.compare)
    data["window"] = window_summary(rows, window_start(scenario, plan))
    data.update({"scenario": scenario.name, "planned_runs": progress.planned, "complete": len(rows) == progress.planned,
                 "interrupted_by": stopped, "worker_lost": lost, "user_code_error": failed, "rows_outside_plan": len(progress.outside), "swept_keys": list(plan.keys), "seeds": plan.describe()["seeds"],
                 "plant": info["overrides"].get("plant"), "compare": progress.compare, "provenance": info})
    write_json(progress.target / SUMMARY_JSON, data)
    return SweepOutcome(directory=progress.target, keys=plan.keys, rows=rows, planned=progress.planned, resumed=resumed,
                        interrupted_by=stopped, wall_time_s=time.perf_counter() - started, summary=data,
                        worker_lost=lost)


def window_start(scenario: Scenario, plan: SweepPlan) -> float | None:
    """Where every point's evaluation window starts [s] (None: ``transient`` or ``duration`` is swept)."""
    if any(key in ("transient", "duration") for key in plan.keys):
        return None
    return None if scenario.transient is None else float(scenario.transient)


# ------------------------------------------------------------ worst point ---


@dataclass(frozen=True)
class WorstPoint:
    """The point ``--record-worst`` runs again as a full run directory.

    Attributes
    ----------
    point : SweepPoint
    row : SweepRow
        Its row in ``runs.csv``.
    scenario : Scenario
        The point's scenario (seed, swept keys and ``--plant`` set), validated: prepare and run it like any scenario.
    overrides : dict
        The key paths the point sets and their values (for the run's provenance).
    """

    point: SweepPoint
    row: SweepRow
    scenario: Scenario
    overrides: dict[str, Any]


def worst_point(scenario: Scenario, plan: SweepPlan, rows: Sequence[SweepRow], *,
                metric: str = "rms_after_transient") -> WorstPoint | None:
    """The point of ``rows`` with the largest ``metric`` (the first in plan order on a tie); None if no row has one.

    Parameters
    ----------
    scenario, plan : what the sweep ran (``rows`` are its :attr:`SweepOutcome.rows`).
    metric : str
        A metric column of ``runs.csv``.
    """
    candidates = [row for row in rows if row.metric(metric) is not None]
    if not candidates:
        return None
    worst = max(candidates, key=lambda row: row.metric(metric) or 0.0)  # max keeps the first of equal ones
    point = next(p for p in plan.iter_points() if (p.texts, p.seed) == worst.key)
    return WorstPoint(point=point, row=worst, scenario=plan.scenario_of(scenario, point),
                      overrides=plan.values_of(point))


def _percentiles(rows: Sequence[SweepRow], metric: str) -> tuple[float, float] | None:
    values = np.array([v for v in (row.metric(metric) for row in rows) if v is not None], dtype=float)
    return (float(np.percentile(values, 50)), float(np.percentile(values, 95))) if values.size else None


def _why(worst: WorstPoint, rows: Sequence[SweepRow]) -> tuple[str, ...]:
    """What sets the worst run apart: its settling time against the evaluation window, its other metrics."""
    s, row = worst.scenario, worst.row
    window, tol = float(s.transient or 0.0), s.metrics.settling_tolerance
    settle = row.settling_time
    settled = _percentiles([r for r in rows if r.settling_time is not None], "settling_time")
    median = f" (sweep p50 {settled[0]:.3g} s)" if settled else ""
    if settle is None:
        lines = [f"it never stays inside the {tol:g} m settling band within the run{median}: its whole evaluation window "
                 f"from {window:g} s is transient"]
    elif settled is not None and abs(settle - settled[0]) <= 0.02 * settled[0]:
        lines = [f"it settles at {settle:.3g} s, as the sweep's median run does (p50 {settled[0]:.3g} s): its settling "
                 "does not set it apart" + (f"; like most runs it settles after the window opens at {window:g} s"
                                            if settle > window else "")]
    elif settle > window:
        lines = [f"it settles into the {tol:g} m band at {settle:.3g} s{median}, after the evaluation window opens at "
                 f"{window:g} s: the end of its transient counts in its rms"]
    else:
        lines = [f"it settles at {settle:.3g} s{median}, before the window opens at {window:g} s: its steady error "
                 "itself is larger"]
    after = row.metric("rms_after_settling")
    spread_after = _percentiles(rows, "rms_after_settling")
    if after is not None and spread_after is not None:
        lines.append(f"rms after settling {after:.3g} m against the sweep's p50 {spread_after[0]:.3g} and p95 "
                     f"{spread_after[1]:.3g} m")
    for metric, unit in (("max_abs_after_transient", "m"), ("rms_estimation_error", "m/s")):
        value, spread = row.metric(metric), _percentiles(rows, metric)
        if value is not None and spread is not None:
            lines.append(f"{metric} {value:.3g} {unit} against the sweep's p50 {spread[0]:.3g} and p95 {spread[1]:.3g} {unit}")
    return tuple(lines)


def worst_rank(worst: WorstPoint, rows: Sequence[SweepRow], *, metric: str = "rms_after_transient") -> SweepRank:
    """Where ``worst`` (:func:`worst_point`) ranks among ``rows`` by ``metric``, the sweep's p50 and p95, and why."""
    ranked = sorted((v for v in (row.metric(metric) for row in rows) if v is not None), reverse=True)
    value = worst.row.metric(metric)
    assert value is not None  # worst_point picks a row that has the metric
    spread = _percentiles(rows, metric)
    assert spread is not None
    swept = ", ".join(f"{key} = {v}" for key, v in worst.overrides.items() if key != "seed")
    point = f"point {worst.point.index}, seed {worst.point.seed}" + (f", {swept}" if swept else "")
    return SweepRank(metric=metric, rank=ranked.index(value) + 1, runs=len(ranked), value=value, p50=spread[0],
                     p95=spread[1], point=point, why=_why(worst, rows))
