"""Tracking and estimation metrics, accumulated block by block at full rate, for a batch of teams."""

from __future__ import annotations

import math

import numpy as np

from ..core.enums import EventKind
from .events import Event
from .results import AxisTracking, DisturbanceMetrics, TrackingMetrics

__all__ = ["MetricsAccumulator", "tracking_metrics", "settling_warning"]


class MetricsAccumulator:
    """Tracking and estimation metrics of ``B`` teams, fed every control sample in blocks.

    The loop feeds every control sample through :meth:`update`, so the
    metrics do not depend on how sparsely the arrays are stored.

    Parameters
    ----------
    shape : (B, n, A)
    transient : sequence of float (B,)
        Start of each team's evaluation window [s].
    tolerance : sequence of float (B,)
        Each team's settling band [m].
    axes : tuple of str
    """

    def __init__(self, shape: tuple[int, int, int], *, transient, tolerance, axes: tuple[str, ...]) -> None:
        B, n, A = shape
        self.transient = np.broadcast_to(np.asarray(transient, dtype=float), (B,)).copy()
        self.tolerance = np.broadcast_to(np.asarray(tolerance, dtype=float), (B,)).copy()
        self.axes = axes
        self.window_count = np.zeros(B, dtype=np.int64)
        self.sq_error = np.zeros(shape)
        self.sq_estimate = np.zeros(shape)
        self.sq_disturbance = np.zeros(shape)
        self.sq_command = np.zeros(B)  # sum over the window of |u_i|^2 (summed over axes and agents)
        self.command_count = np.zeros(B, dtype=np.int64)
        self.max_window = np.zeros(B)
        self.count = 0
        self.first_t: float | None = None
        # The time after each team's last sample outside its band (nan: none yet; inf: the last sample seen was outside).
        self.settled_from = np.full(B, np.nan)
        # Sum of |x_i - x0|^2 (over agents and axes) and samples since each team's last sample outside its band.
        self.sq_settled = np.zeros(B)
        self.settled_count = np.zeros(B, dtype=np.int64)
        self.final = np.full(shape, np.nan)

    def update(self, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, d: np.ndarray, d_hat: np.ndarray,
               u: np.ndarray | None = None) -> None:
        """Add samples: ``t (T,)``, ``x, d, d_hat (T, B, n, A)``, ``x_ref (T, B, A)``, the commands ``u (T, B, n, A)``."""
        if len(t) == 0:
            return
        error = x - x_ref[:, :, None, :]
        window = t[:, None] >= self.transient[None, :] - 1e-9  # (T, B)
        w = window[:, :, None, None]
        if u is not None:
            self.sq_command += np.einsum("tbna,tbna->b", u * w, u)
            self.command_count += window.sum(axis=0)
        self.sq_error += np.einsum("tbna,tbna->bna", error * w, error)
        estimate = (d - d_hat) * w
        self.sq_estimate += np.einsum("tbna,tbna->bna", estimate, d - d_hat)
        self.sq_disturbance += np.einsum("tbna,tbna->bna", d * w, d)
        abs_error = np.abs(error).reshape(len(t), error.shape[1], -1)
        worst = abs_error.max(axis=2)  # (T, B)
        self.max_window = np.maximum(self.max_window, np.where(window, worst, 0.0).max(axis=0))
        self.window_count += window.sum(axis=0)
        outside = worst >= self.tolerance[None, :]  # (T, B)
        if self.first_t is None:
            self.first_t = float(t[0])
        for b in np.flatnonzero(outside.any(axis=0)):
            last = int(np.flatnonzero(outside[:, b])[-1])
            self.settled_from[b] = float(t[last + 1]) if last + 1 < len(t) else np.inf
        pending = np.isinf(self.settled_from) & ~outside.any(axis=0)  # outside at the end of the previous block only
        self.settled_from[pending] = float(t[0])
        self._add_settled(np.einsum("tbna,tbna->tb", error, error), outside)
        self.final = np.abs(error[-1])
        self.count += len(t)

    def _add_settled(self, sq: np.ndarray, outside: np.ndarray) -> None:
        """Keep the sums after each team's last sample outside its band: ``sq, outside (T, B)`` of one block."""
        T = len(sq)
        last = np.where(outside.any(axis=0), T - 1 - np.argmax(outside[::-1], axis=0), -1)  # (B,) -1: none outside
        after = np.arange(T)[:, None] > last[None, :]  # (T, B)
        restart = last >= 0
        self.sq_settled[restart] = 0.0
        self.settled_count[restart] = 0
        self.sq_settled += np.where(after, sq, 0.0).sum(axis=0)
        self.settled_count += after.sum(axis=0)

    def rms_after_settling(self, b: int = 0) -> float | None:
        """Team ``b``'s rms ``|x_i - x0|`` from its settling time to the end [m] (None: never settled)."""
        if self.settling_time(b) is None or self.settled_count[b] == 0:
            return None
        return float(np.sqrt(self.sq_settled[b] / (self.settled_count[b] * self.sq_error[b].size)))

    def _rms(self, sq: np.ndarray, b: int) -> float | None:
        if self.window_count[b] == 0:
            return None
        return float(np.sqrt(sq.sum() / (self.window_count[b] * sq.size)))

    def control_energy(self, b: int = 0) -> float | None:
        """Team ``b``'s mean over the evaluation window and the agents of ``|u_i|^2`` [m^2/s^2] (None: no command seen)."""
        count = int(self.command_count[b])
        if count == 0:
            return None
        return float(self.sq_command[b] / (count * self.sq_error.shape[1]))

    def settling_time(self, b: int) -> float | None:
        """First time after which every ``|error|`` of team ``b`` stays below its tolerance (None: never)."""
        if self.count == 0:
            return None
        value = self.settled_from[b]
        if np.isnan(value):
            return self.first_t
        return None if np.isinf(value) else float(value)

    def result(self, b: int = 0) -> tuple[TrackingMetrics, DisturbanceMetrics]:
        """The ``tracking`` and ``disturbance`` sections of team ``b``'s ``metrics.json``."""
        wc = int(self.window_count[b])
        sq = self.sq_error[b]
        final = self.final[b] if self.count else None
        per_agent = [None if wc == 0 else float(np.sqrt(sq[i].sum() / (wc * len(self.axes)))) for i in range(sq.shape[0])]
        tracking = TrackingMetrics(
            rms_after_transient=self._rms(sq, b),
            max_abs_after_transient=float(self.max_window[b]) if wc else None,
            max_abs_final=float(np.max(final)) if final is not None else None,
            settling_time=self.settling_time(b),
            settling_tolerance=float(self.tolerance[b]),
            per_axis={axis: AxisTracking(rms_after_transient=self._rms(sq[:, a], b),
                                         max_abs_final=float(np.max(final[:, a])) if final is not None else None)
                      for a, axis in enumerate(self.axes)},
            per_agent_rms_after_transient=per_agent,
            rms_after_settling=self.rms_after_settling(b),
        )
        est, dist = self.sq_estimate[b], self.sq_disturbance[b]
        disturbance = DisturbanceMetrics(
            rms_estimation_error_after_transient=self._rms(est, b),
            rms_disturbance_after_transient=self._rms(dist, b),
            per_axis_rms_estimation_error={axis: self._rms(est[:, a], b) for a, axis in enumerate(self.axes)},
        )
        return tracking, disturbance


