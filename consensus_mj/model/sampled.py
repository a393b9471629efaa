"""Sampled-data truth: the exact one-step error map of the loop that actually runs.

Pure numpy/scipy (cvxpy, for the switching certificates, is imported lazily).
Equation numbers are the paper's; ``h`` is the control period, per axis.

The loop (``consensus_mj.control.dobc``)
----------------------------------------
At sample ``t_k = k h`` the controller has ``v_k``, ``xihat_k`` and holds

    u_k = kappa c_k + v_k + rho_k 1 - D xihat_k,      c_k = -L_bar x_k + b x0(t_k)   (26)

over ``[t_k, t_k + h)``, then updates

    v_{k+1}      = v_k + [v0(t_{k+1}) - v0(t_k)] + gamma h c_k                      (7)
    xihat_{k+1}  = Phi_F xihat_k - G_F K (x_{k+1} - x_k - h u_k) / h                (21)

with ``Phi_F = expm(F h)``, ``G_F = int_0^h expm(F s) ds``, ``F = W + K C``
(per agent; ``D``, ``Phi_F``, ``G_F K`` act agent by agent). The
intersample option fixes ``kappa``, ``rho_k`` and ``D``:

* ``"hold"``: ``kappa = 1``, ``rho_k = 0``, ``D = C`` (law (26) at the sample);
* ``"model"``: the interval means of the continuous law under the
  controller's own models: ``kappa = 1 + gamma h / 2`` (``v`` ramps by
  ``gamma c_k`` over the hold), ``rho_k = (x0(t_{k+1}) - x0(t_k)) / h - v0(t_k)``
  (mean leader-velocity increment, a double integral of ``u0``),
  ``D = C G_W / h`` with ``G_W = int_0^h expm(W s) ds`` (mean of
  ``C expm(W s) xihat_k``).

Error coordinates and the one-step map
--------------------------------------
``delta = x - x0 1``, ``v_tilde = v - v0 1`` (28) and the observer error
``eps = T xi - xihat``, where ``T`` solves ``Phi_F T - T Phi_W = G_F K C G_W / h``
(``T = I + O(h)``; with it ``eps_{k+1} = Phi_F eps_k`` exactly on the ideal
plant, the sampled form of (24)). Because ``L_bar 1 = b``, ``c_k = -L_bar delta_k``.

Ideal plant (3), exact ZOH (``x_{k+1} = x_k + h u_k + C G_W xi_k``)::

    delta_{k+1}   = (I - kappa h L_bar) delta_k + h v_tilde_k + h D eps_k + f_k
    v_tilde_{k+1} = v_tilde_k - gamma h L_bar delta_k
    eps_{k+1}     = Phi_F eps_k

The exogenous signals enter only through the additive forcing ``f_k``
(hold: ``f_k = (C G_W - h C T) xi_k - (int_{t_k}^{t_{k+1}} v0 - h v0(t_k)) 1``;
model: ``f_k = C G_W (I - T) xi_k``, the reference drops out entirely); they
never change the map, so stability is a property of the map alone and the
difference of two runs with the same reference and wind is propagated by
it exactly (``tests/test_sampled.py``). The map is block triangular: the
``eps`` block (``rho(Phi_F) = exp(h max Re eig F)``) does not affect the
``(delta, v_tilde)`` loop, which for ``hold`` is exactly the law-(7) loop
``[[I - h L_bar, h I], [-h gamma L_bar, I]]``.

MuJoCo point-mass plant: per axis ``m q'' = kv (u - q') + f`` integrated by
implicitfast at ``dt = h / S``: per substep
``w+ = (w + dt/m (kv u + f)) / (1 + dt kv/m)``, ``q+ = q + dt w+``. Composed
over the ``S`` substeps with ``u`` held: ``[q; w]_{k+1} = P [q; w]_k + g u_k +``
(wind), ``P = A_s^S``, ``g = sum_j A_s^j B_s``. The servo velocity, as
``w_tilde = w - v0 1``, is an extra state, and the observer now sees the lag
``x_{k+1} - x_k - h u_k = P_12 w_k + (g_1 - h) u_k`` (+ wind), so it is
coupled into the loop::

    u~            = -kappa L_bar delta + v_tilde + D eps      (the command minus v0 1 + rho 1)
    delta_{k+1}   = delta_k + P_12 w_tilde_k + g_1 u~
    v_tilde_{k+1} = v_tilde_k - gamma h L_bar delta_k
    w_tilde_{k+1} = P_22 w_tilde_k + g_2 u~
    eps_{k+1}     = Phi_F eps_k + G_F K (P_12 w_tilde_k + (g_1 - h) u~) / h

(``P_11 = 1``, ``P_21 = 0``, ``P_22 + g_2 = 1``). Planar robots and user MJCF
are not covered (the yaw joint and arbitrary bodies change the dynamics).

Structure. Every map is ``I (x) M0 + L_bar (x) M1`` with small per-agent
blocks ``M0``, ``M1`` (state per agent ``[delta, v_tilde, eps (m), w]``), so
its spectrum is the union over ``lambda in eig(L_bar)`` of
``eig(M0 + lambda M1)``: per-mode spectral radii cost O(n) small
eigenproblems (1000 agents is cheap). Products over a schedule do not
commute and need the dense ``q n`` matrices: they are computed up to
:data:`SCHEDULE_MAX_DIM` rows (reported as None above), the schedule bisection
up to :data:`BISECT_MAX_DIM`, the LMIs up to :data:`LMI_MAX_DIM`. For the
ideal plant the triangular ``eps`` block is handled analytically, so the
dense matrices are ``2 n``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov

from .exosystem import expm_and_integral

__all__ = [
    "INTERSAMPLE_MODES",
    "SCHEDULE_MAX_DIM",
    "BISECT_MAX_DIM",
    "LMI_MAX_DIM",
    "SampledLoop",
    "servo_hold",
    "observer_similarity",
    "mode_matrix",
    "spectral_radius",
    "spectral_radius_per_mode",
    "gamma_bound_per_mode",
    "Segments",
    "schedule_segments",
    "schedule_growth_rate",
    "gamma_bound_schedule",
    "continuous_matrix",
    "continuous_schedule_growth_rate",
    "continuous_gamma_bound_schedule",
    "common_quadratic_lyapunov",
    "cqlf_continuous",
    "cqlf_sampled",
    "dwell_time_s",
]

INTERSAMPLE_MODES = ("hold", "model")
# Dense sizes (rows of one mode's matrix) above which a quantity is not computed (None).
SCHEDULE_MAX_DIM = 600
BISECT_MAX_DIM = 200
LMI_MAX_DIM = 64
GAMMA_MAX = 1e6


def servo_hold(kv: float, mass: float, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(P, g)``: one hold of ``S`` implicitfast substeps of ``m q'' = kv (u - q') + f``.

    State ``[q, q']``; ``[q; q']_{k+1} = P [q; q']_k + g u_k`` (without the wind).
    """
    beta = dt * kv / mass
    a = 1.0 / (1.0 + beta)
    A_s = np.array([[1.0, dt * a], [0.0, a]])
    B_s = np.array([dt * a * beta, a * beta])
    P, g = np.eye(2), np.zeros(2)
    for _ in range(int(substeps)):
        P, g = A_s @ P, A_s @ g + B_s
    return P, g


