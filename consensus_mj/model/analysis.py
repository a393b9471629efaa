"""Stability conditions of the paper: Lemma 2, Theorem 4, Lemma 7, Theta.

Plain numpy/scipy. Eigenvalues of ``L_bar`` are computed densely per
connected component (n up to a few thousand is fine for an analysis).
"""

from __future__ import annotations

import hashlib

import numpy as np
from scipy.sparse import csgraph

from .exosystem import obsv
from .topology import Graph

__all__ = [
    "pinned_laplacian_eigenvalues",
    "theorem4_bound",
    "paper_quoted_bound",
    "tracking_poles",
    "theta_matrix",
    "theta_eigenvalues",
    "spectral_abscissa",
    "is_observable",
    "observer_poles",
    "lemma7_symmetric_eigenvalues",
    "place_observer",
    "mode_report",
    "observer_report",
]

# Eigenvalues with |Im| below this are treated as real (no bound from them).
_IMAG_TOL = 1e-9


# Eigenvalues by graph content, so that every realization of the same graph
# (a rerun, the open-loop twin of a comparison, a sweep) reuses them.
_EIG_CACHE: dict[str, np.ndarray] = {}
_EIG_CACHE_SIZE = 256


def graph_key(graph: Graph) -> str:
    """Hex digest of a graph's content (size, edges, weights, pinning): equal graphs, equal keys (cached on the graph)."""
    key = graph._cache.get("key")
    if key is None:  # the arrays are read-only (Graph.__post_init__): the digest is the graph's for good
        parts = [np.int64(graph.n_agents).tobytes()]
        parts += [np.ascontiguousarray(a).tobytes() for a in (graph.receivers, graph.senders, graph.weights, graph.pinning)]
        key = graph._cache["key"] = hashlib.sha256(b"|".join(parts)).hexdigest()
    return key


def compute_pinned_laplacian_eigenvalues(graph: Graph) -> np.ndarray:
    """Eigenvalues of ``L_bar = L + B`` (uncached), sorted by real then imaginary part.

    Dense per weakly connected component of the graph: a block-diagonal
    ``L_bar`` (many teams side by side) costs the sum of its blocks, not the
    cube of its size.
    """
    Lbar = graph.pinned_laplacian
    count, labels = csgraph.connected_components(Lbar, directed=True, connection="weak")
    if count == 1:
        eig = np.linalg.eigvals(Lbar.toarray())
    else:
        eig = np.concatenate(
            [np.linalg.eigvals(Lbar[members][:, members].toarray()) for members in (np.flatnonzero(labels == c) for c in range(count))]
        )
    return eig[np.lexsort((eig.imag, eig.real))]


def remember_eigenvalues(graph: Graph, eig: np.ndarray) -> np.ndarray:
    """Cache ``eig`` for ``graph`` (on the graph and by its content); returns the read-only array."""
    eig = np.array(eig, dtype=complex)
    eig.setflags(write=False)
    if len(_EIG_CACHE) >= _EIG_CACHE_SIZE:
        _EIG_CACHE.pop(next(iter(_EIG_CACHE)))
    _EIG_CACHE[graph_key(graph)] = eig
    graph._cache["eig"] = eig
    return eig


def cached_eigenvalues(graph: Graph) -> np.ndarray | None:
    """The cached eigenvalues of ``graph`` (or of an equal graph), or None."""
    if "eig" in graph._cache:
        return graph._cache["eig"]
    eig = _EIG_CACHE.get(graph_key(graph))
    if eig is not None:
        graph._cache["eig"] = eig
    return eig


def pinned_laplacian_eigenvalues(graph: Graph) -> np.ndarray:
    """Eigenvalues of ``L_bar = L + B``, sorted by real then imaginary part (cached).

    See :func:`compute_pinned_laplacian_eigenvalues`; cached on the graph and
    by its content, so every realization of the same graph (a rerun, the
    open-loop twin of a comparison, a sweep) reuses them.
    """
    eig = cached_eigenvalues(graph)
    if eig is None:
        eig = remember_eigenvalues(graph, compute_pinned_laplacian_eigenvalues(graph))
    return eig


def theorem4_bound(eigenvalues: np.ndarray) -> float:
    """Exact gain bound (10): ``min a |lambda|^2 / b^2`` over ``b != 0``.

    ``s^2 + lambda s + gamma lambda`` (16) is Hurwitz iff ``gamma`` is below
    this (docs/theory.md, section 2). Real eigenvalues give no bound.

    Parameters
    ----------
    eigenvalues : ndarray of complex, shape (n,)
        Eigenvalues of ``L_bar`` (all with positive real part).

    Returns
    -------
    float
        ``inf`` when every eigenvalue is real.
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    complex_ones = lam[np.abs(lam.imag) > _IMAG_TOL]
    if complex_ones.size == 0:
        return float("inf")
    a, b = complex_ones.real, complex_ones.imag
    return float(np.min(a * np.abs(complex_ones) ** 2 / b**2))


def paper_quoted_bound(eigenvalues: np.ndarray) -> float:
    """The form the paper's example evaluates: ``min Re / Im^2`` (docs/theory.md, erratum 5).

    It drops the ``|lambda|^2`` factor of (10) and is therefore conservative
    whenever ``|lambda| > 1``.
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    complex_ones = lam[np.abs(lam.imag) > _IMAG_TOL]
    if complex_ones.size == 0:
        return float("inf")
    return float(np.min(complex_ones.real / complex_ones.imag**2))


