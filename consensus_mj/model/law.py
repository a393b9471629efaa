"""The sampled-data laws, compiled once into one per-agent linear map: what runs is what is certified.

Every law here is, per agent and axis, a discrete linear time-invariant map
with direct feedthrough. At sample ``k`` an agent takes

* ``y_k``: its measured position,
* ``c_k = sum_j a_ij (y_j - y_i) - b_i (y_i - x0(t_k))``: its consensus term,
  the only coupling between agents (what the network delivers),
* ``e_k``: known exogenous signals computed from ``u0`` (:data:`EXOGENOUS`),

and with its state ``s_{k-1}`` computes, in one product,

    [s_k; u_k; v_k; dhat_k] = M @ [s_{k-1}; y_k; c_k; e_k]          (the compiled map)

with ``s_{-1} = init * y_0``. ``u_k`` is held over ``[t_k, t_k + h)``, ``v_k``
is the agent's estimate of the leader velocity and ``dhat_k`` its disturbance
estimate. Every controller implementation (:mod:`consensus_mj.control`)
executes ``M``; the certificate (:mod:`consensus_mj.model.certify`) closes
the same ``M`` with the plant model (:mod:`consensus_mj.model.closedloop`).

The DOBC (law (26) with observer (21)), and law (7) without it
--------------------------------------------------------------
With ``F = W + K C``, ``Phi = expm(F h)``, ``gK = int_0^h expm(F s) ds K`` and,
by the intersample mode, ``kappa``, ``D`` and ``rho_k``:

* ``"hold"``: ``kappa = 1``, ``D = C``, ``rho_k = 0`` (law (26) at the sample);
* ``"model"``: ``kappa = 1 + gamma h / 2`` (``v`` ramps by ``gamma c_k`` over
  the hold), ``D = C G_W / h`` with ``G_W = int_0^h expm(W s) ds`` (the mean of
  ``C expm(W s) xihat_k``) and ``rho_k = (x0(t_{k+1}) - x0(t_k)) / h - v0(t_k)``
  (the mean leader-velocity increment over the hold, a double integral of ``u0``),

the law is, at sample ``k`` (``dv0_k = v0(t_k) - v0(t_{k-1})``, 0 at ``k = 0``)::

    v_k      = v_{k-1} + dv0_k + gamma h c_{k-1}                          (7), exact for u0 known
    xihat_k  = Phi xihat_{k-1} - gK (y_k - y_{k-1} - h u_{k-1}) / h       (21), exact over the hold
    dhat_k   = C xihat_k
    u_k      = kappa c_k + v_k + rho_k - D xihat_k                        (26)

The state carried between samples is the part of the next update already
known: ``p_k = v_k + gamma h c_k`` and ``zeta_k = Phi xihat_k + gK (y_k + h u_k) / h``
(the paper's ``z = xihat + K x`` in sampled form), so ``s`` has ``1 + m``
entries (``1`` for law (7)), and ``v_k = p_{k-1} + dv0_k``,
``xihat_k = zeta_{k-1} - gK y_k / h``. Zero initial estimates are
``p_{-1} = 0``, ``zeta_{-1} = gK y_0 / h``. Derivation and the intersample
means: docs/theory.md, section 5.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from ..core.enums import Intersample, LawKind
from ..core.errors import UserCodeError
from ..core.usercode import call_user, one_line
from .exosystem import expm_and_integral

__all__ = ["LawSpec", "DOBCCoefficients", "CompiledLaw", "LinearMap", "compile_law", "eso_gains", "EXOGENOUS",
           "exogenous_signals"]

# Known exogenous signals a law may take, by name (columns of e_k): see exogenous_signals.
EXOGENOUS = ("dv0", "rho")


@dataclass(frozen=True)
class LawSpec:
    """What a law is compiled from (per axis; every axis is an identical copy).

    Attributes
    ----------
    kind : LawKind
        ``DOBC`` (law (26) with observer (21)), ``LAW7`` (no observer, ``dhat = 0``), ``ESO``, ``PI``, ``IMP``
        (:func:`_compile_eso`, :func:`_compile_pi`, :func:`_compile_imp`) or ``PYTHON``.
    gamma : float
        Gain of (7).
    h : float
        Control period [s].
    W : ndarray (m, m); C, K : ndarray (m,)
        The observer's exosystem model and gain (unused by ``LAW7``; ``IMP`` uses ``W`` and ``C``, not ``K``).
    imp_G : ndarray (m,), optional
        ``IMP``: the internal model's injection gain (``eig(W + imp_G C) = controller.imp_poles``).
    intersample : Intersample
    """

    kind: LawKind
    gamma: float
    h: float
    W: np.ndarray
    C: np.ndarray
    K: np.ndarray
    intersample: Intersample = Intersample.MODEL
    eso_bandwidth: float = 10.0
    ki: float = 1.0
    imp_G: np.ndarray | None = None  # law IMP: the internal model's injection gain (m,), eig(W + imp_G C) = imp_poles
    user: Any = None  # law PYTHON: the user's factory (its optional ``linear_map(spec)`` declares the map)
    user_name: str = ""  # law PYTHON: "module:factory"

    def with_gamma(self, gamma: float) -> "LawSpec":
        return replace(self, gamma=float(gamma))

    def key(self) -> tuple:
        """Content key (memoized compilation and certificates)."""
        arrays = tuple(np.ascontiguousarray(a, dtype=float).tobytes() for a in (self.W, self.C, self.K))
        extra: tuple = ()
        if self.kind == LawKind.ESO:
            extra = (float(self.eso_bandwidth),)
        elif self.kind == LawKind.PI:
            extra = (float(self.ki),)
        elif self.kind == LawKind.IMP:
            extra = (np.ascontiguousarray(self._imp_gain(), dtype=float).tobytes(),)
        elif self.kind == LawKind.PYTHON:
            extra = (self.user_name, id(self.user))
        return (self.kind.value, float(self.gamma), float(self.h), np.shape(self.W), arrays, self.intersample.value) + extra

    def _imp_gain(self) -> np.ndarray:
        if self.imp_G is None:
            raise ValueError("law 'imp' needs its injection gain imp_G (from controller.imp_poles)")
        return np.asarray(self.imp_G, dtype=float).reshape(-1)

    @property
    def declares_map(self) -> bool:
        """A law with a compiled map: every built-in law, and a user's that declares ``linear_map``."""
        return self.kind != LawKind.PYTHON or callable(getattr(self.user, "linear_map", None))


