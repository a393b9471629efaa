"""The safety filter: one function from each robot's nominal command to its safe command.

As Robotarium's barrier certificates, but for the sampled loop that runs:
each robot solves, from what it senses, the smallest change of its command
that keeps the constraint (*) of :mod:`consensus_mj.model.safety` for every
robot within its sensing radius, within a per-axis velocity box::

    min |u_i - u_nom,i|^2   s.t.   -2 p_ij^T u_i <= -rhs(|p_ij|) - 2 p_ij^T c,   |u_i,a| <= max_speed

a strictly convex QP of ``A`` variables solved by DAQP (a dual active-set
solver for small dense QPs: exact at the vertex, no iterations to tune).
Robots whose nominal command already satisfies every constraint keep it
untouched; where only the velocity box binds the QP's solution is the
clipped command; a QP is solved only for robots whose clipped command
violates a pair constraint.
An infeasible QP makes that robot brake (command 0) and is reported, never
passed silently.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp  # type: ignore[import-not-found]  # ships no type information
import numpy as np

from ..model.formation import DENSE_MAX_AGENTS
from ..model.safety import SafetyDesign

__all__ = ["FilterStep", "filter_commands", "sensed_pairs"]

_TOLERANCE = 1e-9  # [m^2/s]: a nominal command within this of a constraint is kept


@dataclass
class FilterStep:
    """What the filter did at one sample, per robot ``(B, n)``.

    Attributes
    ----------
    changed : bool (B, n)
        The command was changed (a constraint or the velocity box bound).
    infeasible : bool (B, n)
        No command satisfied every constraint: the robot braked.
    residual : float
        The largest constraint violation of the returned commands [m^2/s] (0 when every QP solved).
    """

    changed: np.ndarray
    infeasible: np.ndarray
    residual: float


def sensed_pairs(positions: np.ndarray, sensing_radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ordered pairs ``(team, i, j)`` with ``|p_i - p_j| <= sensing_radius`` (each pair both ways)."""
    B, n, _ = positions.shape
    if n < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    if n <= DENSE_MAX_AGENTS:
        diff = positions[:, :, None, :] - positions[:, None, :, :]
        close = np.einsum("bija,bija->bij", diff, diff) <= sensing_radius**2
        close[:, np.arange(n), np.arange(n)] = False
        nb, ni, nj = np.nonzero(close)
        return nb.astype(np.int64), ni.astype(np.int64), nj.astype(np.int64)
    from scipy.spatial import cKDTree

    found = []
    for b in range(B):
        pairs = cKDTree(positions[b]).query_pairs(sensing_radius, output_type="ndarray")
        if len(pairs):
            both = np.vstack([pairs, pairs[:, ::-1]])
            found.append(np.column_stack([np.full(len(both), b), both]))
    if not found:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    rows = np.vstack(found)
    return rows[:, 0], rows[:, 1], rows[:, 2]


def filter_commands(positions: np.ndarray, nominal: np.ndarray, leader_velocity: np.ndarray,
                    design: SafetyDesign) -> tuple[np.ndarray, FilterStep]:
    """Safe commands for the nominal ones.

    Parameters
    ----------
    positions : ndarray, shape (B, n, A)
        What the robots sense of their positions (each robot its own and its neighbours').
    nominal : ndarray, shape (B, n, A)
        The commands the law (and the formation's feedforward) ask for [m/s].
    leader_velocity : ndarray, shape (B, A)
        ``c = v0(t_k)`` of each team [m/s].
    design : SafetyDesign

    Returns
    -------
    safe : ndarray, shape (B, n, A)
    step : FilterStep
    """
    B, n, A = nominal.shape
    vmax = design.max_speed
    safe = np.clip(nominal, -vmax, vmax)  # the QP's solution where no pair constraint binds: the box alone
    changed = np.any(np.abs(nominal) > vmax, axis=2)
    binding = np.zeros((B, n), dtype=bool)
    b, i, j = sensed_pairs(positions, design.sensing_radius)
    a = np.zeros((0, A))
    limit = np.zeros(0)
    if len(b):
        p = positions[b, i] - positions[b, j]
        distance = np.sqrt(np.einsum("ka,ka->k", p, p))
        c = leader_velocity[b]
        speed = np.sqrt(np.einsum("ka,ka->k", c, c))
        a = -2.0 * p  # a u_i <= limit
        limit = -design.bound(distance, speed) + np.einsum("ka,ka->k", a, c)
        violated = np.einsum("ka,ka->k", a, safe[b, i]) > limit + _TOLERANCE  # by the box-clipped command
        binding[b[violated], i[violated]] = True
        changed |= binding
    infeasible = np.zeros((B, n), dtype=bool)
    rows_of = _rows_by_robot(b, i, n)
    residual = 0.0
    for team, robot in zip(*np.nonzero(binding)):
        rows = rows_of.get(int(team) * n + int(robot), np.zeros(0, dtype=np.int64))
        u, ok = _solve(nominal[team, robot], a[rows], limit[rows], vmax)
        if not ok:
            infeasible[team, robot] = True
            u = np.zeros(A)
        elif len(rows):
            residual = max(residual, float(np.max(a[rows] @ u - limit[rows], initial=0.0)))
        safe[team, robot] = u
    return safe, FilterStep(changed=changed, infeasible=infeasible, residual=max(residual, 0.0))


def _rows_by_robot(b: np.ndarray, i: np.ndarray, n: int) -> dict[int, np.ndarray]:
    """The constraint rows of each robot (key ``team n + robot``)."""
    if not len(b):
        return {}
    key = b * n + i
    order = np.argsort(key, kind="stable")
    keys, starts = np.unique(key[order], return_index=True)
    bounds = list(starts[1:]) + [len(order)]
    return {int(k): order[s:e] for k, s, e in zip(keys, starts, bounds)}


def _solve(nominal: np.ndarray, a: np.ndarray, limit: np.ndarray, vmax: float) -> tuple[np.ndarray, bool]:
    """DAQP on ``min |u - nominal|^2, a u <= limit, |u| <= vmax``: (u, solved)."""
    A = len(nominal)
    H = np.eye(A)
    f = -np.asarray(nominal, dtype=float)
    upper = np.concatenate([np.full(A, vmax), limit])
    lower = np.concatenate([np.full(A, -vmax), np.full(len(limit), -1e30)])
    sense = np.zeros(A + len(limit), dtype=np.int32)
    x, _, exitflag, _ = daqp.solve(H, f, np.ascontiguousarray(a, dtype=float).reshape(len(limit), A), upper, lower, sense)
    return np.asarray(x, dtype=float), exitflag == 1
