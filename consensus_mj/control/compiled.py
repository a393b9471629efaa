"""Controllers that execute a compiled law's map (:class:`~consensus_mj.model.law.CompiledLaw`).

Both implementations run ``[s_k; u_k; v_k; dhat_k] = M @ [s_{k-1}; y_k; c_k; e_k]``
per agent and axis, with ``c_k = -L_bar y_k + b x0(t_k)`` for the active mode:

* :class:`DenseController` (teams of at most :data:`DENSE_MAX_AGENTS`): the
  whole team's update is one dense matrix per mode, assembled from ``M`` and
  ``L_bar``; ``B`` teams (each with its own law, graphs and reference) are
  stepped together by one stacked product ``(B, R, R_in) @ (B, R_in, A)``,
  which numpy evaluates as one BLAS product per team: the same arithmetic, in
  the same order, for a team alone or packed with others.
* :class:`StructuredController` (any size, one team): one product of the
  ``(n A, q + 2 + E)`` input rows with ``M^T``, after one (sparse) product with
  ``L_bar`` for the consensus terms: O(n + edges) per step.

Neither derives anything: the law and its certificate are the same ``M``.

Precision. The law's state may hold position-sized terms (the DOBC's
``zeta`` carries ``gK y / h``). Both keep each agent's state relative to its
last measured position ``o`` (the law's ``shift``: the map is equivariant to
moving an agent), feed ``y - o`` to the law's own-position column and the
absolute positions to the consensus term, and move ``o`` to the new sample
after each step. In exact arithmetic this is the same map; in floating point
nothing is lost to cancellation far from the origin.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from ..model.closedloop import CompiledLoop
from ..model.law import CompiledLaw, exogenous_signals
from ..model.reference import Reference

__all__ = ["DenseController", "StructuredController", "DENSE_MAX_AGENTS", "DENSE_LAPLACIAN_MAX", "team_map", "cached_team_map"]

DENSE_MAX_AGENTS = 16
DENSE_LAPLACIAN_MAX = 256


def _samples(loop: CompiledLoop, reference: Reference) -> tuple[np.ndarray, np.ndarray]:
    """``x0(t_k)`` (K + 1, A) and the law's exogenous inputs ``e_k`` (K + 1, E, A) of a run."""
    n_steps = len(loop.modes) - 1
    x0 = reference.sampled(loop.h, n_steps + 2)[0][: n_steps + 1]  # the exogenous inputs' samples, shared
    return x0, exogenous_signals(loop.law, reference, n_steps)


def team_map(law: CompiledLaw, graph) -> np.ndarray:
    """One mode's dense update of a team: ``Z = G @ Y``.

    ``Y = [s_{k-1} (n q); y_k - o (n); y_k (n); x0(t_k); e_k (E)]`` and
    ``Z = [s_k (n q); u_k (n); v_k (n); dhat_k (n)]`` (states agent-major,
    relative to the agents' offsets ``o``), from the law's map ``M`` and
    ``c = -L_bar y + b x0`` of the absolute positions.
    """
    n, q = graph.n_agents, law.q
    M, I = law.M, np.eye(n)
    L = graph.pinned_laplacian.toarray()
    b = np.asarray(graph.pinning, dtype=float)
    groups = [M[:q], M[q : q + 1], M[q + 1 : q + 2], M[q + 2 : q + 3]]  # s, u, v, dhat
    rows = []
    for block in groups:
        A_, By, Bc, Be = block[:, :q], block[:, q], block[:, q + 1], block[:, q + 2 :]
        r = block.shape[0]
        rows.append(np.hstack([
            np.kron(I, A_),
            np.kron(I, By[:, None]),
            -np.kron(L, Bc[:, None]),
            np.kron(b[:, None], Bc[:, None]).reshape(n * r, 1),
            np.kron(np.ones((n, 1)), Be),
        ]))
    return np.vstack(rows)


