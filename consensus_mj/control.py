"""The sampled-data DOBC: consensus tracking law (7)/(26) and observer (21).

Every function is vectorized over agents and axes: positions and velocities
are ``(n, A)``, observer states ``(n, A, m)``. No mujoco or rerun here.

Sampling (the only approximation). The controller samples positions every
``h`` seconds and holds its command ``u_k`` over ``[t_k, t_k + h)``.

* Law (26) is evaluated at the samples:
  ``u_k = -L x_k - B (x_k - x0(t_k)) + v_k - dhat_k``.
* ``v' = u0(t) + gamma c`` with the consensus term ``c`` held; ``u0`` is
  known analytically, so ``v_{k+1} = v_k + [v0(t_{k+1}) - v0(t_k)] + h gamma c_k``
  is exact.
* Observer (21), corrected as NOTES.md items 1-2: with ``xihat = z - K x``,
  ``xihat' = (W + K C) xihat + K u - K x'``. Over a hold interval ``u`` is
  constant and ``x'`` is replaced by its interval mean ``(x_{k+1} - x_k) / h``
  (what position samples can tell), which integrates exactly to
  ``xihat_{k+1} = expm(F h) xihat_k - G_F K (x_{k+1} - x_k - h u_k) / h``,
  ``F = W + K C``, ``G_F = int_0^h expm(F s) ds``. The command enters only
  through the measured increment, so the estimation error does not depend on
  the control input at all; it tracks ``expm(F t) e(0)`` of (24) to O(h^2)
  (the per-step residual ``expm(W h) - expm(F h) + G_F K C G_W / h`` is
  O(h^3), ``G_W = int_0^h expm(W s) ds``).
  The update at ``t_{k+1}`` uses data up to ``t_{k+1}``: it is causal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .exosystem import Exosystem, expm_and_integral
from .reference import Reference
from .topology import Graph

__all__ = [
    "consensus_term",
    "control_law",
    "leader_velocity_update",
    "observer_update",
    "DOBCController",
    "ControllerOutput",
]


def consensus_term(graph: Graph, x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """``c_i = sum_j a_ij (x_j - x_i) - b_i (x_i - x0)``, the bracket of (7)/(26).

    Parameters
    ----------
    graph : Graph
        Active topology mode.
    x : ndarray, shape (n, A)
        Agent positions.
    x_ref : ndarray, shape (A,)
        Reference position ``x0``.

    Returns
    -------
    ndarray, shape (n, A)
        ``-(L x + B (x - 1 x0^T))``.
    """
    return -(graph.laplacian @ x) - graph.pinning[:, None] * (x - x_ref[None, :])


def control_law(consensus: np.ndarray, v: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
    """Velocity command of law (26): ``u = c + v - dhat``; all shapes (n, A).

    With ``d_hat = 0`` this is law (7).
    """
    return consensus + v - d_hat


def leader_velocity_update(
    v: np.ndarray, consensus: np.ndarray, *, gamma: float, h: float, dv0: np.ndarray
) -> np.ndarray:
    """Exact hold-interval update of ``v' = u0 + gamma c`` (second line of (7)).

    Parameters
    ----------
    v, consensus : ndarray, shape (n, A)
    gamma : float
    h : float
        Control period [s].
    dv0 : ndarray, shape (A,)
        ``v0(t_{k+1}) - v0(t_k) = int u0 dt``.

    Returns
    -------
    ndarray, shape (n, A)
    """
    return v + dv0[None, :] + (gamma * h) * consensus


def observer_update(
    xi_hat: np.ndarray,
    dx: np.ndarray,
    u: np.ndarray,
    *,
    h: float,
    transition: np.ndarray,
    input_gain: np.ndarray,
) -> np.ndarray:
    """One hold interval of observer (21) in ``xihat = z - K x`` coordinates.

    Parameters
    ----------
    xi_hat : ndarray, shape (n, A, m)
        ``xihat_k``.
    dx : ndarray, shape (n, A)
        Measured position increment ``x_{k+1} - x_k``.
    u : ndarray, shape (n, A)
        Command held over the interval.
    h : float
        Control period [s].
    transition : ndarray, shape (m, m)
        ``expm((W + K C) h)``.
    input_gain : ndarray, shape (m,)
        ``int_0^h expm((W + K C) s) ds @ K``.

    Returns
    -------
    ndarray, shape (n, A, m)
        ``xihat_{k+1}``.
    """
    mean_disturbance = (dx - h * u) / h
    return xi_hat @ transition.T - mean_disturbance[..., None] * input_gain


@dataclass(frozen=True)
class ControllerOutput:
    """What the controller computed at one sample; arrays (n, A)."""

    u: np.ndarray
    v: np.ndarray
    d_hat: np.ndarray


class DOBCController:
    """Distributed DOBC of Theorems 8/9 run as a sampled-data controller.

    It sees only the agents' sampled positions, its own commands, the
    reference position (pinned agents) and ``u0`` (all agents), never the
    true disturbance.

    Parameters
    ----------
    graphs : sequence of Graph
        Topology modes.
    reference : Reference
    exosystem : Exosystem
        Model ``(W, C)`` the observer is built on.
    K : ndarray, shape (m,)
        Observer gain of (21).
    gamma : float
        Gain of (7).
    control_period : float
        Hold interval ``h`` [s].
    observer : bool
        False runs law (7) with ``dhat = 0`` (the paper's Figure 3 case).
    """

    def __init__(
        self,
        *,
        graphs: tuple[Graph, ...],
        reference: Reference,
        exosystem: Exosystem,
        K: np.ndarray,
        gamma: float,
        control_period: float,
        observer: bool,
    ) -> None:
        self.graphs = tuple(graphs)
        self.reference = reference
        self.exosystem = exosystem
        self.K = np.array(K, dtype=float).reshape(-1)
        self.gamma = float(gamma)
        self.h = float(control_period)
        self.observer = bool(observer)
        F = exosystem.W + np.outer(self.K, exosystem.C)
        self._transition, integral = expm_and_integral(F, self.h)
        self._input_gain = integral @ self.K
        self._state: tuple | None = None

    def reset(self, n_agents: int, n_axes: int) -> None:
        """Zero initial estimates: ``v_i(0) = 0`` and ``xihat_i(0) = 0``."""
        m = self.exosystem.order
        self.v = np.zeros((n_agents, n_axes))
        self.xi_hat = np.zeros((n_agents, n_axes, m))
        self._state = None

    def update(self, t: float, x: np.ndarray, mode: int) -> ControllerOutput:
        """Take the sample ``x(t)`` and return the command to hold until ``t + h``.

        Parameters
        ----------
        t : float
            Sample time ``t_k = k h``.
        x : ndarray, shape (n, A)
            Sampled positions.
        mode : int
            Active topology mode at this sample.
        """
        if self._state is not None:
            t_prev, x_prev, u_prev, c_prev = self._state
            dv0 = self.reference.velocity_at(t) - self.reference.velocity_at(t_prev)
            self.v = leader_velocity_update(self.v, c_prev, gamma=self.gamma, h=self.h, dv0=dv0)
            if self.observer:
                self.xi_hat = observer_update(
                    self.xi_hat,
                    x - x_prev,
                    u_prev,
                    h=self.h,
                    transition=self._transition,
                    input_gain=self._input_gain,
                )
        consensus = consensus_term(self.graphs[mode], x, self.reference.position(t))
        d_hat = self.exosystem.output(self.xi_hat)
        u = control_law(consensus, self.v, d_hat)
        self._state = (t, np.array(x, copy=True), u, consensus)
        return ControllerOutput(u=u, v=self.v, d_hat=d_hat)
