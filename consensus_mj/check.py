"""``consensus-mj check``: run scenarios against their ``[regression]`` bounds.

A scenario's optional ``[regression]`` table bounds its metrics
(:class:`Bound`):

* ``max_rms_after_transient`` [m]: ``tracking.rms_after_transient``;
* ``max_settling_time`` [s]: ``tracking.settling_time`` (never settling fails);
* ``max_disturbance_rms`` [m/s]: ``disturbance.rms_estimation_error_after_transient``;
* ``min_dobc_improvement``: rms of law (7) over rms of the DOBC (a second
  run, law (7) from the same set-up, gated on its own certificate).

Sweep bounds, over the runs of the scenario's ``[sweep]`` table (``seeds``
and optional ``set``, as ``consensus-mj sweep --seeds ... --set ...``):

* ``max_p95_rms_after_transient`` [m]: 95th percentile of
  ``rms_after_transient`` over the runs that ended ``ok``;
* ``max_failed_runs``: runs that did not end ``ok``;
* ``min_clearance`` [m], ``max_contact_periods``: ``safety`` of the run;
* ``min_p5_clearance`` [m], ``max_contact_runs``: over the ``[sweep]`` runs.

Every run is gated on its own law's certificate: a law the gate refuses is
not run, and the bounds that need it fail with the outcome ``refused``. A run
that does not end ``ok`` fails the bounds read from it. A scenario without
bounds gives one row with the verdict ``no bounds`` (neither passed nor
failed). :func:`check_scenario` returns typed rows; :func:`format_rows`
and :func:`junit_xml` render them.
"""

from __future__ import annotations

import contextlib
import re
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from .core.enums import LawKind, RunStatus
from .core.errors import Interrupted
from .io.outputs import write_text
from .sim.pipeline import Prepared, execute, prepare, prepare_setup
from .sim.proof import Unproven, law_kind
from .sim.results import RunMetrics, dobc_improvement
from .sim.sweep import SweepRow, ValidatedPoint, make_batches, make_executor, run_batches, validate_points
from .spec.points import plan_of_table
from .spec.schema import Scenario

__all__ = ["Bound", "Verdict", "Outcome", "Evidence", "CheckRow", "BOUND_TEXT", "SWEEP_BOUNDS", "check_scenario",
           "count_rows", "format_rows", "junit_xml", "write_junit"]


class Bound(StrEnum):
    """The keys of ``[regression]``."""

    MAX_RMS_AFTER_TRANSIENT = "max_rms_after_transient"
    MAX_SETTLING_TIME = "max_settling_time"
    MAX_DISTURBANCE_RMS = "max_disturbance_rms"
    MIN_DOBC_IMPROVEMENT = "min_dobc_improvement"
    MAX_P95_RMS_AFTER_TRANSIENT = "max_p95_rms_after_transient"
    MAX_FAILED_RUNS = "max_failed_runs"
    MIN_CLEARANCE = "min_clearance"
    MAX_CONTACT_PERIODS = "max_contact_periods"
    MIN_P5_CLEARANCE = "min_p5_clearance"
    MAX_CONTACT_RUNS = "max_contact_runs"

    @property
    def is_minimum(self) -> bool:
        return self.value.startswith("min_")


BOUND_TEXT = {
    Bound.MAX_RMS_AFTER_TRANSIENT: "rms |x - x0| after transient [m]",
    Bound.MAX_SETTLING_TIME: "settling time [s]",
    Bound.MAX_DISTURBANCE_RMS: "rms |d - dhat| after transient [m/s]",
    Bound.MIN_DOBC_IMPROVEMENT: "rms law (7) / rms DOBC",
    Bound.MAX_P95_RMS_AFTER_TRANSIENT: "p95 of rms |x - x0| over the sweep [m]",
    Bound.MAX_FAILED_RUNS: "sweep runs not ok",
    Bound.MIN_CLEARANCE: "min clearance (centre distance - 2 footprint radii) [m]",
    Bound.MAX_CONTACT_PERIODS: "control periods with a robot-robot contact",
    Bound.MIN_P5_CLEARANCE: "p5 of the runs' min clearance over the sweep [m]",
    Bound.MAX_CONTACT_RUNS: "sweep runs with a robot-robot contact",
}
SWEEP_BOUNDS = (Bound.MAX_P95_RMS_AFTER_TRANSIENT, Bound.MAX_FAILED_RUNS, Bound.MIN_P5_CLEARANCE, Bound.MAX_CONTACT_RUNS)