@dataclass(frozen=True)
class DOBCCoefficients:
    """The named numbers of the DOBC / law (7) (module docstring), as the readable controller uses them."""

    gamma_h: float
    kappa: float
    C: np.ndarray  # (m,): dhat = C xihat
    D: np.ndarray  # (m,): the estimate the command subtracts
    Phi: np.ndarray  # (m, m): expm(F h)
    gK: np.ndarray  # (m,): int_0^h expm(F s) ds K
    observer: bool
    uses_rho: bool


@dataclass(frozen=True)
class CompiledLaw:
    """One law compiled into its per-agent map (module docstring).

    Attributes
    ----------
    spec : LawSpec
    M : ndarray, shape (q + 3, q + 2 + E)
        Rows ``[s_k (q); u_k; v_k; dhat_k]``; columns ``[s_{k-1} (q); y_k; c_k; e_k (E)]``.
    init : ndarray, shape (q,)
        ``s_{-1} = init * y_0``.
    exogenous : tuple of str
        Names of the columns of ``e_k`` (from :data:`EXOGENOUS`).
    state_names : tuple of str
    coefficients : DOBCCoefficients
    velocity_state : ndarray, shape (q,)
        The state direction of a unit error of the leader-velocity estimate
        (``v_{k} = p_{k-1} + dv0_k``: the ``p`` entry).
    shift : ndarray, shape (q,)
        The map is equivariant to moving an agent: ``y -> y + a`` with
        ``s -> s + a shift`` leaves ``u``, ``v``, ``dhat`` unchanged and moves
        the next state by ``a shift`` (checked at compilation). The
        controllers use it to keep their state relative to the agent's last
        measured position, so that no digits are lost to ``gK y / h`` far from
        the origin; the arithmetic is that of the same map.
    """

    spec: LawSpec
    M: np.ndarray
    init: np.ndarray
    exogenous: tuple[str, ...]
    state_names: tuple[str, ...]
    coefficients: DOBCCoefficients
    velocity_state: np.ndarray
    shift: np.ndarray
    # How the carried state moves per unit of (applied - computed) command: a law that measures what it applied
    # (the DOBC's observer, the ESO's prediction) is told when a safety filter changed its command, so that it
    # does not take the change for a disturbance. None: the law ignores it (law (7), PI, a user's law).
    applied_input: np.ndarray | None = None
    _views: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def q(self) -> int:
        return len(self.state_names)

    @property
    def h(self) -> float:
        return self.spec.h

    @property
    def n_exogenous(self) -> int:
        return len(self.exogenous)

    # Row and column indices of the map.
    @property
    def row_u(self) -> int:
        return self.q

    @property
    def row_v(self) -> int:
        return self.q + 1

    @property
    def row_dhat(self) -> int:
        return self.q + 2

    @property
    def col_y(self) -> int:
        return self.q

    @property
    def col_c(self) -> int:
        return self.q + 1

    @property
    def col_e(self) -> slice:
        return slice(self.q + 2, self.q + 2 + self.n_exogenous)