def tracking_metrics(*, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, d: np.ndarray, d_hat: np.ndarray,
                     transient: float, tolerance: float, axes: tuple[str, ...]) -> tuple[TrackingMetrics, DisturbanceMetrics]:
    """Metrics of one run's recorded arrays in one go: ``t (T,)``, ``x, d, d_hat (T, n, A)``, ``x_ref (T, A)``."""
    _, n, A = x.shape
    acc = MetricsAccumulator((1, n, A), transient=transient, tolerance=tolerance, axes=axes)
    acc.update(t, x[:, None], x_ref[:, None], d[:, None], d_hat[:, None])
    return acc.result(0)


def settling_warning(tracking: TrackingMetrics, transient: float) -> Event | None:
    """A ``warning`` event when a run settles after its evaluation window starts (its rms then holds the transient's tail)."""
    settled = tracking.settling_time
    if settled is None or settled <= transient + 1e-9 or tracking.rms_after_transient is None:
        return None
    after = tracking.rms_after_settling
    window = math.ceil(settled)
    text = (f"warning: settles ({tracking.settling_tolerance:g} m band) at {settled:.2f} s, after the evaluation window "
            f"opens at {transient:g} s: its rms after {transient:g} s ({tracking.rms_after_transient:.4g} m) holds the end "
            f"of the transient, after settling {'-' if after is None else format(after, '.4g')} m "
            f"(transient = {window:g}, or --set transient={window:g}, opens the window after it)")
    return Event(settled, EventKind.WARNING, text)