def cached_team_map(loop: CompiledLoop, mode: int) -> np.ndarray:
    """:func:`team_map` of ``loop``'s law and graph ``mode``, kept on the loop (read-only).

    A sweep's points that share a loop (same law, graphs and schedule:
    :func:`~consensus_mj.sim.proof.compile_loop` hands them one object) share
    its maps, so a packed batch assembles them once, not once per team.
    """
    key = ("team_map", int(mode))
    found = loop._cache.get(key)
    if found is None:
        found = team_map(loop.law, loop.graphs[mode])
        found.setflags(write=False)
        loop._cache[key] = found
    return found


class DenseController:
    """``B`` teams of at most :data:`DENSE_MAX_AGENTS` agents, one dense map per team and mode (module docstring).

    Parameters
    ----------
    loops : sequence of CompiledLoop
        One per team: its law and graphs (teams share ``n``, the law's sizes, the number of modes and the schedule).
    references : sequence of Reference
        One per team.
    """

    def __init__(self, loops: Sequence[CompiledLoop], references: Sequence[Reference]) -> None:
        laws = [loop.law for loop in loops]
        first = laws[0]
        self.n, self.q, self.E = loops[0].n_agents, first.q, first.n_exogenous
        if any(l.q != self.q or l.n_exogenous != self.E for l in laws) or any(p.n_agents != self.n for p in loops):
            raise ValueError("packed teams must share the team size and the law's sizes")
        if len({len(p.graphs) for p in loops}) != 1:
            raise ValueError("packed teams must have the same number of modes")
        if self.n > DENSE_MAX_AGENTS:
            raise ValueError(f"dense maps are for teams of at most {DENSE_MAX_AGENTS} agents, got {self.n}")
        n, q = self.n, self.q
        self.B, self.A = len(loops), references[0].n_axes
        # One map per team and mode, or one map per mode broadcast over the batch when every team runs the same
        # loop (a sweep's seeds): the same products, bit for bit, from 1/B of the memory.
        shared = all(p is loops[0] for p in loops)
        self._maps = [cached_team_map(loops[0], mode)[None] if shared
                      else np.ascontiguousarray(np.stack([cached_team_map(p, mode) for p in loops]))
                      for mode in range(len(loops[0].graphs))]
        # Rows of Y after the state and y: x0 (1), e (E): (K + 1, B, 1 + E, A), written team by team (no stacked copies).
        self._inputs = np.empty((len(loops[0].modes), self.B, 1 + self.E, self.A))
        for b, (p, r) in enumerate(zip(loops, references)):
            self._inputs[:, b, 0], self._inputs[:, b, 1:] = _samples(p, r)
        self.x_ref = self._inputs[:, :, 0]  # (K + 1, B, A)
        self.rows_in = n * q + 2 * n + 1 + self.E
        self._out_rows = n * q + 3 * n
        self._shift = np.stack([law.shift for law in (laws[:1] if shared else laws)])[:, None, :, None]  # (B or 1, 1, q, 1)
        self._offset = np.zeros((self.B, n, self.A))
        # Output blocks are Z's rows u, v, dhat (the state rows stay in the buffer: the loop never reads them).
        self.rows = {"u": slice(0, n), "v": slice(n, 2 * n), "d_hat": slice(2 * n, 3 * n)}
        self._init = np.stack([law.init for law in laws])  # (B, q)
        # Two buffers alternate as Y and Z: Z's state rows are where the next Y needs them, so nothing is copied.
        self._buffers = [np.zeros((self.B, max(self.rows_in, self._out_rows), self.A)) for _ in range(2)]
        self._views = [_BufferViews(buf, n=n, q=q, rows_in=self.rows_in, out_rows=self._out_rows) for buf in self._buffers]
        self._shifted = np.empty(self._views[0].state.shape)  # shift (y - o) of the re-centring
        self._current = 0

    @property
    def batch_shape(self) -> tuple[int, int, int]:
        return (self.B, self.n, self.A)

    @property
    def output_shape(self) -> tuple[int, int, int]:
        return (self.B, 3 * self.n, self.A)

    @property
    def u(self) -> np.ndarray:
        """Commands ``u_k`` (B, n, A) of the last update (a view, valid until the next update)."""
        return self._views[self._current].u

    def reset(self, y0: np.ndarray) -> None:
        """Zero estimates: ``s_{-1} = init * y_0`` for positions ``y0`` (B, n, A)."""
        for buf in self._buffers:
            buf[...] = 0.0
        self._current = 0
        self._offset[...] = 0.0
        self.state = self._init[:, None, None, :] * np.asarray(y0, dtype=float).reshape(self.B, self.n, self.A)[..., None]

    def select(self, blocks: np.ndarray, name: str) -> np.ndarray:
        """``name`` of output blocks ``(..., B, 3 n, A)`` -> ``(..., B, n, A)``."""
        return blocks[..., self.rows[name], :]

    def _state_rows(self) -> np.ndarray:
        """The relative state in the current buffer, as a (B, n, q, A) view."""
        return self._views[self._current].state

    @property
    def state(self) -> np.ndarray:
        """The law's state ``s`` carried to the next sample (absolute), shape (B, n, A, q) (a copy)."""
        absolute = self._state_rows() + self._shift * self._offset[:, :, None, :]
        return absolute.transpose(0, 1, 3, 2).copy()

    @state.setter
    def state(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=float).reshape(self.B, self.n, self.A, self.q).transpose(0, 1, 3, 2)
        self._state_rows()[...] = value - self._shift * self._offset[:, :, None, :]

    def update(self, k: int, y: np.ndarray, mode: int) -> np.ndarray:
        """Sample ``k``: positions ``y`` (B, n, A); returns Z's outputs (B, 3 n, A), a view valid until the next call."""
        Y = self._views[self._current]
        self._current ^= 1
        Z = self._views[self._current]
        np.subtract(y, self._offset, out=Y.moved)
        Y.y[...] = y
        Y.inputs[...] = self._inputs[k]
        np.matmul(self._maps[mode], Y.Y, out=Z.Z)
        # Re-centre on the new sample: the state moves by shift (y - o), o becomes y.
        np.multiply(self._shift, Y.moved4, out=self._shifted)
        np.subtract(Z.state, self._shifted, out=Z.state)
        self._offset[...] = y
        return Z.outputs