@dataclass(frozen=True)
class SampledLoop:
    """Parameters of the running loop (per axis; all axes are identical copies).

    Attributes
    ----------
    gamma, h : float
    W : ndarray (m, m); C, K : ndarray (m,)
    observer : bool
        False: law (7), ``dhat = 0`` (no ``eps`` state).
    intersample : {"hold", "model"}
    plant : {"ideal", "mujoco"}
    kv, mass, dt : float
        MuJoCo servo (``plant == "mujoco"``); ``h / dt`` substeps.
    """

    gamma: float
    h: float
    W: np.ndarray
    C: np.ndarray
    K: np.ndarray
    observer: bool = True
    intersample: str = "hold"
    plant: str = "ideal"
    kv: float = 200.0
    mass: float = 1.0
    dt: float = 0.002

    def __post_init__(self) -> None:
        if self.intersample not in INTERSAMPLE_MODES:
            raise ValueError(f"intersample must be one of {INTERSAMPLE_MODES}, got {self.intersample!r}")
        if self.plant not in ("ideal", "mujoco"):
            raise ValueError(f"plant must be 'ideal' or 'mujoco', got {self.plant!r}")

    def with_gamma(self, gamma: float) -> "SampledLoop":
        return replace(self, gamma=float(gamma))

    @property
    def m(self) -> int:
        return int(np.asarray(self.W).shape[0]) if self.observer else 0

    @property
    def substeps(self) -> int:
        return int(round(self.h / self.dt))

    def observer_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Phi_F, G_F K, D)`` with ``D`` the row the command subtracts (hold ``C``, model ``C G_W / h``)."""
        W = np.asarray(self.W, dtype=float)
        C = np.asarray(self.C, dtype=float).reshape(-1)
        K = np.asarray(self.K, dtype=float).reshape(-1)
        Phi_F, G_F = expm_and_integral(W + np.outer(K, C), self.h)
        if self.intersample == "model":
            D = C @ expm_and_integral(W, self.h)[1] / self.h
        else:
            D = C
        return Phi_F, G_F @ K, D

    def blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """``(M0, M1)``: the one-step map of a mode is ``I (x) M0 + L_bar (x) M1``.

        Per-agent state ``[delta, v_tilde, eps (m), w_tilde]`` (``eps`` only with the
        observer, ``w_tilde`` only on the MuJoCo plant); equations in the module docstring.
        """
        h, gamma, m = self.h, self.gamma, self.m
        kappa = 1.0 + gamma * h / 2.0 if self.intersample == "model" else 1.0
        mujoco = self.plant == "mujoco"
        q = 2 + m + (1 if mujoco else 0)
        iw = q - 1
        M0, M1 = np.zeros((q, q)), np.zeros((q, q))
        # u~ = -kappa Lbar delta + v_tilde + D eps as a row (M0 part, M1 part).
        u0, u1 = np.zeros(q), np.zeros(q)
        u0[1] = 1.0
        u1[0] = -kappa
        if m:
            Phi_F, gK, D = self.observer_matrices()
            u0[2 : 2 + m] = D
        if mujoco:
            P, g = servo_hold(self.kv, self.mass, self.dt, self.substeps)
            g1, g2, P12, P22 = g[0], g[1], P[0, 1], P[1, 1]
        else:
            g1, g2, P12, P22 = h, 0.0, 0.0, 0.0
        M0[0, 0] = 1.0
        M0[0] += g1 * u0
        M1[0] += g1 * u1
        M0[1, 1] = 1.0
        M1[1, 0] = -gamma * h
        if m:
            M0[2 : 2 + m, 2 : 2 + m] += Phi_F
            lag0 = (g1 - h) * u0
            lag1 = (g1 - h) * u1
            if mujoco:
                lag0[iw] += P12
            M0[2 : 2 + m] += np.outer(gK, lag0) / h
            M1[2 : 2 + m] += np.outer(gK, lag1) / h
        if mujoco:
            M0[0, iw] += P12
            M0[iw] += g2 * u0
            M1[iw] += g2 * u1
            M0[iw, iw] += P22
        return M0, M1

    @property
    def triangular_observer(self) -> bool:
        """The ``eps`` block feeds nothing back (ideal plant): dense work uses ``(delta, v_tilde)`` only."""
        return self.plant == "ideal"

    def observer_radius(self) -> float:
        """``rho(Phi_F)`` (0 without the observer)."""
        if not self.m:
            return 0.0
        return float(np.max(np.abs(np.linalg.eigvals(self.observer_matrices()[0]))))

    def dense_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """The blocks used for dense products: ``(delta, v_tilde)`` only when :attr:`triangular_observer`."""
        M0, M1 = self.blocks()
        if self.triangular_observer and self.m:
            return M0[:2, :2], M1[:2, :2]
        return M0, M1


def observer_similarity(loop: SampledLoop) -> np.ndarray:
    """``T`` with ``Phi_F T - T Phi_W = G_F K C G_W / h`` (so ``eps = T xi - xihat`` obeys ``eps+ = Phi_F eps``)."""
    from scipy.linalg import solve_sylvester

    W = np.asarray(loop.W, dtype=float)
    C = np.asarray(loop.C, dtype=float).reshape(-1)
    Phi_F, gK, _ = loop.observer_matrices()
    Phi_W, G_W = expm_and_integral(W, loop.h)
    # Phi_F T + T (-Phi_W) = gK C G_W / h
    return solve_sylvester(Phi_F, -Phi_W, np.outer(gK, C @ G_W) / loop.h)


def mode_matrix(Lbar, M0: np.ndarray, M1: np.ndarray) -> np.ndarray:
    """Dense ``I (x) M0 + L_bar (x) M1`` (agent-major state), shape (q n, q n)."""
    L = Lbar.toarray() if hasattr(Lbar, "toarray") else np.asarray(Lbar, dtype=float)
    return np.kron(np.eye(L.shape[0]), M0) + np.kron(L, M1)


def spectral_radius(eigenvalues: np.ndarray, M0: np.ndarray, M1: np.ndarray) -> float:
    """``max over lambda of rho(M0 + lambda M1)``: the spectral radius of one mode's map."""
    lam = np.asarray(eigenvalues, dtype=complex)
    blocks = M0[None] + lam[:, None, None] * M1[None]
    return float(np.max(np.abs(np.linalg.eigvals(blocks))))


