"""Robots that occupy space, in the loop: the formation's frame, the safety filter, clearance and contacts.

:class:`BodyGuard` sits between the law and the plant of a batch of teams:

* the law sees formation-frame positions ``z = y - delta(t_k)`` and its command
  gets the offsets' mean velocity over the hold (:mod:`consensus_mj.model.formation`);
* the safety filter (:func:`consensus_mj.control.safety.filter_commands`)
  turns the nominal command into the safe one, from positions sensed with the
  scenario's position noise (its own seeded stream);
* after each hold it records the smallest clearance (centre distance minus
  twice the footprint radius) and the robot-robot contacts: at every physics
  step on MuJoCo (the plant watches them), at the samples on the ideal plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import safety as filtering
from ..model.formation import Formation, nearest_pairs
from ..model.safety import SafetyDesign

__all__ = ["BodyGuard", "DEADLOCK_S"]

DEADLOCK_S = 1.0  # a robot held by the filter this long with its formation error above the settling band is in deadlock


@dataclass
class TeamBodies:
    """One team's record (``B`` of them in a :class:`BodyGuard`); times in control steps, -1: never."""

    min_distance: float = np.inf
    min_step: int = -1
    min_pair: tuple[int, int] = (-1, -1)
    contact_periods: int = 0
    first_contact: int = -1
    contact_pair: tuple[int, int] = (-1, -1)
    filter_periods: int = 0
    first_filter: int = -1
    correction: float = 0.0  # integral over time of sum_i |u_i - u_nom,i| [m]
    infeasible: int = 0
    first_infeasible: int = -1
    residual: float = 0.0
    deadlocked: int = 0  # robots that were in deadlock at some time
    first_deadlock: int = -1


_COUNTS = ("min_step", "contact_periods", "first_contact", "filter_periods", "first_filter", "infeasible",
           "first_infeasible", "deadlocked", "first_deadlock")


class _Record:
    """The teams' records as arrays (B,): updated in one vectorized step a sample, read out per team at the end."""

    def __init__(self, teams: int) -> None:
        self.min_distance = np.full(teams, np.inf)
        self.correction = np.zeros(teams)
        self.residual = np.zeros(teams)
        never, zero = (lambda: np.full(teams, -1, dtype=np.int64)), (lambda: np.zeros(teams, dtype=np.int64))
        self.min_step, self.first_contact, self.first_filter = never(), never(), never()
        self.first_infeasible, self.first_deadlock = never(), never()
        self.contact_periods, self.filter_periods, self.infeasible, self.deadlocked = zero(), zero(), zero(), zero()
        self.min_pair = np.full((teams, 2), -1, dtype=np.int64)
        self.contact_pair = np.full((teams, 2), -1, dtype=np.int64)

    def first(self, name: str, mask: np.ndarray, k: int) -> None:
        """Set ``name`` (a first-time field) to ``k`` where ``mask`` and not yet set."""
        field = getattr(self, name)
        field[mask & (field < 0)] = k

    def team(self, b: int) -> TeamBodies:
        counts = {name: int(getattr(self, name)[b]) for name in _COUNTS}
        return TeamBodies(min_distance=float(self.min_distance[b]), min_pair=(int(self.min_pair[b, 0]), int(self.min_pair[b, 1])),
                          contact_pair=(int(self.contact_pair[b, 0]), int(self.contact_pair[b, 1])),
                          correction=float(self.correction[b]), residual=float(self.residual[b]), **counts)


