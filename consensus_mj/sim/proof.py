"""The proof stage: the paper's conditions for a realized scenario, and the gate.

Computed once per run from eigenvalues cached per distinct graph
(:func:`consensus_mj.model.analysis.pinned_laplacian_eigenvalues`), then
used by the gate, ``consensus-mj analyze``, the summary and the recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import analysis, sampled
from ..spec.scenario import ScenarioError
from ..spec.setup import Setup

__all__ = ["Proof", "prove", "gate", "sampled_loop"]


@dataclass(frozen=True)
class Proof:
    """What was checked for a realized scenario.

    Attributes
    ----------
    report : dict
        JSON-ready facts (what ``consensus-mj analyze --json`` prints).
    proven : bool
        Every condition the gate needs holds.
    verdict : str
        One line: what the verdict rests on, or what fails.
    refusal : str or None
        The gate's one-line error (``file: key: ...``) when not proven.
    """

    report: dict
    proven: bool
    verdict: str
    refusal: str | None


def sampled_loop(setup: Setup, plant: str = "ideal") -> tuple[sampled.SampledLoop, str]:
    """The loop the run executes, as :class:`~consensus_mj.model.sampled.SampledLoop`, and what its plant covers.

    ``plant`` is the plant kind ("ideal" or "mujoco"); MuJoCo point masses are
    modelled with their servo; planar and user robots are not covered (the
    numbers are then the ideal plant's, and the text says so).
    """
    s = setup.scenario
    intersample = s.intersample
    common = dict(gamma=s.gamma, h=s.control_period, W=s.W, C=s.C, K=s.K, observer=s.observer, intersample=intersample)
    if plant == "mujoco":
        config = s.plant
        if config.robot == "point_mass":
            loop = sampled.SampledLoop(plant="mujoco", kv=config.kv, mass=config.mass, dt=config.timestep, **common)
            text = f"mujoco point-mass servo kv={config.kv:g}, m={config.mass:g}, dt={config.timestep:g}"
            return loop, text
        what = {"planar": "planar robot", "diff_drive": "differential-drive robot"}.get(config.robot, "user MJCF robot")
        return sampled.SampledLoop(plant="ideal", **common), f"not covered: {what} (numbers are the ideal plant's)"
    return sampled.SampledLoop(plant="ideal", **common), "ideal"


def _finite(value):
    return None if value is None or not math.isfinite(value) else float(value)


def prove(setup: Setup, *, plant: str = "ideal", full: bool = True) -> Proof:
    """The sampled-data loop that runs (the gate), and the paper's continuous conditions (information).

    Sampled data (:mod:`consensus_mj.model.sampled`), for the plant kind
    ``plant`` ("ideal" or "mujoco") and the controller's intersample mode:
    spectral radius of each mode's one-step error map, the largest gamma
    with every used mode Schur stable, the growth rate of the error over the
    schedule and the largest gamma keeping it negative. Switching: common
    quadratic Lyapunov functions (continuous and sampled) and a dwell time.
    Continuous: Lemma 2, Theorem 4 (10) per mode used, the Theta abscissa,
    Lemma 7 and the continuous loop over the same schedule.

    The gate: proven iff the observer is Hurwitz and the sampled loop is
    stable for its schedule (growth rate < 0; where the product is too large
    to form, every mode Schur stable and the run's dwell at least the
    dwell-time certificate).

    ``full=False`` (what a run needs) skips what only informs: the
    continuous loop over the schedule, the common Lyapunov functions, and
    the schedule bisection and dwell time when the growth rate already
    decides; those entries are then None ("computed by analyze").
    """
    s = setup.scenario
    h = s.control_period
    used = setup.used_modes()
    observer = analysis.observer_report(s.W, s.C, s.K) if s.observer else None
    modes = []
    loop, plant_text = sampled_loop(setup, plant)
    eigs = [analysis.pinned_laplacian_eigenvalues(g) for g in setup.graphs]
    radii = sampled.spectral_radius_per_mode(loop, eigs)
    for index, graph in enumerate(setup.graphs):
        report = analysis.mode_report(graph, s.gamma)
        report["used"] = index in used
        abscissa = report["tracking_spectral_abscissa"]
        if observer is not None:
            abscissa = max(abscissa, max(p[0] for p in observer["poles"]))
        report["theta_spectral_abscissa"] = abscissa
        report["sampled_spectral_radius"] = radii[index]
        modes.append(report)
    active = [m for m in modes if m["used"]]
    bound = min(m["theorem4_bound_exact"] for m in active)
    paper = min(m["theorem4_bound_paper_form"] for m in active)

    # ---- sampled data: what runs
    used_eigs = [eigs[i] for i in used]
    laplacians = {i: setup.graphs[i].pinned_laplacian for i in used}
    segments = sampled.schedule_segments(setup.modes(), len(setup.graphs), setup.schedule.period, h)
    per_mode_bound = sampled.gamma_bound_per_mode(loop, used_eigs)
    max_radius = max(radii[i] for i in used)
    single = len(segments.modes) == 1
    if single:
        growth = math.log(max_radius) / h if max_radius > 0 else -math.inf
        schedule_bound = per_mode_bound
        c_growth = max(m["theta_spectral_abscissa"] for m in active)
        c_schedule_bound = bound
    else:
        growth = sampled.schedule_growth_rate(loop, laplacians, segments)
        decided = growth is not None and growth < 0
        schedule_bound = sampled.gamma_bound_schedule(loop, laplacians, segments) if full or not decided else None
        c_growth = sampled.continuous_schedule_growth_rate(s.gamma, laplacians, segments, h) if full else None
        c_schedule_bound = sampled.continuous_gamma_bound_schedule(laplacians, segments, h) if full else None
    Ls = [laplacians[i] for i in used]
    dwell = 0.0 if single else (sampled.dwell_time_s(loop, Ls) if full or growth is None else None)
    switching = {
        "cqlf_continuous": None if single or not full else sampled.cqlf_continuous(s.gamma, Ls),
        "cqlf_sampled": None if single or not full else sampled.cqlf_sampled(loop, Ls),
        "dwell_time_s": _finite(dwell),
        "min_dwell_in_run_s": min(segments.samples) * h if not single else None,
    }
    if single:
        switching["cqlf_continuous"] = switching["cqlf_sampled"] = True  # one mode: its own Lyapunov function
    sampled_report = {
        "control_period": h,
        "intersample": loop.intersample,
        "plant": plant_text,
        "spectral_radius_per_mode": radii,
        "gamma_bound_per_mode": per_mode_bound,
        "schedule": "single mode" if single else ("periodic" if segments.periodic else "explicit switch times over the run"),
        "schedule_growth_rate_per_s": growth,
        "gamma_bound_schedule": schedule_bound,
    }
    continuous = {
        "theorem4_bound_exact": bound,
        "theorem4_bound_paper_form": paper,
        "schedule_growth_rate_per_s": c_growth,
        "gamma_bound_schedule": c_schedule_bound,
    }

    # ---- the gate
    problems, refusal = [], None
    tail = " (pass --allow-unproven to run it anyway)"
    where = f"control_period {h:g} s, intersample {loop.intersample!r}, plant {plant_text}"
    if not all(m["leader_reaches_all"] for m in active):
        problems.append("some agent is not reachable from the leader")
    if observer is not None and not observer["hurwitz"]:
        problems.append("W + K C is not Hurwitz")
        poles = np.round(analysis.observer_poles(s.W, s.C, s.K), 4).tolist()
        refusal = f"{s.source}: observer.K: W + K C is not Hurwitz (poles {poles}), Lemma 7 fails" + tail
    if growth is not None:
        stable = growth < 0
        basis = f"sampled-data loop stable for its schedule (growth {growth:.4g}/s)"
    else:
        dwell_ok = dwell is not None and math.isfinite(dwell) and dwell <= switching["min_dwell_in_run_s"] + 1e-12
        stable = max_radius < 1.0 and dwell_ok
        basis = f"every mode's sampled map Schur stable (max rho {max_radius:.6g}) and dwell {switching['min_dwell_in_run_s']:g} s >= certificate {dwell} s"
    if not stable:
        bound_used = schedule_bound if schedule_bound is not None else per_mode_bound
        which = "schedule" if schedule_bound is not None else "per-mode"
        if growth is None and max_radius < 1.0:
            reason = (f"the sampled loop is not certified for its schedule ({len(setup.graphs[0].pinning)} agents: "
                      f"the schedule product and dwell-time certificate are not computed above the size limits, docs/sampled_data.md)")
            problems.append(f"gamma = {s.gamma:g}: sampled-data loop not certified for its schedule (too large for the product)")
        else:
            reason = None
            problems.append(
                f"gamma = {s.gamma:g}: sampled-data loop unstable for its schedule (growth {growth if growth is not None else float('nan'):.4g}/s, "
                f"max per-mode rho {max_radius:.6g})"
            )
        if refusal is None:
            if reason is not None:
                refusal = f"{s.source}: controller.gamma: {s.gamma}: {reason}" + tail
            elif not s.gamma < bound_used:
                refusal = (f"{s.source}: controller.gamma: {s.gamma} is not below the sampled-data {which} bound "
                           f"{bound_used:.4g} ({where})" + tail)
            else:
                refusal = (f"{s.source}: controller.gamma: {s.gamma}: the sampled-data loop is not stable for its "
                           f"schedule (growth {growth:.4g}/s, {where})" + tail)
    continuous_ok = s.gamma < bound
    continuous_text = (
        f"continuous (paper): gamma {'<' if continuous_ok else '>='} {bound:.4g} (exact bound (10)) "
        + ("in every mode used" if continuous_ok else "in some mode used")
    )
    if problems:
        verdict = "UNPROVEN: " + "; ".join(problems) + f" [{where}]; {continuous_text} (information)"
    else:
        verdict = (
            f"proven: {basis}, gamma = {s.gamma:g}"
            + (f" < {_fmt(schedule_bound)} (sampled schedule bound)," if schedule_bound is not None else "")
            + f" < {_fmt(per_mode_bound)} (sampled per-mode bound) [{where}]"
        )
        verdict += ", W + K C Hurwitz" if observer is not None else ", no observer"
        verdict += f"; {continuous_text} (information)"
        if len(active) > 1:
            cq = switching["cqlf_sampled"]
            verdict += "; switching: " + (
                "common quadratic Lyapunov function (sampled)" if cq else
                "schedule product" if growth is not None else "dwell-time certificate"
            )
    report = {
        "scenario": s.name,
        "agents": s.n_agents,
        "axes": list(s.axes),
        "gamma": s.gamma,
        "modes": modes,
        "theorem4_bound_exact": bound,
        "theorem4_bound_paper_form": paper,
        "observer": observer,
        "observer_poles_requested": (
            None if s.observer_poles is None else [[float(z.real), float(z.imag)] for z in s.observer_poles]
        ),
        "sampled_data": sampled_report,
        "continuous": continuous,
        "switching": switching,
        "proven": not problems,
        "verdict": verdict,
    }
    return Proof(report=report, proven=not problems, verdict=verdict, refusal=refusal)


def _fmt(value) -> str:
    return "n/a (not computed)" if value is None else ("inf" if value == math.inf else f"{value:.4g}")


def gate(proof: Proof, *, allow_unproven: bool) -> None:
    """Refuse an unproven run unless ``allow_unproven``.

    Raises
    ------
    ScenarioError
        With the one-line reason (``file: key: ...``).
    """
    if not proof.proven and not allow_unproven:
        raise ScenarioError(proof.refusal or proof.verdict)