def _unit(width: int, index: int | slice) -> np.ndarray:
    row = np.zeros(width)
    row[index] = 1.0
    return row


@lru_cache(maxsize=512)
def _discrete(W_bytes: bytes, C_bytes: bytes, K_bytes: bytes, m: int, h: float, model: bool):
    """``(Phi, gK, D)`` of the observer and the intersample mean: independent of gamma, so computed once per gamma scan."""
    W = np.frombuffer(W_bytes).reshape(m, m)
    C = np.frombuffer(C_bytes)
    K = np.frombuffer(K_bytes)
    Phi, G_F = expm_and_integral(W + np.outer(K, C), h)
    D = C @ expm_and_integral(W, h)[1] / h if model else C.copy()
    for array in (Phi, G_F, D):
        array.setflags(write=False)
    return Phi, G_F @ K, D


def _coefficients(spec: LawSpec) -> DOBCCoefficients:
    W = np.ascontiguousarray(spec.W, dtype=float)
    C = np.ascontiguousarray(spec.C, dtype=float).reshape(-1)
    K = np.ascontiguousarray(spec.K, dtype=float).reshape(-1)
    model = spec.intersample == Intersample.MODEL
    observer = spec.kind == LawKind.DOBC
    m = W.shape[0]
    if observer:
        Phi, gK, D = _discrete(W.tobytes(), C.tobytes(), K.tobytes(), m, float(spec.h), model)
    else:
        Phi, gK, D = np.zeros((m, m)), np.zeros(m), np.zeros(m)
    kappa = 1.0 + spec.gamma * spec.h / 2.0 if model else 1.0
    return DOBCCoefficients(gamma_h=spec.gamma * spec.h, kappa=kappa, C=C, D=np.asarray(D), Phi=np.asarray(Phi),
                            gK=np.asarray(gK), observer=observer, uses_rho=model)


_COMPILED: dict[tuple, CompiledLaw] = {}
_COMPILED_MAX = 1024


def compile_law(spec: LawSpec) -> CompiledLaw:
    """Compile a law into its per-agent map (module docstring); memoized by content."""
    key = spec.key()
    law = _COMPILED.get(key)
    if law is None:
        if len(_COMPILED) >= _COMPILED_MAX:
            _COMPILED.clear()
        law = _COMPILED[key] = _compile(spec)
    return law


