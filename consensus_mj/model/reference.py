"""The time-varying reference (virtual leader, agent 0), eq. (5).

Per axis ``a``::

    x0_a(t) = offset_a + velocity_a t + sum_k amp_ak sin(freq_ak t + phase_ak)

so ``v0 = x0'`` and ``u0 = v0'`` are analytic. The paper's example (docs/theory.md,
erratum 8) is ``x0' = cos t + 2 cos 2t``: amplitudes 1 and 1 at frequencies 1
and 2, zero phase.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Reference"]


@dataclass(frozen=True)
class Reference:
    """Reference trajectory on ``A`` axes, each a line plus ``S`` sines.

    Parameters
    ----------
    offset, velocity : ndarray, shape (A,)
        ``x0(0)`` minus the sines' value at 0 [m], and drift [m/s].
    amplitude, frequency, phase : ndarray, shape (A, S)
        Sine terms [m], [rad/s], [rad]; axes with fewer terms pad with zero
        amplitude.
    """

    offset: np.ndarray
    velocity: np.ndarray
    amplitude: np.ndarray
    frequency: np.ndarray
    phase: np.ndarray
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for attr in ("offset", "velocity", "amplitude", "frequency", "phase"):
            array = np.array(getattr(self, attr), dtype=float, copy=True)
            array.setflags(write=False)
            object.__setattr__(self, attr, array)
        n_axes = self.offset.shape[0]
        if self.velocity.shape != (n_axes,):
            raise ValueError(f"velocity must have shape ({n_axes},), got {self.velocity.shape}")
        shape = self.amplitude.shape
        if len(shape) != 2 or shape[0] != n_axes or self.frequency.shape != shape or self.phase.shape != shape:
            raise ValueError(
                f"amplitude, frequency and phase must share shape ({n_axes}, S), got "
                f"{self.amplitude.shape}, {self.frequency.shape}, {self.phase.shape}"
            )

    @property
    def n_axes(self) -> int:
        return self.offset.shape[0]

    def _angle(self, t: np.ndarray) -> np.ndarray:
        return np.asarray(t, dtype=float)[..., None, None] * self.frequency + self.phase

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """``x0(t)``, shape ``t.shape + (A,)``."""
        t = np.asarray(t, dtype=float)
        sines = (self.amplitude * np.sin(self._angle(t))).sum(axis=-1)
        return self.offset + self.velocity * t[..., None] + sines

    def sampled(self, h: float, count: int) -> tuple[np.ndarray, np.ndarray]:
        """``x0(t_k)`` and ``v0(t_k)`` at ``t_k = k h``, ``k < count``: shapes (count, A), read-only, kept.

        A run reads them three times (the controller's reference samples, its
        exogenous inputs, the tracking error): computed once per reference. The
        same numbers as :meth:`position` and :meth:`velocity_at` of
        ``np.arange(count) * h`` (elementwise: any prefix is the shorter run's).
        """
        key = (float(h), int(count))
        found = self._cache.get(key)
        if found is None:
            t = np.arange(count) * float(h)
            found = (self.position(t), self.velocity_at(t))
            for array in found:
                array.setflags(write=False)
            self._cache.clear()  # one sampling per run: keep only the latest
            self._cache[key] = found
        return found

    def velocity_at(self, t: float | np.ndarray) -> np.ndarray:
        """``v0(t) = x0'(t)``, eq. (5); shape ``t.shape + (A,)``."""
        t = np.asarray(t, dtype=float)
        cosines = (self.amplitude * self.frequency * np.cos(self._angle(t))).sum(axis=-1)
        return self.velocity + cosines

    def acceleration(self, t: float | np.ndarray) -> np.ndarray:
        """``u0(t) = v0'(t)``, eq. (5); shape ``t.shape + (A,)``."""
        t = np.asarray(t, dtype=float)
        return -(self.amplitude * self.frequency**2 * np.sin(self._angle(t))).sum(axis=-1)
