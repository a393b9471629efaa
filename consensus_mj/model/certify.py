"""Certifying a compiled loop: spectral radii, growth over the schedule, gain bounds, switching, transient.

Everything is computed from one :class:`~consensus_mj.model.closedloop.CompiledLoop`
(the law the controllers execute, closed with the plant model) and returned
as a typed :class:`~consensus_mj.model.certificate.Certificate`.

* Per mode: the spectral radius of ``I (x) M0 + L_bar (x) M1`` is
  ``max_lambda rho(M0 + lambda M1)`` over ``eig(L_bar)``: O(n) small eigenproblems.
* Over the schedule: the growth rate of the product of the modes' maps,
  ``log rho(prod) / cycle`` for a periodic schedule (one cycle repeats
  forever), ``log ||prod||_2 / duration`` for explicit switch times (the run
  as a whole). Dense, on the part the coupling reaches (the rest, the same in
  every mode, enters through its spectral radius); formed up to
  :data:`SCHEDULE_MAX_DIM` rows.
* Gain bounds: stability is not monotone in gamma, so a bound is the *first
  crossing*: a scan on a geometric grid (ratio :data:`SCAN_RATIO` from
  :data:`SCAN_START`), then bisection in the first unstable cell; stable
  pockets above it are reported (:class:`~consensus_mj.model.certificate.GainBound`).
* Switching: common quadratic Lyapunov functions (continuous and sampled,
  cvxpy + Clarabel, up to :data:`LMI_MAX_DIM` rows) and a sufficient dwell time.
* Transient: the largest gain from the initial position errors to the
  position errors at any sample of the run (:func:`transient_peak_gain`): a
  proven loop can still amplify its initial spread a hundredfold.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov

from ..core.enums import Coverage, LawKind, Omitted, ScheduleKind
from . import analysis
from .certificate import (
    Basis,
    Certificate,
    ContinuousFacts,
    GainBound,
    ModeFacts,
    ObserverFacts,
    Problem,
    ProblemKind,
    SampledFacts,
    SwitchingFacts,
    Verdict,
)
from .closedloop import ClosedLoop, CompiledLoop, mode_matrix
from .network import Impairments

__all__ = [
    "Segments",
    "segments_of",
    "mode_radius",
    "schedule_growth_rate",
    "scan_bound",
    "continuous_matrix",
    "continuous_poles",
    "law7_gain",
    "continuous_growth_rate",
    "continuous_growth_rates",
    "schedule_growth_rates",
    "common_quadratic_lyapunov",
    "dwell_time_s",
    "transient_peak_gain",
    "predicted_peak",
    "peak_bound",
    "certify",
    "SCHEDULE_MAX_DIM",
    "BISECT_MAX_DIM",
    "LMI_MAX_DIM",
    "TRANSIENT_MAX_DIM",
    "SCAN_START",
    "SCAN_RATIO",
    "GAMMA_MAX",
]

# Dense sizes (rows of one mode's map) above which a quantity is not computed (None).
SCHEDULE_MAX_DIM = 600
BISECT_MAX_DIM = 64
DWELL_MAX_DIM = 200
LMI_MAX_DIM = 64
TRANSIENT_MAX_DIM = 160
# The gamma scan: a geometric grid from SCAN_START up to GAMMA_MAX, SCAN_RATIO apart.
SCAN_START = 1e-3
SCAN_RATIO = 1.01
GAMMA_MAX = 1e6
# Pockets above the first crossing are looked for up to this multiple of it.
POCKET_SPAN = 10.0
# Eigenproblems a per-mode scan may cost (its grid is coarsened for teams with many distinct eigenvalues).
SCAN_BUDGET = 100_000


# ---------------------------------------------------------------- schedule --


@dataclass(frozen=True)
class Segments:
    """A switching signal as runs of samples.

    Attributes
    ----------
    modes, samples : tuple of int
        Mode and number of control samples of each run.
    kind : ScheduleKind
        ``SINGLE``: one mode for ever. ``PERIODIC``: the runs are one cycle
        repeated for ever (growth = log rho(cycle) / period), whatever the
        run's length. ``EXPLICIT``: the runs are the whole run's switching; its
        last mode persists for ever after (growth = that mode's), and the
        switching before it is the transient.
    """

    modes: tuple[int, ...]
    samples: tuple[int, ...]
    kind: ScheduleKind

    def used(self) -> list[int]:
        return sorted(set(self.modes))

    @property
    def periodic(self) -> bool:
        return self.kind == ScheduleKind.PERIODIC

    @property
    def final(self) -> int:
        """The mode that persists after the last switch (explicit switching)."""
        return self.modes[-1]


def segments_of(modes_at_samples: np.ndarray, n_modes: int, period: float | None, h: float) -> Segments:
    """The switching signal of a run: one mode, a cycle of all modes (``period``), or the run's own switches.

    ``modes_at_samples`` (K + 1,) is the mode at each sample; the transitions applied are the first ``K``.
    """
    if period is not None and n_modes > 1:
        N = int(round(period / h))
        return Segments(tuple(range(n_modes)), tuple([N] * n_modes), ScheduleKind.PERIODIC)
    seq = np.asarray(modes_at_samples[:-1] if len(modes_at_samples) > 1 else modes_at_samples, dtype=np.int64)
    change = np.flatnonzero(np.diff(seq)) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(seq)]]))
    run_modes = seq[starts]
    if len(starts) == 1:
        return Segments((int(run_modes[0]),), (1,), ScheduleKind.SINGLE)
    return Segments(tuple(int(m) for m in run_modes), tuple(int(k) for k in lengths), ScheduleKind.EXPLICIT)


# ------------------------------------------------------------------ spectra --


def _distinct(eigenvalues: np.ndarray) -> np.ndarray:
    """Eigenvalues up to rounding duplicates (many graphs repeat some)."""
    lam = np.asarray(eigenvalues, dtype=complex)
    return np.unique(np.round(lam.real, 12) + 1j * np.round(lam.imag, 12))


def mode_radius(closed: ClosedLoop, eigenvalues: np.ndarray) -> float:
    """``max over lambda of rho(M0 + lambda M1)``: the spectral radius of one mode's map."""
    lam = _distinct(eigenvalues)
    blocks = closed.M0[None] + lam[:, None, None] * closed.M1[None]
    with np.errstate(all="ignore"):
        values = np.linalg.eigvals(blocks)
    radius = float(np.max(np.abs(values)))
    return radius if math.isfinite(radius) else math.inf


def _power_product(stacks: dict[int, np.ndarray], segments: Segments) -> np.ndarray:
    """The product of the segments' matrix powers for a stack of maps per mode ``(G, dim, dim)``."""
    first = next(iter(stacks.values()))
    out = np.broadcast_to(np.eye(first.shape[-1]), first.shape).copy()
    powers: dict[tuple[int, int], np.ndarray] = {}
    for mode, k in zip(segments.modes, segments.samples):
        if (mode, k) not in powers:
            powers[(mode, k)] = np.linalg.matrix_power(stacks[mode], k)
        out = powers[(mode, k)] @ out
    return out


def _growth_rates(products: np.ndarray, segments: Segments, seconds: float) -> np.ndarray:
    """Growth rate [1/s] of each product of a stack (inf where it overflowed)."""
    finite = np.all(np.isfinite(products), axis=(-2, -1))
    safe = np.where(finite[:, None, None], products, 0.0)
    if segments.periodic:
        rho = np.abs(np.linalg.eigvals(safe)).max(axis=-1)
    else:
        rho = np.linalg.norm(safe, 2, axis=(-2, -1))
    with np.errstate(divide="ignore"):
        rate = np.log(rho) / seconds
    return np.where(finite, rate, np.inf)


def schedule_growth_rates(closed: list[ClosedLoop], laplacians: dict, segments: Segments, h: float) -> np.ndarray | None:
    """Growth rates [1/s] of the sampled error over a switching schedule, one per loop (< 0 stable).

    None above :data:`SCHEDULE_MAX_DIM` rows. Loops whose reduced blocks differ in size are done one by one.
    """
    n = next(iter(laplacians.values())).shape[0]
    dims = {c.reduced[0].shape[0] for c in closed}
    if n * max(dims) > SCHEDULE_MAX_DIM:
        return None
    if len(dims) > 1:
        return np.concatenate([schedule_growth_rates([c], laplacians, segments, h) for c in closed])
    stacks = {i: np.stack([mode_matrix(laplacians[i], *c.reduced) for c in closed]) for i in segments.used()}
    with np.errstate(over="ignore", invalid="ignore"):
        rates = _growth_rates(_power_product(stacks, segments), segments, h * sum(segments.samples))
    with np.errstate(divide="ignore"):
        floor = np.log(np.array([c.quotient_radius() for c in closed])) / h
    return np.maximum(rates, floor)


def schedule_growth_rate(closed: ClosedLoop, laplacians: dict, segments: Segments, h: float) -> float | None:
    """Growth rate [1/s] of the sampled error over a switching schedule (< 0 stable); None above the size limit."""
    rates = schedule_growth_rates([closed], laplacians, segments, h)
    return None if rates is None else float(rates[0])


def scan_grid(start: float = SCAN_START, end: float = GAMMA_MAX, ratio: float = SCAN_RATIO) -> np.ndarray:
    """The geometric grid of the gamma scan, ``ratio`` apart from ``start`` to at least ``end``."""
    return start * ratio ** np.arange(int(math.ceil(math.log(end / start) / math.log(ratio))) + 1)


def scan_ratio(eigenproblems_per_gamma: int) -> float:
    """The finest grid ratio (at most :data:`SCAN_RATIO`) that keeps a scan within :data:`SCAN_BUDGET` eigenproblems."""
    points = SCAN_BUDGET / max(1, eigenproblems_per_gamma)
    return max(SCAN_RATIO, math.exp(12.0 / max(points, 1.0)))


def scan_bound(stable: Callable[[np.ndarray], np.ndarray], *, start: float = SCAN_START, end: float = GAMMA_MAX,
               pockets: bool = False, rel_tol: float = 1e-5, chunk: int = 64, ratio: float = SCAN_RATIO) -> GainBound:
    """The first gamma at which the loop is unstable: grid scan, then bisection (module docstring).

    ``stable`` maps an array of gammas to an array of booleans (evaluated a
    chunk of the grid at a time, so that an early crossing is cheap). With
    ``pockets`` the grid goes on to ``min(end, POCKET_SPAN x crossing)`` and
    the stable intervals found there are reported.
    """
    grid = scan_grid(start, end, ratio)
    first = None
    for at in range(0, len(grid), chunk):
        flags = np.asarray(stable(grid[at : at + chunk]), dtype=bool)
        if not flags.all():
            first = at + int(np.argmin(flags))
            break
    if first is None:
        return GainBound(math.inf, resolution=ratio)
    lo, hi = (float(grid[first - 1]) if first else 0.0), float(grid[first])
    while hi - lo > rel_tol * hi and hi > start * 1e-6:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if bool(stable(np.array([mid]))[0]) else (lo, mid)
    found: list[tuple[float, float]] = []
    if pockets:
        above = grid[(grid > hi) & (grid <= min(end, POCKET_SPAN * hi))]
        flags = np.asarray(stable(above), dtype=bool) if above.size else np.zeros(0, dtype=bool)
        for g, ok, prev in zip(above, flags, np.concatenate([[False], flags[:-1]])):
            if ok and not prev:
                found.append((float(g), float(g)))
            elif ok:
                found[-1] = (found[-1][0], float(g))
    return GainBound(hi, tuple(found), resolution=ratio)


# -------------------------------------------------------------- continuous --


def continuous_matrix(Lbar, gamma: float) -> np.ndarray:
    """``[[-L_bar, I], [-gamma L_bar, 0]]`` (14): the (delta, v_tilde) part of (28); the e block is a cascade."""
    L = Lbar.toarray() if hasattr(Lbar, "toarray") else np.asarray(Lbar, dtype=float)
    n = L.shape[0]
    return np.block([[-L, np.eye(n)], [-gamma * L, np.zeros((n, n))]])


def continuous_growth_rates(gammas: np.ndarray, laplacians: dict, segments: Segments, h: float) -> np.ndarray | None:
    """Growth rates [1/s] of the continuous loop (14) switched by the same schedule (dwell = samples h), per gamma."""
    n = next(iter(laplacians.values())).shape[0]
    if 2 * n > SCHEDULE_MAX_DIM or len(segments.modes) == 1:
        return None
    gammas = np.atleast_1d(np.asarray(gammas, dtype=float))
    flows: dict[tuple[int, int], np.ndarray] = {}
    out = np.broadcast_to(np.eye(2 * n), (len(gammas), 2 * n, 2 * n)).copy()
    for mode, k in zip(segments.modes, segments.samples):
        if (mode, k) not in flows:
            stack = np.stack([continuous_matrix(laplacians[mode], g) for g in gammas])
            flows[(mode, k)] = expm(stack * (k * h))
        out = flows[(mode, k)] @ out
    with np.errstate(over="ignore", invalid="ignore"):
        return _growth_rates(out, segments, h * sum(segments.samples))


def continuous_growth_rate(gamma: float, laplacians: dict, segments: Segments, h: float) -> float | None:
    """Growth rate [1/s] of the continuous loop (14) switched by the same schedule."""
    rates = continuous_growth_rates(np.array([gamma]), laplacians, segments, h)
    return None if rates is None else float(rates[0])


# ---------------------------------------------------------------- switching --


def common_quadratic_lyapunov(mats: list[np.ndarray], *, discrete: bool, margin: float = 1e-4, scale: float = 1.0) -> bool:
    """Feasibility of ``P >= I``, ``(A^T P A - P) / scale <= -margin P`` (discrete) / ``A^T P + P A <= -margin P`` for all A.

    The solver's ``P`` is then checked as a certificate with strict inequalities (no margin).
    """
    import cvxpy as cp  # lazy: only the switching certificates need it

    dim = mats[0].shape[0]
    P = cp.Variable((dim, dim), symmetric=True)
    constraints = [P >> np.eye(dim)]
    for A in mats:
        expr = (A.T @ P @ A - P) / scale + margin * P if discrete else A.T @ P + P @ A + margin * P
        constraints.append((expr + expr.T) / 2 << 0)
    problem = cp.Problem(cp.Minimize(cp.trace(P)), constraints)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return False
    if P.value is None or problem.status not in ("optimal", "optimal_inaccurate"):
        return False
    Pv = (P.value + P.value.T) / 2
    if np.linalg.eigvalsh(Pv)[0] <= 0:
        return False
    for A in mats:
        Q = A.T @ Pv @ A - Pv if discrete else A.T @ Pv + Pv @ A
        if np.linalg.eigvalsh((Q + Q.T) / 2)[-1] >= 0:
            return False
    return True


def dwell_time_s(closed: ClosedLoop, laplacians: list, h: float, *,
                 cqlf: bool | None = None) -> tuple[float | None, Omitted | None]:
    """A sufficient minimum dwell time [s] for the switched loop from per-mode Lyapunov functions.

    Per mode ``A_i^T P_i A_i - P_i = -I``, so ``V_i`` decays by
    ``r_i = 1 - 1 / lambda_max(P_i)`` per sample; with
    ``mu = max_{i,j} lambda_max(P_i) / lambda_min(P_j)`` any dwell of ``N``
    samples with ``mu max_i r_i^N < 1`` makes ``V`` decrease from switch to
    switch: ``N > ln mu / -ln max r_i``. 0 when a common quadratic Lyapunov
    function exists.
    """
    M0, M1 = closed.reduced
    n = laplacians[0].shape[0]
    if len(laplacians) == 1:
        return None, Omitted.NO_SWITCHING
    if n * M0.shape[0] > DWELL_MAX_DIM:
        return None, Omitted.SIZE_LIMIT
    mats = [mode_matrix(L, M0, M1) for L in laplacians]
    if closed.quotient_radius() >= 1.0 or any(np.max(np.abs(np.linalg.eigvals(A))) >= 1.0 for A in mats):
        return math.inf, Omitted.UNSTABLE_MODE
    if cqlf is None and n * M0.shape[0] <= LMI_MAX_DIM:  # (a CQLF already decided is not solved again)
        cqlf = common_quadratic_lyapunov(mats, discrete=True, scale=h)
    if cqlf:
        return 0.0, None
    Ps = [solve_discrete_lyapunov(A.T, np.eye(A.shape[0])) for A in mats]
    spans = [np.linalg.eigvalsh((P + P.T) / 2) for P in Ps]
    mu = max(s[-1] for s in spans) / min(s[0] for s in spans)
    r = max(1.0 - 1.0 / s[-1] for s in spans)
    if mu <= 1.0:
        return 0.0, None
    return float(math.ceil(math.log(mu) / -math.log(r)) * h), None


# ---------------------------------------------------------------- transient --


def _mode_sequence(modes: np.ndarray) -> np.ndarray:
    """The mode of each transition ``k -> k + 1`` of the run."""
    return np.asarray(modes[:-1] if len(modes) > 1 else modes, dtype=np.int64)


def transient_peak_gain(loop: CompiledLoop) -> tuple[float | None, float | None, Omitted | None]:
    """The loop's worst-case transient over the run: ``(G_delta, G_v, omitted)``.

    ``G_delta = max_k ||Phi_delta(k)||_2``, the largest gain from the initial
    position errors to the position errors at any sample, with
    ``Phi_delta(k) = (I (x) position^T) M_{sigma(k-1)} ... M_{sigma(0)} (I (x) start)``
    (the plant at rest and the estimates at zero at ``k = 0``, what a run
    starts from). ``G_v`` [s] is the largest rms over agents of the position
    error at any sample per m/s of initial leader-velocity error (every
    agent alike). So a run's error satisfies, per axis,
    ``||delta_k||_2 <= G_delta ||delta_0||_2 + G_v sqrt(n) |v_err|`` (the
    wind adds its own forced response). None above :data:`TRANSIENT_MAX_DIM` rows.
    """
    closed = loop.closed
    n, d = loop.n_agents, closed.dim
    if n * d > TRANSIENT_MAX_DIM:
        return None, None, Omitted.SIZE_LIMIT
    mats = {i: mode_matrix(loop.graphs[i].pinned_laplacian, closed.M0, closed.M1) for i in loop.used_modes()}
    Z = np.hstack([np.kron(np.eye(n), closed.start.reshape(d, 1)), np.kron(np.ones((n, 1)), closed.start_velocity.reshape(d, 1))])
    read = np.kron(np.eye(n), closed.position.reshape(1, d))  # (n, n d)
    g_delta, g_v, block = 1.0, 0.0, []
    with np.errstate(all="ignore"):
        for mode in _mode_sequence(loop.modes):
            Z = mats[int(mode)] @ Z
            block.append(read @ Z)
            if len(block) == 512:
                g_delta, g_v = _gains(block, g_delta, g_v, n)
                block = []
                if not math.isfinite(g_delta + g_v):
                    break
        if block:
            g_delta, g_v = _gains(block, g_delta, g_v, n)
    return g_delta, g_v, None


def _gains(block: list[np.ndarray], g_delta: float, g_v: float, n: int) -> tuple[float, float]:
    """Running maxima of the position and velocity gains over a block of read-out products (inf on overflow)."""
    stack = np.stack(block)  # (k, n, n + 1)
    if not np.all(np.isfinite(stack)):  # an overflowed product: the SVD of inf / nan does not converge
        return math.inf, math.inf
    g_delta = max(g_delta, float(np.max(np.linalg.norm(stack[:, :, :n], 2, axis=(1, 2)))))
    g_v = max(g_v, float(np.max(np.linalg.norm(stack[:, :, n], axis=1))) / math.sqrt(n))
    return g_delta, g_v


def predicted_peak(loop: CompiledLoop, delta0: np.ndarray, v_error: np.ndarray) -> float:
    """``max_k max|delta_k|`` [m] of the loop's own response to this run's initial errors.

    ``delta0`` (n, A) are the initial position errors and ``v_error`` (A,)
    the initial leader-velocity error ``-v0(0)``. Structured (``O(n + edges)``
    per sample, any size): the coupling enters only through the consensus
    term, ``M1 = b (x) position``. Exact for the loop without wind on the
    ideal plant with ``intersample = "model"`` (where the reference drops out
    of the error dynamics); the wind adds its own forced response.
    """
    closed = loop.closed
    n, A = delta0.shape
    b = (closed.M1 @ closed.start) / float(closed.position @ closed.start)  # M1 = b position^T
    if not np.allclose(np.outer(b, closed.position), closed.M1, rtol=0, atol=1e-14 * max(1.0, np.abs(closed.M1).max())):
        raise ValueError("the loop's coupling is not through the consensus term alone")
    X = delta0.reshape(n * A, 1) * closed.start[None, :] + np.tile(v_error, n).reshape(n * A, 1) * closed.start_velocity
    laplacians = {i: loop.graphs[i].pinned_laplacian for i in loop.used_modes()}
    M0T, position = np.ascontiguousarray(closed.M0.T), closed.position
    peak = float(np.max(np.abs(delta0)))
    with np.errstate(all="ignore"):
        for mode in _mode_sequence(loop.modes):
            y = (X @ position).reshape(n, A)
            X = X @ M0T
            X += (laplacians[int(mode)] @ y).reshape(n * A, 1) * b[None, :]
            top = float(np.max(np.abs(X @ position)))
            if top > peak:
                if not math.isfinite(top):
                    return math.inf
                peak = top
    return peak


def peak_bound(g_delta: float, g_v: float, delta0: np.ndarray, v_error: np.ndarray) -> float:
    """The bound of :func:`transient_peak_gain` on this run's largest position error [m] (2-norm over agents, per axis)."""
    if not (math.isfinite(g_delta) and math.isfinite(g_v)):
        return math.inf  # no finite gain, no bound (even where the factor is 0: inf * 0 is not a bound)
    n = delta0.shape[0]
    return float(max(g_delta * np.linalg.norm(delta0[:, a]) + g_v * math.sqrt(n) * abs(v_error[a]) for a in range(delta0.shape[1])))


# -------------------------------------------------------------- certificate --

# Certificates by the content they depend on (loop, and whether analyze's extras were asked):
# the points of a sweep that share graphs, gains, plant and schedule share one.
_MEMO: dict[tuple, Certificate] = {}
_MEMO_MAX = 4096
# A predicted peak beyond this multiple of the initial spread is worth a warning.
TRANSIENT_WARNING_RATIO = 10.0


def certify(loop: CompiledLoop, *, name: str, axes: tuple[str, ...], requested_poles: np.ndarray | None = None,
            full: bool = False, delta0: np.ndarray | None = None, v_error: np.ndarray | None = None,
            window: tuple[int, int] | None = None, network_scan: bool = False) -> Certificate:
    """The certificate of ``loop`` (module docstring), memoized by content.

    Parameters
    ----------
    loop : CompiledLoop
    name, axes : the scenario's, for reports
    requested_poles : ndarray, optional
        ``observer.poles``, when ``K`` was placed.
    full : bool
        Also compute what only informs (``consensus-mj analyze``): the continuous
        loop over the schedule, the common Lyapunov functions, the stable
        pockets, and the schedule bound and dwell time when the growth rate
        already decides.
    delta0, v_error : ndarray (n, A) and (A,), optional
        This run's initial position errors and leader-velocity error: with them
        the certificate predicts this run's peak position error
        (``predicted_peak_error``): the bound of the memoized gains where it
        is below :data:`TRANSIENT_WARNING_RATIO` times the initial error, else
        the loop's exact response (structured, any size).
    window : (first, last), optional
        The evaluation window's samples: with it the certificate predicts the
        tracking error the position noise causes there (``noise``).
    network_scan : bool
        Also scan the delay margin and the critical loss rate of the loop over
        their whole ranges (``consensus-mj analyze --network``; a run's gate
        needs only its own delay and loss).
    """
    poles = None if requested_poles is None else np.asarray(requested_poles).tobytes()
    key = (loop.base_key(), bool(full), name, tuple(axes), poles)
    certificate = _MEMO.get(key)
    if certificate is None:
        if len(_MEMO) >= _MEMO_MAX:
            _MEMO.clear()
        base = loop.with_network(Impairments()) if loop.network.active else loop
        certificate = _MEMO[key] = _certify(base, name=name, axes=axes, requested_poles=requested_poles, full=full)
    if (full or network_scan or loop.network.active) and loop.spec.declares_map:
        certificate = _with_network(certificate, loop, scan=network_scan, full=full, window=window)
    if delta0 is not None and loop.spec.declares_map:
        from dataclasses import replace

        delta0 = np.asarray(delta0, dtype=float)
        v_error = np.zeros(delta0.shape[1]) if v_error is None else np.asarray(v_error, dtype=float)
        sd = certificate.sampled
        initial = float(np.max(np.abs(delta0)))
        peak, exact = math.inf, False
        if sd.transient_peak_gain is not None and sd.velocity_peak_gain is not None:
            peak = peak_bound(sd.transient_peak_gain, sd.velocity_peak_gain, delta0, v_error)
        if peak > TRANSIENT_WARNING_RATIO * initial:  # the cheap bound does not settle it: the loop's own response does
            peak, exact = predicted_peak(loop, delta0, v_error), True
        certificate = replace(certificate, sampled=replace(sd, predicted_peak_error=peak, initial_error=initial,
                                                           prediction_exact=exact))
    return certificate


# Network facts by the loop's full content (impairments included), analyze's extras and the window.
_NETWORK_MEMO: dict[tuple, tuple] = {}


def _with_network(certificate: Certificate, loop: CompiledLoop, *, scan: bool, full: bool,
                  window: tuple[int, int] | None) -> Certificate:
    """The certificate of the unimpaired loop with the facts of its impairments, and their problems in the verdict."""
    from dataclasses import replace

    from .netcert import network_facts  # the network certificates use this module's schedules

    key = (loop.key(), bool(scan), bool(full), window)
    found = _NETWORK_MEMO.get(key)
    if found is None:
        if len(_NETWORK_MEMO) >= _MEMO_MAX:
            _NETWORK_MEMO.clear()
        found = _NETWORK_MEMO[key] = network_facts(loop, scan=scan, full=full, window=window)
    network, noise, problems = found
    verdict = certificate.verdict
    if problems:
        verdict = Verdict(proven=False, basis=None, problems=verdict.problems + tuple(problems))
    return replace(certificate, network=network, noise=noise, verdict=verdict)


def _gain_facts(W, C, K, requested_poles) -> ObserverFacts:
    poles = analysis.observer_poles(W, C, K)
    sym = analysis.lemma7_symmetric_eigenvalues(W, C, K)
    return ObserverFacts(
        observable=analysis.is_observable(W, C), K=tuple(float(k) for k in np.ravel(K)), poles=poles,
        hurwitz=bool(np.all(poles.real < 0)), symmetric_part_eigenvalues=tuple(float(s) for s in sym),
        negative_definite=bool(np.all(sym < 0)),
        requested_poles=None if requested_poles is None else np.asarray(requested_poles, dtype=complex))


def _observer_facts(loop: CompiledLoop, requested_poles) -> ObserverFacts | None:
    spec = loop.spec
    if spec.kind != LawKind.DOBC:
        return None
    return _gain_facts(spec.W, spec.C, spec.K, requested_poles)


def _internal_model_facts(loop: CompiledLoop) -> ObserverFacts | None:
    """Law 'imp': its injection ``G`` (as ``K``) and ``eig(W + G C)``, the poles ``controller.imp_poles`` placed."""
    spec = loop.spec
    if spec.kind != LawKind.IMP or spec.imp_G is None:
        return None
    facts = _gain_facts(spec.W, spec.C, spec.imp_G, None)
    from dataclasses import replace

    return replace(facts, requested_poles=facts.poles)


def law7_gain(spec) -> float | None:
    """The gain of law (7) whose continuous loop (14) is the law's continuous limit (``ContinuousFacts.law7_gain``)."""
    if spec.kind in (LawKind.DOBC, LawKind.LAW7, LawKind.ESO):
        return float(spec.gamma)
    if spec.kind == LawKind.PI:
        return float(spec.gamma) + float(spec.ki)
    return None


def continuous_poles(spec, eig: np.ndarray) -> np.ndarray:
    """The poles of the law's continuous closed loop for the eigenvalues ``eig`` of ``L_bar`` (its ``h -> 0`` limit).

    Law (7)'s (16) at :func:`law7_gain`, with the DOBC's observer poles and
    the ESO's double pole at ``-eso_bandwidth`` (cascades: their errors do not
    depend on the command); for ``"imp"`` the roots, for each ``lambda``, of
    ``(s^2 + gamma lambda) det(sI - W) + lambda s det(sI - W - G C)`` (the
    loop ``u = c + v - C eta``, ``eta' = W eta + G c``, ``c = -lambda delta``).
    """
    lam = np.asarray(eig, dtype=complex)
    if spec.kind == LawKind.IMP:
        a = np.poly(np.asarray(spec.W, dtype=float))
        p = np.poly(np.asarray(spec.W, dtype=float) + np.outer(spec.imp_G, spec.C))
        roots = [np.roots(np.polyadd(np.polymul([1.0, 0.0, spec.gamma * z], a), z * np.polymul([1.0, 0.0], p)))
                 for z in lam]
        return np.concatenate(roots)
    gain = law7_gain(spec)
    if gain is None:  # a user's law: no continuous form is known
        return np.full(1, np.nan, dtype=complex)
    poles = analysis.tracking_poles(lam, gain)
    if spec.kind == LawKind.DOBC:
        poles = np.concatenate([poles, analysis.observer_poles(spec.W, spec.C, spec.K)])
    elif spec.kind == LawKind.ESO:
        poles = np.concatenate([poles, [-float(spec.eso_bandwidth)]])
    return poles


def _mode_facts(loop: CompiledLoop, observer: ObserverFacts | None) -> tuple[ModeFacts, ...]:
    used = set(loop.used_modes())
    facts = []
    for index, graph in enumerate(loop.graphs):
        eig = analysis.pinned_laplacian_eigenvalues(graph)
        abscissa = analysis.spectral_abscissa(continuous_poles(loop.spec, eig))
        unreachable = graph.unreachable()
        facts.append(ModeFacts(
            name=graph.name, used=index in used, leader_reaches_all=unreachable.size == 0,
            unreachable_agents=tuple(int(i) + 1 for i in unreachable), eigenvalues_Lbar=eig,
            theorem4_bound_exact=analysis.theorem4_bound(eig), theorem4_bound_paper_form=analysis.paper_quoted_bound(eig),
            continuous_abscissa=abscissa, sampled_spectral_radius=mode_radius(loop.closed, eig)))
    return tuple(facts)


def _laplacians(loop: CompiledLoop) -> dict:
    return {i: loop.graphs[i].pinned_laplacian for i in loop.used_modes()}


def _used_eigs(loop: CompiledLoop) -> list[np.ndarray]:
    return [analysis.pinned_laplacian_eigenvalues(loop.graphs[i]) for i in loop.used_modes()]


def _per_mode_stable(loop: CompiledLoop) -> Callable[[np.ndarray], np.ndarray]:
    """Every used mode Schur stable, for an array of gammas (one batched eigenproblem per chunk)."""
    lam = _distinct(np.concatenate(_used_eigs(loop)))

    def stable(gammas: np.ndarray) -> np.ndarray:
        closed = [loop.with_gamma(float(g)).closed for g in np.atleast_1d(gammas)]
        M0 = np.stack([c.M0 for c in closed])[:, None]
        M1 = np.stack([c.M1 for c in closed])[:, None]
        with np.errstate(all="ignore"):
            radius = np.abs(np.linalg.eigvals(M0 + lam[None, :, None, None] * M1)).max(axis=(1, 2))
        return radius < 1.0

    return stable


def _growth(loop: CompiledLoop, segments: Segments) -> float | None:
    """Growth rate of the loop over its schedule: the one mode's, the cycle's, or the mode persisting after the last switch."""
    if segments.kind != ScheduleKind.PERIODIC:
        eig = analysis.pinned_laplacian_eigenvalues(loop.graphs[segments.final])
        radius = mode_radius(loop.closed, eig)
        return math.log(radius) / loop.h if radius > 0 else -math.inf
    return schedule_growth_rate(loop.closed, _laplacians(loop), segments, loop.h)


def _schedule_bound(loop: CompiledLoop, segments: Segments, per_mode: GainBound, *, needed: bool, full: bool) -> GainBound:
    if segments.kind == ScheduleKind.SINGLE:
        return per_mode
    if not (needed or full):
        return GainBound(None, omitted=Omitted.NOT_NEEDED)
    if segments.kind == ScheduleKind.EXPLICIT:  # the mode persisting after the last switch decides
        final = _distinct(analysis.pinned_laplacian_eigenvalues(loop.graphs[segments.final]))

        def final_stable(gammas: np.ndarray) -> np.ndarray:
            return np.array([mode_radius(loop.with_gamma(float(g)).closed, final) < 1.0 for g in gammas], dtype=bool)

        return scan_bound(final_stable, pockets=full, ratio=scan_ratio(len(final)))
    if loop.n_agents * loop.closed.reduced[0].shape[0] > BISECT_MAX_DIM:
        return GainBound(None, omitted=Omitted.SIZE_LIMIT)
    laplacians = _laplacians(loop)

    def stable(gammas: np.ndarray) -> np.ndarray:
        rates = schedule_growth_rates([loop.with_gamma(float(g)).closed for g in gammas], laplacians, segments, loop.h)
        return np.zeros(len(gammas), dtype=bool) if rates is None else rates < 0

    return scan_bound(stable, pockets=full, rel_tol=1e-4)


def _sampled(loop: CompiledLoop, segments: Segments, modes: tuple[ModeFacts, ...], full: bool) -> SampledFacts:
    spec = loop.spec
    growth = _growth(loop, segments)
    decided = growth is not None and growth < 0
    if full or not decided:
        distinct = len(_distinct(np.concatenate(_used_eigs(loop))))
        per_mode = scan_bound(_per_mode_stable(loop), pockets=full, ratio=scan_ratio(distinct))
    else:
        per_mode = GainBound(None, omitted=Omitted.NOT_NEEDED)
    schedule_bound = _schedule_bound(loop, segments, per_mode, needed=not decided, full=full)
    gain, velocity_gain, omitted = transient_peak_gain(loop)
    return SampledFacts(
        law=spec.kind, control_period=loop.h, intersample=spec.intersample, plant=loop.plant.text,
        coverage=loop.plant.coverage, spectral_radius_per_mode=tuple(m.sampled_spectral_radius for m in modes),
        gamma_bound_per_mode=per_mode, schedule=segments.kind, schedule_growth_rate_per_s=growth,
        growth_omitted=None if growth is not None else Omitted.SIZE_LIMIT, gamma_bound_schedule=schedule_bound,
        transient_peak_gain=gain, velocity_peak_gain=velocity_gain, transient_omitted=omitted)


def _continuous(loop: CompiledLoop, segments: Segments, modes: tuple[ModeFacts, ...], full: bool) -> ContinuousFacts:
    """The paper's continuous facts of law (7) at the law's :func:`law7_gain` (none for a law whose loop is not (14))."""
    used = [m for m in modes if m.used]
    bound = min(m.theorem4_bound_exact for m in used)
    paper = min(m.theorem4_bound_paper_form for m in used)
    gain = law7_gain(loop.spec)
    if gain is None:
        return ContinuousFacts(bound, paper, None, GainBound(None, omitted=Omitted.NOT_LAW7), law7_gain=None)
    if segments.kind != ScheduleKind.PERIODIC:  # one mode, or the one persisting after the last switch
        final = modes[segments.final]
        return ContinuousFacts(bound, paper, final.continuous_abscissa, GainBound(final.theorem4_bound_exact, resolution=None),
                               law7_gain=gain)
    if not full:
        return ContinuousFacts(bound, paper, None, GainBound(None, omitted=Omitted.NOT_NEEDED), law7_gain=gain)
    laplacians = _laplacians(loop)
    growth = continuous_growth_rate(gain, laplacians, segments, loop.h)
    if 2 * loop.n_agents > BISECT_MAX_DIM:
        return ContinuousFacts(bound, paper, growth, GainBound(None, omitted=Omitted.SIZE_LIMIT), law7_gain=gain)


    def stable(gammas: np.ndarray) -> np.ndarray:
        rates = continuous_growth_rates(gammas, laplacians, segments, loop.h)
        return np.zeros(len(gammas), dtype=bool) if rates is None else rates < 0

    return ContinuousFacts(bound, paper, growth, scan_bound(stable, pockets=True, rel_tol=1e-4), law7_gain=gain)


def _switching(loop: CompiledLoop, segments: Segments, growth: float | None, full: bool) -> SwitchingFacts:
    if segments.kind == ScheduleKind.SINGLE:
        return SwitchingFacts(None, None, Omitted.NO_SWITCHING, None, Omitted.NO_SWITCHING, None)
    Ls = list(_laplacians(loop).values())
    h, n = loop.h, loop.n_agents
    cq_c = cq_s = None
    cq_omitted: Omitted | None = Omitted.NOT_NEEDED
    if full:
        M0, M1 = loop.closed.reduced
        cq_omitted = None if n * M0.shape[0] <= LMI_MAX_DIM else Omitted.SIZE_LIMIT
        gain = law7_gain(loop.spec)
        if 2 * n <= LMI_MAX_DIM and gain is not None:
            cq_c = common_quadratic_lyapunov([continuous_matrix(L, gain) for L in Ls], discrete=False)
        if cq_omitted is None:
            cq_s = common_quadratic_lyapunov([mode_matrix(L, M0, M1) for L in Ls], discrete=True, scale=h)
    if full or growth is None:
        dwell, dwell_omitted = dwell_time_s(loop.closed, Ls, h, cqlf=cq_s)
    else:
        dwell, dwell_omitted = None, Omitted.NOT_NEEDED
    return SwitchingFacts(cq_c, cq_s, cq_omitted, dwell, dwell_omitted, min(segments.samples) * h)


def _verdict(loop: CompiledLoop, modes, observer, sampled: SampledFacts, switching: SwitchingFacts) -> Verdict:
    problems: list[Problem] = []
    used = [m for m in modes if m.used]
    if not all(m.leader_reaches_all for m in used):
        problems.append(Problem(ProblemKind.UNREACHABLE, "topology"))
    if observer is not None and not observer.hurwitz:
        problems.append(Problem(ProblemKind.OBSERVER, "observer.poles" if observer.requested_poles is not None else "observer.K"))
    growth, basis = sampled.schedule_growth_rate_per_s, None
    max_radius = max(m.sampled_spectral_radius for m in used)
    if growth is not None:
        stable = growth < 0
        basis = Basis.SINGLE_MODE if sampled.schedule == ScheduleKind.SINGLE else Basis.SCHEDULE
        if not stable:
            problems.append(Problem(ProblemKind.UNSTABLE, "controller.gamma"))
    else:
        dwell, shortest = switching.dwell_time_s, switching.min_dwell_in_run_s
        stable = (max_radius < 1.0 and dwell is not None and math.isfinite(dwell) and shortest is not None
                  and dwell <= shortest + 1e-12)
        basis = Basis.DWELL_TIME
        if not stable:
            kind = ProblemKind.NOT_CERTIFIED if max_radius < 1.0 else ProblemKind.UNSTABLE
            problems.append(Problem(kind, "controller.gamma"))
    return Verdict(proven=not problems, basis=basis if not problems else None, problems=tuple(problems))


def _import_cvxpy_meanwhile() -> None:
    """Start importing cvxpy (about a second) in a thread while the scans run; the LMIs then find it loaded."""
    import sys
    import threading

    if "cvxpy" not in sys.modules:
        threading.Thread(target=lambda: __import__("cvxpy"), name="import-cvxpy", daemon=True).start()
def _uncovered(loop: CompiledLoop, *, name: str, axes: tuple[str, ...], segments: Segments) -> Certificate:
    """The certificate of a law without a compiled map (a user's ``"python"`` law): the graph facts, nothing proven."""
    used, nan = set(loop.used_modes()), math.nan
    modes = []
    for index, graph in enumerate(loop.graphs):
        eig = analysis.pinned_laplacian_eigenvalues(graph)
        unreachable = graph.unreachable()
        modes.append(ModeFacts(
            name=graph.name, used=index in used, leader_reaches_all=unreachable.size == 0,
            unreachable_agents=tuple(int(i) + 1 for i in unreachable), eigenvalues_Lbar=eig,
            theorem4_bound_exact=analysis.theorem4_bound(eig), theorem4_bound_paper_form=analysis.paper_quoted_bound(eig),
            continuous_abscissa=nan, sampled_spectral_radius=nan))
    facts = tuple(modes)
    omitted = GainBound(None, omitted=Omitted.LAW_NOT_COVERED)
    sampled = SampledFacts(
        law=loop.spec.kind, control_period=loop.h, intersample=loop.spec.intersample,
        plant=f"{loop.plant.text}; law not covered: {loop.spec.user_name} declares no linear map",
        coverage=Coverage.NOT_COVERED, spectral_radius_per_mode=tuple(nan for _ in facts), gamma_bound_per_mode=omitted,
        schedule=segments.kind, schedule_growth_rate_per_s=None, growth_omitted=Omitted.LAW_NOT_COVERED,
        gamma_bound_schedule=omitted, transient_peak_gain=None, velocity_peak_gain=None,
        transient_omitted=Omitted.LAW_NOT_COVERED)
    problems = [Problem(ProblemKind.LAW_NOT_COVERED, "controller.object")]
    if not all(m.leader_reaches_all for m in facts if m.used):
        problems.insert(0, Problem(ProblemKind.UNREACHABLE, "topology"))
    switching = SwitchingFacts(None, None, Omitted.LAW_NOT_COVERED, None, Omitted.LAW_NOT_COVERED,
                               None if segments.kind == ScheduleKind.SINGLE else min(segments.samples) * loop.h)
    return Certificate(scenario=name, agents=loop.n_agents, axes=tuple(axes), gamma=float(loop.spec.gamma),
                       law=loop.spec.kind, modes=facts, observer=None, sampled=sampled,
                       continuous=_continuous(loop, segments, facts, False), switching=switching,
                       verdict=Verdict(proven=False, basis=None, problems=tuple(problems)))


def _certify(loop: CompiledLoop, *, name: str, axes: tuple[str, ...], requested_poles, full: bool) -> Certificate:
    segments = segments_of(loop.modes, len(loop.graphs), loop.period, loop.h)
    if not loop.spec.declares_map:
        return _uncovered(loop, name=name, axes=axes, segments=segments)
    if full and segments.kind != ScheduleKind.SINGLE:
        _import_cvxpy_meanwhile()
    observer = _observer_facts(loop, requested_poles)
    modes = _mode_facts(loop, observer)
    sampled = _sampled(loop, segments, modes, full)
    continuous = _continuous(loop, segments, modes, full)
    switching = _switching(loop, segments, sampled.schedule_growth_rate_per_s, full)
    verdict = _verdict(loop, modes, observer, sampled, switching)
    return Certificate(scenario=name, agents=loop.n_agents, axes=tuple(axes), gamma=float(loop.spec.gamma),
                       law=loop.spec.kind, modes=modes, observer=observer, sampled=sampled, continuous=continuous,
                       switching=switching, verdict=verdict, internal_model=_internal_model_facts(loop))
