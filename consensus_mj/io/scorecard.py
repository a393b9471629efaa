"""The scorecard: every law against every named disturbance on the same seeds, through the sweep machinery.

:func:`run_scorecard` is what ``consensus-mj scorecard`` calls:

1. every cell (a law and a disturbance variant,
   :mod:`consensus_mj.spec.scorecard`) is compiled, certified and gated like
   any run (one seed per cell when the graphs are explicit, since the
   certificate does not depend on the seed then; every seed otherwise). A
   cell the gate refuses is not run unless ``allow_unproven``: its row says
   ``runs = 0``, ``proven = false``, and the refusal is reported;
2. the cells that may run go to :func:`~consensus_mj.io.sweepdir.run_sweep`
   as one :class:`~consensus_mj.spec.scorecard.ScorecardPlan`: packed
   batches, worker processes or Dask, ``runs.csv`` after every batch,
   ``--resume``;
3. the rows are summarized per cell into ``DIR/scorecard.csv``
   (:data:`COLUMNS`), a Markdown table (:func:`markdown_table`), a heat map
   ``DIR/scorecard.png`` (matplotlib, the ``plot`` extra) and optionally a
   JUnit report (one test case per cell: it fails when the cell's runs did
   not all end ``ok`` or its law is not proven).

Statistics of a cell are over its runs that have the metric (a run that
diverged keeps the metrics of what it simulated); ``settling_time`` of a run
that never settled counts as infinite.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.enums import LawKind, RunStatus
from ..core.errors import BadInput, Interrupted, MissingEnvironment
from ..sim.pipeline import prepare_setup
from ..sim.proof import law_kind, refusal_text
from ..sim.sweep import SweepRow
from ..spec.scorecard import ScorecardPlan
from ..spec.schema import Scenario
from ..spec.setup import realize
from .outputs import OutputRefused, write_text
from .sweepdir import SweepOutcome, claimed_directory, run_sweep

__all__ = ["COLUMNS", "ScorecardRow", "ScorecardOutcome", "run_scorecard", "summarize", "format_csv", "markdown_table",
           "write_heatmap", "junit_xml", "default_scorecard_dir", "check_junit_path", "SCORECARD_CSV", "SCORECARD_PNG",
           "OWN_FILES", "LAW_LABELS", "law_label"]

COLUMNS = ("law", "disturbance", "runs", "rms_after_transient_p50", "rms_after_transient_p95", "max_abs_p95",
           "settling_time_p50", "control_energy_p50", "proven")
SCORECARD_CSV = "scorecard.csv"
SCORECARD_PNG = "scorecard.png"
# Every file a scorecard directory holds (its own two, then the sweep's): a JUnit report may be none of them.
OWN_FILES = (SCORECARD_CSV, SCORECARD_PNG, "runs.csv", "summary.json", "provenance.json", "scenario.toml")
# Agents per packed simulation: small enough that the costly cells (turbulence is evaluated mode by mode at every
# agent) are split over the workers instead of landing in one batch (the rounds of equal batches split every
# structure over the workers too). The paper case's 256 runs on 2 workers: 1 min 7 s at 96, 1 min 11 s at 128,
# 1 min 16 s at 64 (smaller packed models cost more per run).
SCORECARD_AGENTS_PER_BATCH = 96
# How a law is named in the Markdown table and the heat map (scorecard.csv keeps the controller.law value): the PI
# compiles to exactly law (7) with its integral gain raised to gamma + ki (model/law.py), and says so.
LAW_LABELS = {LawKind.PI: "pi (law (7) at gamma + ki)"}


def law_label(law: LawKind) -> str:
    """The law's name in the table and the heat map (:data:`LAW_LABELS`, else its ``controller.law`` value)."""
    return LAW_LABELS.get(law, law.value)


@dataclass(frozen=True)
class ScorecardRow:
    """One cell of the scorecard (the columns of ``scorecard.csv``; metrics [m], [s], [m^2/s^2])."""

    law: LawKind
    disturbance: str
    runs: int
    rms_after_transient_p50: float | None
    rms_after_transient_p95: float | None
    max_abs_p95: float | None
    settling_time_p50: float | None
    control_energy_p50: float | None
    proven: bool
    not_ok: int = 0  # runs that did not end ok (shown in the Markdown table)
    refusal: str | None = None  # the gate's line, for a cell not run


