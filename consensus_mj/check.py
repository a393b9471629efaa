"""``consensus-mj check``: run scenarios against their ``[regression]`` bounds.

A scenario's optional ``[regression]`` table bounds its metrics:

* ``max_rms_after_transient`` [m]: ``tracking.rms_after_transient``;
* ``max_settling_time`` [s]: ``tracking.settling_time`` (never settling fails);
* ``max_disturbance_rms`` [m/s]: ``disturbance.rms_estimation_error_after_transient``;
* ``min_dobc_improvement``: rms with the observer off over rms with it on
  (runs the scenario a second time with ``--no-dobc``).

Sweep bounds, over the runs of the scenario's ``[sweep]`` table (``seeds``
and optional ``set``, as ``consensus-mj sweep --seeds ... --set ...``):

* ``max_p95_rms_after_transient`` [m]: 95th percentile of
  ``rms_after_transient`` over the runs that ended ``ok``;
* ``max_failed_runs``: runs that did not end ``ok``.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .io.outputs import write_text
from .sim.pipeline import Prepared, execute, prepare
from .sim.results import RunMetrics, dobc_improvement
from .spec.scenario import Scenario

__all__ = ["BOUNDS", "CheckRow", "check_scenario", "format_rows", "junit_xml", "write_junit"]

# key -> (what, how the value is read from the DOBC and open-loop metrics, "max" or "min")
BOUNDS: dict[str, tuple[str, Callable[[RunMetrics, RunMetrics | None], float | None], str]] = {
    "max_rms_after_transient": ("rms |x - x0| after transient [m]", lambda on, off: on.tracking.rms_after_transient, "max"),
    "max_settling_time": ("settling time [s]", lambda on, off: on.tracking.settling_time, "max"),
    "max_disturbance_rms": (
        "rms |d - dhat| after transient [m/s]",
        lambda on, off: on.disturbance.rms_estimation_error_after_transient,
        "max",
    ),
    "min_dobc_improvement": ("rms open / rms DOBC", lambda on, off: dobc_improvement(on, off), "min"),
    # Sweep bounds: read from the [sweep] runs (see SWEEP_BOUNDS), not from one run.
    "max_p95_rms_after_transient": ("p95 of rms |x - x0| over the sweep [m]", lambda on, off: None, "max"),
    "max_failed_runs": ("sweep runs not ok", lambda on, off: None, "max"),
}
SWEEP_BOUNDS = ("max_p95_rms_after_transient", "max_failed_runs")


@dataclass(frozen=True)
class CheckRow:
    """One bound of one scenario."""

    scenario: str
    key: str
    value: float | None
    bound: float | None
    passed: bool
    status: str  # run status, e.g. "ok" or "diverged"
    seconds: float

    @property
    def description(self) -> str:
        return BOUNDS[self.key][0] if self.key in BOUNDS else self.key


def check_scenario(scenario: Scenario | Prepared, *, should_stop: Callable[[], str | None] | None = None) -> list[CheckRow]:
    """Run ``scenario`` (and its DOBC-off twin when needed) and test every bound.

    A run that does not end with status ``ok`` fails every bound. A
    scenario without bounds gives one passing row with key ``(no bounds)``.
    """
    prepared = scenario if isinstance(scenario, Prepared) else prepare(scenario)
    scenario = prepared.scenario
    on = execute(prepared, dobc=scenario.observer, should_stop=should_stop).metrics
    seconds = on.wall_time_s
    off = None
    if "min_dobc_improvement" in scenario.regression and on.status != "interrupted":
        off = execute(prepared, dobc=False, should_stop=should_stop).metrics
        seconds += off.wall_time_s
    status = on.status if off is None or off.status == "ok" else f"{on.status} / open {off.status}"
    if not scenario.regression:
        return [CheckRow(scenario.name, "(no bounds)", None, None, on.status == "ok", status, seconds)]
    rows = []
    sweep = _sweep_values(scenario, should_stop) if any(k in scenario.regression for k in SWEEP_BOUNDS) else None
    for key, bound in scenario.regression.items():
        _, read, kind = BOUNDS[key]
        if key in SWEEP_BOUNDS:
            value, sweep_status, sweep_seconds = sweep[key], sweep["status"], sweep["seconds"]
            ok = sweep_status.startswith("ok") and value is not None and value <= bound
            rows.append(CheckRow(scenario.name, key, value, bound, ok, sweep_status, sweep_seconds))
            continue
        value = None if key == "min_dobc_improvement" and off is None else read(on, off)
        ok = status == "ok" and value is not None and (value <= bound if kind == "max" else value >= bound)
        rows.append(CheckRow(scenario.name, key, value, bound, ok, status, seconds))
    return rows


def _sweep_values(scenario: Scenario, should_stop) -> dict:
    """Run the scenario's ``[sweep]``: p95 of rms after transient and the count of runs not ok."""
    import time

    import numpy as np

    from .sim.sweep import check_points, make_points, sweep_rows
    from .spec.points import plan_points

    if scenario.sweep is None:
        return {"max_p95_rms_after_transient": None, "max_failed_runs": None, "status": "no [sweep] table", "seconds": 0.0}
    started = time.perf_counter()
    plan = plan_points(scenario.sweep.seeds, scenario.sweep.set)
    points = make_points(scenario, plan)
    for kind in {p.scenario.plant.kind for p in points}:
        check_points([p for p in points if p.scenario.plant.kind == kind], kind, allow_unproven=False)
    rows, stopped = sweep_rows(points, should_stop=should_stop)
    seconds = time.perf_counter() - started
    ok = [r["rms_after_transient"] for r in rows.values() if r["status"] == "ok" and r["rms_after_transient"] is not None]
    failed = len(points) - sum(r["status"] == "ok" for r in rows.values())
    return {
        "max_p95_rms_after_transient": float(np.percentile(ok, 95)) if ok else None,
        "max_failed_runs": float(failed),
        "status": f"interrupted by {stopped}" if stopped else f"ok ({len(points)} runs)",
        "seconds": seconds,
    }


