"""Markdown of a run for the recording's Summary and Conditions panes, rendered from typed facts.

Everything shown about the proof comes from the run's own
:class:`~consensus_mj.model.certificate.Certificate` (a comparison's DOBC
run and its law (7) run each have theirs); nothing is parsed back from text.
A quantity the certificate did not compute (None) is shown with the
:class:`~consensus_mj.core.enums.Omitted` reason it carries. One renderer
per section, so each can be read (and tested) alone. No rerun import here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..core.enums import Coverage, LawKind, Omitted, PlantKind
from ..model.certificate import Basis, Certificate, Problem, ProblemKind
from ..model.certify import TRANSIENT_WARNING_RATIO
from ..sim.proof import LAW_TITLES, continuous_text, fmt_bound, network_text, verdict_text
from ..sim.results import RunMetrics, RunResult, rms_ratio
from ..spec.schema import Scenario
from .recording_network import network_account
from .report import bodies_lines
from .scene import GraphFacts

__all__ = ["LAW_NAMES", "summary_markdown", "conditions_markdown", "verdict_summary", "quantity", "SHOWN_MODES",
           "SweepRank", "compare_markdown", "graph_markdown", "saturation_line", "estimates_disturbance"]

LAW_NAMES = LAW_TITLES  # one naming of the laws, shared with the verdict text
# Modes listed in the Conditions table (consensus-mj analyze lists them all).
SHOWN_MODES = 6
THEORY = "docs/theory.md"


def quantity(value: float | None, omitted: Omitted | None = None, *, spec: str = ".4g", unit: str = "",
             missing: str | None = None) -> str:
    """A number with its unit, ``inf``, or ``n/a (why)``.

    Parameters
    ----------
    value : float or None
    omitted : Omitted, optional
        Why ``value`` is None (a certificate's reason).
    missing : str, optional
        The reason to give when ``value`` is None and ``omitted`` is not given.
    """
    if value is None:
        reason = omitted.value if omitted is not None else missing
        return f"n/a ({reason})" if reason else "n/a"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    separator = "" if unit.startswith("/") else " "  # 1.5 m, but -0.1/s
    return f"{format(value, spec)}{separator + unit if unit else ''}"


def _matrix(values: np.ndarray | Sequence[float]) -> str:
    return str(np.round(np.asarray(values, dtype=float), 6).tolist())


def _complex(values: np.ndarray) -> str:
    """Complex numbers as ``-1``, ``-0.5+2j``, sorted by real part."""
    return ", ".join(f"{z.real:.4g}" + ("" if abs(z.imag) < 1e-9 else f"{z.imag:+.4g}j")
                     for z in sorted(np.asarray(values, dtype=complex).ravel(), key=lambda z: (z.real, z.imag)))


# ------------------------------------------------------------------ verdict --


def _problem(c: Certificate, problem: Problem) -> str:
    """One reason a loop is not proven, with the file key to change."""
    sd, sw = c.sampled, c.switching
    if problem.kind == ProblemKind.UNREACHABLE:
        agents = sorted({a for m in c.used_modes() for a in m.unreachable_agents})
        text = f"agent(s) {', '.join(map(str, agents))} not reachable from the leader (Lemma 2)"
    elif problem.kind == ProblemKind.OBSERVER:
        poles = _complex(c.observer.poles) if c.observer is not None else "?"
        text = f"W + K C is not Hurwitz (eigenvalues {poles}; Lemma 7)"
    elif problem.kind == ProblemKind.NOT_CERTIFIED:
        text = (f"every mode's sampled map is Schur stable, but the switched loop is not certified (schedule product: "
                f"{quantity(sd.schedule_growth_rate_per_s, sd.growth_omitted)}; dwell-time certificate "
                f"{quantity(sw.dwell_time_s, sw.dwell_omitted, unit='s')} against a shortest dwell of "
                f"{quantity(sw.min_dwell_in_run_s, missing='one mode', unit='s')})")
    elif sd.schedule_growth_rate_per_s is not None:
        text = f"the sampled loop grows over its schedule ({sd.schedule_growth_rate_per_s:.4g}/s)"
    else:
        text = f"a mode's sampled map is not Schur stable (max rho {max(sd.spectral_radius_per_mode):.6g})"
    return f"{text} [{problem.key}]"


def verdict_summary(c: Certificate) -> str:
    """The verdict in one short line: what it rests on (proven) or every problem (unproven)."""
    law = LAW_NAMES[c.law]  # the certificate's own law: a comparison's runs each show theirs
    if not c.proven:
        problems = "; ".join(_problem(c, p) for p in c.verdict.problems)
        return f"UNPROVEN for {law} (refused without --allow-unproven): {problems}"
    sd, sw = c.sampled, c.switching
    # With delay or loss the growth above is the loop without them; the network facts are of the loop that ran.
    net = network_text(c)
    net = f"; with its {net}" if net else ""
    if c.verdict.basis == Basis.DWELL_TIME:
        return (f"proven for {law}: every mode's sampled map is Schur stable (max rho {max(sd.spectral_radius_per_mode):.6g}) and "
                f"the shortest dwell {quantity(sw.min_dwell_in_run_s, unit='s')} is at least the dwell-time certificate "
                f"{quantity(sw.dwell_time_s, sw.dwell_omitted, unit='s')}{net}")
    basis = c.verdict.basis.value if c.verdict.basis is not None else "proven"
    alone = c.unstable_alone()  # the product can be stable although a mode alone is not
    caveat = f", although mode(s) {', '.join(repr(m.name) for m in alone)} alone are not Schur stable" if alone else ""
    growth = quantity(sd.schedule_growth_rate_per_s, sd.growth_omitted, unit='/s')
    return f"proven for {law}: {basis} (growth {growth}{' without the network' if net else ''}){caveat}{net}"


def _coverage_note(c: Certificate) -> str:
    """A warning when the certified numbers do not model this robot (planar, wheeled, user MJCF)."""
    return f"; **{c.sampled.plant}**" if c.sampled.coverage == Coverage.NOT_COVERED else ""


# ------------------------------------------------------------------ summary --


@dataclass(frozen=True)
class SweepRank:
    """Where a run recorded again from a sweep (``sweep --record-worst``) ranks in it, and why.

    Attributes
    ----------
    metric : str
        The ranking column of ``runs.csv`` (``rms_after_transient``).
    rank, runs : int
        1 for the worst, of ``runs`` rows with that metric.
    value, p50, p95 : float
        This run's value and the sweep's percentiles of the metric [m].
    point : str
        The point (its swept values and seed).
    why : tuple of str
        What sets it apart, each one line (:func:`consensus_mj.io.sweepdir.worst_rank`).
    """

    metric: str
    rank: int
    runs: int
    value: float
    p50: float
    p95: float
    point: str
    why: tuple[str, ...]


def _sweep_lines(rank: SweepRank) -> list[str]:
    where = "worst" if rank.rank == 1 else f"rank {rank.rank}"
    lines = [f"**Sweep:** {where} of {rank.runs} runs by {rank.metric} ({rank.point}): **{rank.value:.4g} m** against the "
             f"sweep's p50 {rank.p50:.4g} m and p95 {rank.p95:.4g} m ({rank.value / rank.p50:.2g}x the median)"
             if rank.p50 > 0 else f"**Sweep:** {where} of {rank.runs} runs by {rank.metric} ({rank.point})"]
    return lines + [f"- why: {line}" for line in rank.why]


def estimates_disturbance(result: RunResult) -> bool:
    """The run's law estimates the disturbance (``d_hat``): the DOBC's observer, the ESO, or a user's law that sets it."""
    law = result.metrics.law
    if law in (LawKind.DOBC, LawKind.ESO):
        return True
    return law == LawKind.PYTHON and bool(np.any(result.d_hat))


def saturation_line(result: RunResult) -> str | None:
    """One line on the actuators: at a limit (how long) or never, when the plant has limits."""
    saturation = result.metrics.saturation
    if saturation is None:
        return None
    if not saturation.periods:
        names = ", ".join(limit.limit for limit in saturation.limits)
        return f"**Actuators:** never at a limit ({names}; checked each control period on MuJoCo's actuator state)"
    reached = [limit for limit in saturation.limits if limit.periods]
    parts = "; ".join(f"{limit.limit}: {limit.saturated_time_s:.3g} s, up to {limit.max_agents} robots, from t = "
                      f"{limit.first_t:.2f} s" for limit in reached)
    return (f"**Actuators: SATURATED** in {saturation.periods} control period(s) ({saturation.saturated_time_s:.3g} s): "
            f"{parts}; the certified loop assumes no saturation (Events)")


def _results_table(result: RunResult) -> list[str]:
    """The run's headline metrics; a None metric says why (docs/theory.md, section 6)."""
    m = result.metrics
    tr, dist = m.tracking, m.disturbance
    window = (f"no samples after {m.transient_s:g} s (the run stopped at {m.simulated_time:g} s)"
              if m.simulated_time <= m.transient_s else "undefined")
    return [
        "| result | value |",
        "| --- | --- |",
        f"| rms x - x0 after {m.transient_s:g} s (per coordinate, over agents and axes) | "
        f"{quantity(tr.rms_after_transient, unit='m', missing=window)} |",
        f"| max x - x0 at the end | {quantity(tr.max_abs_final, unit='m', missing='no samples')} |",
        f"| settling time ({tr.settling_tolerance:g} m) | "
        f"{quantity(tr.settling_time, spec='.2f', unit='s', missing='not settled within the run')} |",
        f"| rms x - x0 after settling | {quantity(tr.rms_after_settling, unit='m', missing='not settled')} |",
        f"| rms d - d_hat after {m.transient_s:g} s | "
        f"{quantity(dist.rms_estimation_error_after_transient, unit='m/s', missing=window)} |",
    ]


def summary_markdown(scenario: Scenario, result: RunResult, certificate: Certificate, title: str, *,
                     notes: Sequence[str] = (), sweep: SweepRank | None = None) -> str:
    """The Summary pane: status, the results, the run's verdict in one line, display notes.

    Kept to about 20 lines: it is read in the viewer's default pane without scrolling.

    Parameters
    ----------
    scenario : Scenario
        The scenario the run executed (description, seed, team).
    result : RunResult
        Its status and metrics.
    certificate : Certificate
        Of the law the run executed.
    title : str
        The pane's heading.
    notes : sequence of str
        Lines on how the recording draws the run (bullets at the end).
    sweep : SweepRank, optional
        Where the run ranks in the sweep it was recorded from (first, after the status).
    """
    s, m = scenario, result.metrics
    status = (f"**Status:** {m.status.value} · plant **{m.plant.value}** · {LAW_NAMES[m.law]} · seed {s.seed} · "
              f"{s.agents} agents · axes {', '.join(s.axes)}")
    actuators = saturation_line(result)
    lines = [
        f"### {title}", "", s.description.strip(), "", status, "",
        *([*_sweep_lines(sweep), ""] if sweep is not None else []),
        *_results_table(result), "",
        f"**Verdict:** {verdict_summary(certificate)}{_coverage_note(certificate)} (details: Conditions)", "",
        *([actuators, ""] if actuators else []),
        *([f"**Network:** {network_account(m.network).removeprefix('network: ')}", ""] if m.network is not None else []),
        *_scope_lines(m),
        *[f"- {note}" for note in notes],
    ]
    return "\n".join(lines)


def _scope_lines(m: RunMetrics) -> list[str]:
    """The run's bodies (clearance, contacts, the filter), what the certificate does not model, and what acted."""
    shown = bodies_lines(m)  # one bullet, before the display notes' (the pane is read without scrolling)
    if m.verdict is not None and m.verdict.uncovered:
        shown.append("not modelled by the certificate: " + "; ".join(u["text"] for u in m.verdict.uncovered))
    return [f"- {'; '.join(shown)}"] if shown else []


def compare_markdown(runs: Sequence[tuple[str, RunMetrics]]) -> str:
    """The comparison's summary: the improvement factor, both rms, both settling times (DOBC run first)."""
    lines = ["### DOBC vs open: what the observer buys", "",
             "| run | rms x - x0 after the transient (per coordinate) | max at the end | settling time | actuators at a limit |",
             "| --- | --- | --- | --- | --- |"]
    for name, m in runs:
        tr = m.tracking
        sat = "n/a (no limits)" if m.saturation is None else f"{m.saturation.saturated_time_s:.3g} s"
        lines.append(f"| {name} | {quantity(tr.rms_after_transient, unit='m', missing='undefined')} | "
                     f"{quantity(tr.max_abs_final, unit='m', missing='undefined')} | "
                     f"{quantity(tr.settling_time, spec='.2f', unit='s', missing='not settled')} | {sat} |")
    if len(runs) == 2:
        ratio = rms_ratio(runs[1][1].tracking.rms_after_transient, runs[0][1].tracking.rms_after_transient)
        text = "undefined" if ratio is None else f"**{ratio:.1f}x**"
        lines += ["", f"**DOBC improvement** (rms open / rms DOBC, same initial state, graphs and wind): {text}"]
    else:
        lines += ["", "The open run did not run (the comparison was interrupted): no improvement factor."]
    return "\n".join(lines)


def graph_markdown(facts: Sequence[GraphFacts], starts: Sequence[tuple[float, int]], *, current: int, agents: int) -> str:
    """Every mode's pinned count, in-degree spread and spanning-tree depth, and the schedule, ``current`` in bold.

    Parameters
    ----------
    facts : the modes' :class:`~consensus_mj.io.scene.GraphFacts`
    starts : (start time [s], mode index) of each stretch of the run
    current : the stretch now (an index of ``starts``)
    """
    now_t, now = starts[current]
    lines = [f"### Communication graph: {agents} agents, mode '{facts[now].name}' from t = {now_t:.2f} s", "",
             "Edges sender -> receiver (the receiver reads the sender); the leader x0 feeds the pinned agents; depth: "
             "the longest chain of listeners from x0.", "",
             "| mode | edges | pinned | in-degree min / median / max | depth from x0 |", "| --- | --- | --- | --- | --- |"]
    for i, f in enumerate(facts):
        depth = f"{f.depth}" if f.depth is not None else f"**{f.unreachable} unreachable**"
        name = f"**{f.name}** (now)" if i == now else f.name
        low, median, high = f.in_degree
        lines.append(f"| {name} | {f.edges} | {f.pinned} | {low} / {median:g} / {high} | {depth} |")
    schedule = ", ".join((f"**{facts[m].name} from {t:.2f} s**" if k == current else f"{facts[m].name} from {t:.2f} s")
                         for k, (t, m) in enumerate(starts[:24]))
    more = f" ... {len(starts) - 24} more" if len(starts) > 24 else ""
    return "\n".join(lines + ["", f"Schedule: {schedule}{more}"])


# --------------------------------------------------------------- conditions --


def _loop_section(scenario: Scenario, result: RunResult, c: Certificate) -> list[str]:
    """The loop that runs and its sampled-data certificate (the gate)."""
    s, sd = scenario, c.sampled
    physics = ""
    if result.metrics.plant == PlantKind.MUJOCO:
        p = s.plant
        physics = (f"; MuJoCo: physics step {p.timestep:g} s, kv {p.kv:g} N s/m, mass {p.mass:g} kg, "
                   f"robot {p.bundled_robot.value if p.bundled_robot else p.robot}")
    return [
        f"**The loop that runs: sampled-data certificate, the gate ({THEORY}, section 5)**",
        f"- {LAW_NAMES[c.law]}, gamma = {c.gamma:g}; control period {sd.control_period:g} s, intersample "
        f"'{sd.intersample.value}'{physics}",
        f"- plant model: {sd.plant} (coverage: {sd.coverage.value})",
        f"- schedule: {sd.schedule.value}; growth rate of the error "
        f"**{quantity(sd.schedule_growth_rate_per_s, sd.growth_omitted, unit='/s')}** (stable below 0)",
        f"- spectral radius of each mode's map: max {max(sd.spectral_radius_per_mode):.6g} over "
        f"{len(sd.spectral_radius_per_mode)} mode(s)",
        f"- gamma bound, every used mode stable alone: {fmt_bound(sd.gamma_bound_per_mode)}; over the schedule: "
        f"{fmt_bound(sd.gamma_bound_schedule)}",
        _transient_line(c, floor=s.metrics.settling_tolerance),
    ]


def _transient_line(c: Certificate, *, floor: float) -> str:
    """How far the position errors grow before they decay: the worst-case gains and this run's peak.

    The peak is in bold when the run warns about it (an event at t = 0, the rule of
    :mod:`consensus_mj.sim.pipeline`): above TRANSIENT_WARNING_RATIO times the initial
    error, or ``floor`` [m] (the settling tolerance) if that is larger.
    """
    sd = c.sampled
    if sd.predicted_peak_error is None:
        run = "n/a (certified without this run's initial state)"
    else:
        how = "exact, the loop's own response" if sd.prediction_exact else "a bound from the gains"
        run = f"{quantity(sd.predicted_peak_error, unit='m')} ({how}) from {quantity(sd.initial_error, unit='m')}"
        if sd.initial_error is not None and sd.predicted_peak_error > TRANSIENT_WARNING_RATIO * max(sd.initial_error, floor):
            run = f"**{run}**"
    return (f"- transient: worst-case peak gain from the initial position errors "
            f"{quantity(sd.transient_peak_gain, sd.transient_omitted)}, per m/s of initial leader-velocity error "
            f"{quantity(sd.velocity_peak_gain, sd.transient_omitted, unit='s')}; this run's peak error {run}")


def _continuous_section(c: Certificate) -> list[str]:
    """The paper's continuous-time conditions: information, the run is sampled."""
    ct = c.continuous
    real_only = "every eigenvalue of L_bar is real: no bound"
    head = f"**The paper's continuous-time conditions (information; {THEORY}, section 2)**"
    if ct.law7_gain is None:
        return [head, f"- {continuous_text(c)}; for law (7) on these graphs, bound (10) exact: "
                      f"{quantity(ct.theorem4_bound_exact)}"]
    pi = "" if ct.law7_gain == c.gamma else f" (on gamma + ki = {ct.law7_gain:g}: the PI is law (7) at gamma + ki)"
    return [
        head + pi,
        f"- Theorem 4 bound (10), exact: **{quantity(ct.theorem4_bound_exact)}**"
        + (f" ({real_only})" if math.isinf(ct.theorem4_bound_exact) else "")
        + f"; the paper's quoted form min Re/Im^2: {quantity(ct.theorem4_bound_paper_form)} ({THEORY}, section 3, erratum 5)",
        f"- continuous growth rate over the schedule: "
        f"{quantity(ct.schedule_growth_rate_per_s, ct.gamma_bound_schedule.omitted, unit='/s')}; "
        f"gamma bound over the schedule: {fmt_bound(ct.gamma_bound_schedule)}",
    ]


def _observer_section(scenario: Scenario, c: Certificate) -> list[str]:
    """The exosystem and, for the DOBC, the observer's Lemma 7 facts."""
    d = scenario.disturbance
    assert d.C is not None  # settled by spec.checks.settle
    lines = [f"**Disturbance and observer ({THEORY}, section 1)**",
             f"- W = {_matrix(d.W)}, C = {_matrix(d.C)}" + ("" if d.enabled else " (disturbance off: d = 0)")]
    o = c.observer
    if o is None and c.law == LawKind.ESO:
        return lines + [f"- extended-state observer: both poles at -{scenario.controller.eso_bandwidth:g} rad/s "
                        "(controller.eso_bandwidth); its estimate d_hat is drawn against d (Disturbance, Estimation error)"]
    if o is None:
        return lines + [f"- no disturbance estimate: {LAW_NAMES[c.law]}, d_hat = 0"]
    placed = f" (placed at the requested poles {_complex(o.requested_poles)})" if o.requested_poles is not None else ""
    return lines + [
        f"- K = {_matrix(o.K)}{placed}; (W, C) {'observable' if o.observable else '**not observable**'}",
        f"- eig(W + K C) = {_complex(o.poles)}: {'Hurwitz' if o.hurwitz else '**NOT Hurwitz**'} (Lemma 7); the literal "
        f"test of (25), symmetric part negative definite: {'yes' if o.negative_definite else 'no'} "
        f"(eigenvalues {', '.join(f'{v:.4g}' for v in o.symmetric_part_eigenvalues)}; {THEORY}, section 3, erratum 3)",
    ]


def _switching_section(c: Certificate) -> list[str]:
    """Certificates for switching among the used modes (the schedule product decides when it is formed)."""
    sw = c.switching

    def cqlf(value: bool | None) -> str:
        return quantity(None, sw.cqlf_omitted) if value is None else ("exists" if value else "none found")

    return [
        f"**Switching ({THEORY}, section 3, item 6)**",
        f"- common quadratic Lyapunov function: continuous {cqlf(sw.cqlf_continuous)}; sampled {cqlf(sw.cqlf_sampled)}",
        f"- dwell-time certificate {quantity(sw.dwell_time_s, sw.dwell_omitted, unit='s')}; shortest dwell in the run "
        f"{quantity(sw.min_dwell_in_run_s, missing=Omitted.NO_SWITCHING.value, unit='s')}",
    ]


def _modes_table(c: Certificate) -> list[str]:
    """Per mode: the continuous bounds and abscissa, the sampled spectral radius (the first SHOWN_MODES)."""
    lines = ["| mode | used | exact bound (10) | paper form | continuous abscissa | sampled rho |",
             "| --- | --- | --- | --- | --- | --- |"]
    for m in c.modes[:SHOWN_MODES]:
        lines.append(f"| {m.name} | {'yes' if m.used else 'no'} | {quantity(m.theorem4_bound_exact)} | "
                     f"{quantity(m.theorem4_bound_paper_form)} | {m.continuous_abscissa:.4f} | "
                     f"{m.sampled_spectral_radius:.6f} |")
    if len(c.modes) > SHOWN_MODES:
        lines.append(f"| ... {len(c.modes) - SHOWN_MODES} more (consensus-mj analyze) | | | | | |")
    return lines


def conditions_markdown(scenario: Scenario, result: RunResult, certificate: Certificate, title: str) -> str:
    """The Conditions pane: the full verdict, then every fact of the run's certificate, one section each.

    Parameters as :func:`summary_markdown`; a quantity the certificate did not compute gives its
    :class:`~consensus_mj.core.enums.Omitted` reason.
    """
    head = [f"### {title}: gains and conditions", "", f"**Verdict:** {verdict_text(certificate)}"]
    sections = [
        _loop_section(scenario, result, certificate),
        _continuous_section(certificate),
        _observer_section(scenario, certificate),
        _switching_section(certificate),
        _modes_table(certificate),
    ]
    body = "\n\n".join("\n".join(lines) for lines in sections) + "\n"
    absent = f"n/a ({Omitted.NOT_NEEDED.value})"
    if absent in body:  # one line says where they come from, instead of the reason at every one
        head += ["", f"Figures marked n/a ({NOT_NEEDED_MARK}) are not needed by the gate, so the run does not spend time "
                 f"on them: `consensus-mj analyze {certificate.scenario}` computes every one (gamma bounds, common "
                 "Lyapunov function, dwell time, growth rates) and prints them beside the sampled ones."]
        body = body.replace(absent, f"n/a ({NOT_NEEDED_MARK})")
    return "\n".join(head) + "\n\n" + body


# What an absent figure the gate did not need says in the Conditions pane (the note above them says where it comes from).
NOT_NEEDED_MARK = "analyze"