def _compile(spec: LawSpec) -> CompiledLaw:
    if spec.kind == LawKind.ESO:
        return _compile_eso(spec)
    if spec.kind == LawKind.PI:
        return _compile_pi(spec)
    if spec.kind == LawKind.IMP:
        return _compile_imp(spec)
    if spec.kind == LawKind.PYTHON:
        return _compile_user(spec)
    co = _coefficients(spec)
    m = co.C.shape[0] if co.observer else 0
    exogenous = ("dv0", "rho") if co.uses_rho else ("dv0",)
    q = 1 + m
    width = q + 2 + len(exogenous)
    col_y, col_c = q, q + 1
    p = _unit(width, 0)
    dv0 = _unit(width, q + 2)
    rho = _unit(width, q + 3) if co.uses_rho else np.zeros(width)
    c = _unit(width, col_c)
    y = _unit(width, col_y)
    v = p + dv0  # v_k = p_{k-1} + dv0_k
    if m:
        zeta = np.eye(m, width, 1)  # rows: zeta_{k-1}
        xihat = zeta - np.outer(co.gK / spec.h, y)  # xihat_k = zeta_{k-1} - gK y_k / h
    else:
        xihat = np.zeros((0, width))
    dhat = co.C[:m] @ xihat if m else np.zeros(width)
    u = co.kappa * c + v + rho - (co.D[:m] @ xihat if m else 0.0)
    p_next = v + co.gamma_h * c
    rows = [p_next]
    if m:
        zeta_next = co.Phi @ xihat + np.outer(co.gK / spec.h, y + spec.h * u)
        rows.extend(zeta_next)
    M = np.vstack(rows + [u, v, dhat])
    init = np.concatenate([[0.0], co.gK / spec.h]) if m else np.zeros(1)
    M.setflags(write=False)
    init.setflags(write=False)
    names = ("p",) + tuple(f"zeta{j + 1}" for j in range(m))
    velocity = np.eye(q)[0]
    shift = np.concatenate([[0.0], co.gK / spec.h]) if m else np.zeros(1)
    _check_shift(M, shift, q)
    for array in (velocity, shift):
        array.setflags(write=False)
    # zeta_k carries gK (y_k + h u_k) / h; p_k (the leader-velocity estimate) takes the applied command too
    # (back-calculation: an integrator that does not wind up while a filter holds the robot back).
    applied = np.concatenate([[1.0], co.gK])
    if applied is not None:
        applied.setflags(write=False)
    return CompiledLaw(spec=spec, M=M, init=init, exogenous=exogenous, state_names=names, coefficients=co,
                       velocity_state=velocity, shift=shift, applied_input=applied)


def _law7_rows(co: DOBCCoefficients, width: int, q: int) -> dict[str, np.ndarray]:
    """The rows every law (7)-based law shares: ``c``, ``y``, ``v = p + dv0``, ``rho`` and law (7)'s ``u`` and ``p_next``."""
    c, y = _unit(width, q + 1), _unit(width, q)
    v = _unit(width, 0) + _unit(width, q + 2)  # v_k = p_{k-1} + dv0_k
    rho = _unit(width, q + 3) if co.uses_rho else np.zeros(width)
    return {"c": c, "y": y, "v": v, "u7": co.kappa * c + v + rho, "p_next": v + co.gamma_h * c}


def _finish(spec: LawSpec, co: DOBCCoefficients, rows: list[np.ndarray], exogenous: tuple[str, ...], *,
            init: np.ndarray, names: tuple[str, ...], shift: np.ndarray, applied: np.ndarray | None = None) -> CompiledLaw:
    M = np.vstack(rows)
    q = len(names)
    velocity = np.eye(q)[0]
    _check_shift(M, shift, q)
    for array in (M, init, velocity, shift) + ((applied,) if applied is not None else ()):
        array.setflags(write=False)
    return CompiledLaw(spec=spec, M=M, init=init, exogenous=exogenous, state_names=names, coefficients=co,
                       velocity_state=velocity, shift=shift, applied_input=applied)


def _compile_pi(spec: LawSpec) -> CompiledLaw:
    """Law (7) plus integral action on the consensus term (the docstring's ``"pi"``), in its minimal form.

    As written, ``u_k = kappa c_k + v_k + rho_k + ki sigma_k`` with
    ``sigma_k = sigma_{k-1} + h c_k``: but law (7)'s ``v`` already integrates
    ``c`` (``v_k = v_{k-1} + dv0_k + gamma h c_{k-1}``), so ``v`` and ``ki sigma``
    are two integrators of the same signal and only their sum reaches the
    command. Carried as two states, their difference ``v - (gamma / ki) ki sigma``
    would be a mode at exactly 1 that no input reaches and the plant never
    sees, and no certificate could call the loop asymptotically stable. The
    map keeps their sum ``w_k = p_k + ki sigma_k`` (one state, the command is
    exactly the literal law's)::

        u_k = (kappa + ki h) c_k + w_{k-1} + dv0_k + rho_k,    w_k = w_{k-1} + dv0_k + (gamma + ki) h c_k

    i.e. law (7) with its integral gain raised from ``gamma`` to
    ``gamma + ki``. ``v_k = w_{k-1} + dv0_k`` is that integrator (the leader
    velocity and the negated wind mean together); ``dhat = 0``. ``shift = 0``.
    """
    co = _coefficients(spec)
    exogenous = EXOGENOUS if co.uses_rho else ("dv0",)
    q, width = 1, 3 + len(exogenous)
    r = _law7_rows(co, width, q)
    u = r["u7"] + spec.ki * spec.h * r["c"]
    w_next = r["v"] + (co.gamma_h + spec.ki * spec.h) * r["c"]
    return _finish(spec, co, [w_next, u, r["v"], np.zeros(width)], exogenous, init=np.zeros(1), names=("w",),
                   shift=np.zeros(1))