class Verdict(StrEnum):
    """A row's result."""

    PASS = "pass"
    FAIL = "FAIL"
    NO_BOUNDS = "no bounds"  # the scenario has no [regression] bounds: nothing was checked


class Outcome(StrEnum):
    """How the evidence behind a bound ended: a run's status, or why there is no run."""

    OK = RunStatus.OK.value
    DIVERGED = RunStatus.DIVERGED.value
    INTERRUPTED = RunStatus.INTERRUPTED.value
    ERROR = RunStatus.ERROR.value
    REFUSED = "refused"  # the gate refused the law: not run
    NO_SWEEP = "no [sweep] table"


@dataclass(frozen=True)
class Evidence:
    """One run (or the ``[sweep]``) a bound is read from.

    Attributes
    ----------
    what : str
        ``"DOBC"``, ``"law (7)"`` or ``"sweep"``.
    outcome : Outcome
    seconds : float
        Its wall time.
    detail : str
        The gate's reason when refused; ``"12 runs"`` for a sweep.
    """

    what: str
    outcome: Outcome
    seconds: float = 0.0
    detail: str = ""

    @property
    def text(self) -> str:
        tail = f" ({self.detail})" if self.detail else ""
        return f"{self.what} {self.outcome.value}{tail}"


@dataclass(frozen=True)
class CheckRow:
    """One bound of one scenario (or the one row of a scenario without bounds: ``key`` None).

    Attributes
    ----------
    scenario : str
    key : Bound or None
        The ``[regression]`` key.
    value : float or None
        The measured value (None: not measured).
    bound : float or None
        The bound's value.
    verdict : Verdict
    evidence : tuple of Evidence
        The runs the value is read from.
    """

    scenario: str
    key: Bound | None
    value: float | None
    bound: float | None
    verdict: Verdict
    evidence: tuple[Evidence, ...] = ()

    @property
    def key_text(self) -> str:
        return self.key.value if self.key is not None else "(no bounds)"

    @property
    def passed(self) -> bool | None:
        """True, False, or None for a scenario without bounds."""
        return None if self.verdict == Verdict.NO_BOUNDS else self.verdict == Verdict.PASS

    @property
    def description(self) -> str:
        return BOUND_TEXT[self.key] if self.key is not None else "no [regression] bounds"

    @property
    def seconds(self) -> float:
        return sum(e.seconds for e in self.evidence)

    @property
    def status(self) -> str:
        """The run column: each run's outcome (``DOBC ok, law (7) refused (...)``)."""
        return ", ".join(e.text for e in self.evidence) or "-"


# ------------------------------------------------------------------ runs ---


@dataclass(frozen=True)
class _Run:
    evidence: Evidence
    metrics: RunMetrics | None  # None unless the run ended ok

    @property
    def ok(self) -> bool:
        return self.metrics is not None


def _what(law: LawKind) -> str:
    return {LawKind.DOBC: "DOBC", LawKind.LAW7: "law (7)"}.get(law, f"law {law.value!r}")


def _execute(prepared: Prepared, should_stop: Callable[[], str | None] | None) -> _Run:
    """Run one prepared law; an interrupted run raises :class:`~consensus_mj.core.errors.Interrupted`."""
    result = execute(prepared, should_stop=should_stop)
    if result.status == RunStatus.INTERRUPTED:
        raise Interrupted(result.interrupted_by or "SIGINT")
    m = result.metrics
    evidence = Evidence(_what(prepared.law), Outcome(m.status.value), m.wall_time_s)
    return _Run(evidence, m if m.status == RunStatus.OK else None)


