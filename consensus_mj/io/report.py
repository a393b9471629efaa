"""Text for people: the ``analyze`` report and the run summary, rendered from typed facts.

Nothing here is parsed back; ``analyze --json`` is :func:`certificate_json`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.enums import LawKind, Omitted
from ..model.certificate import Certificate, GainBound, NetworkFacts
from ..model.netcert import DELAY_SCAN_STEPS
from ..sim.proof import LAW_NAMES, LAW_TITLES, continuous_text, fmt_bound, verdict_text
from ..sim.events import Event
from .recording_network import network_account
from ..sim.results import RunMetrics, RunResult, to_json

__all__ = ["table", "analyze_text", "certificate_json", "summary_text", "fmt_number", "event_line"]


def table(header: list[str], rows: list[list[str]], *, align: str) -> str:
    """Columns as wide as their widest cell, two spaces apart: values never run together."""
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows)]
    lines = []
    for row in [header, *rows]:
        cells = [f"{str(cell):{a}{w}}" for cell, a, w in zip(row, align, widths)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def fmt_number(value: float | None, spec: str = ".4f") -> str:
    """A metric as printed: ``-`` for none, small and large values in scientific notation."""
    if value is None:
        return "-"
    if spec == ".4f" and 0 < abs(value) < 1e-3:
        return format(value, ".2e")
    if spec == ".4f" and abs(value) >= 1e5:
        return format(value, ".4g")
    return format(value, spec)


def _complex(z: complex) -> str:
    return f"{z.real:.4g}" if abs(z.imag) < 1e-9 else f"{z.real:.4g}{'+' if z.imag > 0 else '-'}{abs(z.imag):.4g}j"


def _opt(value: Any, omitted: Any = None, spec: str = ".4g", unit: str = "") -> str:
    """A fact (with its ``unit``), or why it is missing (no unit: "n/a (...) /s" would read as a quantity)."""
    if value is None:
        return f"n/a ({omitted.value})" if omitted is not None else "n/a"
    return _fact(value, spec) + unit


def _fact(value: Any, spec: str) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, GainBound):
        return fmt_bound(value)
    if value in (math.inf, -math.inf):
        return "inf" if value > 0 else "-inf"
    return f"{value:{spec}}"


def _bound10(value: float) -> str:
    """A Theorem 4 bound as the paper quotes them (2.218, 14.574)."""
    return "none (all real)" if value == math.inf else f"{value:.3f}"


def _modes(c: Certificate) -> list[str]:
    rows = []
    for mode in c.modes:
        eig = mode.eigenvalues_Lbar
        shown = ", ".join(_complex(z) for z in eig[:6]) + (f", ... ({len(eig)} in all)" if len(eig) > 6 else "")
        rows.append([mode.name, "yes" if mode.leader_reaches_all else "NO", _bound10(mode.theorem4_bound_exact),
                     _bound10(mode.theorem4_bound_paper_form), f"{mode.continuous_abscissa:.4f}",
                     f"{mode.sampled_spectral_radius:.6f}", shown + ("" if mode.used else "  (not used)")])
    return [table(["mode", "reach", "bound (10) exact", "paper form", "continuous abscissa", "sampled rho", "eig(L + B)"],
                  rows, align="<<>>>><")]


def _observer(c: Certificate) -> list[str]:
    obs = c.observer
    im = c.internal_model
    if im is not None:
        return [f"internal model (law 'imp'): eta' = W eta + G c, u = c + v - C eta; G = "
                f"[{', '.join(f'{k:.6g}' for k in im.K)}] placed at controller.imp_poles: eig(W + G C) = "
                f"{', '.join(_complex(p) for p in im.poles)}; no observer (21)"]
    if obs is None:
        return ["observer: off (law (7), dhat = 0)" if c.law == LawKind.LAW7 else f"observer (21): none ({LAW_TITLES[c.law]})"]
    poles = ", ".join(_complex(p) for p in obs.poles)
    sym = ", ".join(f"{v:.4g}" for v in obs.symmetric_part_eigenvalues)
    placed = " (placed at the requested poles)" if obs.requested_poles is not None else ""
    return [
        f"observer: (W, C) observable: {'yes' if obs.observable else 'NO'}; K = [{', '.join(f'{k:.6g}' for k in obs.K)}]"
        f"{placed}; eig(W + K C) = {poles}: {'Hurwitz' if obs.hurwitz else 'NOT Hurwitz'}",
        f"Lemma 7 read literally (25): symmetric part of W + K C has eigenvalues {sym}: "
        f"{'negative definite' if obs.negative_definite else 'not negative definite'} "
        "(Hurwitz is what (24) needs; docs/theory.md, erratum 3)",
    ]


def _sampled(c: Certificate) -> list[str]:
    sd, ct, sw = c.sampled, c.continuous, c.switching
    law7 = ct.law7_gain is not None
    none = "n/a (not law (7)'s loop (14))"  # the reason in full is the verdict's
    rows = [
        ["gamma bound per mode (first crossing)", _bound10(ct.theorem4_bound_exact) if law7 else none,
         _opt(sd.gamma_bound_per_mode)],
        ["gamma bound for the schedule", _opt(ct.gamma_bound_schedule) if law7 else none, _opt(sd.gamma_bound_schedule)],
        ["growth rate at gamma [1/s]", _opt(ct.schedule_growth_rate_per_s) if law7 else none,
         _opt(sd.schedule_growth_rate_per_s, sd.growth_omitted)],
        ["common quadratic Lyapunov fn", _opt(sw.cqlf_continuous, sw.cqlf_omitted) if law7 else none,
         _opt(sw.cqlf_sampled, sw.cqlf_omitted)],
    ]
    head = "continuous (paper)"
    if law7 and ct.law7_gain != c.gamma:
        head = "continuous (law (7) at gamma + ki)"
    radii = ", ".join(f"{m.name} {m.sampled_spectral_radius:.6f}" for m in c.modes if m.used)
    lines = [
        f"sampled data: {sd.law.value}, control period {sd.control_period:g} s, intersample {sd.intersample.value!r}, "
        f"plant: {sd.plant}; schedule: {sd.schedule.value}",
        table(["", head, "sampled (runs)"], rows, align="<>>"),
        f"sampled spectral radius per mode: {radii}",
        f"dwell-time certificate (sampled): {_opt(sw.dwell_time_s, sw.dwell_omitted, unit=' s')}"
        + (f"; shortest dwell in the run: {sw.min_dwell_in_run_s:g} s" if sw.min_dwell_in_run_s is not None else ""),
        f"transient: the largest gain from the initial position errors to any later ones: "
        f"{_opt(sd.transient_peak_gain, sd.transient_omitted)}; per m/s of initial leader-velocity error: "
        f"{_opt(sd.velocity_peak_gain, sd.transient_omitted, unit=' s')}"
        + (f"; this run's peak error {'(exact)' if sd.prediction_exact else '(bound)'}: {sd.predicted_peak_error:.4g} m "
           f"from {sd.initial_error:.4g} m" if sd.predicted_peak_error is not None else ""),
    ]
    resolutions = {b.resolution for b in (sd.gamma_bound_per_mode, sd.gamma_bound_schedule, ct.gamma_bound_schedule)
                   if b.resolution is not None}
    if resolutions:
        lines.append("bounds are first crossings of a gamma scan (grid ratio "
                     + ", ".join(f"{r:.3g}" for r in sorted(resolutions)) + "), then bisection; stability is not "
                     "monotone in gamma, stable pockets above a crossing are listed")
    return lines


def _network_head(n: NetworkFacts) -> str:
    impaired = n.delay_steps > 0 or n.loss_rate > 0
    if not impaired and n.growth_rate_per_s is None:
        return "network: no delay, no loss (the loop above)"
    rate = "mean-square growth" if n.mean_square else "growth"
    return (f"network: delay {n.delay_steps} step(s), loss {n.loss_rate:.12g}; {rate} at them: "
            f"{_opt(n.growth_rate_per_s, n.growth_omitted, unit=' /s')}")


def _delay_margin(n: NetworkFacts) -> str:
    if n.delay_margin_steps is None:
        return _opt(None, n.delay_margin_omitted)
    top, margin = n.delay_scan_limit_steps, n.delay_margin_steps
    if top is not None and margin >= top:
        text = f"at least {margin} (every delay 0-{margin} stable"
        text += f", the scan's limit: {_scan_limit(n)})" if n.delay_scanned else f"; consensus-mj analyze --network scans further)"
    else:
        text = f"{margin} (first unstable delay {margin + 1}, scanned to {top})"
    pockets = ", ".join(f"{a}-{b}" for a, b in n.stable_delays_beyond_margin)
    return text + (f"; stable again beyond it: {pockets}" if pockets else "")


def _scan_limit(n: NetworkFacts) -> str:
    """What stops the delay scan, and what extends it."""
    if n.delay_scan_limit_steps is not None and n.lossless_delay_limit_steps is not None \
            and n.delay_scan_limit_steps >= DELAY_SCAN_STEPS:
        return f"{DELAY_SCAN_STEPS} steps, the most it scans"
    if n.mean_square and n.size_limit_rows is not None:
        return (f"beyond {n.delay_scan_limit_steps} steps the second moment with loss exceeds {n.size_limit_rows} rows; "
                f"with loss 0 the scan reaches {n.lossless_delay_limit_steps} steps")
    return f"beyond it the delayed loop exceeds {n.size_limit_rows} rows; fewer agents scan further"


def _loss_margin(n: NetworkFacts) -> str:
    where = f"mean-square, at delay {n.delay_steps}"
    if n.critical_loss_rate is None and n.critical_loss_omitted == Omitted.NOT_SCANNED and n.loss_rate > 0:
        return (f"above {n.loss_rate:.12g} (every rate scanned up to it stable; consensus-mj analyze --network scans "
                f"the whole range) ({where})")
    if n.critical_loss_rate is None:
        return f"{_opt(None, n.critical_loss_omitted)} ({where})"
    pockets = ", ".join(f"[{a:g}, {b:g}]" for a, b in n.stable_loss_pockets)
    critical = "none below 1 (every scanned rate stable)" if n.critical_loss_rate >= 1.0 else f"{n.critical_loss_rate:.4g}"
    return f"{critical} ({where})" + (f"; stable again above it: {pockets}" if pockets else "")


def _network(c: Certificate) -> list[str]:
    """The network and noise certificates (docs/network.md)."""
    n, z = c.network, c.noise
    lines = []
    if n is not None:
        lines += [_network_head(n), f"  delay margin [steps]: {_delay_margin(n)}", f"  critical loss rate: {_loss_margin(n)}"]
    if z is not None:
        head = f"noise: position_noise {z.position_noise:g} m; predicted rms tracking it adds: "
        if z.predicted_rms_tracking is None or z.rms_tracking_per_noise is None:
            lines.append(head + _opt(None, z.omitted))
        else:
            lines.append(head + f"{z.predicted_rms_tracking:.4g} m ({z.rms_tracking_per_noise:.4g} m per m of noise)")
    return lines


def analyze_text(certificate: Certificate) -> str:
    """The ``consensus-mj analyze`` report."""
    c = certificate
    lines = [f"scenario {c.scenario}: {c.agents} agents, axes {', '.join(c.axes)}, gamma = {c.gamma:g}"]
    lines += _modes(c)
    lines.append(f"Theorem 4 (law (7)): gamma < {_bound10(c.continuous.theorem4_bound_exact)} (exact (10)); the paper's "
                 f"quoted form gives {_bound10(c.continuous.theorem4_bound_paper_form)}; {continuous_text(c)}")
    lines += _observer(c)
    lines += _sampled(c)
    lines += _network(c)
    lines.append(f"verdict: {verdict_text(c)}")
    return "\n".join(lines)


def certificate_json(certificate: Certificate) -> dict:
    """``analyze --json``: the certificate's facts (complex numbers as ``[re, im]``) and the verdict line."""

    data = to_json(_arrays_first(certificate))
    data["verdict_text"] = verdict_text(certificate)
    return data