def eso_gains(bandwidth: float, h: float) -> tuple[float, float]:
    """``(L1, L2)`` of the sampled extended-state observer: both poles of its error map at ``exp(-bandwidth h)``.

    The error map of prediction ``[x; d]+ = [[1, h], [0, 1]] [x; d] + [h; 0] u``
    followed by the correction with ``y_k`` is ``(I - L [1, 0]) A``, whose
    determinant is ``1 - L1`` and trace ``2 - L1 - h L2``: a double pole at
    ``beta`` needs ``L1 = 1 - beta^2``, ``L2 = (1 - beta)^2 / h``.
    """
    beta = float(np.exp(-bandwidth * h))
    return 1.0 - beta * beta, (1.0 - beta) ** 2 / h


def _compile_eso(spec: LawSpec) -> CompiledLaw:
    """Law (7) minus a linear extended-state observer's estimate (the docstring's ``"eso"``).

    Per agent and axis the observer models ``x' = u + d`` with ``d`` constant
    over a hold (it needs no ``W``). State ``[p, xbar, dhat]``, ``xbar`` its
    prediction of the next sample's position::

        e_k       = y_k - xbar_{k-1}                  (innovation)
        xhat_k    = xbar_{k-1} + L1 e_k,  dhat_k = dhat_{k-1} + L2 e_k   (:func:`eso_gains`)
        u_k       = kappa c_k + v_k + rho_k - dhat_k
        xbar_k    = xhat_k + h u_k + h dhat_k

    ``xbar_{-1} = y_0`` (``init``). Moving an agent by ``a`` moves ``xbar`` by
    ``a`` and changes nothing else: ``shift = [0, 1, 0]``.
    """
    co = _coefficients(spec)
    exogenous = EXOGENOUS if co.uses_rho else ("dv0",)
    q, width = 3, 5 + len(exogenous)
    r = _law7_rows(co, width, q)
    L1, L2 = eso_gains(spec.eso_bandwidth, spec.h)
    innovation = r["y"] - _unit(width, 1)
    xhat = _unit(width, 1) + L1 * innovation
    dhat = _unit(width, 2) + L2 * innovation
    u = r["u7"] - dhat
    xbar = xhat + spec.h * u + spec.h * dhat
    return _finish(spec, co, [r["p_next"], xbar, dhat, u, r["v"], dhat], exogenous, init=np.array([0.0, 1.0, 0.0]),
                   names=("p", "xbar", "dhat"), shift=np.array([0.0, 1.0, 0.0]),
                   applied=np.array([0.0, spec.h, 0.0]))  # xbar_k predicts with h u_k


