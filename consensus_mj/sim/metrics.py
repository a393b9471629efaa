"""Tracking and estimation metrics computed from recorded arrays (numpy only)."""

from __future__ import annotations

import numpy as np

from .results import AxisTracking, DisturbanceMetrics, TrackingMetrics

__all__ = ["MetricsAccumulator", "tracking_metrics"]


class MetricsAccumulator:
    """Tracking and estimation metrics computed block by block at full rate.

    The loop feeds every control sample through :meth:`update` (in blocks),
    so the metrics do not depend on how sparsely the arrays are stored.

    Parameters
    ----------
    n_agents, n_axes : int
    transient : float
        Start of the evaluation window [s].
    tolerance : float
        Settling band [m].
    axes : tuple of str
    """

    def __init__(self, n_agents: int, n_axes: int, *, transient: float, tolerance: float, axes: tuple[str, ...]) -> None:
        self.transient, self.tolerance, self.axes = transient, tolerance, axes
        self.count = 0  # samples seen
        self.window_count = 0
        self.sq_error = np.zeros((n_agents, n_axes))
        self.sq_estimate = np.zeros((n_agents, n_axes))
        self.sq_disturbance = np.zeros((n_agents, n_axes))
        self.max_window = 0.0
        self.last_outside: int | None = None  # sample index of the last |e| >= tolerance
        self.first_t = None
        self.final = None
        self._t_after_outside = None

    def update(self, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, d: np.ndarray, d_hat: np.ndarray) -> None:
        """Add samples: ``t (B,)``, ``x, d, d_hat (B, n, A)``, ``x_ref (B, A)``."""
        if len(t) == 0:
            return
        error = x - x_ref[:, None, :]
        window = t >= self.transient - 1e-9
        if window.any():
            err_w = error[window]
            self.sq_error += np.einsum("tna,tna->na", err_w, err_w)
            est_w = (d - d_hat)[window]
            self.sq_estimate += np.einsum("tna,tna->na", est_w, est_w)
            self.sq_disturbance += np.einsum("tna,tna->na", d[window], d[window])
            self.max_window = max(self.max_window, float(np.max(np.abs(err_w))))
            self.window_count += int(window.sum())
        outside = np.flatnonzero(np.any(np.abs(error.reshape(len(t), -1)) >= self.tolerance, axis=1))
        if self.first_t is None:
            self.first_t = float(t[0])
        if outside.size:
            last = int(outside[-1])
            self.last_outside = self.count + last
            self._t_after_outside = float(t[last + 1]) if last + 1 < len(t) else None
        elif self.last_outside is not None and self._t_after_outside is None:
            self._t_after_outside = float(t[0])
        self.final = np.abs(error[-1])
        self.count += len(t)

    def _rms(self, sq: np.ndarray) -> float | None:
        if self.window_count == 0:
            return None
        return float(np.sqrt(sq.sum() / (self.window_count * sq.size)))

    def settling_time(self) -> float | None:
        """First time after which every ``|error|`` stays below the tolerance (None: never)."""
        if self.count == 0:
            return None
        if self.last_outside is None:
            return self.first_t
        return self._t_after_outside

    def result(self) -> tuple[TrackingMetrics, DisturbanceMetrics]:
        """The ``tracking`` and ``disturbance`` sections of ``metrics.json``."""
        n_agents = self.sq_error.shape[0]
        wc = self.window_count
        per_agent = [None if wc == 0 else float(np.sqrt(self.sq_error[i].sum() / (wc * len(self.axes)))) for i in range(n_agents)]
        final = self.final
        tracking = TrackingMetrics(
            rms_after_transient=self._rms(self.sq_error),
            max_abs_after_transient=self.max_window if wc else None,
            max_abs_final=float(np.max(final)) if final is not None else None,
            settling_time=self.settling_time(),
            settling_tolerance=self.tolerance,
            per_axis={
                axis: AxisTracking(
                    rms_after_transient=self._rms(self.sq_error[:, a]),
                    max_abs_final=float(np.max(final[:, a])) if final is not None else None,
                )
                for a, axis in enumerate(self.axes)
            },
            per_agent_rms_after_transient=per_agent,
        )
        disturbance = DisturbanceMetrics(
            rms_estimation_error_after_transient=self._rms(self.sq_estimate),
            rms_disturbance_after_transient=self._rms(self.sq_disturbance),
            per_axis_rms_estimation_error={axis: self._rms(self.sq_estimate[:, a]) for a, axis in enumerate(self.axes)},
        )
        return tracking, disturbance


def tracking_metrics(
    *,
    t: np.ndarray,
    x: np.ndarray,
    x_ref: np.ndarray,
    d: np.ndarray,
    d_hat: np.ndarray,
    transient: float,
    tolerance: float,
    axes: tuple[str, ...],
) -> tuple[TrackingMetrics, DisturbanceMetrics]:
    """Metrics of recorded arrays in one go (see :class:`MetricsAccumulator`).

    Parameters
    ----------
    t : ndarray, shape (T,)
    x, d, d_hat : ndarray, shape (T, n, A)
    x_ref : ndarray, shape (T, A)
    transient : float
        Start of the evaluation window [s].
    tolerance : float
        Settling band [m].
    axes : tuple of str
    """
    acc = MetricsAccumulator(x.shape[1], x.shape[2], transient=transient, tolerance=tolerance, axes=axes)
    acc.update(t, x, x_ref, d, d_hat)
    return acc.result()