def _refused(law: LawKind, error: Unproven) -> _Run:
    return _Run(Evidence(_what(law), Outcome.REFUSED, detail=str(error)), None)


# A run to make (gated), or its outcome already decided (the gate refused it).
_Job = Prepared | _Run


def _gate_main(scenario: Scenario | Prepared) -> _Job:
    """The scenario's own law (the DOBC, or law (7) with the observer off), compiled and gated."""
    if isinstance(scenario, Prepared):
        return scenario
    try:
        return prepare(scenario)
    except Unproven as error:
        return _refused(law_kind(scenario), error)


def _gate_law7(main: _Job) -> _Job | None:
    """Law (7) from the main run's set-up, gated on its own certificate; None when the main run is law (7) itself."""
    if not isinstance(main, Prepared):
        return None
    if main.law == LawKind.LAW7:
        return None
    try:
        return prepare_setup(main.setup, law=LawKind.LAW7)
    except Unproven as error:
        return _refused(LawKind.LAW7, error)


def _run(job: _Job, should_stop: Callable[[], str | None] | None) -> _Run:
    return job if isinstance(job, _Run) else _execute(job, should_stop)


@dataclass(frozen=True)
class _SweepValues:
    evidence: Evidence
    p95: float | None
    failed: float | None
    clearance_p5: float | None = None  # 5th percentile of the runs' smallest clearance [m]
    contact_runs: float | None = None  # runs with a robot-robot contact


def _gate_sweep(scenario: Scenario) -> list[ValidatedPoint] | _SweepValues:
    """The validated points of the scenario's ``[sweep]``, or the outcome that replaces its runs."""
    plan = plan_of_table(scenario)
    if plan is None:
        return _SweepValues(Evidence("sweep", Outcome.NO_SWEEP), None, None)
    try:
        return validate_points(scenario, plan)
    except Unproven as error:
        return _SweepValues(Evidence("sweep", Outcome.REFUSED, detail=str(error)), None, None)


def _run_sweep(scenario: Scenario, points: list[ValidatedPoint] | _SweepValues, *, workers: int | None,
               scheduler: str | None, should_stop: Callable[[], str | None] | None) -> _SweepValues:
    """Run the ``[sweep]``: p95 of rms after transient over the ok runs, and the runs not ok."""
    if isinstance(points, _SweepValues):
        return points
    started = time.perf_counter()
    executor = make_executor(workers=workers, scheduler=scheduler, should_stop=should_stop)
    rows: list[SweepRow] = []
    try:
        tasks = make_batches(scenario, points, workers=executor.slots)
        stopped = run_batches(tasks, executor, on_batch=lambda batch: rows.extend(row for _, row in batch))
    finally:
        executor.close()
    if stopped:
        raise Interrupted(stopped)
    seconds = time.perf_counter() - started
    ok = [r.rms_after_transient for r in rows if r.status == RunStatus.OK and r.rms_after_transient is not None]
    failed = sum(r.status != RunStatus.OK for r in rows)
    clearance = [r.min_clearance for r in rows if r.min_clearance is not None]
    contacts = [r.contact_periods for r in rows if r.contact_periods is not None]
    return _SweepValues(Evidence("sweep", Outcome.OK, seconds, f"{len(rows)} runs"),
                        float(np.percentile(ok, 95)) if ok else None, float(failed),
                        float(np.percentile(clearance, 5)) if clearance else None,
                        float(sum(c > 0 for c in contacts)) if contacts else None)


# ---------------------------------------------------------------- verdicts ---


