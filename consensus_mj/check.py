"""``consensus-mj check``: run scenarios against their ``[regression]`` bounds.

A scenario's optional ``[regression]`` table bounds its metrics:

* ``max_rms_after_transient`` [m]: ``tracking.rms_after_transient``;
* ``max_settling_time`` [s]: ``tracking.settling_time`` (never settling fails);
* ``max_disturbance_rms`` [m/s]: ``disturbance.rms_estimation_error_after_transient``;
* ``min_dobc_improvement``: rms with the observer off over rms with it on
  (runs the scenario a second time with ``--no-dobc``).
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from .api import make_plant
from .io.outputs import write_text
from .sim.loop import run_loop
from .sim.proof import gate, prove
from .spec.scenario import Scenario

__all__ = ["BOUNDS", "CheckRow", "check_scenario", "format_rows", "junit_xml"]

# key -> (what, how the value is read from the DOBC and open-loop metrics, "max" or "min")
BOUNDS = {
    "max_rms_after_transient": ("rms |x - x0| after transient [m]", lambda on, off: on["tracking"]["rms_after_transient"], "max"),
    "max_settling_time": ("settling time [s]", lambda on, off: on["tracking"]["settling_time"], "max"),
    "max_disturbance_rms": ("rms |d - dhat| after transient [m/s]", lambda on, off: on["disturbance"]["rms_estimation_error_after_transient"], "max"),
    "min_dobc_improvement": (
        "rms open / rms DOBC",
        lambda on, off: (off["tracking"]["rms_after_transient"] / on["tracking"]["rms_after_transient"])
        if on["tracking"]["rms_after_transient"] and off["tracking"]["rms_after_transient"] is not None
        else None,
        "min",
    ),
}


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


def check_scenario(scenario: Scenario) -> list[CheckRow]:
    """Run ``scenario`` (and its DOBC-off twin when needed) and test every bound.

    A run that does not end with status ``ok`` fails every bound. A
    scenario without bounds gives one passing row with key ``(no bounds)``.
    """
    setup = scenario.realize()
    gate(prove(setup), allow_unproven=False)
    on = run_loop(setup, make_plant(setup, scenario.plant.kind), dobc=scenario.observer)
    seconds = on.wall_time_s
    off = None
    if "min_dobc_improvement" in scenario.regression:
        off = run_loop(setup, make_plant(setup, scenario.plant.kind), dobc=False)
        seconds += off.wall_time_s
    status = on.status if off is None or off.status == "ok" else f"{on.status} / open {off.status}"
    if not scenario.regression:
        return [CheckRow(scenario.name, "(no bounds)", None, None, on.status == "ok", status, seconds)]
    rows = []
    for key, bound in scenario.regression.items():
        _, read, kind = BOUNDS[key]
        value = read(on.metrics, None if off is None else off.metrics)
        ok = status == "ok" and value is not None and (value <= bound if kind == "max" else value >= bound)
        rows.append(CheckRow(scenario.name, key, value, bound, ok, status, seconds))
    return rows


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
        case = ET.SubElement(suite, "testcase", classname=f"consensus_mj.check.{row.scenario}", name=row.key, time=f"{seconds:.3f}")
        if not row.passed:
            value = "none" if row.value is None else f"{row.value:.6g}"
            limit = "none" if row.bound is None else f"{row.bound:.6g}"
            failure = ET.SubElement(case, "failure", message=f"{row.description}: {value}, bound {limit} (run {row.status})")
            failure.text = f"{row.scenario}: {row.key} = {value}, bound {limit}, run status {row.status}"
    ET.indent(suite, space="  ")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suite, encoding="unicode") + "\n"


def write_junit(path: Path, rows: list[CheckRow]) -> None:
    write_text(Path(path), junit_xml(rows))


class Progress:
    """A one-line progress bar on stderr, shown only on a terminal."""

    def __init__(self, total: int, *, stream=None) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.enabled = total > 1 and getattr(self.stream, "isatty", lambda: False)()

    def show(self, done: int, label: str) -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / self.total)
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} {label:<24}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * 70 + "\r")
            self.stream.flush()
