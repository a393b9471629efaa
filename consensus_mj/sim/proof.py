"""The proof stage: the paper's conditions for a realized scenario, and the gate.

Computed once per run from eigenvalues cached per distinct graph
(:func:`consensus_mj.model.analysis.pinned_laplacian_eigenvalues`), then
used by the gate, ``consensus-mj analyze``, the summary and the recording.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import analysis
from ..spec.scenario import ScenarioError
from ..spec.setup import Setup

__all__ = ["Proof", "prove", "gate"]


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


def prove(setup: Setup) -> Proof:
    """Lemma 2, Theorem 4 (10) per mode used, Lemma 7, and the Theta abscissa.

    Per topology mode: eig(L_bar), reachability, the exact bound (10) and
    the paper's quoted form, and the spectral abscissa of Theta (31)/(36)
    (from (32)-(33); with the observer off, of (14) alone). Then
    observability, observer poles (Lemma 7, Hurwitz) and the literal
    negative-definiteness test of (25).
    """
    s = setup.scenario
    used = setup.used_modes()
    observer = analysis.observer_report(s.W, s.C, s.K) if s.observer else None
    modes = []
    for index, graph in enumerate(setup.graphs):
        report = analysis.mode_report(graph, s.gamma)
        report["used"] = index in used
        abscissa = report["tracking_spectral_abscissa"]
        if observer is not None:
            abscissa = max(abscissa, max(p[0] for p in observer["poles"]))
        report["theta_spectral_abscissa"] = abscissa
        modes.append(report)
    active = [m for m in modes if m["used"]]
    bound = min(m["theorem4_bound_exact"] for m in active)
    paper = min(m["theorem4_bound_paper_form"] for m in active)
    problems, refusal = [], None
    if not all(m["leader_reaches_all"] for m in active):
        problems.append("some agent is not reachable from the leader")
    if not s.gamma < bound:
        problems.append(f"gamma = {s.gamma:g} is not below the exact Theorem 4 bound {bound:.4g}")
        worst = min(active, key=lambda m: m["theorem4_bound_exact"])
        refusal = (
            f"{s.source}: controller.gamma: {s.gamma} is not below the exact Theorem 4 bound (10) "
            f"{bound:.4g} of topology mode {worst['name']!r} (pass --allow-unproven to run it anyway)"
        )
    if observer is not None and not observer["hurwitz"]:
        problems.append("W + K C is not Hurwitz")
        if refusal is None:
            poles = np.round(analysis.observer_poles(s.W, s.C, s.K), 4).tolist()
            refusal = (
                f"{s.source}: observer.K: W + K C is not Hurwitz (poles {poles}), "
                "Lemma 7 fails (pass --allow-unproven to run it anyway)"
            )
    if problems:
        verdict = "UNPROVEN: " + "; ".join(problems)
    else:
        verdict = f"proven: gamma = {s.gamma:g} < {bound:.4g} (exact bound (10)) in every mode used"
        verdict += ", W + K C Hurwitz" if observer is not None else ", no observer"
        if len(active) > 1:
            verdict += "; switching: each mode stable (Theorem 9 assumes this suffices, docs/theory.md)"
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
        "proven": not problems,
        "verdict": verdict,
    }
    return Proof(report=report, proven=not problems, verdict=verdict, refusal=refusal)


def gate(proof: Proof, *, allow_unproven: bool) -> None:
    """Refuse an unproven run unless ``allow_unproven``.

    Raises
    ------
    ScenarioError
        With the one-line reason (``file: key: ...``).
    """
    if not proof.proven and not allow_unproven:
        raise ScenarioError(proof.refusal or proof.verdict)