def format_rows(rows: list[CheckRow]) -> str:
    """The table printed by ``consensus-mj check``."""
    lines = [f"{'scenario':<20} {'bound':<24} {'value':>10} {'limit':>10}  {'result':<6} run"]
    for row in rows:
        value = "-" if row.value is None else f"{row.value:.4g}"
        bound = "-" if row.bound is None else f"{'<=' if row.key.startswith('max') else '>='} {row.bound:.4g}"
        lines.append(
            f"{row.scenario:<20} {row.key:<24} {value:>10} {bound:>10}  {'pass' if row.passed else 'FAIL':<6} {row.status}"
        )
    failed = sum(not r.passed for r in rows)
    lines.append(f"{len(rows) - failed} passed, {failed} failed")
    return "\n".join(lines)


# Characters XML 1.0 cannot hold, even escaped.
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def _xml_text(text: str) -> str:
    return _NOT_XML.sub("\N{REPLACEMENT CHARACTER}", text)


def junit_xml(rows: list[CheckRow]) -> str:
    """JUnit XML: one testsuite, one testcase per scenario and bound."""
    failures = sum(not r.passed for r in rows)
    per_scenario = {r.scenario: sum(q.scenario == r.scenario for q in rows) for r in rows}
    suite = ET.Element(
        "testsuite", name="consensus-mj check", tests=str(len(rows)), failures=str(failures), errors="0",
        time=f"{sum({r.scenario: r.seconds for r in rows}.values()):.3f}",
    )
    for row in rows:
        # A scenario's run time is shared by its bounds, so the cases add up to the suite.
        seconds = row.seconds / per_scenario[row.scenario]
        case = ET.SubElement(suite, "testcase", classname=_xml_text(f"consensus_mj.check.{row.scenario}"), name=row.key, time=f"{seconds:.3f}")
        if not row.passed:
            value = "none" if row.value is None else f"{row.value:.6g}"
            limit = "none" if row.bound is None else f"{row.bound:.6g}"
            failure = ET.SubElement(case, "failure", message=_xml_text(f"{row.description}: {value}, bound {limit} (run {row.status})"))
            failure.text = _xml_text(f"{row.scenario}: {row.key} = {value}, bound {limit}, run status {row.status}")
    ET.indent(suite, space="  ")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suite, encoding="unicode") + "\n"


def write_junit(path: Path, rows: list[CheckRow]) -> None:
    write_text(Path(path), junit_xml(rows))