def _mode_radius(loop: SampledLoop, eigenvalues: np.ndarray) -> float:
    M0, M1 = loop.blocks()
    return spectral_radius(eigenvalues, M0, M1)


def spectral_radius_per_mode(loop: SampledLoop, eigenvalue_sets: list[np.ndarray]) -> list[float]:
    """Spectral radius of each mode's one-step map (``eigenvalue_sets``: eig(L_bar) per mode)."""
    return [_mode_radius(loop, eig) for eig in eigenvalue_sets]


def _bisect(stable, *, lo: float = 0.0, hi: float = 1.0, rel_tol: float = 1e-5) -> float:
    """Largest gamma with ``stable(gamma)``, assuming stable on (0, g*) and unstable above."""
    while stable(hi):
        lo, hi = hi, 2.0 * hi
        if hi > GAMMA_MAX:
            return math.inf
    if lo == 0.0:
        lo = hi
        while not stable(lo):
            lo /= 2.0
            if lo < 1e-9:
                return 0.0
        hi = 2.0 * lo
    while hi - lo > rel_tol * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def gamma_bound_per_mode(loop: SampledLoop, eigenvalue_sets: list[np.ndarray]) -> float:
    """Largest gamma with every given mode's sampled map Schur stable (everything else fixed; bisection)."""
    if loop.observer_radius() >= 1.0:
        return 0.0
    return _bisect(lambda g: max(spectral_radius_per_mode(loop.with_gamma(g), eigenvalue_sets)) < 1.0)