class _BufferViews:
    """The views of one of :class:`DenseController`'s two buffers, made once (each slice costs a call per step)."""

    def __init__(self, buf: np.ndarray, *, n: int, q: int, rows_in: int, out_rows: int) -> None:
        B, _, A = buf.shape
        self.Y, self.Z = buf[:, :rows_in], buf[:, :out_rows]
        self.moved = buf[:, n * q : n * q + n]  # y - o (as Y)
        self.moved4 = self.moved[:, :, None, :]
        self.y = buf[:, n * q + n : n * q + 2 * n]  # y (as Y)
        self.inputs = buf[:, n * q + 2 * n : rows_in]  # x0, e (as Y)
        self.state = buf[:, : n * q]
        self.state.shape = (B, n, q, A)  # in place: raises rather than copy (it must be a view of the buffer)
        self.outputs = buf[:, n * q : n * q + 3 * n]  # u, v, dhat (as Z)
        self.u = buf[:, n * q : n * q + n]


class StructuredController:
    """One team of any size: the per-agent map applied to all agents and axes at once (module docstring).

    Output blocks are ``(1, n A, 3)`` with columns ``[u, v, dhat]`` (a view of the outputs ``[s (q), u, v,
    dhat]`` without the state columns, which the loop never reads).
    """

    def __init__(self, loops: Sequence[CompiledLoop], references: Sequence[Reference]) -> None:
        if len(loops) != 1:
            raise ValueError("the structured controller runs one team")
        loop, reference = loops[0], references[0]
        law = loop.law
        self.law, self.n, self.A = law, loop.n_agents, reference.n_axes
        self.q, self.E = law.q, law.n_exogenous
        self._M_T = np.ascontiguousarray(law.M.T)
        n = self.n
        self._laplacians = [g.pinned_laplacian.toarray() if n <= DENSE_LAPLACIAN_MAX else sp.csr_matrix(g.pinned_laplacian)
                            for g in loop.graphs]
        self._pinning = [np.asarray(g.pinning, dtype=float)[:, None] for g in loop.graphs]
        x0, exo = _samples(loop, reference)
        self.x_ref = x0[:, None, :]  # (K + 1, 1, A)
        self._x0 = x0
        # e_k per input row (agent-major, then axis): (K + 1, A, E) broadcast over agents.
        self._exo = np.ascontiguousarray(np.transpose(exo, (0, 2, 1)))
        self._in = np.zeros((n * self.A, self.q + 2 + self.E))
        self._out = np.zeros((n * self.A, self.q + 3))
        self._y_in = self._in[:, self.q].reshape(n, self.A)
        self._c_in = self._in[:, self.q + 1].reshape(n, self.A)
        self._e_in = self._in[:, self.q + 2 :].reshape(n, self.A, self.E)
        self._u_out = self._out[:, self.q].reshape(1, n, self.A)
        self._block = self._out[None, :, self.q :]  # (1, n A, 3): u, v, dhat
        self.columns = {"u": 0, "v": 1, "d_hat": 2}
        self._shift = np.asarray(law.shift)[None, :]  # (1, q)
        self._offset = np.zeros(n * self.A)
        self._shifted = np.empty((n * self.A, self.q))  # the re-centring's shift (y - o), into a buffer made once
        self._pinned = np.empty((n, self.A))  # b x0(t_k)
        self._state_out, self._state_in = self._out[:, : self.q], self._in[:, : self.q]
        self._moved_in = self._in[:, self.q : self.q + 1]

    @property
    def batch_shape(self) -> tuple[int, int, int]:
        return (1, self.n, self.A)

    @property
    def output_shape(self) -> tuple[int, int, int]:
        return (1, self._out.shape[0], 3)

    @property
    def u(self) -> np.ndarray:
        """Command ``u_k`` (1, n, A) of the last update (a view)."""
        return self._u_out

    def reset(self, y0: np.ndarray) -> None:
        """Zero estimates: ``s_{-1} = init * y_0`` for positions ``y0`` (1, n, A)."""
        self._in[...] = 0.0
        self._out[...] = 0.0
        self._offset[...] = 0.0
        y0 = np.asarray(y0, dtype=float).reshape(self.n * self.A)
        self.state = (y0[:, None] * self.law.init[None, :]).reshape(1, self.n, self.A, self.q)

    @property
    def state(self) -> np.ndarray:
        """The law's state ``s`` carried to the next sample (absolute), shape (1, n, A, q) (a copy)."""
        absolute = self._out[:, : self.q] + self._offset[:, None] * self._shift
        return absolute.reshape(1, self.n, self.A, self.q)

    @state.setter
    def state(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=float).reshape(self.n * self.A, self.q)
        self._out[:, : self.q] = value - self._offset[:, None] * self._shift

    def select(self, blocks: np.ndarray, name: str) -> np.ndarray:
        """``name`` of output blocks ``(..., 1, n A, 3)`` -> ``(..., 1, n, A)``."""
        column = blocks[..., self.columns[name]]
        return column.reshape(column.shape[:-1] + (self.n, self.A))

    def update(self, k: int, y: np.ndarray, mode: int) -> np.ndarray:
        """Sample ``k``: positions ``y`` (1, n, A); returns the output block (a view, valid until the next call)."""
        y = np.asarray(y).reshape(self.n, self.A)
        self._state_in[...] = self._state_out
        np.subtract(y, self._offset.reshape(self.n, self.A), out=self._y_in)  # relative to the last sample
        np.multiply(self._pinning[mode], self._x0[k], out=self._pinned)
        np.subtract(self._pinned, self._laplacians[mode] @ y, out=self._c_in)
        self._e_in[...] = self._exo[k]
        np.matmul(self._in, self._M_T, out=self._out)
        np.multiply(self._moved_in, self._shift, out=self._shifted)  # re-centre: o becomes y
        np.subtract(self._state_out, self._shifted, out=self._state_out)
        self._offset[...] = y.reshape(-1)
        return self._block
