"""The disturbance exosystem ``xi' = W xi``, ``d = C xi`` (eq. (4)).

One copy runs per agent and axis: the state has shape ``(n, A, m)``. It is
propagated exactly with the matrix exponential; the integral of ``d`` over
an interval (needed by the exact ideal plant) is closed-form too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = ["Exosystem", "expm_and_integral", "obsv", "growing_mode", "NEUTRAL_TOLERANCE"]

NEUTRAL_TOLERANCE = 1e-9  # |Re(lambda)| at most this times max(1, ||W||) is on the imaginary axis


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


def growing_mode(W: np.ndarray) -> str | None:
    """Why ``xi' = W xi`` is not neutrally stable (None when it is): a growing or a defective imaginary-axis mode.

    The paper's exosystem (4) is neutrally stable: every eigenvalue of ``W`` has
    a real part <= 0 (within :data:`NEUTRAL_TOLERANCE` of ``||W||``) and those
    on the imaginary axis are semisimple (no Jordan block: ``[[0, 1], [0, 0]]``
    is a ramp). Eigenvalues within ``1e-6 ||W||`` of each other count as one
    repeated eigenvalue.
    """
    W = np.asarray(W, dtype=float)
    m = W.shape[0]
    scale = max(1.0, float(np.linalg.norm(W, 2)))
    values = np.linalg.eigvals(W)
    worst = values[int(np.argmax(values.real))]
    if worst.real > NEUTRAL_TOLERANCE * scale:
        return (f"eigenvalue {complex(worst):.4g} has a positive real part: the disturbance grows like "
                f"exp({worst.real:.3g} t), but the paper's exosystem (4) is neutrally stable")
    for value in values[np.abs(values.real) <= NEUTRAL_TOLERANCE * scale]:
        repeated = int(np.sum(np.abs(values - value) <= 1e-6 * scale))
        if repeated < 2:
            continue
        if abs(value.imag) <= 1e-6 * scale:  # a real eigenvalue (0): W - lambda I loses `repeated` ranks
            shifted, needed, size = W - value.real * np.eye(m), repeated, scale
        else:  # a complex pair: its real quadratic (W - lambda)(W - conj lambda) loses two ranks per copy
            shifted, needed, size = W @ W - 2 * value.real * W + abs(value) ** 2 * np.eye(m), 2 * repeated, scale ** 2
        nullity = int(np.sum(np.linalg.svd(shifted, compute_uv=False) <= 1e-6 * size))
        if nullity < needed:
            return (f"eigenvalue {complex(value):.4g} on the imaginary axis is repeated without as many modes (a Jordan "
                    "block: the disturbance grows like a polynomial in t), but the paper's exosystem (4) is neutrally stable")
    return None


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
