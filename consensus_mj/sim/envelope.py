"""The tracking envelope: a run whose status is ``ok`` tracked as its certificate says a certified loop does.

``metrics.divergence_limit`` bounds every run. A run whose certificate
predicts its peak error (a proven law with a compiled map, on a plant the
certificate models: the ideal plant or MuJoCo point masses, without network
impairments) is also held to its **envelope**, per team and per sample ``k``:

    |x_i(t_k) - x0(t_k)| <= ENVELOPE_RATIO * (P + D_k * tau)

- ``P`` [m]: the certificate's predicted peak error of this run's response to
  its initial errors (``predicted_peak_error``);
- ``D_k`` [m/s]: the largest wind ``|d|`` seen by the team up to sample ``k``
  (the plant's, every agent and axis);
- ``tau = 1 / |growth rate|`` [s]: the loop's slowest time constant over the
  schedule (``schedule_growth_rate_per_s``, else the slowest mode's
  ``ln(rho) / h``), so ``D tau`` is the displacement the certified loop lets a
  wind of ``D`` cause (a first-order loop's steady response; the factor
  ``ENVELOPE_RATIO`` = 10 is the margin for peaking).

A team beyond its envelope ends the run ``diverged``, with a line giving the
three numbers: the loop that ran did not behave like the loop that was
certified (a law that departs from its declared map, a plant outside the
model). Other runs (unproven, not covered, impaired networks) keep the
divergence limit alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..core.enums import Coverage, EventKind
from ..model.certificate import Certificate
from .events import Event

__all__ = ["ENVELOPE_RATIO", "TrackingEnvelope", "envelope_terms"]

ENVELOPE_RATIO = 10.0


def envelope_terms(certificate: Certificate, *, h: float, impaired: bool) -> tuple[float, float]:
    """``(P, tau)`` of one run's envelope; ``(inf, 0)`` when the certificate predicts nothing to hold it to."""
    sd = certificate.sampled
    peak = sd.predicted_peak_error
    if (not certificate.proven or impaired or sd.coverage == Coverage.NOT_COVERED or peak is None
            or not math.isfinite(peak)):
        return math.inf, 0.0
    rate = sd.schedule_growth_rate_per_s
    if rate is None:
        radius = max(sd.spectral_radius_per_mode)
        rate = math.log(radius) / h if 0 < radius < 1 else (-math.inf if radius == 0 else math.nan)
    if not (rate < 0):
        return math.inf, 0.0
    return float(peak), (0.0 if math.isinf(rate) else -1.0 / rate)


class TrackingEnvelope:
    """The envelope check of a batch (module docstring); ``check`` is called by the loop's divergence guard.

    Parameters
    ----------
    terms : sequence of (P, tau)
        One per team (:func:`envelope_terms`).
    t : ndarray (K + 1,)
    x_ref : ndarray (K + 1, B, A)
    """

    def __init__(self, terms: Sequence[tuple[float, float]], *, t: np.ndarray, x_ref: np.ndarray) -> None:
        self.peak = np.array([p for p, _ in terms], dtype=float)
        self.tau = np.array([tau for _, tau in terms], dtype=float)
        self.t, self.x_ref = t, x_ref
        self.wind = np.zeros(len(terms))  # largest |d| seen so far, per team

    @property
    def active(self) -> bool:
        return bool(np.any(np.isfinite(self.peak)))

    def check(self, x: np.ndarray, d: np.ndarray, first: int) -> tuple[int, Event] | None:
        """Samples ``first, ...`` with positions ``x`` and winds ``d`` (k, B, n, A); (samples to keep, event) or None."""
        k, B = x.shape[:2]
        error = np.abs(x - self.x_ref[first : first + k, :, None, :]).reshape(k, B, -1).max(axis=2)
        seen = np.maximum.accumulate(np.abs(d).reshape(k, B, -1).max(axis=2), axis=0)
        wind = np.maximum(seen, self.wind[None, :])
        with np.errstate(invalid="ignore"):
            limit = ENVELOPE_RATIO * (self.peak[None, :] + wind * self.tau[None, :])
        bad = np.argwhere(error > limit)
        if bad.size == 0:
            self.wind = wind[-1]
            return None
        row, team = (int(v) for v in bad[0])
        at = first + row
        text = (f"diverged: tracking error {error[row, team]:.3g} m beyond the certificate's envelope "
                f"{limit[row, team]:.3g} m = {ENVELOPE_RATIO:g} x (predicted peak {self.peak[team]:.3g} m + wind "
                f"{wind[row, team]:.3g} m/s x time constant {self.tau[team]:.3g} s): the run does not behave like "
                "the certified loop")
        return at + 1, Event(float(self.t[at]), EventKind.DIVERGED, text)