# ----------------------------------------------------------------- schedule --


@dataclass(frozen=True)
class Segments:
    """A switching signal as runs of samples.

    Attributes
    ----------
    modes, samples : tuple of int
        Mode and number of control samples of each run.
    periodic : bool
        The runs are one period of a cycle repeated forever (growth = log rho / period);
        otherwise they are the whole run (growth = log ||product|| / duration).
    """

    modes: tuple[int, ...]
    samples: tuple[int, ...]
    periodic: bool

    def used(self) -> list[int]:
        return sorted(set(self.modes))


def schedule_segments(modes_at_samples: np.ndarray, n_modes: int, period: float | None, h: float) -> Segments:
    """Runs of the sampled mode sequence: one cycle when the schedule is periodic and the run covers it.

    ``modes_at_samples`` (K + 1,) is the mode at each sample (``Setup.modes()``); the
    transitions applied are the first ``K``.
    """
    seq = np.asarray(modes_at_samples[:-1] if len(modes_at_samples) > 1 else modes_at_samples, dtype=np.int64)
    change = np.flatnonzero(np.diff(seq)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(seq)]]))
    run_modes = seq[starts]
    if len(starts) == 1:
        return Segments((int(run_modes[0]),), (1,), True)
    if period is not None and n_modes > 1 and len(starts) > n_modes:
        N = int(round(period / h))
        return Segments(tuple(int(m) for m in run_modes[:n_modes]), tuple([N] * n_modes), True)
    return Segments(tuple(int(m) for m in run_modes), tuple(int(k) for k in lengths), False)


def _product(mats: dict[int, np.ndarray], segments: Segments) -> np.ndarray:
    dim = next(iter(mats.values())).shape[0]
    out = np.eye(dim)
    powers: dict[tuple[int, int], np.ndarray] = {}
    for mode, k in zip(segments.modes, segments.samples):
        key = (mode, k)
        if key not in powers:
            powers[key] = np.linalg.matrix_power(mats[mode], k)
        out = powers[key] @ out
    return out