@lru_cache(maxsize=256)
def _imp_discrete(W_bytes: bytes, m: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Phi, G_W, G2)``: ``expm(W h)``, ``int_0^h expm(W s) ds`` and ``int_0^h int_0^s expm(W r) dr ds``.

    One block exponential (Van Loan): the (1, 3) block of
    ``expm([[W, I, 0], [0, 0, I], [0, 0, 0]] h)`` is ``int_0^h expm(W r) (h - r) dr``,
    the double integral.
    """
    from scipy.linalg import expm

    W = np.frombuffer(W_bytes).reshape(m, m)
    block = np.zeros((3 * m, 3 * m))
    block[:m, :m] = W
    block[:m, m:2 * m] = np.eye(m)
    block[m:2 * m, 2 * m:] = np.eye(m)
    E = expm(block * h)
    out = (E[:m, :m].copy(), E[:m, m:2 * m].copy(), E[:m, 2 * m:].copy())
    for array in out:
        array.setflags(write=False)
    return out


def _compile_imp(spec: LawSpec) -> CompiledLaw:
    """Law (7) plus a distributed internal model of the exosystem (the docstring's ``"imp"``).

    Per agent and axis, in continuous time, ``u = c + v - C eta`` and
    ``eta' = W eta + G c``: the internal model carries ``W``'s modes and is
    driven by the same consensus term ``c`` as law (7)'s ``v``; at steady
    state ``-C eta`` cancels ``d`` (the internal model principle), without
    the agent's own position or command (unlike observer (21)). ``G`` is
    ``spec.imp_G`` (``eig(W + G C) = controller.imp_poles``). Sampled exactly
    with ``c`` held over ``[t_k, t_k + h)``::

        eta_{k+1} = Phi eta_k + G_W G c_k                          (Phi = expm(W h), G_W = int_0^h expm(W s) ds)
        dhat_k    = C eta_k                                        (the internal model's implicit estimate of d)
        u_k       = kappa c_k + v_k + rho_k - D eta_k - (C G2 G / h if "model" else 0) c_k

    with ``kappa``, ``rho`` as law (7)'s and, by ``intersample``, ``D = C`` (``"hold"``) or
    ``D = C G_W / h`` (``"model"``: with the ``c_k`` term, the exact mean of
    ``C eta`` over the hold, ``G2 = int_0^h int_0^s expm(W r) dr ds``). The state is
    ``[p, zeta]`` with ``zeta_{k-1} = eta_k`` (the part of the next update
    already known), ``p`` law (7)'s; zero initial estimates, ``init = 0``; no
    own-position column, so ``shift = 0``. docs/robustness.md gives the
    design rule of ``imp_poles`` and its limits.
    """
    co = _coefficients(spec)
    W = np.ascontiguousarray(spec.W, dtype=float)
    C = np.ascontiguousarray(spec.C, dtype=float).reshape(-1)
    G = spec._imp_gain()
    m = W.shape[0]
    if G.shape != (m,):
        raise ValueError(f"law 'imp': the injection gain has {G.shape[0]} entries, W is {m}x{m}")
    Phi, G_W, G2 = _imp_discrete(W.tobytes(), m, float(spec.h))
    exogenous = EXOGENOUS if co.uses_rho else ("dv0",)
    q = 1 + m
    width = q + 2 + len(exogenous)
    r = _law7_rows(co, width, q)
    eta = np.eye(m, width, 1)  # eta_k = zeta_{k-1}
    if co.uses_rho:
        u = r["u7"] - (C @ G_W / spec.h) @ eta - (C @ G2 @ G / spec.h) * r["c"]
    else:
        u = r["u7"] - C @ eta
    eta_next = Phi @ eta + np.outer(G_W @ G, r["c"])
    rows = [r["p_next"], *eta_next, u, r["v"], C @ eta]
    names = ("p",) + tuple(f"eta{j + 1}" for j in range(m))
    return _finish(spec, co, rows, exogenous, init=np.zeros(q), names=names, shift=np.zeros(q))


@dataclass(frozen=True)
class LinearMap:
    """A user's law as its per-agent map (what ``linear_map(spec)`` of a ``"python"`` law's factory returns).

    Attributes
    ----------
    M : ndarray (q + 3, q + 2 + E)
        As :attr:`CompiledLaw.M`.
    init, shift : ndarray (q,)
        As :attr:`CompiledLaw.init` and :attr:`CompiledLaw.shift` (checked).
    exogenous : tuple of str
        Names from :data:`EXOGENOUS` of the columns of ``e_k``.
    velocity_state : ndarray (q,), optional
        Default: the first state entry.
    """

    M: np.ndarray
    init: np.ndarray
    shift: np.ndarray
    exogenous: tuple[str, ...] = ("dv0",)
    velocity_state: np.ndarray | None = None


def _compile_user(spec: LawSpec) -> CompiledLaw:
    """The map a user's factory declares (its ``linear_map(spec)``), checked for type, shape, finiteness and equivariance.

    Raises
    ------
    UserCodeError
        ``linear_map`` raises or exits, or returns what is not a finite :class:`LinearMap` (one line; the
        pipeline prefixes the scenario file).
    """
    what = f"controller.object: {spec.user_name}: linear_map(spec)"
    declare = call_user(what, getattr, spec.user, "linear_map", None)
    if not callable(declare):
        raise ValueError(f"law 'python' ({spec.user_name}) declares no linear map: it has no compiled form")
    declared = call_user(what, declare, spec)
    if not isinstance(declared, LinearMap):
        raise UserCodeError(f"{what} returned an object of type {type(declared).__name__}, expected a consensus_mj.model.law.LinearMap")
    try:
        M = np.array(declared.M, dtype=float)
        exogenous = tuple(str(name) for name in declared.exogenous)
        init, shift = np.array(declared.init, dtype=float), np.array(declared.shift, dtype=float)
        velocity_given = None if declared.velocity_state is None else np.array(declared.velocity_state, dtype=float)
    except (TypeError, ValueError) as error:
        raise UserCodeError(f"{what} returned a LinearMap whose entries are not numbers ({one_line(error)})") from None
    E = len(exogenous)
    q = M.shape[0] - 3 if M.ndim == 2 else -1
    if q < 1 or M.shape != (q + 3, q + 2 + E):
        raise UserCodeError(f"{what}: M must be of shape (q + 3, q + 2 + {E}), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise UserCodeError(f"{what}: M must be finite, got {int(np.sum(~np.isfinite(M)))} inf or NaN entries")
    if any(name not in EXOGENOUS for name in exogenous):
        raise UserCodeError(f"{what}: exogenous signals are among {EXOGENOUS}, got {exogenous}")
    if init.shape != (q,) or shift.shape != (q,) or not (np.all(np.isfinite(init)) and np.all(np.isfinite(shift))):
        raise UserCodeError(f"{what}: init and shift must be {q} finite numbers each")
    co = _coefficients(replace(spec, kind=LawKind.LAW7))
    velocity = np.eye(q)[0] if velocity_given is None else velocity_given
    if velocity.shape != (q,) or not np.all(np.isfinite(velocity)):
        raise UserCodeError(f"{what}: velocity_state must be {q} finite numbers")
    try:
        _check_shift(M, shift, q)
    except ValueError as error:
        raise UserCodeError(f"{what}: {one_line(error)}") from None
    for array in (M, init, velocity, shift):
        array.setflags(write=False)
    return CompiledLaw(spec=spec, M=M, init=init, exogenous=exogenous,
                       state_names=tuple(f"s{j + 1}" for j in range(q)), coefficients=co, velocity_state=velocity,
                       shift=shift)


def _check_shift(M: np.ndarray, shift: np.ndarray, q: int) -> None:
    """``M [shift; 1; 0; 0] = [shift; 0; 0; 0]``: moving an agent moves its state and changes no output."""
    moved = np.zeros(M.shape[1])
    moved[:q], moved[q] = shift, 1.0
    expected = np.concatenate([shift, np.zeros(M.shape[0] - q)])
    scale = np.abs(M) @ np.abs(moved) + np.abs(expected)  # the magnitudes the rounding is relative to, per row
    if not np.all(np.abs(M @ moved - expected) <= 1e-12 * scale + 1e-300):
        raise ValueError("the compiled law is not equivariant to moving an agent (its state shift is wrong)")


def exogenous_signals(law: CompiledLaw, reference, n_steps: int) -> np.ndarray:
    """The law's exogenous inputs at every sample, shape (K + 1, E, A).

    ``dv0_k = v0(t_k) - v0(t_{k-1})`` (0 at k = 0) and
    ``rho_k = (x0(t_{k+1}) - x0(t_k)) / h - v0(t_k)``.
    """
    h = law.h
    x0, v0 = reference.sampled(h, n_steps + 2)  # at t_k = k h, k <= K + 1
    v0 = v0[:-1]
    signals = {
        "dv0": np.vstack([np.zeros((1, v0.shape[1])), np.diff(v0, axis=0)]),
        "rho": np.diff(x0, axis=0) / h - v0,
    }
    return np.ascontiguousarray(np.stack([signals[name] for name in law.exogenous], axis=1))