def _arrays_first(value: Any) -> Any:
    """Dataclasses to dicts keeping numpy arrays (``to_json`` then sees plain lists of them)."""
    import dataclasses

    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _arrays_first(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray) and np.iscomplexobj(value):
        return [[float(z.real), float(z.imag)] for z in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_arrays_first(v) for v in value]
    return value


def event_line(event: Event) -> str:
    """An event as one line: its time first (a text that names its own time keeps it)."""
    return event.text if " at t = " in event.text else f"t = {event.t:.2f} s: {event.text}"


def summary_text(result: RunResult) -> str:
    """The table ``run`` prints for one run."""
    m = result.metrics
    tr, dist = m.tracking, m.disturbance
    w = m.transient_s
    error = "x - delta - x0" if m.formation is not None else "x - x0"  # a formation: the error the law tracks
    rows = [
        [f"rms |{error}| after {w:g} s [m]", fmt_number(tr.rms_after_transient),
         *[fmt_number(tr.per_axis[a].rms_after_transient) for a in m.axes]],
        [f"max |{error}| at the end [m]", fmt_number(tr.max_abs_final), *[fmt_number(tr.per_axis[a].max_abs_final) for a in m.axes]],
        [f"rms |d - dhat| after {w:g} s [m/s]", fmt_number(dist.rms_estimation_error_after_transient),
         *[fmt_number(dist.per_axis_rms_estimation_error[a]) for a in m.axes]],
        [f"settling time ({tr.settling_tolerance:g} m) [s]", fmt_number(tr.settling_time, ".2f"), *["" for _ in m.axes]],
        [f"rms |{error}| after settling [m]", fmt_number(tr.rms_after_settling), *["" for _ in m.axes]],
    ]
    law = LAW_NAMES[m.law]
    lines = [f"{m.scenario}: plant {m.plant.value}, {law}, seed {m.seed}, {m.agents} agents, status {m.status.value}"]
    lines += ["  " + line for line in table(["", "all", *m.axes], rows, align="<" + ">" * (1 + len(m.axes))).splitlines()]
    if len(m.axes) > 1 and tr.rms_after_transient is not None:
        lines.append(f"  (rms over agents and axes, per coordinate: the rms of the distance |{error.replace('x', 'x_i', 1)}| "
                     f"is {fmt_number(tr.rms_after_transient * math.sqrt(len(m.axes)))} m)")
    steps = f"{m.control_steps} control steps" + (f", {m.physics_steps} physics steps" if m.physics_steps is not None else "")
    rtf = fmt_number(m.real_time_factor, ".0f")
    lines.append(f"  {steps}, wall {m.wall_time_s:.2f} s ({rtf}x real time)")
    if m.network is not None:
        lines.append(f"  {network_account(m.network)}")
    lines += [f"  {line}" for line in bodies_lines(m)]
    for event in result.events:
        if event.kind.value in ("diverged", "interrupted", "error", "warning"):
            lines.append(f"  {event_line(event)}")
    return "\n".join(lines)