def _growth_from_product(product: np.ndarray, segments: Segments, seconds: float) -> float:
    if segments.periodic:
        rho = float(np.max(np.abs(np.linalg.eigvals(product))))
    else:
        rho = float(np.linalg.norm(product, 2))
    return math.log(rho) / seconds if rho > 0 else -math.inf


def schedule_growth_rate(loop: SampledLoop, laplacians: dict, segments: Segments) -> float | None:
    """Growth rate [1/s] of the sampled error over the schedule; < 0 is stable. None above the size limit.

    Periodic: ``log rho(prod_j M_j^{N_j}) / cycle``; explicit switch times:
    ``log ||prod||_2 / duration``. A single mode: ``log rho(M) / h`` (structured, any size).
    ``laplacians`` maps mode index -> L_bar (sparse or dense); ``eigenvalues`` are not needed.
    """
    h = loop.h
    floor = math.log(loop.observer_radius()) / h if loop.triangular_observer and loop.m else -math.inf
    if len(segments.modes) == 1:
        raise ValueError("single mode: use the per-mode spectral radius")
    M0, M1 = loop.dense_blocks()
    n = next(iter(laplacians.values())).shape[0]
    if n * M0.shape[0] > SCHEDULE_MAX_DIM:
        return None
    mats = {i: mode_matrix(laplacians[i], M0, M1) for i in segments.used()}
    with np.errstate(over="ignore", invalid="ignore"):
        product = _product(mats, segments)
        if not np.all(np.isfinite(product)):
            return math.inf
        growth = _growth_from_product(product, segments, h * sum(segments.samples))
    return max(growth, floor)


def gamma_bound_schedule(loop: SampledLoop, laplacians: dict, segments: Segments) -> float | None:
    """Largest gamma with a negative schedule growth rate (bisection); None above :data:`BISECT_MAX_DIM`."""
    M0, _ = loop.dense_blocks()
    n = next(iter(laplacians.values())).shape[0]
    if n * M0.shape[0] > BISECT_MAX_DIM:
        return None
    if loop.observer_radius() >= 1.0:
        return 0.0
    return _bisect(lambda g: schedule_growth_rate(loop.with_gamma(g), laplacians, segments) < 0.0, rel_tol=1e-4)


# --------------------------------------------------------------- continuous --


def continuous_matrix(Lbar, gamma: float) -> np.ndarray:
    """``[[-L_bar, I], [-gamma L_bar, 0]]`` (14): the (delta, v_tilde) part of (28); the e block is a cascade."""
    L = Lbar.toarray() if hasattr(Lbar, "toarray") else np.asarray(Lbar, dtype=float)
    n = L.shape[0]
    return np.block([[-L, np.eye(n)], [-gamma * L, np.zeros((n, n))]])


def continuous_schedule_growth_rate(gamma: float, laplacians: dict, segments: Segments, h: float) -> float | None:
    """Growth rate [1/s] of the continuous loop (14) switched by the same schedule (dwell = samples h)."""
    n = next(iter(laplacians.values())).shape[0]
    if 2 * n > SCHEDULE_MAX_DIM or len(segments.modes) == 1:
        return None
    out = np.eye(2 * n)
    cache: dict[tuple[int, int], np.ndarray] = {}
    for mode, k in zip(segments.modes, segments.samples):
        if (mode, k) not in cache:
            cache[(mode, k)] = expm(continuous_matrix(laplacians[mode], gamma) * (k * h))
        out = cache[(mode, k)] @ out
    with np.errstate(over="ignore", invalid="ignore"):
        if not np.all(np.isfinite(out)):
            return math.inf
        return _growth_from_product(out, segments, h * sum(segments.samples))


def continuous_gamma_bound_schedule(laplacians: dict, segments: Segments, h: float) -> float | None:
    """Largest gamma with a negative continuous schedule growth rate (bisection); None above the size limit."""
    n = next(iter(laplacians.values())).shape[0]
    if 2 * n > BISECT_MAX_DIM or len(segments.modes) == 1:
        return None
    return _bisect(lambda g: continuous_schedule_growth_rate(g, laplacians, segments, h) < 0.0, rel_tol=1e-4)


# ---------------------------------------------------------------- switching --


