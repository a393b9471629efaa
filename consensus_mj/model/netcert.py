"""The network certificates: delay margin, critical loss rate, the tracking error the noise causes (docs/network.md).

All three are about the loop that runs, lifted with its impairments
(:mod:`consensus_mj.model.network`), over its schedule (one mode for ever,
the periodic cycle, or the mode persisting after the last explicit switch,
as for the unimpaired growth rate in :mod:`consensus_mj.model.certify`).

* **Delay** (deterministic, exact for integer delays): the growth rate of
  the lifted loop at every delay ``0 .. D`` at once. The spectral radius of
  the cycle's map is found by a batched subspace iteration: all delays are
  propagated side by side through the cycle, from a few random directions,
  and the Ritz values of the result give the dominant eigenvalues. Over a
  cycle of hundreds of steps the spectrum of the product is spread over
  tens of orders of magnitude, so two or three products settle it to
  rounding (the iteration reports the ratio it had).
* **Loss** (mean square, exact for independent Bernoulli losses with
  hold-last-value): the growth rate of ``E[X X^T]`` under
  ``P -> Abar P Abar^T + p (1 - p) sum_e w_e (r_e^T P r_e) w_e^T``, the same
  iteration on symmetric matrices, batched over loss rates.
* **Noise**: the stationary covariance of the loop driven by the
  measurement noise, by a discrete Lyapunov equation (doubling) for one
  mode, the same for the cycle's map with the noise it gathers over one
  cycle (periodic), then averaged over the evaluation window's samples;
  with loss, the second-moment recursion iterated to its fixed point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.enums import ScheduleKind
from .closedloop import ClosedLoop, CompiledLoop
from .network import AgentBlocks, Links, LiftedMode, lift_mode, links_of

__all__ = ["Cycle", "cycle_of", "agent_blocks", "delay_growth_rates", "mean_square_growth_rates", "mean_square_dim", "noise_gain",
           "SUBSPACE", "SINGLE_MODE_STEPS"]

SUBSPACE = 12  # directions of the subspace iteration
SINGLE_MODE_STEPS = 512  # one mode for ever: the iteration runs on this power of its map
ITERATIONS = 6  # products at most; it stops when two agree to RATE_TOL
RATE_TOL = 1e-9  # [1/s]


@dataclass(frozen=True)
class Cycle:
    """What repeats for ever: ``(mode, samples)`` segments; ``seconds`` of it."""

    segments: tuple[tuple[int, int], ...]
    h: float

    @property
    def steps(self) -> int:
        return sum(k for _, k in self.segments)

    @property
    def seconds(self) -> float:
        return self.steps * self.h

    def modes(self) -> list[int]:
        return sorted({m for m, _ in self.segments})


def cycle_of(loop: CompiledLoop) -> Cycle:
    """The loop's schedule as the cycle that decides its growth (module docstring)."""
    from .certify import segments_of  # certify imports this module lazily

    seg = segments_of(loop.modes, len(loop.graphs), loop.period, loop.h)
    if seg.kind == ScheduleKind.PERIODIC:
        return Cycle(tuple(zip(seg.modes, seg.samples)), loop.h)
    return Cycle(((seg.final if seg.kind == ScheduleKind.EXPLICIT else seg.modes[0], SINGLE_MODE_STEPS),), loop.h)


def agent_blocks(closed: ClosedLoop, *, reduced: bool) -> AgentBlocks:
    """An agent's blocks (:class:`~consensus_mj.model.network.AgentBlocks`); ``reduced``: on the part the coupling reaches.

    The reduced blocks decide stability (the rest, the same in every mode, is
    a cascade entering through its spectral radius); the noise on an agent's
    own measurement also drives the rest (the observer), so the noise uses the full blocks.
    """
    bc = -(closed.M1 @ closed.start) / float(closed.position @ closed.start)  # M1 = -bc position^T
    law, plant = closed.law, closed.plant
    M = law.M
    by = np.concatenate([plant.g * M[law.row_u, law.col_y], M[: law.q, law.col_y]])
    if not reduced:
        return AgentBlocks(M0=closed.M0, bc=bc, by=by, pos=closed.position)
    V = closed.V
    return AgentBlocks(M0=V.T @ closed.M0 @ V, bc=V.T @ bc, by=V.T @ by, pos=V.T @ closed.position)