def _single_value(key: Bound, main: _Run, law7: _Run) -> float | None:
    """A single-run bound's value from the main run (and the law (7) run); None when a run it needs is not ok."""
    m = main.metrics
    if m is None:
        return None
    if key == Bound.MAX_RMS_AFTER_TRANSIENT:
        return m.tracking.rms_after_transient
    if key == Bound.MAX_SETTLING_TIME:
        return m.tracking.settling_time
    if key == Bound.MAX_DISTURBANCE_RMS:
        return m.disturbance.rms_estimation_error_after_transient
    if key == Bound.MIN_CLEARANCE:
        return None if m.safety is None else m.safety.min_clearance
    if key == Bound.MAX_CONTACT_PERIODS:
        return None if m.safety is None else float(m.safety.contact_periods)
    return None if law7.metrics is None else dobc_improvement(m, law7.metrics)


def _row(name: str, key: Bound, bound: float, value: float | None, runs: Sequence[Evidence]) -> CheckRow:
    """A bound's row: it passes when every run behind it ended ok and the value is within the bound."""
    ran = all(e.outcome == Outcome.OK for e in runs)
    within = value is not None and (value >= bound if key.is_minimum else value <= bound)
    return CheckRow(name, key, value, bound, Verdict.PASS if ran and within else Verdict.FAIL, tuple(runs))


def check_scenario(scenario: Scenario | Prepared, *, workers: int | None = None, scheduler: str | None = None,
                   should_stop: Callable[[], str | None] | None = None,
                   interruptible: Callable[[], AbstractContextManager[Any]] | None = None) -> list[CheckRow]:
    """Run ``scenario`` (its law (7) twin and its ``[sweep]`` when its bounds need them) and test every bound.

    Every law is compiled and gated, and every ``[sweep]`` point validated,
    before the first run starts.

    Parameters
    ----------
    scenario : Scenario or Prepared
        A scenario (gated here: a refused law fails its bounds) or a prepared run.
    workers, scheduler : as :func:`~consensus_mj.io.sweepdir.run_sweep`, for the ``[sweep]`` runs.
    should_stop : callable, optional
        Polled by the runs; a signal name stops the check.
    interruptible : callable, optional
        A context manager entered around the preparation (start-up: a signal raises there).

    Returns
    -------
    list of CheckRow
        One per bound, in the file's order; one ``no bounds`` row without bounds.

    Raises
    ------
    BadInput
        A ``[sweep]`` point the file format refuses.
    Interrupted
        A signal stopped the check (no rows of this scenario).
    """
    s = scenario.scenario if isinstance(scenario, Prepared) else scenario
    bounds = {Bound(key): limit for key, limit in s.regression.bounds().items()}
    if not bounds:
        return [CheckRow(str(s.name), None, None, None, Verdict.NO_BOUNDS)]
    single = [b for b in bounds if b not in SWEEP_BOUNDS]
    with (interruptible or contextlib.nullcontext)():
        main_job = _gate_main(scenario) if single else None
        law7_job = _gate_law7(main_job) if main_job is not None and Bound.MIN_DOBC_IMPROVEMENT in bounds else None
        sweep_job = _gate_sweep(s) if any(b in SWEEP_BOUNDS for b in bounds) else None
    values: dict[Bound, float | None] = {}
    evidence: dict[Bound, list[Evidence]] = {}
    if main_job is not None:
        main = _run(main_job, should_stop)
        law7 = _run(law7_job, should_stop) if law7_job is not None else None
        for key in single:
            values[key] = _single_value(key, main, law7 if law7 is not None else main)
            twin = key == Bound.MIN_DOBC_IMPROVEMENT and law7 is not None
            evidence[key] = [main.evidence] + ([law7.evidence] if twin and law7 is not None else [])
    if sweep_job is not None:
        sweep = _run_sweep(s, sweep_job, workers=workers, scheduler=scheduler, should_stop=should_stop)
        values.update({Bound.MAX_P95_RMS_AFTER_TRANSIENT: sweep.p95, Bound.MAX_FAILED_RUNS: sweep.failed,
                       Bound.MIN_P5_CLEARANCE: sweep.clearance_p5, Bound.MAX_CONTACT_RUNS: sweep.contact_runs})
        evidence.update({key: [sweep.evidence] for key in SWEEP_BOUNDS})
    return [_row(str(s.name), key, bound, values[key], evidence[key]) for key, bound in bounds.items()]


