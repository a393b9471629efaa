"""What the simulation loop needs of a plant (:class:`Plant`)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Plant"]


@runtime_checkable
class Plant(Protocol):
    """A team of ``n`` agents on ``A`` axes under the exosystem's disturbance.

    Returned arrays may be views, valid until the next :meth:`advance`; the
    loop copies what it keeps. The disturbance is read only to record it:
    the controller never sees it.
    """

    kind: str
    physics_steps: int

    def reset(self, positions: np.ndarray, xi0: np.ndarray) -> None:
        """Start at ``positions`` (n, A) with exosystem states ``xi0`` (n, A, m)."""

    def positions(self) -> np.ndarray:
        """Measured positions now, (n, A)."""

    def disturbance(self) -> np.ndarray:
        """True disturbance ``d = C xi`` now, (n, A)."""

    def headings(self) -> np.ndarray | None:
        """Yaw of each robot [rad], (n,), or None for robots without one."""

    def advance(self, u: np.ndarray) -> None:
        """Hold the commands ``u`` (n, A) for one control period."""

    def warning(self) -> str | None:
        """A solver warning since the last call (the state may be invalid), or None."""