def _ritz_rates(Q: np.ndarray, Z: np.ndarray, log_scale: np.ndarray, seconds: float) -> np.ndarray:
    """Growth rates [1/s] from the Ritz values of ``Q^T Z`` (``Z`` = the cycle applied to ``Q``, scaled by ``exp(-log_scale)``)."""
    H = np.swapaxes(Q, 1, 2) @ Z
    with np.errstate(all="ignore"):
        top = np.abs(np.linalg.eigvals(np.where(np.isfinite(H), H, 0.0))).max(axis=1)
        rates = (np.log(top) + log_scale) / seconds
    bad = ~np.all(np.isfinite(Z.reshape(len(Z), -1)), axis=1)
    return np.where(bad, np.inf, rates)


def _orthonormal(S: np.ndarray) -> np.ndarray:
    Q, _ = np.linalg.qr(np.where(np.isfinite(S), S, 0.0))
    return Q


# ------------------------------------------------------------------- delay --


def _delay_maps(blocks: AgentBlocks, loop: CompiledLoop, links: Links, mode: int) -> tuple[np.ndarray, np.ndarray]:
    """``(F, G)``: ``x+ = F x + G y(k - d)`` for the agents' stacked blocks in one mode (``y`` the broadcasts)."""
    n, graph = loop.n_agents, loop.graphs[mode]
    adjacency = np.zeros((n, n))
    adjacency[links.receivers, links.senders] = links.weights[mode]
    dbar = adjacency.sum(axis=1) + np.asarray(graph.pinning, dtype=float)
    F = np.kron(np.eye(n), blocks.M0) - np.kron(np.diag(dbar), np.outer(blocks.bc, blocks.pos))
    return F, np.kron(adjacency, blocks.bc[:, None])