def tracking_poles(eigenvalues: np.ndarray, gamma: float) -> np.ndarray:
    """Roots of ``s^2 + lambda s + gamma lambda`` for each ``lambda``, eq. (16).

    Returns
    -------
    ndarray of complex, shape (2 n,)
        The spectrum of ``[[-L_bar, I], [-gamma L_bar, 0]]`` (14).
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    root = np.sqrt(lam**2 - 4.0 * gamma * lam)
    return np.concatenate([(-lam + root) / 2.0, (-lam - root) / 2.0])


def theta_matrix(graph: Graph, gamma: float, W: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Closed-loop matrix Theta of (31)/(36), dense, shape (2n + mn, 2n + mn).

    State order ``[delta, v_tilde, e]`` with ``e`` agent-major
    (``e = [e_1; ...; e_n]``, each of length m), ``Psi = I_n kron C`` and
    ``Omega = I_n kron (W + K C)``.
    """
    n = graph.n_agents
    W = np.asarray(W, dtype=float)
    C = np.asarray(C, dtype=float).reshape(1, -1)
    K = np.asarray(K, dtype=float).reshape(-1, 1)
    m = W.shape[0]
    Lbar = graph.pinned_laplacian.toarray()
    theta = np.zeros((2 * n + m * n, 2 * n + m * n))
    theta[:n, :n] = -Lbar
    theta[:n, n : 2 * n] = np.eye(n)
    theta[:n, 2 * n :] = np.kron(np.eye(n), C)
    theta[n : 2 * n, :n] = -gamma * Lbar
    theta[2 * n :, 2 * n :] = np.kron(np.eye(n), W + K @ C)
    return theta


def theta_eigenvalues(eigenvalues: np.ndarray, gamma: float, W: np.ndarray, C: np.ndarray, K: np.ndarray, n_agents: int) -> np.ndarray:
    """Spectrum of Theta (31) from its block-triangular structure (32)-(33).

    ``eig(Theta) = tracking_poles(eig(L_bar), gamma)`` plus ``n`` copies of
    ``eig(W + K C)``; no (2n + mn)-sized matrix is formed.
    """
    return np.concatenate(
        [tracking_poles(eigenvalues, gamma), np.tile(observer_poles(W, C, K), n_agents)]
    )


def spectral_abscissa(eigenvalues: np.ndarray) -> float:
    """``max Re(lambda)``."""
    return float(np.max(np.real(eigenvalues)))


def is_observable(W: np.ndarray, C: np.ndarray) -> bool:
    """``(W, C)`` observable: the observability matrix has full rank m."""
    W = np.asarray(W, dtype=float)
    return bool(np.linalg.matrix_rank(obsv(W, C)) == W.shape[0])


def observer_poles(W: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``W + K C``, the error dynamics (24)."""
    F = np.asarray(W, dtype=float) + np.outer(np.asarray(K, dtype=float).reshape(-1), np.asarray(C, dtype=float).reshape(-1))
    eig = np.linalg.eigvals(F)
    return eig[np.lexsort((eig.imag, eig.real))]


def lemma7_symmetric_eigenvalues(W: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Eigenvalues of the symmetric part of ``W + K C``: the literal test of (25).

    (25) asks ``W + K C`` to be negative definite; docs/theory.md (erratum 3) shows the
    paper's own gain fails it while being Hurwitz, which is what (24) needs.
    """
    F = np.asarray(W, dtype=float) + np.outer(np.asarray(K, dtype=float).reshape(-1), np.asarray(C, dtype=float).reshape(-1))
    return np.linalg.eigvalsh((F + F.T) / 2.0)


def place_observer(W: np.ndarray, C: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """Observer gain ``K`` with ``eig(W + K C) = poles`` (pole placement on the dual).

    ``place_poles(W^T, C^T, poles)`` returns ``G`` with
    ``eig(W^T - C^T G) = poles``; then ``K = -G^T``.

    Parameters
    ----------
    W : ndarray, shape (m, m)
    C : ndarray, shape (m,)
    poles : ndarray, shape (m,)
        Distinct (single output), closed under conjugation.

    Returns
    -------
    ndarray, shape (m,)
    """
    from scipy.signal import place_poles  # scipy.signal costs ~1 s to import: only when poles are placed

    W = np.asarray(W, dtype=float)
    C = np.asarray(C, dtype=float).reshape(1, -1)
    result = place_poles(W.T, C.T, np.asarray(poles))
    return -np.asarray(result.gain_matrix).reshape(-1)


def mode_report(graph: Graph, gamma: float) -> dict:
    """Lemma 2 and Theorem 4 facts for one topology mode (JSON-ready)."""
    eig = pinned_laplacian_eigenvalues(graph)
    poles = tracking_poles(eig, gamma)
    return {
        "name": graph.name,
        "eigenvalues_Lbar": [[float(z.real), float(z.imag)] for z in eig],
        "leader_reaches_all": graph.unreachable().size == 0,
        "unreachable_agents": [int(i) + 1 for i in graph.unreachable()],
        "theorem4_bound_exact": theorem4_bound(eig),
        "theorem4_bound_paper_form": paper_quoted_bound(eig),
        "gamma_within_bound": bool(gamma < theorem4_bound(eig)),
        "tracking_spectral_abscissa": spectral_abscissa(poles),
    }


def observer_report(W: np.ndarray, C: np.ndarray, K: np.ndarray) -> dict:
    """Observability and Lemma 7 facts (JSON-ready)."""
    poles = observer_poles(W, C, K)
    sym = lemma7_symmetric_eigenvalues(W, C, K)
    return {
        "observable": is_observable(W, C),
        "K": [float(k) for k in np.asarray(K).reshape(-1)],
        "poles": [[float(z.real), float(z.imag)] for z in poles],
        "hurwitz": bool(np.all(poles.real < 0)),
        "lemma7_symmetric_part_eigenvalues": [float(s) for s in sym],
        "lemma7_negative_definite": bool(np.all(sym < 0)),
    }