def bodies_lines(m: RunMetrics) -> list[str]:
    """The run's bodies (clearance, contacts, the filter) and its verdict's claim, a line each."""
    lines = []
    sf = m.safety
    if sf is not None and m.agents > 1 and sf.min_clearance is not None:
        where = f"agents {sf.min_clearance_agents[0]} and {sf.min_clearance_agents[1]}" if sf.min_clearance_agents else ""
        contacts = (f"{sf.contact_periods} control period(s) with contacts" if sf.contact_source == "mujoco contacts" else
                    f"{sf.contact_periods} control period(s) with shells overlapping (abstract agents: they pass through "
                    "each other)")
        lines.append(f"bodies: min clearance {sf.min_clearance:.4g} m ({where} at t = {sf.min_clearance_t:.2f} s, "
                     f"at {sf.measured_at}), {contacts}")
        if sf.filter_enabled:
            fraction = fmt_number(100 * (sf.filter_active_fraction or 0.0), ".1f")
            lines.append(f"safety filter (radius {sf.radius:.3g} m): changed commands in {sf.filter_active_periods} control "
                         f"period(s) ({fraction} %), correction {sf.filter_correction_integral:.3g} m, infeasible "
                         f"{sf.infeasible_steps}, deadlocks {sf.deadlocks}")
    v = m.verdict
    if v is not None:
        acted = "; ".join(f"{a.element} in {a.periods} period(s) from t = {a.first_t:.2f} s" if a.first_t is not None
                          else f"{a.element} in {a.periods} period(s)" for a in v.acted)
        lines.append(f"verdict: {v.claim}" + (f": outside the certificate, {acted}" if acted else "")
                     + f" (covers: {v.coverage})")
    return lines