def _propagate_delays(maps: dict, cycle: Cycle, pos: np.ndarray, x: np.ndarray, ring: np.ndarray,
                      delays: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One cycle of every delay's lifted loop, side by side; returns ``(x, ring, log_scale)`` (scaled per delay)."""
    R, G = ring.shape[0], len(delays)
    column_delay = np.repeat(delays, r)[None, None, :]
    log_scale = np.zeros(G)
    k = 0
    with np.errstate(over="ignore", invalid="ignore"):
        for mode, samples in cycle.segments:
            F, Gm = maps[mode]
            for _ in range(samples):
                ring[k % R] = pos @ x
                delayed = np.take_along_axis(ring, (k - column_delay) % R, axis=0)[0]
                x = F @ x + Gm @ delayed
                k += 1
            # Rescale each delay's columns (all its directions alike: the subspace is unchanged).
            size = np.abs(x).reshape(x.shape[0], G, r).max(axis=(0, 2))
            size = np.where(np.isfinite(size) & (size > 0), size, 1.0)
            log_scale += np.log(size)
            x = x / np.repeat(size, r)[None, :]
            ring /= np.repeat(size, r)[None, None, :]
    return x, ring, log_scale


def delay_growth_rates(loop: CompiledLoop, delays: np.ndarray) -> np.ndarray:
    """Growth rates [1/s] of the loop (no loss) at each integer delay (< 0 stable).

    The rate at a delay is ``log rho(cycle map) / cycle seconds`` of the
    lifted loop, at least that of the part no coupling reaches.
    """
    closed = loop.closed
    with np.errstate(divide="ignore"):
        floor = math.log(closed.quotient_radius()) / loop.h if closed.quotient_radius() > 0 else -math.inf
    rates = _settled(lambda members, r, iterations: _delay_iteration(loop, np.asarray(delays)[members], r, iterations),
                     len(delays))
    return np.maximum(rates, floor)


def _settled(iteration, count: int) -> np.ndarray:
    """Rates of ``count`` members by ``iteration(members, r, iterations)``; members not settled run again, wider and longer.

    Clustered dominant eigenvalues (a loss rate near 1: every held value
    decays alike) converge slowly in a narrow subspace.
    """
    rates = np.full(count, np.nan)
    members = np.arange(count)
    for r, iterations in ((SUBSPACE, ITERATIONS), (2 * SUBSPACE, 2 * ITERATIONS), (4 * SUBSPACE, 4 * ITERATIONS)):
        found, settled = iteration(members, r, iterations)
        rates[members] = found
        members = members[~settled]
        if members.size == 0:
            break
    return rates


def _delay_iteration(loop: CompiledLoop, delays: np.ndarray, r: int, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """The batched subspace iteration over ``delays``: rates and which settled (module docstring)."""
    closed = loop.closed
    blocks, links, cycle = agent_blocks(closed, reduced=True), links_of(loop.graphs), cycle_of(loop)
    delays = np.asarray(delays, dtype=np.int64)
    seed = 0
    n, dmax = loop.n_agents, int(delays.max())
    ndr, G, R = n * blocks.dim, len(delays), int(delays.max()) + 1
    maps = {m: _delay_maps(blocks, loop, links, m) for m in cycle.modes()}
    pos = np.kron(np.eye(n), blocks.pos[None, :])
    rows = ndr + dmax * n
    mask = (np.arange(rows)[None, :] < (ndr + delays * n)[:, None]).astype(float)[:, :, None]
    S = np.random.default_rng(seed).normal(size=(G, rows, r)) * mask
    rates, settled = np.full(G, np.nan), np.zeros(G, dtype=bool)
    for _ in range(iterations):
        Q = _orthonormal(S) * mask
        x = np.ascontiguousarray(Q[:, :ndr].transpose(1, 0, 2).reshape(ndr, G * r))
        ring = np.zeros((R, n, G * r))
        for lag in range(1, dmax + 1):  # the delay line y(-1) .. y(-d)
            ring[(-lag) % R] = Q[:, ndr + (lag - 1) * n : ndr + lag * n].transpose(1, 0, 2).reshape(n, G * r)
        x, ring, log_scale = _propagate_delays(maps, cycle, pos, x, ring, delays, r)
        S = np.zeros_like(S)
        S[:, :ndr] = x.reshape(ndr, G, r).transpose(1, 0, 2)
        for lag in range(1, dmax + 1):
            S[:, ndr + (lag - 1) * n : ndr + lag * n] = ring[(cycle.steps - lag) % R].reshape(n, G, r).transpose(1, 0, 2)
        S *= mask
        new = _ritz_rates(Q, S, log_scale, cycle.seconds)
        settled = (np.abs(new - rates) < RATE_TOL) | ~np.isfinite(new)
        rates = new
        if settled.all():
            break
    return rates, settled


# -------------------------------------------------------------------- loss --


def _vech(P: np.ndarray, iu: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return P[..., iu[0], iu[1]]


def _unvech(v: np.ndarray, N: int, iu: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    P = np.zeros(v.shape[:-1] + (N, N))
    P[..., iu[0], iu[1]] = v
    P[..., iu[1], iu[0]] = v
    return P


def _second_moment_step(P: np.ndarray, Abar: np.ndarray, AbarT: np.ndarray, mode: LiftedMode, q: np.ndarray) -> np.ndarray:
    """``Abar P Abar^T + q sum_e w_e (r_e^T P r_e) w_e^T`` for a stack of ``P`` (one ``q`` and ``Abar`` per member)."""
    spread = np.sum((P @ mode.R) * mode.R, axis=1)  # r_e^T P r_e, (G, E)
    P = np.matmul(np.matmul(Abar, P), AbarT)
    return P + np.matmul(mode.W * (q[:, None] * spread)[:, None, :], mode.W.T)


def mean_square_growth_rates(loop: CompiledLoop, delay: int, losses: np.ndarray) -> np.ndarray:
    """Mean-square growth rates [1/s] of ``E[X X^T]`` at each loss rate (module docstring), < 0 stable."""
    closed = loop.closed
    with np.errstate(divide="ignore"):
        floor = 2.0 * math.log(closed.quotient_radius()) / loop.h if closed.quotient_radius() > 0 else -math.inf
    losses = np.asarray(losses, dtype=float)
    rates = _settled(lambda members, r, iterations: _loss_iteration(loop, delay, losses[members], r // 2, iterations),
                     len(losses))
    return np.maximum(rates, floor)


def mean_square_dim(loop: CompiledLoop, delay: int) -> int:
    """Rows of the lifted loop whose second moment the loss certificate iterates."""
    return loop.n_agents * (agent_blocks(loop.closed, reduced=True).dim + int(delay)) + links_of(loop.graphs).n_links


def _loss_iteration(loop: CompiledLoop, delay: int, losses: np.ndarray, r: int, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """The batched subspace iteration of the second moment over ``losses``: rates and which settled."""
    closed = loop.closed
    blocks, links, cycle = agent_blocks(closed, reduced=True), links_of(loop.graphs), cycle_of(loop)
    seed, G = 0, len(losses)
    lifted = {m: lift_mode(blocks, loop.graphs[m], links, m, delay=delay, lossy=True) for m in cycle.modes()}
    N = next(iter(lifted.values())).dim
    iu = np.triu_indices(N)
    q = np.repeat(losses * (1.0 - losses), r)
    means = {}
    for m, mode in lifted.items():
        Abar = np.repeat(np.stack([mode.mean(p)[0] for p in losses]), r, axis=0)
        means[m] = (Abar, np.ascontiguousarray(np.swapaxes(Abar, 1, 2)))
    V = np.random.default_rng(seed).normal(size=(G, len(iu[0]), r))
    rates, settled = np.full(G, np.nan), np.zeros(G, dtype=bool)
    for _ in range(iterations):
        Q = _orthonormal(V)
        P = _unvech(np.swapaxes(Q, 1, 2), N, iu).reshape(G * r, N, N)
        log_scale = np.zeros(G)
        with np.errstate(over="ignore", invalid="ignore"):
            for m, samples in cycle.segments:
                for _ in range(samples):
                    P = _second_moment_step(P, *means[m], lifted[m], q)
                size = np.abs(P).reshape(G, -1).max(axis=1)
                size = np.where(np.isfinite(size) & (size > 0), size, 1.0)
                log_scale += np.log(size)
                P = P / np.repeat(size, r)[:, None, None]
        V = np.swapaxes(_vech(P.reshape(G, r, N, N), iu), 1, 2)
        new = _ritz_rates(Q, V, log_scale, cycle.seconds)
        settled = (np.abs(new - rates) < RATE_TOL) | ~np.isfinite(new)
        rates = new
        if settled.all():
            break
    return rates, settled


# ------------------------------------------------------------------- noise --


def _doubling(A: np.ndarray, Q: np.ndarray, *, tol: float = 1e-15, max_iter: int = 64) -> np.ndarray | None:
    """``P = A P A^T + Q`` by doubling (Smith): ``P = sum_k A^k Q A^kT``; None if ``A`` is not Schur stable."""
    P, Ak = Q.copy(), A.copy()
    for _ in range(max_iter):
        step = Ak @ P @ Ak.T
        P = P + step
        Ak = Ak @ Ak
        if not np.all(np.isfinite(P)):
            return None
        if np.abs(step).max() <= tol * max(np.abs(P).max(), 1e-300) and np.abs(Ak).max() < 1.0:
            return (P + P.T) / 2
    return None


def _lifted_noise(loop: CompiledLoop) -> tuple[dict[int, LiftedMode], Cycle]:
    blocks, links, cycle = agent_blocks(loop.closed, reduced=False), links_of(loop.graphs), cycle_of(loop)
    net = loop.network
    lifted = {m: lift_mode(blocks, loop.graphs[m], links, m, delay=net.delay, lossy=net.loss > 0) for m in cycle.modes()}
    return lifted, cycle


def _covariance_step(P: np.ndarray, mode: LiftedMode, loss: float) -> np.ndarray:
    """``E[X+ X+^T]`` from ``E[X X^T] = P`` with unit measurement noise (at ``loss``).

    An unstable loop's covariance overflows to inf / nan (the callers test finiteness): no warning is printed.
    """
    Abar, Bbar = mode.mean(loss)
    with np.errstate(over="ignore", invalid="ignore"):
        P_next = Abar @ P @ Abar.T + Bbar @ Bbar.T
        if loss > 0:
            q = loss * (1.0 - loss)
            spread = np.sum((P @ mode.R) * mode.R, axis=0) + np.sum(mode.Rw * mode.Rw, axis=0)
            P_next += (mode.W * (q * spread)[None, :]) @ mode.W.T
    return P_next


def _window_mean(P0: np.ndarray, lifted: dict[int, LiftedMode], cycle: Cycle, loss: float, phases: np.ndarray) -> float:
    """Mean over ``phases`` (samples of one cycle) of the agents' mean position variance, from ``P0`` at phase 0."""
    weight = np.bincount(phases, minlength=cycle.steps).astype(float)
    total, k, P = 0.0, 0, P0
    for m, samples in cycle.segments:
        position = lifted[m].position
        for _ in range(samples):
            if weight[k]:
                total += weight[k] * float(np.einsum("ij,jk,ik->", position, P, position)) / position.shape[0]
            P = _covariance_step(P, lifted[m], loss)
            k += 1
    return total / max(weight.sum(), 1.0)


def noise_gain(loop: CompiledLoop, window: tuple[int, int], *, max_cycles: int = 400) -> float | None:
    """rms tracking error [m] per m of measurement noise, over the samples ``window = (first, last)`` (stationary).

    None when the loop is not (mean-square) stable or the fixed point does not settle in ``max_cycles`` cycles.
    """
    gain = _noise_gain(loop, window, max_cycles=max_cycles)
    return gain if isinstance(gain, float) else None


def _noise_gain(loop: CompiledLoop, window: tuple[int, int], *, max_cycles: int = 400):
    """:func:`noise_gain`, or the :class:`~consensus_mj.core.enums.Omitted` reason it is None."""
    from ..core.enums import Omitted

    lifted, cycle = _lifted_noise(loop)
    loss = loop.network.loss
    N = next(iter(lifted.values())).dim
    P0: np.ndarray | str | None
    if loss == 0.0:  # the cycle's map and the noise it gathers: one Lyapunov equation
        Phi, Q = np.eye(N), np.zeros((N, N))
        for m, samples in cycle.segments:
            for _ in range(samples):
                Q = _covariance_step(Q, lifted[m], 0.0)
                Phi = lifted[m].A0 @ Phi
        P0 = _doubling(Phi, Q)
    else:
        P0 = _fixed_point(lifted, cycle, loss, N, max_cycles)
    if P0 is None:
        return Omitted.UNSTABLE_LOOP
    if isinstance(P0, str):  # iterated to the limit, finite: not settled
        return Omitted.NOT_SETTLED
    taken = np.arange(window[0], window[1] + 1)
    phases = taken % cycle.steps if len(cycle.segments) > 1 else np.zeros(len(taken), dtype=np.int64)
    return math.sqrt(max(_window_mean(P0, lifted, cycle, loss, phases), 0.0))


def _fixed_point(lifted: dict[int, LiftedMode], cycle: Cycle, loss: float, N: int,
                 max_cycles: int) -> np.ndarray | str | None:
    """The second moment at phase 0 that one cycle maps to itself (with loss the recursion is iterated).

    None when it diverges (the loop is not mean-square stable), ``"not settled"`` when ``max_cycles`` pass first.
    """
    P = np.zeros((N, N))
    for _ in range(max_cycles):
        previous = P
        for m, samples in cycle.segments:
            for _ in range(samples):
                P = _covariance_step(P, lifted[m], loss)
        if not np.all(np.isfinite(P)):
            return None
        if np.abs(P - previous).max() <= 1e-12 * max(np.abs(P).max(), 1e-300):
            return P
    return "not settled"


# ------------------------------------------------------------- certificate --

# Delays are scanned up to this many control periods, and while the lifted loop has at most DELAY_MAX_DIM rows.
DELAY_SCAN_STEPS = 200
DELAY_MAX_DIM = 1000
# The second moment (loss) is iterated while the lifted loop has at most this many rows.
MEAN_SQUARE_MAX_DIM = 48
# The noise covariance, while the lifted loop has at most this many rows.
NOISE_MAX_DIM = 200
# The loss scan: these rates, then bisection (BISECT_POINTS points a round, BISECT_ROUNDS rounds) in the first unstable cell.
LOSS_GRID = tuple(np.round(np.arange(0.05, 0.951, 0.05), 2).tolist()) + (0.99, 0.999, 0.9999)
BISECT_POINTS, BISECT_ROUNDS = 8, 3


def _intervals(values: np.ndarray, flags: np.ndarray) -> tuple[tuple, ...]:
    """Runs of consecutive ``values`` whose flag is set, as ``(first, last)``."""
    found: list[list] = []
    previous = False
    for value, flag in zip(values.tolist(), flags.tolist()):
        if flag and not previous:
            found.append([value, value])
        elif flag:
            found[-1][1] = value
        previous = bool(flag)
    return tuple((a, b) for a, b in found)


def _delay_limit(loop: CompiledLoop, lossy: bool) -> int:
    """The largest delay the scan may reach (by steps and the size limits)."""
    n, dr = loop.n_agents, agent_blocks(loop.closed, reduced=True).dim
    if lossy:
        return min(DELAY_SCAN_STEPS, (MEAN_SQUARE_MAX_DIM - n * dr - links_of(loop.graphs).n_links) // n)
    return min(DELAY_SCAN_STEPS, (DELAY_MAX_DIM - n * dr) // n)


def _size_facts(loop: CompiledLoop) -> dict:
    """What limits the network certificates of ``loop``: the largest delays they reach, its rows and their limit."""
    lossy = loop.network.loss > 0
    rows = (mean_square_dim(loop, loop.network.delay) if lossy
            else loop.n_agents * (agent_blocks(loop.closed, reduced=True).dim + loop.network.delay))
    return dict(delay_limit_steps=max(_delay_limit(loop, lossy), -1), lossless_delay_limit_steps=_delay_limit(loop, False),
                size_rows=int(rows), size_limit_rows=MEAN_SQUARE_MAX_DIM if lossy else DELAY_MAX_DIM)


def _rates_at_delays(loop: CompiledLoop, delays: np.ndarray) -> np.ndarray:
    loss = loop.network.loss
    if loss == 0.0:
        return delay_growth_rates(loop, delays)
    return np.array([mean_square_growth_rates(loop, int(d), np.array([loss]))[0] for d in delays])


def _delay_facts(loop: CompiledLoop, full: bool, skipped) -> dict:
    """The delay part of :class:`~consensus_mj.model.certificate.NetworkFacts` (as keyword arguments).

    ``full`` scans every delay to the limit; otherwise only what the gate needs
    (the delays up to the configured one), and ``skipped`` says why the rest is absent.
    """
    from ..core.enums import Omitted

    net = loop.network
    limit = _delay_limit(loop, net.loss > 0)
    top = limit if full else net.delay
    if top < 0 or (not full and net.delay > limit):
        return dict(delay_margin_steps=None, delay_margin_omitted=Omitted.SIZE_LIMIT, delay_scan_limit_steps=None,
                    stable_delays_beyond_margin=(), growth_rate_per_s=None, growth_omitted=Omitted.SIZE_LIMIT)
    if not full and net.delay == 0 and net.loss == 0.0:
        return dict(delay_margin_steps=None, delay_margin_omitted=skipped, delay_scan_limit_steps=None,
                    stable_delays_beyond_margin=(), growth_rate_per_s=None, growth_omitted=skipped)
    delays = np.arange(top + 1)
    rates = _rates_at_delays(loop, delays)
    unstable = ~(rates < 0)
    first = int(np.argmax(unstable)) if unstable.any() else None
    margin = (first - 1) if first is not None else top
    pockets = _intervals(delays[first:], ~unstable[first:]) if first is not None else ()
    own = float(rates[net.delay]) if net.delay <= top else None
    return dict(delay_margin_steps=margin, delay_margin_omitted=None, delay_scan_limit_steps=top,
                stable_delays_beyond_margin=tuple((int(a), int(b)) for a, b in pockets), growth_rate_per_s=own,
                growth_omitted=None if own is not None else Omitted.SIZE_LIMIT, delay_scanned=full)


def _loss_bisect(stable, lo: float, hi: float) -> float:
    """The first unstable rate in ``(lo, hi]`` (``hi`` unstable), by rounds of evenly spaced points."""
    for _ in range(BISECT_ROUNDS):
        points = np.linspace(lo, hi, BISECT_POINTS + 2)[1:-1]
        flags = stable(points)
        bad = np.flatnonzero(~flags)
        index = int(bad[0]) if bad.size else len(points)
        lo, hi = (float(points[index - 1]) if index else lo), (float(points[index]) if index < len(points) else hi)
    return hi


def _loss_facts(loop: CompiledLoop, full: bool, skipped) -> dict:
    """The loss part of :class:`~consensus_mj.model.certificate.NetworkFacts` (as keyword arguments); as :func:`_delay_facts`."""
    from ..core.enums import Omitted

    net = loop.network
    if not full and net.loss == 0.0:
        return dict(critical_loss_rate=None, critical_loss_omitted=skipped, stable_loss_pockets=())
    if mean_square_dim(loop, net.delay) > MEAN_SQUARE_MAX_DIM:
        return dict(critical_loss_rate=None, critical_loss_omitted=Omitted.SIZE_LIMIT, stable_loss_pockets=())

    def stable(losses: np.ndarray) -> np.ndarray:
        return mean_square_growth_rates(loop, net.delay, np.asarray(losses, dtype=float)) < 0

    grid = np.array(LOSS_GRID if full else [p for p in LOSS_GRID if p < net.loss] + [net.loss])
    flags = stable(grid)
    if flags.all():
        return dict(critical_loss_rate=1.0 if full else None,
                    critical_loss_omitted=None if full else skipped, stable_loss_pockets=())
    first = int(np.argmin(flags))
    critical = _loss_bisect(stable, float(grid[first - 1]) if first else 0.0, float(grid[first]))
    pockets = _intervals(grid[first:], flags[first:]) if full else ()
    return dict(critical_loss_rate=critical, critical_loss_omitted=None,
                stable_loss_pockets=tuple((float(a), float(b)) for a, b in pockets))


def _noise_facts(loop: CompiledLoop, window: tuple[int, int] | None, full: bool):
    from ..core.enums import Omitted
    from .certificate import NoiseFacts

    sigma = loop.network.noise
    if window is None or not (full or sigma > 0):
        return NoiseFacts(sigma, None, None, Omitted.NOT_NEEDED)
    n, d = loop.n_agents, loop.network.delay
    rows = n * (agent_blocks(loop.closed, reduced=False).dim + d) + (links_of(loop.graphs).n_links if loop.network.loss else 0)
    if rows > NOISE_MAX_DIM:
        return NoiseFacts(sigma, None, None, Omitted.SIZE_LIMIT)
    gain = _noise_gain(loop, window)
    if not isinstance(gain, float):
        return NoiseFacts(sigma, None, None, gain)
    return NoiseFacts(sigma, gain, sigma * gain, None)


def network_facts(loop: CompiledLoop, *, scan: bool, full: bool, window: tuple[int, int] | None):
    """``(NetworkFacts, NoiseFacts, problems)`` of ``loop``.

    A run computes what its gate needs; ``scan`` (``analyze --network``) every
    delay to the scan limit and the whole loss range (seconds to a minute);
    ``full`` (``analyze``) the noise gain, and says the scans were not run.
    """
    from ..core.enums import Omitted
    from .certificate import NetworkFacts, Problem, ProblemKind

    net = loop.network
    skipped = Omitted.NOT_SCANNED if full else Omitted.NOT_NEEDED
    delay, loss = _delay_facts(loop, scan, skipped), _loss_facts(loop, scan, skipped)
    facts = NetworkFacts(delay_steps=net.delay, loss_rate=net.loss, mean_square=net.loss > 0, **delay, **loss,
                         **_size_facts(loop))
    problems = []
    lossy_uncertified = net.loss > 0 and facts.critical_loss_rate is None and facts.critical_loss_omitted == Omitted.SIZE_LIMIT
    if (net.delay > 0 or net.loss > 0) and (facts.delay_margin_steps is None or lossy_uncertified):
        problems.append(Problem(ProblemKind.NETWORK_NOT_CERTIFIED, "network.delay" if net.delay else "network.loss"))
    elif not facts.loss_covered:
        problems.append(Problem(ProblemKind.LOSS, "network.loss"))
    elif net.delay > 0 and not facts.delay_covered:
        problems.append(Problem(ProblemKind.DELAY, "network.delay"))
    return facts, _noise_facts(loop, window, full or scan), problems
