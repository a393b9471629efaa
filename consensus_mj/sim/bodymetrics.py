"""One run's body record as metrics, events and the verdict's ``acted``: what happened outside the certificate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.enums import Element, EventKind, PlantKind
from .events import Event
from .results import (Acted, ContactRecord, FormationMetrics, SafetyMetrics, SaturationMetrics, TrackingMetrics,
                      VerdictMetrics)

__all__ = ["BodyResults", "body_results", "claim_text"]


@dataclass
class BodyResults:
    """What :func:`body_results` returns for one team of a batch."""

    safety: SafetyMetrics | None
    formation: FormationMetrics | None
    verdict: VerdictMetrics
    events: list[Event] = field(default_factory=list)
    contact_t: np.ndarray | None = None
    filter_t: np.ndarray | None = None


def claim_text(proven: bool, acted: list[Acted]) -> str:
    """The verdict's claim for a run: ``proven``, ``proven (covered loop; left by the run)`` or ``unproven``."""
    if not proven:
        return "unproven"
    return "proven (covered loop; left by the run)" if acted else "proven"


def _time(step: int, h: float) -> float | None:
    return None if step < 0 else float(step * h)


def body_results(p, out, b: int, *, tracking: TrackingMetrics, saturation: SaturationMetrics | None) -> BodyResults:
    """Team ``b``'s safety and formation metrics, its contact / filter events and its verdict with what acted."""
    s, c = p.scenario, p.certificate
    h = float(s.controller.control_period)
    guard = out.bodies
    events: list[Event] = []
    safety = None
    contact_t = filter_t = None
    if guard is not None:
        team = guard.team(b)
        watched = guard.watched
        mujoco = s.plant.kind == PlantKind.MUJOCO
        contacts_on = mujoco and s.plant.contacts
        first = None
        if team.first_contact >= 0:
            first = ContactRecord(t=float(team.first_contact * h), agents=(team.contact_pair[0] + 1, team.contact_pair[1] + 1))
            if contacts_on:  # abstract agents overlap by design: their summary says so, no warning
                events.append(Event(first.t, EventKind.WARNING, f"warning: contact: robots {first.agents[0]} and "
                                    f"{first.agents[1]} touched: a contact force the certificate does not model "
                                    f"({team.contact_periods} control period(s) with contacts)"))
        active = team.filter_periods
        steps = max(out.samples - 1, 1)
        if team.first_infeasible >= 0:
            events.append(Event(float(team.first_infeasible * h), EventKind.WARNING,
                                f"warning: safety filter infeasible in {team.infeasible} control period(s): those robots "
                                "braked (command 0)"))
        if team.first_deadlock >= 0:
            events.append(Event(float(team.first_deadlock * h), EventKind.WARNING,
                                f"warning: deadlock: {team.deadlocked} robot(s) held by the safety filter for more than 1 s "
                                f"with their formation error above {s.metrics.settling_tolerance:g} m"))
        safety = SafetyMetrics(
            footprint_radius=guard.footprint,
            min_clearance=None if not np.isfinite(team.min_distance) else float(team.min_distance),
            min_clearance_t=_time(team.min_step, h),
            min_clearance_agents=None if team.min_pair[0] < 0 else (team.min_pair[0] + 1, team.min_pair[1] + 1),
            measured_at="physics steps" if watched else "control samples",
            contact_source="mujoco contacts" if contacts_on else "geometry (shells overlapping; no contact forces)",
            contact_periods=team.contact_periods, first_contact=first, filter_enabled=guard.design is not None,
            radius=guard.design.radius if guard.design is not None else None,
            filter_active_periods=active, filter_active_fraction=active / steps if guard.design is not None else None,
            filter_first_t=_time(team.first_filter, h), filter_correction_integral=team.correction,
            infeasible_steps=team.infeasible, max_residual=team.residual, deadlocks=team.deadlocked,
            first_deadlock_t=_time(team.first_deadlock, h))
        contact_t = np.array([k * h for k, teams in guard.contact_steps if teams[b]], dtype=float)
        filter_t = np.array([k * h for k, robots in guard.filter_steps if robots[b].any()], dtype=float)
    formation = None
    if s.formation.offsets is not None:
        formation = FormationMetrics(rotation_rate=float(s.formation.rotation_rate),
                                     rms_after_transient=tracking.rms_after_transient,
                                     max_abs_after_transient=tracking.max_abs_after_transient,
                                     settling_time=tracking.settling_time,
                                     per_agent_rms_after_transient=tracking.per_agent_rms_after_transient)
    acted = _acted(safety, saturation, contacts_on=s.plant.kind == PlantKind.MUJOCO and s.plant.contacts)
    verdict = VerdictMetrics(proven=c.proven, coverage=c.verdict.coverage.value,
                             uncovered=[{"element": u.element.value, "text": u.text} for u in c.verdict.uncovered],
                             acted=acted, claim=claim_text(c.proven, acted))
    return BodyResults(safety=safety, formation=formation, verdict=verdict, events=events, contact_t=contact_t,
                       filter_t=filter_t)


def _acted(safety: SafetyMetrics | None, saturation: SaturationMetrics | None, *, contacts_on: bool) -> list[Acted]:
    acted = []
    if safety is not None and contacts_on and safety.contact_periods:
        first = safety.first_contact.t if safety.first_contact is not None else None
        acted.append(Acted(element=Element.CONTACT_FORCES.value, periods=safety.contact_periods, first_t=first))
    if safety is not None and safety.filter_active_periods:
        acted.append(Acted(element=Element.SAFETY_FILTER.value, periods=safety.filter_active_periods,
                           first_t=safety.filter_first_t))
    if saturation is not None:
        for limit in saturation.limits:
            if limit.periods:
                acted.append(Acted(element=f"{Element.SERVO_LIMIT.value if 'servo' in limit.limit else Element.DRIVE_LIMITS.value}"
                                           f": {limit.limit}", periods=limit.periods, first_t=limit.first_t))
    return acted
