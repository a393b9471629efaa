"""The ``ideal`` plant: the paper's model (3) integrated exactly.

Over a hold interval with constant command ``u_k`` the single integrator
``x' = u + C xi`` with ``xi' = W xi`` (eqs. (3), (4)) has the closed form::

    x_{k+1}  = x_k + h u_k + C (int_0^h expm(W s) ds) xi_k
    xi_{k+1} = expm(W h) xi_k

so the only approximation of a run on this plant is the controller's sampling.
"""

from __future__ import annotations

import numpy as np

from ..model.exosystem import Exosystem, expm_and_integral

__all__ = ["IdealPlant"]


class IdealPlant:
    """Exact sampled model (3)-(4) of ``n`` agents on ``A`` axes.

    Parameters
    ----------
    exosystem : Exosystem
        The true disturbance generator ``(W, C)``.
    control_period : float
        Hold interval ``h`` [s].
    """

    kind = "ideal"

    def __init__(self, exosystem: Exosystem, control_period: float) -> None:
        self.exosystem = exosystem
        self.h = float(control_period)
        self._transition, self._integral = expm_and_integral(exosystem.W, self.h)
        # d integrated over one interval is xi_k @ (Gamma^T C).
        self._disturbance_integral = self._integral.T @ exosystem.C
        self.physics_steps = 0

    def reset(self, positions: np.ndarray, xi0: np.ndarray) -> None:
        """Start at ``positions`` (n, A) with exosystem states ``xi0`` (n, A, m)."""
        self.x = np.array(positions, dtype=float, copy=True)
        self.shape = self.x.shape
        # (n A, m): 2-D products are one BLAS call (stacked 3-D ones are ~10x slower).
        self._xi = np.array(xi0, dtype=float).reshape(-1, self.exosystem.order)
        self.physics_steps = 0

    @property
    def xi(self) -> np.ndarray:
        """Exosystem states, shape (n, A, m) (a view)."""
        return self._xi.reshape(*self.shape, -1)

    def positions(self) -> np.ndarray:
        """Current positions, shape (n, A); the array is replaced, never changed, by advance."""
        return self.x

    def disturbance(self) -> np.ndarray:
        """True disturbance ``d = C xi`` now, shape (n, A); for recording only."""
        return (self._xi @ self.exosystem.C).reshape(self.shape)

    def advance(self, u: np.ndarray) -> None:
        """Hold ``u`` (n, A) for one control period."""
        self.x = self.x + self.h * u + (self._xi @ self._disturbance_integral).reshape(self.shape)
        self._xi = self._xi @ self._transition.T
        self.physics_steps += 1

    def headings(self) -> None:
        """Point agents have no heading."""
        return None

    def warning(self) -> str | None:
        """The exact plant has no solver warnings."""
        return None
