"""What the simulation loop needs of a controller (:class:`Controller`)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "OUTPUT_NAMES"]

# Quantities every controller reports at each sample, each (n, A).
OUTPUT_NAMES = ("x", "v", "u", "d_hat")


@runtime_checkable
class Controller(Protocol):
    """A sampled-data controller of ``n`` agents on ``A`` axes.

    At sample ``k`` it takes the positions and returns an *output block*, an
    array of ``output_shape`` holding the sampled positions ``x``, the
    leader-velocity estimates ``v``, the command ``u`` to hold until the
    next sample and the disturbance estimate ``d_hat``; :meth:`select` reads
    one of them out of one block or a stack of blocks. The block layout is
    the controller's own, so the fast implementations need not copy.
    """

    @property
    def output_shape(self) -> tuple[int, ...]:
        """Shape of one output block."""

    @property
    def u(self) -> np.ndarray:
        """The command ``u_k`` (n, A) of the last update, to hold over ``[t_k, t_k + h)``."""

    def reset(self, x0: np.ndarray, n_steps: int) -> None:
        """Zero estimates for a run from positions ``x0`` (n, A) over ``n_steps`` holds."""

    def update(self, k: int, x: np.ndarray, mode: int) -> np.ndarray:
        """Take sample ``k`` (positions ``x`` (n, A), topology ``mode``); return the output block (a view valid until the next call)."""

    def select(self, blocks: np.ndarray, name: str) -> np.ndarray:
        """``name`` (one of OUTPUT_NAMES) of blocks ``(..., *output_shape)`` as ``(..., n, A)``."""
