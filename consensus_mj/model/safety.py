"""The safety filter's design for the sampled loop that runs: its tightened constraint and what it guarantees.

Robot ``i`` filters its command ``u_i`` (held over one control period ``h``)
against every robot ``j`` it senses, with ``p = p_i - p_j`` (measured),
``c = v0(t_k)`` the leader's velocity (known to every robot) and the barrier
``h_ij = |z_i - z_j|^2 - rho^2``::

    2 p^T (u_i - c) >= -(g / 2) ((|p| - eta)_+^2 - rho^2) + 2 delta (|p| + eta) + 2 eta (V + |c|)     (*)

and ``|u_i,a| <= max_speed`` per axis (``V = sqrt(A) max_speed``). Robot ``j``
imposes the same with ``-p``; the sum of the two is, for any common ``c``,
the pair condition of a discrete-time barrier. Derivation (docs/safety.md):

* exact plant ``x' = u + d``, ``|d| <= delta``: with the quadratic term of
  ``|p + a|^2`` dropped (it is >= 0), ``h(t_k + s) >= (1 - g s) h(t_k) >= 0``
  for every ``s`` in ``[0, h]`` when ``g h <= 1``: safe at every instant, not
  only at the samples;
* sensing error: each measured position within ``noise_sigmas`` standard
  deviations per axis, ``|p_meas - p| <= eta``: the ``eta`` terms of (*);
* MuJoCo's velocity servo ``m v' = kv (u + d - v)``: ``z = p + (m / kv) v``
  obeys ``z' = u + d`` exactly, so the argument holds for ``z``, and the
  measured ``p`` is ``z`` within ``tau |v| <= tau (V + delta)``, ``tau = m / kv``
  (in ``eta``); ``|p| >= |z| - 2 tau (V + delta)`` gives ``rho = radius + 2 tau (V + delta)``;
* delay: the filter uses the robot's own sensor, not the network: the
  network's delay does not reach it.

So: no pair closer than ``radius`` at any time, provided both robots of a
pair sense each other whenever (*) can bind (``sensing_radius >=
active_distance + eta``), the QP is feasible, ``|d| <= delta`` and the
initial positions are safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SafetyDesign", "design", "exosystem_bound"]


@dataclass(frozen=True)
class SafetyDesign:
    """The numbers of the filter's constraint (*) (module docstring) and of its guarantee [m, m/s, 1/s].

    Attributes
    ----------
    radius : float
        No pair of robot centres closer than this (the claim).
    rho : float
        The barrier's radius on the servo's integrator state (``radius`` on the exact plant).
    eta : float
        Bound on the error of a measured relative position.
    delta : float
        Bound on ``|d|`` the filter is robust to.
    gain, max_speed, sensing_radius : float
    speed_bound : float
        ``V + max |c|``: the largest ``|u_i - c|`` the box allows.
    command_speed : float
        ``V = sqrt(A) max_speed``, the largest filtered command.
    servo_tau : float
        ``m / kv`` of MuJoCo's servo (0 on the exact plant).
    active_distance : float
        Beyond it (measured) no command within the box can violate (*).
    footprint : float
        The robot's footprint radius [m] (clearance = distance - 2 footprint).
    """

    radius: float
    rho: float
    eta: float
    delta: float
    gain: float
    max_speed: float
    sensing_radius: float
    speed_bound: float
    active_distance: float
    footprint: float
    servo_tau: float
    command_speed: float

    @property
    def sensing_covers(self) -> bool:
        """Both robots of a pair sense each other wherever (*) can bind."""
        return self.sensing_radius >= self.active_distance + self.eta

    def bound(self, distance: np.ndarray, leader_speed: float) -> np.ndarray:
        """The right-hand side of (*) for measured distances ``|p|`` (any shape) and ``|c|``."""
        gap = np.maximum(distance - self.eta, 0.0)
        return (-(self.gain / 2.0) * (gap * gap - self.rho**2) + 2.0 * self.delta * (distance + self.eta)
                + 2.0 * self.eta * (self.command_speed + leader_speed))

    def inactive_distance(self, relative_speed: float) -> float:
        """The distance beyond which (*) holds for every command with ``|u_i - c| <= relative_speed``."""
        lo, hi = self.rho + self.eta, max(self.rho + self.eta, 1.0)
        while 2.0 * hi * relative_speed + float(self.bound(np.array(hi), 0.0)) > -1e-12 * hi:
            hi *= 2.0
            if hi > 1e9:
                return math.inf
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if -2.0 * mid * relative_speed >= float(self.bound(np.array(mid), 0.0)):
                hi = mid
            else:
                lo = mid
        return hi


def exosystem_bound(W: np.ndarray, C: np.ndarray, xi0: np.ndarray) -> float:
    """``sup_t |d_i(t)|`` over agents of ``d = C expm(W t) xi0`` (norm over axes), by its modal amplitudes.

    ``xi0`` (n, A, m). For a diagonalizable ``W`` with eigenvalues on the
    imaginary axis, ``|C V exp(L t) V^-1 xi| <= sum_l |(C V)_l| |(V^-1 xi)_l|``;
    ``inf`` for growing or defective modes.
    """
    values, vectors = np.linalg.eig(np.asarray(W, dtype=float))
    if np.any(values.real > 1e-9) or np.linalg.cond(vectors) > 1e8:
        return math.inf
    modal = np.linalg.solve(vectors, np.asarray(xi0, dtype=float).reshape(-1, W.shape[0]).T)  # (m, n A)
    weights = np.abs(np.asarray(C, dtype=float) @ vectors)
    amplitude = (weights[:, None] * np.abs(modal)).sum(axis=0)  # (n A,)
    per_agent = amplitude.reshape(xi0.shape[0], -1)
    return float(np.sqrt((per_agent**2).sum(axis=1)).max()) if per_agent.size else 0.0


def design(*, radius: float, footprint: float, gain: float, max_speed: float, sensing_radius: float, delta: float,
           noise: float, noise_sigmas: float, axes: int, servo_tau: float, leader_speed: float) -> SafetyDesign:
    """The filter's constants for a scenario (module docstring); ``servo_tau = m / kv`` (0 on the exact plant)."""
    V = math.sqrt(axes) * max_speed
    lag = servo_tau * (V + delta)
    eta = 2.0 * (noise_sigmas * noise * math.sqrt(axes) + lag)
    rho = radius + 2.0 * lag
    made = SafetyDesign(radius=radius, rho=rho, eta=eta, delta=delta, gain=gain, max_speed=max_speed,
                        sensing_radius=sensing_radius, speed_bound=V + leader_speed, active_distance=0.0,
                        footprint=footprint, servo_tau=servo_tau, command_speed=V)
    active = made.inactive_distance(V + leader_speed)
    return SafetyDesign(**{**made.__dict__, "active_distance": active})
