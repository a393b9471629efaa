"""Many independent small teams as one controller: the single-run maps, stacked.

A sweep packs ``B`` runs of the same structure (team size ``n <= 16``,
axes, control period, schedule) side by side. Each run (block) keeps its
own :class:`~consensus_mj.control.dobc.SampledDOBC` maps (its graphs,
reference, gamma and observer gain K: so blocks may differ in any of them);
one step is one stacked product ``Z_b = G_b,sigma @ Y_b`` over the blocks,
``np.matmul`` on ``(B, R, R + 2) @ (B, R + 2, A)``, which numpy evaluates
as one BLAS product per block: the same arithmetic, in the same order, as a
single run's ``G @ Y``.

Agents are block-major: agent ``b n + i`` is agent ``i`` of block ``b``.
"""

from __future__ import annotations

import numpy as np

from .dobc import SampledDOBC

__all__ = ["PackedDOBC"]


class PackedDOBC:
    """``B`` :class:`SampledDOBC` controllers of ``n`` agents stepped together.

    Parameters
    ----------
    blocks : list of dict
        Keyword arguments of :class:`SampledDOBC`, one per block; every block
        has the same number of agents and of modes.
    """

    def __init__(self, blocks: list[dict]) -> None:
        self.blocks = [SampledDOBC(**kw) for kw in blocks]
        first = self.blocks[0]
        self.n, self.B = first.n, len(self.blocks)
        if any(c.n != self.n or len(c._maps) != len(first._maps) for c in self.blocks):
            raise ValueError("packed blocks must have the same team size and number of modes")
        for c in self.blocks:
            if any(not isinstance(G, np.ndarray) for G in c._maps):
                raise ValueError("packed blocks need dense maps (teams of at most 16 agents)")
        self._maps = [np.ascontiguousarray(np.stack([c._maps[mode] for c in self.blocks])) for mode in range(len(first._maps))]

    def reset(self, x0: np.ndarray, n_steps: int) -> None:
        """Zero estimates for a run of ``n_steps`` holds from ``x0`` (B n, A)."""
        n, B = self.n, self.B
        A = np.shape(x0)[1]
        x0 = np.asarray(x0).reshape(B, n, A)
        for b, c in enumerate(self.blocks):
            c.reset(x0[b], n_steps)
        first = self.blocks[0]
        self.rows, self.rows_in, self._out_rows = first.rows, first.rows_in, first._out_rows
        self._x_rows, self._input_rows = first._x_rows, first._input_rows
        self._buffers = [np.ascontiguousarray(np.stack([c._buffers[i] for c in self.blocks])) for i in (0, 1)]
        self._current = 0
        self._inputs = np.ascontiguousarray(np.stack([c._inputs for c in self.blocks], axis=1))  # (K + 1, B, 2, A)
        self._x_ref = np.ascontiguousarray(np.stack([c._x_ref for c in self.blocks], axis=1))  # (K + 1, B, A)
        self._u = np.zeros((B * n, A))
        self._u_blocks = self._u.reshape(B, n, A)
        self.n_axes = A

    @property
    def x_ref(self) -> np.ndarray:
        """Each block's reference at every sample, shape (K + 1, B, A)."""
        return self._x_ref

    @property
    def output_shape(self) -> tuple[int, int, int]:
        return (self.B, self._out_rows, self.n_axes)

    @property
    def u(self) -> np.ndarray:
        """Commands ``u_k`` (B n, A) of the last update (a buffer, valid until the next call)."""
        self._u_blocks[...] = self._buffers[self._current][:, self.rows["u"]]
        return self._u

    def select(self, z: np.ndarray, name: str) -> np.ndarray:
        """``name`` of output blocks ``(..., B, R, A)`` -> ``(..., B n, A)`` (a copy)."""
        part = z[..., self.rows[name], :]
        return part.reshape(part.shape[:-3] + (self.B * self.n, part.shape[-1]))

    def update(self, k: int, x: np.ndarray, mode: int) -> np.ndarray:
        """Sample ``k`` with positions ``x`` (B n, A); every block in topology mode ``mode``."""
        Y = self._buffers[self._current]
        self._current ^= 1
        Z = self._buffers[self._current][:, : self._out_rows]
        Y[:, self._x_rows] = np.asarray(x).reshape(self.B, self.n, -1)
        Y[:, self._input_rows] = self._inputs[k]
        np.matmul(self._maps[mode], Y, out=Z)
        return Z
