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

Intersample (``intersample``). ``"hold"`` is the above: the command is law
(26) at the sample. ``"model"`` holds instead the interval mean of the
continuous law (26) over ``[t_k, t_k + h)`` as the controller can predict it
from its own models (no extra communication):

* leader velocity: ``v(t) = v_k + [v0(t) - v0(t_k)] + gamma c_k (t - t_k)``
  (``u0`` known analytically, ``c`` held), so its mean is
  ``v_k + rho_k + (gamma h / 2) c_k`` with
  ``rho_k = (x0(t_{k+1}) - x0(t_k)) / h - v0(t_k)`` (a double integral of ``u0``);
* disturbance: ``xihat`` propagated by the exosystem model ``W``, mean
  ``dhat = C G_W xihat_k / h``, ``G_W = int_0^h expm(W s) ds``.

So ``u_k = (1 + gamma h / 2) c_k + v_k + rho_k - C G_W xihat_k / h``; the ``v``
and observer updates are unchanged. On the ideal plant the reference then
drops out of the error dynamics exactly (docs/sampled_data.md,
:mod:`consensus_mj.model.sampled`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..model.exosystem import Exosystem, expm_and_integral
from ..model.reference import Reference
from ..model.topology import Graph
from .protocol import OUTPUT_NAMES

__all__ = [
    "consensus_term",
    "control_law",
    "leader_velocity_update",
    "observer_update",
    "DOBCController",
    "ControllerOutput",
    "SampledDOBC",
    "StructuredDOBC",
    "make_controller",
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


def discrete_observer(exosystem: Exosystem, K: np.ndarray, h: float, *, enabled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(expm(F h), G_F K)`` of :func:`observer_update`, ``F = W + K C``; zeros when disabled.

    Returns
    -------
    transition : ndarray, shape (m, m)
    input_gain : ndarray, shape (m,)
    """
    m = exosystem.order
    if not enabled:
        return np.zeros((m, m)), np.zeros(m)
    K = np.asarray(K, dtype=float).reshape(-1)
    transition, integral = expm_and_integral(exosystem.W + np.outer(K, exosystem.C), h)
    return transition, integral @ K


INTERSAMPLE_MODES = ("hold", "model")


def intersample_terms(exosystem: Exosystem, gamma: float, h: float, intersample: str) -> tuple[float, np.ndarray]:
    """``(kappa, D)`` of the held command ``u = kappa c + v + rho - D xihat``.

    ``"hold"``: ``(1, C)``; ``"model"``: ``(1 + gamma h / 2, C G_W / h)``.
    """
    if intersample not in INTERSAMPLE_MODES:
        raise ValueError(f"intersample must be one of {', '.join(INTERSAMPLE_MODES)}, got {intersample!r}")
    if intersample == "hold":
        return 1.0, np.array(exosystem.C, dtype=float)
    return 1.0 + gamma * h / 2.0, exosystem.C @ expm_and_integral(exosystem.W, h)[1] / h


def reference_hold_means(reference: Reference, h: float, n_steps: int) -> np.ndarray:
    """``rho_k = (x0(t_{k+1}) - x0(t_k)) / h - v0(t_k)`` for ``k = 0..n_steps``, shape (K + 1, A).

    The mean of ``v0(t) - v0(t_k)`` over the hold ``[t_k, t_k + h)``.
    """
    t = np.arange(n_steps + 2) * h
    x0 = reference.position(t)
    return np.diff(x0, axis=0) / h - reference.velocity_at(t[:-1])


def reference_samples(reference: Reference, h: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``x0(t_k)`` and ``v0(t_k) - v0(t_{k-1})`` (0 at k = 0) for ``k = 0..n_steps``; shapes (K + 1, A)."""
    t = np.arange(n_steps + 1) * h
    v0 = reference.velocity_at(t)
    return reference.position(t), np.vstack([np.zeros((1, v0.shape[1])), np.diff(v0, axis=0)])


@dataclass(frozen=True)
class ControllerOutput:
    """What the controller computed at one sample; arrays (n, A)."""

    u: np.ndarray
    v: np.ndarray
    d_hat: np.ndarray


class DOBCController:
    """Distributed DOBC of Theorems 8/9 run as a sampled-data controller.

    The readable reference, one equation per line; the loop runs the same
    math as one linear map per mode (:func:`make_controller`), and the tests
    hold the two equal to 1e-12.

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
    intersample : {"hold", "model"}
        What the held command is (module docstring).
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
        intersample: str = "hold",
    ) -> None:
        self.graphs = tuple(graphs)
        self.reference = reference
        self.exosystem = exosystem
        self.intersample = intersample
        self.K = np.array(K, dtype=float).reshape(-1)
        self.gamma = float(gamma)
        self.h = float(control_period)
        self.observer = bool(observer)
        self._transition, self._input_gain = discrete_observer(exosystem, self.K, self.h)
        self._kappa, self._D = intersample_terms(exosystem, self.gamma, self.h, intersample)

    def reset(self, x0: np.ndarray, n_steps: int) -> None:
        """Zero initial estimates: ``v_i(0) = 0`` and ``xihat_i(0) = 0``; ``x0`` is (n, A)."""
        n_agents, n_axes = np.shape(x0)
        m = self.exosystem.order
        self.v = np.zeros((n_agents, n_axes))
        self.xi_hat = np.zeros((n_agents, n_axes, m))
        self._state: tuple | None = None
        self._block = np.zeros((len(OUTPUT_NAMES), n_agents, n_axes))

    @property
    def output_shape(self) -> tuple[int, int, int]:
        """``(4, n, A)``: x, v, u, d_hat stacked (OUTPUT_NAMES order)."""
        return self._block.shape

    @property
    def u(self) -> np.ndarray:
        """Command of the last update, (n, A)."""
        return self._block[OUTPUT_NAMES.index("u")]

    def select(self, blocks: np.ndarray, name: str) -> np.ndarray:
        """``name`` of blocks ``(..., 4, n, A)`` -> ``(..., n, A)``."""
        return blocks[..., OUTPUT_NAMES.index(name), :, :]

    def update(self, k: int, x: np.ndarray, mode: int) -> np.ndarray:
        """Take the sample ``x(t_k)``, ``t_k = k h``, and return the output block (see :meth:`step`)."""
        out = self.step(k * self.h, x, mode)
        self._block[:] = (x, out.v, out.u, out.d_hat)
        return self._block

    def step(self, t: float, x: np.ndarray, mode: int) -> ControllerOutput:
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
        if self.intersample == "model":
            rho = (self.reference.position(t + self.h) - self.reference.position(t)) / self.h - self.reference.velocity_at(t)
            u = control_law(self._kappa * consensus, self.v + rho[None, :], self.xi_hat @ self._D)
        else:
            u = control_law(consensus, self.v, d_hat)
        self._state = (t, np.array(x, copy=True), u, consensus)
        return ControllerOutput(u=u, v=self.v, d_hat=d_hat)


class _LinearDOBC:
    """Shared set-up of the compiled controllers: the discretized observer
    (:func:`discrete_observer`) and ``gamma h``; subclasses build their maps."""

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
        intersample: str = "hold",
    ) -> None:
        self.graphs = tuple(graphs)
        self.reference = reference
        self.h = float(control_period)
        self.intersample = intersample
        self.n, self.m = self.graphs[0].n_agents, exosystem.order
        transition, g = discrete_observer(exosystem, K, self.h, enabled=observer)
        self._kappa, self._D = intersample_terms(exosystem, float(gamma), self.h, intersample)
        self._build(exosystem.C, transition, g, float(gamma) * self.h)

    def _build(self, C: np.ndarray, transition: np.ndarray, g: np.ndarray, gh: float) -> None:
        raise NotImplementedError

    def _hold_means(self, n_steps: int) -> np.ndarray:
        """``rho_k`` per sample (zeros for "hold"), shape (K + 1, A)."""
        rho = reference_hold_means(self.reference, self.h, n_steps)
        return rho if self.intersample == "model" else np.zeros_like(rho)

    @property
    def x_ref(self) -> np.ndarray:
        """``x0`` at every sample of the run, shape (K + 1, A)."""
        return self._x_ref


class SampledDOBC(_LinearDOBC):
    """The same sampled-data DOBC as :class:`DOBCController`, as one linear map per mode.

    Per topology mode, law (26), the ``v`` update and observer (21) are
    together a linear time-invariant update. With, per axis (columns),

    ``Y = [v_{k-1}; xihat_{k-1}; x_{k-1}; u_{k-1}; x_k; x0(t_k); v0(t_k) - v0(t_{k-1}); rho_k; rho_{k-1}]``

    (``xihat`` agent-major, ``n m`` rows), one product ``Z = G_sigma @ Y``
    gives ``Z = [v_k; xihat_k; x_k; u_k; dhat_k]``, whose first rows are the
    next step's state. The previous consensus term is recovered from the
    state, ``c_{k-1} = (u_{k-1} - v_{k-1} - rho_{k-1} + D xihat_{k-1}) / kappa``
    (``intersample``: ``kappa``, ``D``, ``rho`` in the module docstring), so ``G`` depends on
    the mode only through the ``u_k`` rows. ``G`` is dense for small teams and
    CSR for large ones: the work per step is linear in the number of edges.

    Parameters are those of :class:`DOBCController`.
    """

    DENSE_MAX_AGENTS = 16

    def _build(self, C: np.ndarray, transition: np.ndarray, g: np.ndarray, gh: float) -> None:
        n, m, h = self.n, self.m, self.h
        I = sp.identity(n, format="csr")
        Z_nn = sp.csr_matrix((n, n))
        Cm = sp.kron(I, C.reshape(1, m), format="csr")  # (n, n m): dhat = Cm xihat
        Phi = sp.kron(I, transition, format="csr")  # (n m, n m)
        Gk = sp.kron(I, g.reshape(m, 1), format="csr")  # (n m, n)
        ones = sp.csr_matrix(np.ones((n, 1)))
        zero_col = sp.csr_matrix((n, 1))
        kappa = self._kappa
        Dm = sp.kron(I, self._D.reshape(1, m), format="csr")  # (n, n m): the dhat the command subtracts
        z1 = lambda rows: sp.csr_matrix((rows, 1))  # noqa: E731
        # Columns: v, xihat, x_prev, u_prev, x_k, x_ref, dv0, rho_k, rho_{k-1};
        # c_{k-1} = (u_{k-1} - v_{k-1} - rho_{k-1} + D xihat_{k-1}) / kappa.
        gk = gh / kappa
        V = sp.hstack([(1 - gk) * I, gk * Dm, Z_nn, gk * I, Z_nn, zero_col, ones, zero_col, -gk * ones])
        Xi = sp.hstack([sp.csr_matrix((n * m, n)), Phi, Gk / h, Gk, -Gk / h] + [z1(n * m)] * 4)
        Xk = sp.hstack([Z_nn, sp.csr_matrix((n, n * m)), Z_nn, Z_nn, I] + [zero_col] * 4)
        D = Cm @ Xi
        Du = Dm @ Xi
        rho = sp.hstack([sp.csr_matrix((n, 4 * n + n * m + 2)), ones, zero_col])
        self.rows_in = 4 * n + n * m + 4
        self._maps = []
        for graph in self.graphs:
            Lbar = graph.pinned_laplacian
            b = sp.csr_matrix(graph.pinning.reshape(n, 1))
            pin = sp.hstack([sp.csr_matrix((n, 4 * n + n * m)), b, zero_col, zero_col, zero_col])
            U = kappa * (pin - Lbar @ Xk) + V + rho - Du
            G = sp.vstack([V, Xi, Xk, U, D], format="csr")
            self._maps.append(G.toarray() if n <= self.DENSE_MAX_AGENTS else G)

    def reset(self, x0: np.ndarray, n_steps: int) -> None:
        """Zero estimates (``v_i(0) = 0``, ``xihat_i(0) = 0``) for a run of ``n_steps`` holds from ``x0`` (n, A).

        Rows of ``Z``: v ``[0, n)``, xihat ``[n, n + nm)``, x ``[n + nm, 2n + nm)``,
        u ``[2n + nm, 3n + nm)``, dhat ``[3n + nm, 4n + nm)``; ``Y`` has the
        same first ``3n + nm`` rows (x and u as ``x_{k-1}``, ``u_{k-1}``), then
        ``x_k`` (where ``Z`` has dhat), ``x0(t_k)`` and the ``v0`` increment.
        Two buffers alternate as ``Y`` and ``Z``, so the state is never copied.
        """
        n, nm = self.n, self.n * self.m
        n_axes = np.shape(x0)[1]
        self._buffers = [np.zeros((self.rows_in, n_axes)), np.zeros((self.rows_in, n_axes))]
        self._current = 0
        # x_{-1} = x_0 and u_{-1} = 0 with zero estimates make step 0 law (26) at zero state.
        self._buffers[0][n + nm : 2 * n + nm] = x0
        x_ref, dv0 = reference_samples(self.reference, self.h, n_steps)
        rho = self._hold_means(n_steps)
        rho_prev = np.vstack([np.zeros((1, rho.shape[1])), rho[:-1]])
        self._inputs = np.ascontiguousarray(np.stack([x_ref, dv0, rho, rho_prev], axis=1))  # (K + 1, 4, A)
        self._x_ref = x_ref
        self._x_rows = slice(3 * n + nm, 4 * n + nm)
        self._input_rows = slice(4 * n + nm, 4 * n + nm + 4)
        self._out_rows = 4 * n + nm
        self.rows = {
            "v": slice(0, n),
            "x": slice(n + nm, 2 * n + nm),
            "u": slice(2 * n + nm, 3 * n + nm),
            "d_hat": slice(3 * n + nm, 4 * n + nm),
        }
        self._u_views = [buffer[self.rows["u"]] for buffer in self._buffers]

    @property
    def u(self) -> np.ndarray:
        """Command ``u_k`` (n, A) of the last update (a view)."""
        return self._u_views[self._current]

    def select(self, z: np.ndarray, name: str) -> np.ndarray:
        """``name`` ("x", "v", "u", "d_hat") of an output block ``(..., 4n + nm, A)`` -> ``(..., n, A)``."""
        return z[..., self.rows[name], :]

    @property
    def output_shape(self) -> tuple[int, int]:
        """Shape of the output block ``Z``: ``(4 n + n m, A)``."""
        return (self._out_rows, self._buffers[0].shape[1])

    def update(self, k: int, x: np.ndarray, mode: int) -> np.ndarray:
        """Sample ``k`` with positions ``x`` (n, A).

        Returns
        -------
        ndarray, shape (4 n + n m, A)
            ``Z = [v_k; xihat_k; x_k; u_k; dhat_k]`` (see ``rows``), a view
            valid until the next call.
        """
        Y = self._buffers[self._current]
        self._current ^= 1
        Z = self._buffers[self._current][: self._out_rows]
        Y[self._x_rows] = x
        Y[self._input_rows] = self._inputs[k]
        G = self._maps[mode]
        if isinstance(G, np.ndarray):
            np.matmul(G, Y, out=Z)
        else:
            Z[...] = G @ Y
        return Z


class StructuredDOBC(_LinearDOBC):
    """The same sampled-data DOBC for large teams, per agent and axis.

    Every (agent, axis) pair carries the local state
    ``s = [v, xihat (m), x_{k-1}, u_{k-1}]``; the only coupling between
    agents is the consensus term. One step is a small dense map ``M``
    (identical for every pair and mode) applied to ``[s, x_k, dv0, rho_k, rho_{k-1}]`` as one
    ``(n A, m + 7) @ (m + 7, m + 4)`` product, plus
    ``u += kappa (-L_bar x_k + b x0(t_k))`` with the mode's ``L_bar`` (dense up to
    256 agents, CSR beyond): O(n + edges) per step.

    Parameters are those of :class:`DOBCController`. Output blocks are
    ``(n A, m + 4)`` with columns ``[v, xihat (m), x, u, dhat]``.
    """

    DENSE_LAPLACIAN_MAX = 256

    def _build(self, C: np.ndarray, transition: np.ndarray, g: np.ndarray, gh: float) -> None:
        n, m, h = self.n, self.m, self.h
        q = m + 3  # local state: v, xihat, x_prev, u_prev
        kappa, Dr = self._kappa, self._D
        gk = gh / kappa  # c_{k-1} = (u_{k-1} - v_{k-1} - rho_{k-1} + D xihat_{k-1}) / kappa
        # Input columns: v | xihat (m) | x_prev | u_prev | x_k | dv0 | rho_k | rho_{k-1}.
        M_v = np.concatenate([[1 - gk], gk * Dr, [0.0, gk, 0.0, 1.0, 0.0, -gk]])
        M_xi = np.hstack([np.zeros((m, 1)), transition, (g / h)[:, None], g[:, None], (-g / h)[:, None], np.zeros((m, 3))])
        M_x = np.zeros(q + 4)
        M_x[q] = 1.0
        M_d = C @ M_xi
        M_u = M_v - Dr @ M_xi  # plus kappa times the consensus term, added per mode
        M_u[q + 2] += 1.0  # rho_k
        M = np.vstack([M_v, M_xi, M_x, M_u, M_d])  # (q + 1, q + 4): outputs v, xihat, x, u, dhat
        self._M_T = np.ascontiguousarray(M.T)
        self.q = q
        self.columns = {"v": 0, "x": m + 1, "u": m + 2, "d_hat": m + 3}
        self._laplacians = [
            g_.pinned_laplacian.toarray() if n <= self.DENSE_LAPLACIAN_MAX else g_.pinned_laplacian for g_ in self.graphs
        ]
        self._pinning = [g_.pinning[:, None] for g_ in self.graphs]

    def reset(self, x0: np.ndarray, n_steps: int) -> None:
        """Zero estimates (``v_i(0) = 0``, ``xihat_i(0) = 0``) for a run of ``n_steps`` holds from ``x0`` (n, A)."""
        n, q = self.n, self.q
        n_axes = np.shape(x0)[1]
        self.n_axes = n_axes
        self._in = np.zeros((n * n_axes, q + 4))
        self._out = np.zeros((n * n_axes, q + 1))
        self._in[:, q - 2] = np.asarray(x0).reshape(-1)  # x_{-1} = x_0, u_{-1} = 0
        self._x_in = self._in[:, q].reshape(n, n_axes)
        self._dv0_in = self._in[:, q + 1].reshape(n, n_axes)
        self._rho_in = self._in[:, q + 2].reshape(n, n_axes)
        self._rho_prev_in = self._in[:, q + 3].reshape(n, n_axes)
        self._u_out = self._out[:, self.columns["u"]].reshape(n, n_axes)
        self._x_ref, self._dv0 = reference_samples(self.reference, self.h, n_steps)
        self._rho = self._hold_means(n_steps)

    @property
    def output_shape(self) -> tuple[int, int]:
        return self._out.shape

    @property
    def u(self) -> np.ndarray:
        """Command ``u_k`` (n, A) of the last update (a view)."""
        return self._u_out

    def select(self, z: np.ndarray, name: str) -> np.ndarray:
        """``name`` ("x", "v", "u", "d_hat") of output blocks ``(..., n A, m + 4)`` -> ``(..., n, A)``."""
        column = z[..., self.columns[name]]
        return column.reshape(column.shape[:-1] + (self.n, self.n_axes))

    def update(self, k: int, x: np.ndarray, mode: int) -> np.ndarray:
        """Sample ``k`` with positions ``x`` (n, A); returns the output block (a view, valid until the next call)."""
        if k:  # carry v, xihat, x, u over as the next step's state
            self._in[:, : self.q] = self._out[:, : self.q]
        self._x_in[...] = x
        self._dv0_in[...] = self._dv0[k]
        self._rho_in[...] = self._rho[k]
        self._rho_prev_in[...] = self._rho[k - 1] if k else 0.0
        np.matmul(self._in, self._M_T, out=self._out)
        if self._kappa == 1.0:
            self._u_out += self._pinning[mode] * self._x_ref[k] - self._laplacians[mode] @ x
        else:
            self._u_out += self._kappa * (self._pinning[mode] * self._x_ref[k] - self._laplacians[mode] @ x)
        return self._out


def make_controller(*, readable: bool = False, **parameters) -> "DOBCController | SampledDOBC | StructuredDOBC":
    """A controller for the loop (see :class:`~consensus_mj.control.protocol.Controller`).

    By default the fastest exact implementation for the team size (same
    math, see the tests): one dense map per mode for small teams
    (:class:`SampledDOBC`), the per-agent structured form for larger ones
    (:class:`StructuredDOBC`). ``readable=True`` gives the reference
    :class:`DOBCController`. Parameters are those of :class:`DOBCController`.
    """
    if readable:
        return DOBCController(**parameters)
    n = parameters["graphs"][0].n_agents
    return SampledDOBC(**parameters) if n <= SampledDOBC.DENSE_MAX_AGENTS else StructuredDOBC(**parameters)