def common_quadratic_lyapunov(mats: list[np.ndarray], *, discrete: bool, margin: float, scale: float = 1.0) -> bool | None:
    """Feasibility of ``P >= I``, ``(A^T P A - P) / scale <= -margin P`` (discrete) / ``A^T P + P A <= -margin P`` for all A.

    The solver's ``P`` is then checked as a certificate with strict inequalities (no margin)."""
    import cvxpy as cp  # lazy: only the switching certificates need it

    dim = mats[0].shape[0]
    P = cp.Variable((dim, dim), symmetric=True)
    constraints = [P >> np.eye(dim)]
    for A in mats:
        # Discrete: (A^T P A - P) / h_scale, scaled like the continuous form (A = I + O(h)).
        expr = (A.T @ P @ A - P) / scale + margin * P if discrete else A.T @ P + P @ A + margin * P
        constraints.append((expr + expr.T) / 2 << 0)
    problem = cp.Problem(cp.Minimize(cp.trace(P)), constraints)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return False
    if P.value is None or problem.status not in ("optimal", "optimal_inaccurate"):
        return False
    # Check the solver's P exactly as a certificate (strict inequalities, no margin).
    Pv = (P.value + P.value.T) / 2
    if np.linalg.eigvalsh(Pv)[0] <= 0:
        return False
    for A in mats:
        Q = A.T @ Pv @ A - Pv if discrete else A.T @ Pv + Pv @ A
        if np.linalg.eigvalsh((Q + Q.T) / 2)[-1] >= 0:
            return False
    return True


def cqlf_continuous(gamma: float, laplacians: list, *, margin: float = 1e-4) -> bool | None:
    """A common quadratic Lyapunov function for the continuous loops (14) of all given modes; None above :data:`LMI_MAX_DIM`."""
    n = laplacians[0].shape[0]
    if 2 * n > LMI_MAX_DIM:
        return None
    return common_quadratic_lyapunov([continuous_matrix(L, gamma) for L in laplacians], discrete=False, margin=margin)


def cqlf_sampled(loop: SampledLoop, laplacians: list, *, margin: float = 1e-4) -> bool | None:
    """A common quadratic Lyapunov function for the sampled maps of all given modes; None above :data:`LMI_MAX_DIM`.

    (For the ideal plant the triangular ``eps`` block is left out: a CQLF of the
    ``(delta, v_tilde)`` part extends to the cascade with a common stable ``Phi_F``.)
    """
    M0, M1 = loop.dense_blocks()
    n = laplacians[0].shape[0]
    if n * M0.shape[0] > LMI_MAX_DIM:
        return None
    return common_quadratic_lyapunov([mode_matrix(L, M0, M1) for L in laplacians], discrete=True, margin=margin, scale=loop.h)


def dwell_time_s(loop: SampledLoop, laplacians: list) -> float | None:
    """A sufficient minimum dwell time [s] for the sampled switched loop from per-mode Lyapunov functions.

    0 when a CQLF exists (:func:`cqlf_sampled`); ``inf`` if a mode is not Schur
    stable; None above :data:`SCHEDULE_MAX_DIM`. Per mode ``A_i^T P_i A_i - P_i = -I``,
    so ``V_i`` decays by ``r_i = 1 - 1 / lambda_max(P_i)`` per sample; with
    ``mu = max_{i,j} lambda_max(P_i) / lambda_min(P_j)`` any dwell of ``N`` samples
    with ``mu max_i r_i^N < 1`` makes ``V`` decrease from switch to switch
    (the standard dwell-time argument): ``N > ln mu / -ln max r_i``.
    """
    M0, M1 = loop.dense_blocks()
    n = laplacians[0].shape[0]
    if n * M0.shape[0] > SCHEDULE_MAX_DIM:
        return None
    if len(laplacians) == 1:
        return 0.0
    mats = [mode_matrix(L, M0, M1) for L in laplacians]
    if any(np.max(np.abs(np.linalg.eigvals(A))) >= 1.0 for A in mats):
        return math.inf
    if n * M0.shape[0] <= LMI_MAX_DIM and cqlf_sampled(loop, laplacians):
        return 0.0
    Ps = [solve_discrete_lyapunov(A.T, np.eye(A.shape[0])) for A in mats]
    spans = [np.linalg.eigvalsh((P + P.T) / 2) for P in Ps]
    mu = max(s[-1] for s in spans) / min(s[0] for s in spans)
    r = max(1.0 - 1.0 / s[-1] for s in spans)
    if mu <= 1.0:
        return 0.0
    return float(math.ceil(math.log(mu) / -math.log(r)) * loop.h)

