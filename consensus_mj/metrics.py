"""Tracking and estimation metrics computed from recorded arrays (numpy only)."""

from __future__ import annotations

import numpy as np

__all__ = ["tracking_metrics", "settling_time", "rms"]


def rms(values: np.ndarray) -> float | None:
    """Root mean square over all entries; None for an empty array."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None
    return float(np.sqrt(np.mean(values**2)))


def settling_time(t: np.ndarray, error: np.ndarray, tolerance: float) -> float | None:
    """First time after which every ``|error|`` stays below ``tolerance``.

    Parameters
    ----------
    t : ndarray, shape (T,)
    error : ndarray, shape (T, ...)
    tolerance : float

    Returns
    -------
    float or None
        None if the error is outside the tolerance at the last sample.
    """
    if len(t) == 0:
        return None
    outside = np.any(np.abs(error.reshape(len(t), -1)) >= tolerance, axis=1)
    if not outside.any():
        return float(t[0])
    last = int(np.flatnonzero(outside)[-1])
    return None if last + 1 >= len(t) else float(t[last + 1])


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
) -> dict:
    """Metrics of a run, JSON-ready.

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

    Returns
    -------
    dict
        ``tracking`` and ``disturbance`` sections with overall, per-axis and
        per-agent figures; window figures are None when the window is empty.
    """
    error = x - x_ref[:, None, :]
    window = t >= transient - 1e-9
    err_w = error[window]
    est_w = (d - d_hat)[window]
    n_agents = x.shape[1]
    final = np.abs(error[-1]) if len(t) else np.zeros((n_agents, len(axes)))
    return {
        "tracking": {
            "rms_after_transient": rms(err_w),
            "max_abs_after_transient": float(np.max(np.abs(err_w))) if err_w.size else None,
            "max_abs_final": float(np.max(final)) if len(t) else None,
            "settling_time": settling_time(t, error, tolerance),
            "settling_tolerance": tolerance,
            "per_axis": {
                axis: {
                    "rms_after_transient": rms(err_w[..., a]),
                    "max_abs_final": float(np.max(final[:, a])) if len(t) else None,
                }
                for a, axis in enumerate(axes)
            },
            "per_agent_rms_after_transient": [rms(err_w[:, i, :]) for i in range(n_agents)],
        },
        "disturbance": {
            "rms_estimation_error_after_transient": rms(est_w),
            "rms_disturbance_after_transient": rms(d[window]),
            "per_axis_rms_estimation_error": {axis: rms(est_w[..., a]) for a, axis in enumerate(axes)},
        },
    }
