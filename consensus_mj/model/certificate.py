"""Typed facts of a certificate: what was checked for the loop that runs, and the verdict.

Computed by :func:`consensus_mj.model.certify.certify`; read by the gate,
``consensus-mj analyze``, the summary and the recording. Nothing here is
text to be parsed: messages are rendered from these facts at the edges
(:mod:`consensus_mj.sim.proof`, :mod:`consensus_mj.io.recording`).
Quantities not computed are None with an :class:`~consensus_mj.core.enums.Omitted` reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ..core.enums import Coverage, Element, Intersample, LawKind, Omitted, ScheduleKind
from .safety import SafetyDesign

__all__ = [
    "ModeFacts",
    "ObserverFacts",
    "GainBound",
    "SampledFacts",
    "ContinuousFacts",
    "SwitchingFacts",
    "Basis",
    "ProblemKind",
    "Problem",
    "Verdict",
    "Uncovered",
    "NetworkFacts",
    "NoiseFacts",
    "Certificate",
]


@dataclass(frozen=True)
class ModeFacts:
    """One topology mode (Lemma 2, Theorem 4, the sampled map)."""

    name: str
    used: bool  # activated by the schedule during the run
    leader_reaches_all: bool  # Lemma 2
    unreachable_agents: tuple[int, ...]  # agents from 1
    eigenvalues_Lbar: np.ndarray  # complex, sorted
    theorem4_bound_exact: float  # (10): inf when every eigenvalue is real
    theorem4_bound_paper_form: float  # min Re / Im^2 (the paper's example)
    continuous_abscissa: float  # max Re of the continuous loop (14) with the observer's poles
    sampled_spectral_radius: float  # of this mode's one-step map


@dataclass(frozen=True)
class ObserverFacts:
    """Lemma 7 and observability of the observer (21)."""

    observable: bool
    K: tuple[float, ...]
    poles: np.ndarray  # eig(W + K C)
    hurwitz: bool
    symmetric_part_eigenvalues: tuple[float, ...]  # the literal test of (25)
    negative_definite: bool
    requested_poles: np.ndarray | None  # observer.poles, when K was placed


@dataclass(frozen=True)
class GainBound:
    """Where the loop stops being stable as gamma grows (everything else fixed).

    Attributes
    ----------
    first_crossing : float or None
        The smallest gamma found unstable: a scan on a geometric grid (ratio
        :data:`~consensus_mj.model.certify.SCAN_RATIO`) from
        :data:`~consensus_mj.model.certify.SCAN_START`, then bisection in the
        first unstable cell; ``inf`` when nothing up to the scan's end is
        unstable. Every gamma below it (on the grid's resolution) is stable.
    stable_pockets : tuple of (low, high)
        Intervals above the first crossing where the grid found the loop
        stable again (stability is not monotone in gamma), empty if none or
        not scanned.
    omitted : Omitted or None
        Why ``first_crossing`` is None.
    resolution : float or None
        The grid ratio of the scan (coarser than the default for teams with
        many distinct eigenvalues, so that a scan stays within its budget);
        None for a closed-form bound.
    """

    first_crossing: float | None
    stable_pockets: tuple[tuple[float, float], ...] = ()
    omitted: Omitted | None = None
    resolution: float | None = None  # the scan's grid ratio (None: closed form, no scan)


@dataclass(frozen=True)
class SampledFacts:
    """The sampled-data loop that runs: law, plant model, schedule."""

    law: LawKind
    control_period: float
    intersample: Intersample
    plant: str
    coverage: Coverage
    spectral_radius_per_mode: tuple[float, ...]
    gamma_bound_per_mode: GainBound  # every used mode Schur stable on its own
    schedule: ScheduleKind
    schedule_growth_rate_per_s: float | None  # < 0: stable over the schedule
    growth_omitted: Omitted | None
    gamma_bound_schedule: GainBound
    transient_peak_gain: float | None  # max_k ||delta_k||_2 / ||delta_0||_2, worst case over initial position errors
    velocity_peak_gain: float | None  # [s] max_k rms_i(delta_k) per m/s of initial leader-velocity error
    transient_omitted: Omitted | None
    predicted_peak_error: float | None = None  # [m] this run's peak position error: a bound from the gains, or exact
    initial_error: float | None = None  # [m] this run's max |x_i(0) - x0(0)|
    prediction_exact: bool | None = None  # the loop's own response (True) or the gains' bound (False)


@dataclass(frozen=True)
class ContinuousFacts:
    """The paper's continuous-time conditions (information: the run is sampled)."""

    theorem4_bound_exact: float
    theorem4_bound_paper_form: float
    schedule_growth_rate_per_s: float | None
    gamma_bound_schedule: GainBound
    # The gain of law (7) whose continuous loop (14) is this law's continuous limit: gamma (the DOBC, law (7), the
    # ESO: their observers' errors do not depend on the command), gamma + ki (PI); None when it is no law (7)'s
    # (the internal model, a user's law): then (10) and (14) say nothing about the law.
    law7_gain: float | None = None


@dataclass(frozen=True)
class SwitchingFacts:
    """Certificates for switching among the used modes."""

    cqlf_continuous: bool | None
    cqlf_sampled: bool | None
    cqlf_omitted: Omitted | None
    dwell_time_s: float | None  # sufficient dwell time; inf when a mode is unstable alone
    dwell_omitted: Omitted | None
    min_dwell_in_run_s: float | None  # None with one mode


@dataclass(frozen=True)
class NetworkFacts:
    """The loop with its network (docs/network.md): how much delay and loss it tolerates, everything else fixed.

    Attributes
    ----------
    delay_steps, loss_rate : the scenario's ``[network] delay`` and ``loss``
    delay_margin_steps : int or None
        The first unstable integer delay minus one (at the scenario's loss
        rate): every delay up to it keeps the loop stable over its schedule
        (mean-square stable with loss); ``delay_scan_limit_steps`` when no
        delay up to the scan limit is unstable.
    delay_scan_limit_steps : int or None
        The largest delay scanned.
    stable_delays_beyond_margin : tuple of (first, last)
        Stable delays above the first unstable one, up to the scan limit (stability is not monotone in the delay).
    growth_rate_per_s : float or None
        At the scenario's delay and loss: of the error (no loss) or of its second moment ``E[X X^T]`` (loss), < 0 stable.
    mean_square : bool
        The rates are of the second moment (the loss rate is positive).
    critical_loss_rate : float or None
        The first loss rate at which the loop (at the scenario's delay) is not
        mean-square stable: a scan of :data:`~consensus_mj.model.netcert.LOSS_GRID`
        then bisection in the first unstable cell; ``1.0`` when no rate
        scanned below 1 is unstable.
    stable_loss_pockets : tuple of (low, high)
        Scanned loss rates above the crossing that are stable again.
    delay_scanned : bool
        The delays were scanned to the size and step limits (``analyze --network``),
        not only up to the scenario's (a run's gate): a margin equal to the scan
        limit is then the most the scan can say.
    delay_limit_steps, lossless_delay_limit_steps : int or None
        The largest delay the certificates can cover at the scenario's loss, and with loss 0: the smaller of
        :data:`~consensus_mj.model.netcert.DELAY_SCAN_STEPS` and the delay at which the lifted loop reaches its
        size limit (``size_limit_rows``).
    size_rows, size_limit_rows : int or None
        Rows of the lifted loop at the scenario's delay (the second moment's with loss) and their limit.
    """

    delay_steps: int
    loss_rate: float
    delay_margin_steps: int | None
    delay_margin_omitted: Omitted | None
    delay_scan_limit_steps: int | None
    stable_delays_beyond_margin: tuple[tuple[int, int], ...]
    growth_rate_per_s: float | None
    growth_omitted: Omitted | None
    mean_square: bool
    critical_loss_rate: float | None
    critical_loss_omitted: Omitted | None
    stable_loss_pockets: tuple[tuple[float, float], ...]
    delay_scanned: bool = False
    delay_limit_steps: int | None = None
    lossless_delay_limit_steps: int | None = None
    size_rows: int | None = None
    size_limit_rows: int | None = None

    @property
    def delay_covered(self) -> bool:
        """Every delay up to the scenario's keeps the loop stable (the gate)."""
        return self.delay_margin_steps is not None and self.delay_steps <= self.delay_margin_steps

    @property
    def loss_covered(self) -> bool:
        """Every loss rate up to the scenario's keeps the loop mean-square stable (the gate)."""
        if self.loss_rate == 0.0:
            return True
        if self.critical_loss_rate is None:  # the gate (and analyze without --network) scan only up to the own rate
            return self.critical_loss_omitted in (Omitted.NOT_NEEDED, Omitted.NOT_SCANNED)  # and found nothing unstable
        return self.loss_rate < self.critical_loss_rate


@dataclass(frozen=True)
class NoiseFacts:
    """What the position noise does (docs/network.md).

    Attributes
    ----------
    position_noise : float
        ``[sensing] position_noise`` [m].
    rms_tracking_per_noise : float or None
        rms tracking error of the true positions per m of noise, after the
        transient (the stationary covariance of the loop driven by the noise
        alone, over the evaluation window): the same definition as
        ``tracking.rms_after_transient``.
    predicted_rms_tracking : float or None
        [m] ``position_noise`` times that: what the noise alone adds (in quadrature) to the tracking error.
    """

    position_noise: float
    rms_tracking_per_noise: float | None
    predicted_rms_tracking: float | None
    omitted: Omitted | None


class Basis(StrEnum):
    """What a proven verdict rests on."""

    SINGLE_MODE = "the sampled map of the one mode is Schur stable"
    SCHEDULE = "the sampled loop's product over its schedule is stable"
    DWELL_TIME = "every mode's sampled map is Schur stable and the run dwells at least the dwell-time certificate"


class ProblemKind(StrEnum):
    """Why a loop is not proven."""

    UNREACHABLE = "unreachable"  # Lemma 2 fails
    OBSERVER = "observer not Hurwitz"  # Lemma 7 fails
    UNSTABLE = "unstable"  # the sampled loop grows over its schedule (or a mode, for one mode)
    NOT_CERTIFIED = "not certified"  # too large for the product and no dwell-time certificate
    LAW_NOT_COVERED = "law not covered"  # a user's law ('python') that declares no linear map: nothing to certify
    DELAY = "delay beyond the margin"  # [network] delay above delay_margin_steps
    LOSS = "loss beyond the critical rate"  # [network] loss at or above critical_loss_rate
    NETWORK_NOT_CERTIFIED = "network not certified"  # the impaired loop is above the size limit


@dataclass(frozen=True)
class Problem:
    """One reason a loop is not proven; ``key`` is the file key to change."""

    kind: ProblemKind
    key: str


@dataclass(frozen=True)
class Verdict:
    """``proven`` is about the certified loop (``coverage``); ``uncovered`` names what may act in a run outside it."""

    proven: bool
    basis: Basis | None
    problems: tuple[Problem, ...]
    coverage: Coverage = Coverage.EXACT
    uncovered: tuple["Uncovered", ...] = ()


@dataclass(frozen=True)
class Uncovered:
    """One element of a run the certificate does not model, and what follows (``verdict.uncovered``)."""

    element: Element
    text: str


@dataclass(frozen=True)
class Certificate:
    """Everything checked for one loop (one law on one plant model over one schedule)."""

    scenario: str
    agents: int
    axes: tuple[str, ...]
    gamma: float
    law: LawKind
    modes: tuple[ModeFacts, ...]
    observer: ObserverFacts | None
    sampled: SampledFacts
    continuous: ContinuousFacts
    switching: SwitchingFacts
    verdict: Verdict
    network: NetworkFacts | None = None
    noise: NoiseFacts | None = None
    safety: SafetyDesign | None = None  # the safety filter's design, when the run filters its commands
    internal_model: ObserverFacts | None = None  # law 'imp': its injection G as "K", eig(W + G C), controller.imp_poles

    @property
    def proven(self) -> bool:
        return self.verdict.proven

    def used_modes(self) -> tuple[ModeFacts, ...]:
        return tuple(m for m in self.modes if m.used)

    def unstable_alone(self) -> tuple[ModeFacts, ...]:
        """Used modes whose sampled map alone is not Schur stable."""
        return tuple(m for m in self.used_modes() if not m.sampled_spectral_radius < 1.0)