@dataclass(frozen=True)
class ScorecardOutcome:
    rows: tuple[ScorecardRow, ...]
    sweep: SweepOutcome | None  # None when no cell could run
    directory: Path
    figure: Path | None
    figure_note: str | None  # why the heat map was not written
    complete: bool = True  # False: the sweep stopped (signal, lost worker); no table or heat map was written


def default_scorecard_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{scenario.name}-scorecard"


def _gate_cells(scenario: Scenario, plan: ScorecardPlan,
                should_stop: Callable[[], str | None] | None = None) -> dict[tuple[LawKind, str], str | None]:
    """Each cell's refusal line (None: proven), from its points' certificates (``should_stop`` polled per point)."""
    by_cell: dict[tuple[LawKind, str], str | None] = {}
    every_seed = scenario.topology.generate is not None  # random graphs: the certificate depends on the seed
    for point in plan.iter_points():
        stop = should_stop() if should_stop is not None else None
        if stop:
            raise Interrupted(stop)
        cell = (LawKind(point.values[0]), str(point.values[1]))
        if cell in by_cell and (by_cell[cell] is not None or not every_seed):
            continue
        point_scenario = plan.scenario_of(scenario, point)
        setup = realize(point_scenario)
        prepared = prepare_setup(setup, law=law_kind(point_scenario), allow_unproven=True)
        c = prepared.certificate
        by_cell[cell] = None if c.proven else f"seed {point.seed}: {refusal_text(c, point_scenario)}"
    return by_cell


def check_junit_path(junit: Path, target: Path) -> None:
    """A JUnit report may not be the scorecard's directory or one of the files it writes there (checked before any work).

    Raises
    ------
    OutputRefused
        One line naming ``--junit``.
    """
    try:
        same_dir = junit.resolve().parent == target.resolve()
        is_target = junit.resolve() == target.resolve()
    except (OSError, RuntimeError):
        return  # check_output_path names what is wrong with the path itself
    if is_target or (same_dir and junit.name in OWN_FILES):
        raise OutputRefused(f"--junit {junit}: is the scorecard's directory or one of its files "
                            f"({', '.join(OWN_FILES)}): give another path")


def run_scorecard(scenario: Scenario, plan: ScorecardPlan, *, out: Path | None = None, workers: int | None = None,
                  scheduler: str | None = None, resume: bool = False, force: bool = False, allow_unproven: bool = False,
                  argv: Sequence[str] | None = None, should_stop: Callable[[], str | None] | None = None,
                  interruptible: Callable[[], AbstractContextManager[Any]] | None = None,
                  on_progress: Callable[[int, int], None] | None = None,
                  log: Callable[[str], None] | None = None) -> ScorecardOutcome:
    """Gate the cells, run the sweep, write ``scorecard.csv`` and the heat map (module docstring).

    The table and the heat map are written under the sweep directory's lock, only into a directory the sweep
    accepted (a foreign or a run directory is refused, as for ``sweep``), and only when every run of the plan is
    done: an interrupted or stopped scorecard leaves ``runs.csv`` (finish with ``--resume``) and no table.

    Raises
    ------
    BadInput
        A point that cannot be made (one line), a directory that cannot take the sweep.
    MissingEnvironment, WriteFault, Interrupted
        As :func:`~consensus_mj.io.sweepdir.run_sweep`.
    """
    target = Path(out) if out is not None else default_scorecard_dir(scenario)
    with (interruptible or contextlib.nullcontext)():
        refusals = _gate_cells(scenario, plan, should_stop)
    runnable = [cell for cell in plan.cells if allow_unproven or refusals[cell] is None]
    if log is not None:
        for cell in plan.cells:
            if refusals[cell] is not None and cell not in runnable:
                log(f"  not run: {cell[0].value} / {cell[1]}: {refusals[cell]}")
    window = f"after {scenario.transient:g} s" if scenario.transient is not None else "over the window"
    title = (f"{scenario.name}: rms tracking error {window}; colour: p50 over {len(plan.seeds)} seeds "
             f"({plan.describe()['seeds']}), p95 beside it")
    written: dict[str, Any] = {}

    def finish(outcome: SweepOutcome | None) -> None:
        """Under the lock: the table and the heat map of a complete plan."""
        if outcome is not None and (outcome.interrupted_by or outcome.worker_lost):
            return
        rows = summarize(plan, outcome.rows if outcome is not None else (), refusals)
        write_text(target / SCORECARD_CSV, format_csv(rows))
        written.update(rows=rows, figure=target / SCORECARD_PNG, note=None)
        try:
            write_heatmap(target / SCORECARD_PNG, rows, title=title)
        except (BadInput, MissingEnvironment) as error:  # matplotlib missing: the table stands without its figure
            written.update(figure=None, note=str(error))

    outcome = None
    if runnable:
        outcome = run_sweep(scenario, plan.with_cells(runnable), out=target, workers=workers, scheduler=scheduler,
                            resume=resume, force=force, allow_unproven=allow_unproven, argv=argv,
                            should_stop=should_stop, interruptible=interruptible, on_progress=on_progress, log=log,
                            agents_per_batch=SCORECARD_AGENTS_PER_BATCH, owned=OWN_FILES[:2], on_done=finish)
    else:
        with claimed_directory(target, resume=resume, force=force):
            finish(None)
    rows = written.get("rows", summarize(plan, outcome.rows if outcome is not None else (), refusals))
    return ScorecardOutcome(rows=rows, sweep=outcome, directory=target, figure=written.get("figure"),
                            figure_note=written.get("note"), complete="rows" in written)