# --------------------------------------------------------------- rendering ---


def count_rows(rows: Sequence[CheckRow]) -> dict[Verdict, int]:
    """Rows per verdict (every verdict present)."""
    return {v: sum(r.verdict == v for r in rows) for v in Verdict}


def _totals(rows: Sequence[CheckRow]) -> str:
    counts = count_rows(rows)
    text = f"{counts[Verdict.PASS]} passed, {counts[Verdict.FAIL]} failed"
    if counts[Verdict.NO_BOUNDS]:
        text += f", {counts[Verdict.NO_BOUNDS]} scenario(s) without bounds (nothing checked)"
    return text


def format_rows(rows: Sequence[CheckRow]) -> str:
    """The table printed by ``consensus-mj check``: one line per row, then the totals."""
    lines = [f"{'scenario':<20} {'bound':<28} {'value':>10} {'limit':>11}  {'result':<9} run"]
    for row in rows:
        value = "-" if row.value is None else f"{row.value:.4g}"
        limit = "-" if row.bound is None or row.key is None else \
            f"{'>=' if row.key.is_minimum else '<='} {row.bound:.4g}"
        lines.append(f"{row.scenario:<20} {row.key_text:<28} {value:>10} {limit:>11}  "
                     f"{row.verdict.value:<9} {row.status}")
    lines.append(_totals(rows))
    return "\n".join(lines)


# Characters XML 1.0 cannot hold, even escaped.
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def _xml_text(text: str) -> str:
    return _NOT_XML.sub("\N{REPLACEMENT CHARACTER}", text)


def _case(suite: ET.Element, row: CheckRow, seconds: float) -> None:
    case = ET.SubElement(suite, "testcase", classname=_xml_text(f"consensus_mj.check.{row.scenario}"),
                         name=row.key_text, time=f"{seconds:.3f}")
    if row.verdict == Verdict.NO_BOUNDS:
        ET.SubElement(case, "skipped", message="no [regression] bounds")
    elif row.verdict == Verdict.FAIL:
        value = "none" if row.value is None else f"{row.value:.6g}"
        limit = "none" if row.bound is None else f"{row.bound:.6g}"
        failure = ET.SubElement(case, "failure",
                                message=_xml_text(f"{row.description}: {value}, bound {limit} ({row.status})"))
        failure.text = _xml_text(f"{row.scenario}: {row.key_text} = {value}, bound {limit}, runs: {row.status}")


def junit_xml(rows: Sequence[CheckRow]) -> str:
    """JUnit XML: one testsuite, one testcase per scenario and bound (a scenario without bounds is ``skipped``)."""
    counts = count_rows(rows)
    per_scenario = {r.scenario: sum(q.scenario == r.scenario for q in rows) for r in rows}
    # The runs of a scenario are shared by its bounds: each case gets its share, so the cases add up to the suite.
    runs: dict[str, dict[int, float]] = {}
    for row in rows:
        runs.setdefault(row.scenario, {}).update((id(e), e.seconds) for e in row.evidence)
    shares = {name: sum(seconds.values()) for name, seconds in runs.items()}
    suite = ET.Element("testsuite", name="consensus-mj check", tests=str(len(rows)), failures=str(counts[Verdict.FAIL]),
                       errors="0", skipped=str(counts[Verdict.NO_BOUNDS]), time=f"{sum(shares.values()):.3f}")
    for row in rows:
        _case(suite, row, shares[row.scenario] / per_scenario[row.scenario])
    ET.indent(suite, space="  ")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suite, encoding="unicode") + "\n"


def write_junit(path: Path, rows: Sequence[CheckRow]) -> None:
    """Write :func:`junit_xml` atomically (``WriteFault`` on failure)."""
    write_text(Path(path), junit_xml(rows))