class BodyGuard:
    """The formation frame, the filter and the body record of a batch (module docstring).

    Parameters
    ----------
    formation : Formation or None
    design : SafetyDesign or None
        None: no filter (the clearance and contacts are still recorded).
    footprint : float
        Footprint radius of the robots [m].
    leader_velocity : ndarray, shape (K + 1, B, A)
        ``v0(t_k)`` of each team.
    h : float
    noise : float
        Standard deviation of the position sensing [m] (0: exact).
    seeds : sequence of int (B,)
        Each team's impairment seed: the filter's sensing stream is its child 2.
    tolerance : ndarray (B,)
        Settling bands [m] (deadlock test).
    x_ref : ndarray, shape (K + 1, B, A)
        The teams' reference positions (deadlock test: the law's tracking error).
    """

    def __init__(self, *, formation: Formation | None, design: SafetyDesign | None, footprint: float,
                 leader_velocity: np.ndarray, h: float, noise: float, seeds, tolerance: np.ndarray, x_ref: np.ndarray) -> None:
        self.formation, self.design, self.footprint = formation, design, float(footprint)
        self.leader_velocity, self.h, self.noise = leader_velocity, float(h), float(noise)
        self.tolerance = np.asarray(tolerance, dtype=float)
        self._reference = x_ref
        self._teams = x_ref.shape[1]
        self.watched = False  # the plant reports clearance and contacts at every physics step
        self.applied_input: np.ndarray | None = None  # the law's CompiledLaw.applied_input (set by the pipeline)
        self._seeds = list(seeds)
        self.contact_steps: list[tuple[int, np.ndarray]] = []  # (k, teams with a contact in hold k)
        self.filter_steps: list[tuple[int, np.ndarray]] = []  # (k, robots (B, n) the filter changed)
        self.reset()

    def reset(self) -> None:
        self.record = _Record(self._teams)
        self._rng = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,))) for seed in self._seeds]
        self._held: np.ndarray | None = None  # (B, n) control periods each robot has been held with a large error
        self._offsets: np.ndarray | None = None
        self.contact_steps, self.filter_steps = [], []

    @property
    def filters(self) -> bool:
        return self.design is not None

    def law_positions(self, k: int, y: np.ndarray) -> np.ndarray:
        """What the law takes at sample ``k``: ``y - delta(t_k)`` (``y`` itself without a formation)."""
        if self.formation is None:
            return y
        self._offsets = self.formation.at(k * self.h)
        return y - self._offsets

    def nominal(self, k: int, u_law: np.ndarray) -> np.ndarray:
        """The law's command plus the formation's feedforward (the offsets' mean velocity over the hold from ``k``)."""
        if self.formation is None:
            return u_law
        return u_law + self.formation.hold_velocity(k * self.h, self.h, self._offsets)

    def command(self, k: int, y: np.ndarray, u_law: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nominal command (law + feedforward) and the one applied (filtered) for the hold from sample ``k``."""
        nominal = self.nominal(k, u_law)
        if self.design is None:
            return nominal, nominal
        sensed = y if not self.noise else y + np.stack([g.normal(0.0, self.noise, y.shape[1:]) for g in self._rng])
        safe, step = filtering.filter_commands(sensed, nominal, self.leader_velocity[k], self.design)
        self._record_filter(k, nominal, safe, step, z)
        return nominal, safe

    def _record_filter(self, k: int, nominal, safe, step, z: np.ndarray) -> None:
        changed, r = step.changed, self.record
        if changed.any():
            self.filter_steps.append((k, changed.copy()))
        r.correction += np.sqrt(((safe - nominal) ** 2).sum(axis=2)).sum(axis=1) * self.h
        error = np.abs(z - self._reference[k][:, None, :]).max(axis=2)  # the law's tracking error (formation frame)
        before = self._held if self._held is not None else np.zeros(changed.shape, dtype=np.int64)
        held = changed & (error >= self.tolerance[:, None])
        self._held = now = np.where(held, before + 1, 0)
        active = changed.any(axis=1)
        r.filter_periods += active
        r.first("first_filter", active, k)
        infeasible = step.infeasible.any(axis=1)
        r.infeasible += infeasible
        r.first("first_infeasible", infeasible, k)
        np.maximum(r.residual, step.residual, out=r.residual)
        stuck = np.count_nonzero(now == int(round(DEADLOCK_S / self.h)), axis=1)
        r.deadlocked += stuck
        r.first("first_deadlock", stuck > 0, k)

    def team(self, b: int) -> TeamBodies:
        """Team ``b``'s record."""
        return self.record.team(b)

    def observe(self, k: int, y: np.ndarray, watched: tuple | None) -> None:
        """Clearance and contacts of the hold that ended at sample ``k`` (``y`` its positions, ``watched`` the plant's report)."""
        if watched is None:
            distance, i, j = nearest_pairs(y)
            contact = distance < 2.0 * self.footprint
            pairs = np.stack([i, j], axis=1)
        else:
            distance, i, j, contact, pairs = watched
        r = self.record
        closer = distance - 2.0 * self.footprint < r.min_distance
        if closer.any():
            r.min_distance[closer] = distance[closer] - 2.0 * self.footprint
            r.min_step[closer] = k
            r.min_pair[closer] = np.stack([i, j], axis=1)[closer]
        if contact.any():
            r.contact_periods += contact
            new = contact & (r.first_contact < 0)
            r.contact_pair[new] = np.asarray(pairs)[new]
            r.first("first_contact", contact, k)
        if np.any(contact):
            self.contact_steps.append((k, np.asarray(contact, dtype=bool).copy()))