# ---------------------------------------------------------------- summary ---


def _percentile(values: Sequence[float], q: float) -> float | None:
    """Linear-interpolated percentile that keeps infinities (an inf neighbour gives inf); None for no values."""
    if not values:
        return None
    a = sorted(values)
    pos = (len(a) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    if math.isinf(a[lo]) or math.isinf(a[hi]):
        return math.inf
    return a[lo] + (a[hi] - a[lo]) * (pos - lo)


def _values(rows: Sequence[SweepRow], name: str, *, missing_is_inf: bool = False) -> list[float]:
    out = []
    for r in rows:
        v = r.metric(name)
        if v is None and missing_is_inf and r.status == RunStatus.OK:
            v = math.inf  # never settled
        if v is not None:
            out.append(v)
    return out


def summarize(plan: ScorecardPlan, rows: Sequence[SweepRow], refusals: dict[tuple[LawKind, str], str | None]) -> tuple[ScorecardRow, ...]:
    """One :class:`ScorecardRow` per cell of ``plan``, in table order."""
    out = []
    for law, name in plan.cells:
        cell = [r for r in rows if r.values == (law.value, name)]
        out.append(ScorecardRow(
            law=law, disturbance=name, runs=len(cell),
            rms_after_transient_p50=_percentile(_values(cell, "rms_after_transient"), 50),
            rms_after_transient_p95=_percentile(_values(cell, "rms_after_transient"), 95),
            max_abs_p95=_percentile(_values(cell, "max_abs_after_transient"), 95),
            settling_time_p50=_percentile(_values(cell, "settling_time", missing_is_inf=True), 50),
            control_energy_p50=_percentile(_values(cell, "control_energy"), 50),
            proven=refusals[(law, name)] is None, not_ok=sum(r.status != RunStatus.OK for r in cell),
            refusal=refusals[(law, name)]))
    return tuple(out)


def _cell(value: float | None) -> str:
    if value is None:
        return ""
    return "inf" if math.isinf(value) else repr(float(f"{value:.6g}"))


def format_csv(rows: Sequence[ScorecardRow]) -> str:
    """The text of ``scorecard.csv``: :data:`COLUMNS`, one line per cell."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in rows:
        writer.writerow([r.law.value, r.disturbance, str(r.runs), _cell(r.rms_after_transient_p50),
                         _cell(r.rms_after_transient_p95), _cell(r.max_abs_p95), _cell(r.settling_time_p50),
                         _cell(r.control_energy_p50), "true" if r.proven else "false"])
    return buffer.getvalue()


def _md(value: float | None, unit: str = "") -> str:
    if value is None:
        return "–"
    if math.isinf(value):
        return "never"
    return f"{value:.3g}{unit}"


def markdown_table(rows: Sequence[ScorecardRow]) -> str:
    """The scorecard as a Markdown table (one row per cell; the best p50 rms of each disturbance in bold)."""
    best: dict[str, float] = {}
    for r in rows:
        if r.rms_after_transient_p50 is not None:
            best[r.disturbance] = min(best.get(r.disturbance, math.inf), r.rms_after_transient_p50)
    lines = ["| law | disturbance | runs | rms p50 [m] | rms p95 [m] | max abs p95 [m] | settling p50 [s] | "
             "control energy p50 [m²/s²] | proven |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        rms = _md(r.rms_after_transient_p50)
        if r.rms_after_transient_p50 is not None and r.rms_after_transient_p50 == best.get(r.disturbance):
            rms = f"**{rms}**"
        runs = str(r.runs) + (f" ({r.not_ok} not ok)" if r.not_ok else "")
        lines.append(f"| {law_label(r.law)} | {r.disturbance} | {runs} | {rms} | {_md(r.rms_after_transient_p95)} | "
                     f"{_md(r.max_abs_p95)} | {_md(r.settling_time_p50)} | {_md(r.control_energy_p50)} | "
                     f"{'yes' if r.proven else 'no'} |")
    return "\n".join(lines)


def write_heatmap(path: Path, rows: Sequence[ScorecardRow], *, title: str) -> None:
    """Laws x disturbances, coloured by the p50 rms (log scale), each cell annotated; atomic PNG.

    Raises
    ------
    MissingEnvironment
        matplotlib is not installed.
    """
    from .figures import _pyplot, _save

    plt = _pyplot()
    import numpy as np
    from matplotlib.colors import LogNorm

    laws = list(dict.fromkeys(r.law.value for r in rows))
    names = list(dict.fromkeys(r.disturbance for r in rows))
    grid = np.full((len(laws), len(names)), np.nan)
    for r in rows:
        if r.rms_after_transient_p50 is not None and math.isfinite(r.rms_after_transient_p50):
            grid[laws.index(r.law.value), names.index(r.disturbance)] = r.rms_after_transient_p50
    fig, ax = plt.subplots(figsize=(1.7 * len(names) + 2.5, 0.95 * len(laws) + 1.8))
    finite = grid[np.isfinite(grid) & (grid > 0)]
    norm = LogNorm(vmin=float(finite.min()), vmax=float(finite.max())) if finite.size and finite.min() < finite.max() else None
    image = ax.imshow(np.ma.masked_invalid(grid), cmap="viridis_r", norm=norm, aspect="auto")
    for (i, j), value in np.ndenumerate(grid):
        row = next(r for r in rows if r.law.value == laws[i] and r.disturbance == names[j])
        text = "not run" if row.runs == 0 else (f"p50 {_md(value if np.isfinite(value) else None)}\n"
                                               f"p95 {_md(row.rms_after_transient_p95)}\n"
                                               + ("proven" if row.proven else "UNPROVEN"))
        ax.text(j, i, text, ha="center", va="center", fontsize=9, color="black",
                bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "alpha": 0.6, "linewidth": 0})
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(laws)), [law_label(LawKind(law)) for law in laws])
    ax.set_xlabel("disturbance")
    ax.set_ylabel("law")
    ax.set_title(title, fontsize=10)
    fig.colorbar(image, ax=ax, label="rms after transient, p50 [m]")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def junit_xml(rows: Sequence[ScorecardRow], *, scenario: str) -> str:
    """JUnit XML: one test case per cell; it fails when the cell is not proven or a run did not end ok."""
    failures = [r for r in rows if not r.proven or r.not_ok or r.runs == 0]
    suite = ET.Element("testsuite", name=f"consensus-mj scorecard {scenario}", tests=str(len(rows)),
                       failures=str(len(failures)), errors="0", skipped="0")
    for r in rows:
        case = ET.SubElement(suite, "testcase", classname=f"scorecard.{scenario}", name=f"{r.law.value}/{r.disturbance}")
        if r in failures:
            why = r.refusal if r.refusal else f"{r.not_ok} of {r.runs} run(s) did not end ok"
            ET.SubElement(case, "failure", message=why).text = why
        ET.SubElement(case, "system-out").text = (f"runs {r.runs}, rms p50 {_md(r.rms_after_transient_p50)} m, "
                                                  f"p95 {_md(r.rms_after_transient_p95)} m")
    ET.indent(suite, space="  ")
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suite, encoding="unicode") + "\n"
