"""The disturbance exosystem ``xi' = W xi``, ``d = C xi`` (eq. (4)).

One copy runs per agent and axis: the state has shape ``(n, A, m)``. It is
propagated exactly with the matrix exponential; the integral of ``d`` over
an interval (needed by the exact ideal plant) is closed-form too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = ["Exosystem", "expm_and_integral", "obsv"]


def expm_and_integral(M: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``expm(M h)`` and ``int_0^h expm(M s) ds`` in one block exponential.

    Van Loan's construction: ``expm([[M, I], [0, 0]] h)`` holds both blocks,
    so singular ``M`` (the paper's ``W`` is a pure rotation) needs no inverse.

    Parameters
    ----------
    M : ndarray, shape (m, m)
    h : float

    Returns
    -------
    Phi, Gamma : ndarray, shape (m, m)
    """
    M = np.asarray(M, dtype=float)
    m = M.shape[0]
    block = np.zeros((2 * m, 2 * m))
    block[:m, :m] = M
    block[:m, m:] = np.eye(m)
    E = expm(block * h)
    return E[:m, :m], E[:m, m:]


def obsv(W: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Observability matrix ``[C; C W; ...; C W^(m-1)]``, shape (m, m)."""
    W = np.asarray(W, dtype=float)
    C = np.atleast_2d(np.asarray(C, dtype=float))
    rows = [C]
    for _ in range(W.shape[0] - 1):
        rows.append(rows[-1] @ W)
    return np.vstack(rows)


@dataclass(frozen=True)
class Exosystem:
    """Exosystem matrices, eq. (4).

    Parameters
    ----------
    W : ndarray, shape (m, m)
    C : ndarray, shape (m,)
        The output row ``C`` (1 x m in the paper) stored flat.
    """

    W: np.ndarray
    C: np.ndarray

    def __post_init__(self) -> None:
        W = np.array(self.W, dtype=float, copy=True)
        C = np.array(self.C, dtype=float, copy=True).reshape(-1)
        if W.ndim != 2 or W.shape[0] != W.shape[1]:
            raise ValueError(f"W must be square (m, m), got shape {W.shape}")
        if C.shape != (W.shape[0],):
            raise ValueError(f"C must have {W.shape[0]} entries to match W, got {C.shape[0]}")
        W.setflags(write=False)
        C.setflags(write=False)
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "C", C)

    @property
    def order(self) -> int:
        """Exosystem order ``m``."""
        return self.W.shape[0]

    def output(self, xi: np.ndarray) -> np.ndarray:
        """``d = C xi`` over the last axis: ``(..., m) -> (...)``."""
        return xi @ self.C

    def transition(self, h: float) -> np.ndarray:
        """``expm(W h)``, shape (m, m)."""
        return expm(self.W * h)

    def propagate(self, xi0: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """``xi(t) = expm(W t) xi0`` for each scalar time in ``t``.

        Parameters
        ----------
        xi0 : ndarray, shape (..., m)
        t : float or ndarray, shape (T,)

        Returns
        -------
        ndarray, shape (..., m) for scalar t, else (T, ..., m)
        """
        xi0 = np.asarray(xi0, dtype=float)
        times = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.stack([xi0 @ expm(self.W * ti).T for ti in times])
        return out[0] if np.ndim(t) == 0 else out
