"""Formation tracking: each agent tracks its own place ``x0(t) + delta_i(t)``.

The shape turns about the leader in the x-y plane at ``rate``::

    delta_i(t) = R(rate t) delta_i(0)        (axes other than x, y: constant)

Agent ``i`` runs the team's law on its *formation-frame* position
``z_i = y_i - delta_i(t_k)`` (what it measures and broadcasts) and adds the
offset's mean velocity over the hold to the law's command::

    u_i(applied) = u_i(law) + (delta_i(t_{k+1}) - delta_i(t_k)) / h

On the exact plant ``x' = u + d`` this gives ``z_{k+1} = z_k + h u(law) +
int d``: the formation-frame loop is exactly the loop without formation, so
its certificate is the same object (docs/safety.md). Rotation keeps every
distance between places, so a shape admissible at ``t = 0`` is admissible
at every time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["Formation", "closest_places", "nearest_pairs"]

DENSE_MAX_AGENTS = 48  # teams up to this size: every pair at once; larger ones: a k-d tree per team


@dataclass(frozen=True)
class Formation:
    """The offsets of ``B`` teams: ``offsets (B, n, A)`` at ``t = 0`` and each team's ``rate (B,)`` [rad/s].

    ``plane`` holds the column indices of x and y among the axes (None when
    the team has not both: then every rate is 0).
    """

    offsets: np.ndarray
    rate: np.ndarray
    plane: tuple[int, int] | None

    def __post_init__(self) -> None:
        for name in ("offsets", "rate"):
            array = np.array(getattr(self, name), dtype=float, copy=True)
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def at(self, t: float) -> np.ndarray:
        """``delta_i(t)`` of every team, shape (B, n, A)."""
        if self.plane is None or not self.rate.any():
            return self.offsets
        ix, iy = self.plane
        angle = self.rate * t
        cos, sin = np.cos(angle)[:, None], np.sin(angle)[:, None]
        out = np.array(self.offsets)
        x, y = self.offsets[..., ix], self.offsets[..., iy]
        out[..., ix] = cos * x - sin * y
        out[..., iy] = sin * x + cos * y
        return out

    def hold_velocity(self, t: float, h: float, now: np.ndarray | None = None) -> np.ndarray:
        """The mean of ``delta_i'`` over ``[t, t + h)``: ``(delta_i(t + h) - delta_i(t)) / h``, shape (B, n, A)."""
        if self.plane is None or not self.rate.any():
            return np.zeros(self.offsets.shape)
        return (self.at(t + h) - (self.at(t) if now is None else now)) / h


@lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair ``i < j`` of ``n`` robots, in one fixed order (read-only)."""
    i, j = np.triu_indices(n, 1)
    for array in (i, j):
        array.setflags(write=False)
    return i, j


def nearest_pairs(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each team's smallest centre distance and its pair: ``positions (B, n, A)`` -> ``distance (B,), i (B,), j (B,)``.

    Teams of one robot have distance ``inf`` and pair ``(-1, -1)``.
    """
    B, n, _ = positions.shape
    distance = np.full(B, np.inf)
    first, second = np.full(B, -1, dtype=np.int64), np.full(B, -1, dtype=np.int64)
    if n < 2:
        return distance, first, second
    if n <= DENSE_MAX_AGENTS:
        i, j = _pairs(n)
        diff = positions[:, i] - positions[:, j]  # (B, n (n - 1) / 2, A)
        squared = np.einsum("bpa,bpa->bp", diff, diff)
        k = np.argmin(squared, axis=1)
        return np.sqrt(squared[np.arange(B), k]), i[k], j[k]
    from scipy.spatial import cKDTree

    for b in range(B):
        d, index = cKDTree(positions[b]).query(positions[b], k=2)
        near = int(np.argmin(d[:, 1]))
        other = int(index[near, 1])
        distance[b], first[b], second[b] = d[near, 1], min(near, other), max(near, other)
    return distance, first, second


def closest_places(offsets: np.ndarray) -> tuple[float, int, int]:
    """The smallest distance between two places of one team's ``offsets (n, A)`` and the pair (from 0), or (inf, -1, -1)."""
    distance, i, j = nearest_pairs(np.asarray(offsets, dtype=float)[None])
    return float(distance[0]), int(i[0]), int(j[0])
