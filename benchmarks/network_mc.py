"""Predictions of the network certificates against Monte-Carlo runs (docs/network.md).

For each case, at the scenario's own delay, loss rate and noise (each check
turns the other impairments' randomness it does not study off, as stated):

* **certificates**: ``analyze --network`` of the case (delay margin, stable
  delays beyond it, critical loss rate, predicted noise rms);
* **delay**: runs at the margin and one step beyond, the reference at rest,
  no wind, no noise. Without loss one long run each: the error sampled once
  per schedule cycle (the cycle map's own samples), its growth rate (a) by a
  least-squares fit of ``log |e|`` over the second half of the run and (b) by
  a two-term Prony fit ``e_{k+2} = c1 e_{k+1} + c2 e_k`` of the samples
  (every agent and axis at once), whose roots are the two leading
  multipliers of the cycle map, complex pairs included. With loss the
  mean-square rate over SEEDS_MS draws of the network;
* **loss**: a sweep over ``p`` around the critical rate, SEEDS_MS draws each,
  the reference at rest, no wind, no noise: the growth rate of the mean over
  the draws of ``|e|^2`` (fit once per cycle from the case's ``ms_from``-th
  cycle on, agents started within MS_SPREAD of the reference so that a
  growing draw stays linear: MuJoCo's actuators have a force range); the
  Monte-Carlo threshold is where it crosses zero (linear interpolation),
  next to the predicted mean-square rates at the same ``p`` (and their own
  interpolated crossing, the grid's share of the gap);
* **noise**: SEEDS_NOISE draws with the reference at rest, no wind, agents on
  it, the evaluation window stretched to at least NOISE_WINDOW (the
  certificate is that of the stretched run: the same definition over a
  longer window): the mean of ``rms_after_transient^2`` against the predicted rms
  squared (with the exact expectation over the run's window, from the law's
  first noisy measurement on, beside it when there is no loss); then
  SEEDS_QUAD draws with the reference and the wind: the mean rms^2 against
  the clean runs' mean rms^2 + predicted^2 (quadrature), and the noise's
  share alone, the mean of the paired differences noisy rms^2 - clean rms^2
  (draw i has the same losses in both), against predicted^2: the clean
  error is most of the total, so the total alone says little about the noise.

A *draw of the network* is the run's impairment seed (which seeds its noise
and loss streams) replaced by 1, 2, ...: the graphs, the initial positions and
the certificate stay those of the scenario's seed (generated graphs too).

Prints markdown table rows. Usage::

    python benchmarks/network_mc.py [CASE ...]   # cases: paper, mujoco, generated
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from consensus_mj import load_scenario
from consensus_mj.model.netcert import agent_blocks, cycle_of, mean_square_growth_rates
from consensus_mj.model.network import lift_mode, links_of
from consensus_mj.sim.pipeline import Prepared, execute_batch, prepare
from consensus_mj.sim.proof import evaluation_window

HERE = Path(__file__).resolve().parent
SEEDS_MS, SEEDS_NOISE, SEEDS_QUAD = 64, 256, 256
BATCH = 64
BOOTSTRAP = 200  # resamples of the draws for a mean-square rate's standard error
MS_SPREAD = 1e-5  # [m] mean-square runs start this close: a growing draw stays far below MuJoCo's force range
FLOOR = 1e-9  # [m] errors below this are the rounding of positions near 1 m, not the loop's
NOISE_WINDOW = 200.0  # [s] the noise at rest over at least this window (a slow mode makes a 30 s window's rms^2 vary by 50 %)
LOSS_FACTORS = (0.9, 0.95, 0.98, 1.02, 1.05, 1.1)  # the loss sweep, times the critical rate


@dataclass(frozen=True)
class Case:
    scenario: Callable[[], object]
    noise: float | None = None  # the noise check's sigma [m] (None: the scenario's)
    loss_gamma: float | None = None  # the loss check at this gamma (the case's own critical rate is 1)
    delay_cycles: int = 50  # deterministic delay runs: this many cycles
    ms_cycles: int = 5  # mean-square runs: this many cycles
    ms_from: int = 2  # their rate fitted from this cycle on


CASES = {
    "paper": Case(lambda: load_scenario("paper-case2-dobc").with_values({"plant.kind": "ideal"}), noise=0.002,
                  loss_gamma=12.0),
    # its second moment has a slow oscillating transient (per-cycle rates at delay 2 swing by +-50 % over the first
    # six cycles): fitted from cycle 6 of 16
    "mujoco": Case(lambda: load_scenario(HERE / "network-mujoco.toml"), ms_cycles=16, ms_from=6),
    "generated": Case(lambda: load_scenario(HERE / "network-generated.toml"), ms_cycles=8),
}


def _still(s, *, spread: float, noise: float = 0.0):
    """The reference at rest (its offset only), no wind, the given noise; agents within ``spread`` [m] of it (0: on it)."""
    values = {"reference.x.sines": [], "reference.y.sines": [], "reference.x.offset": 1.0, "reference.y.offset": 1.0,
              "disturbance.enabled": False, "sensing.position_noise": noise, "metrics.divergence_limit": 1e9}
    values["initial.positions"] = {"uniform": [1.0 - spread, 1.0 + spread]} if spread else [[1.0, 1.0]] * s.agents
    return s.with_values(values)


def _draws(s, count: int) -> list[Prepared]:
    """``count`` draws of the network of ``s`` (module docstring): one certificate, impairment seeds 1 .. count."""
    p = prepare(s, allow_unproven=True)
    return [replace(p, setup=replace(p.setup, impairment_seed=seed)) for seed in range(1, count + 1)]


def _runs(prepared: list[Prepared], store: bool = True):
    out = []
    for at in range(0, len(prepared), BATCH):
        out += execute_batch(prepared[at:at + BATCH], store=store)
    return out


def _at_cycles(run, cycle: float) -> tuple[np.ndarray, np.ndarray]:
    """``(t, e)`` at the whole cycles ``0, cycle, 2 cycle, ...`` (``e`` the errors, (K, n A))."""
    wanted = np.arange(0.0, run.t[-1] + 1e-9, cycle)
    index = np.searchsorted(run.t, wanted - 1e-9)
    assert np.allclose(run.t[index], wanted), "recording samples must fall on the cycle boundaries"
    return wanted, (run.x - run.x_ref[:, None, :])[index].reshape(len(index), -1)


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t, y, 1)[0])


def prony(E: np.ndarray) -> tuple[np.ndarray, float]:
    """The two leading multipliers of the cycle map from per-cycle samples ``E`` (K, m), and the fit's relative residual."""
    A = np.stack([E[1:-1].ravel(), E[:-2].ravel()], axis=1)
    b = E[2:].ravel()
    c, *_ = np.linalg.lstsq(A, b, rcond=None)
    mu = np.roots([1.0, -c[0], -c[1]])
    return mu[np.argsort(-np.abs(mu))], float(np.linalg.norm(A @ c - b) / np.linalg.norm(b))


def _row(case: str, what: str, predicted, measured, note: str = "") -> str:
    shown = ["-" if v is None else format(v, ".5g") for v in (predicted, measured)]
    gap = "-" if predicted is None or measured is None else f"{100 * (measured - predicted) / abs(predicted):+.2f} %"
    return f"| {case} | {what} | {shown[0]} | {shown[1]} | {gap} |" + (f" {note} |" if note else "")


def certificates(name: str, s) -> tuple[object, list[str]]:
    c = prepare(s, full_proof=True, network_scan=True, allow_unproven=True).certificate
    n, z = c.network, c.noise
    pockets = ", ".join(f"{a}-{b}" for a, b in n.stable_delays_beyond_margin) or "none"
    loss_pockets = ", ".join(f"[{a:g}, {b:g}]" for a, b in n.stable_loss_pockets) or "none"
    rows = [f"| {name} | delay {n.delay_steps}, loss {n.loss_rate:g}, noise {z.position_noise:g} m | delay margin "
            f"{n.delay_margin_steps} (scanned to {n.delay_scan_limit_steps}; stable again: {pockets}) | critical loss "
            f"rate {n.critical_loss_rate} (stable again: {loss_pockets}) | noise rms {z.predicted_rms_tracking} m "
            f"({z.rms_tracking_per_noise:.5g} m/m) | proven {c.proven} |"]
    return c, rows


def delay_check(name: str, case: Case, s, margin: int) -> list[str]:
    rows = []
    loss = s.network.loss
    for d in (margin, margin + 1):
        point = _still(s, spread=1.0 if loss == 0.0 else MS_SPREAD).with_values({"network.delay": d})
        cycle = cycle_of(prepare(point, allow_unproven=True).loop).seconds
        if loss == 0.0:
            point = point.with_values({"duration": case.delay_cycles * cycle, "transient": case.delay_cycles * cycle / 2,
                                       "recording.rate": 10.0})
            (p,) = _draws(point, 1)
            (run,) = _runs([p])
            t, E = _at_cycles(run, cycle)
            above = np.flatnonzero(np.linalg.norm(E, axis=1) > FLOOR)  # a decaying error ends in rounding
            t, E = t[: above[-1] + 1], E[: above[-1] + 1]
            half = len(t) // 2
            fitted = _slope(t[half:], np.log(np.linalg.norm(E[half:], axis=1)))
            mu, residual = prony(E[5:])
            rate = math.log(abs(mu[0])) / cycle
            predicted = p.certificate.network.growth_rate_per_s
            rows.append(_row(name, f"delay {d}: growth, log-norm fit over [{t[half]:g}, {t[-1]:g}] s [1/s]", predicted, fitted))
            rows.append(_row(name, f"delay {d}: growth, Prony |mu1| (mu1 {mu[0]:.6g}, mu2 {mu[1]:.6g}; residual "
                                   f"{residual:.1e}) [1/s]", predicted, rate))
        else:
            point = point.with_values({"duration": case.ms_cycles * cycle, "transient": case.ms_cycles * cycle / 2,
                                       "recording.rate": 10.0})
            prepared = _draws(point, SEEDS_MS)
            measured, error = _mean_square_rate(_runs(prepared), cycle, case.ms_from)
            rows.append(_row(name, f"delay {d} at loss {loss:g}: mean-square growth, {SEEDS_MS} draws [1/s]",
                             prepared[0].certificate.network.growth_rate_per_s, measured,
                             f"standard error {error:.2g}"))
    return rows


def _mean_square_rate(runs, cycle: float, start: int) -> tuple[float, float]:
    """Growth rate [1/s] of the mean over the runs of ``|e|^2``, fit once per cycle from cycle ``start`` on; its standard error.

    The standard error is the spread of the rate over BOOTSTRAP resamples of
    the draws: the mean of a few heavy-tailed squares is what limits a
    mean-square estimate.
    """
    samples = [_at_cycles(r, cycle) for r in runs]
    t = samples[0][0][start:]
    squares = np.array([np.sum(E ** 2, axis=1) for _, E in samples])[:, start:]  # (draws, cycles)
    rate = _slope(t, np.log(squares.mean(axis=0)))
    picks = np.random.default_rng(0).integers(0, len(squares), size=(BOOTSTRAP, len(squares)))
    spread = [_slope(t, np.log(squares[pick].mean(axis=0))) for pick in picks]
    return rate, float(np.std(spread, ddof=1))


def _crossing(grid: np.ndarray, rates: np.ndarray) -> float | None:
    up = np.flatnonzero((rates[:-1] < 0) & (rates[1:] >= 0))
    if not up.size:
        return None
    j = int(up[0])
    return float(grid[j] + (grid[j + 1] - grid[j]) * (-rates[j]) / (rates[j + 1] - rates[j]))


def loss_check(name: str, case: Case, s) -> list[str]:
    if case.loss_gamma is not None:
        s = s.with_values({"controller.gamma": case.loss_gamma})
    c = prepare(s, full_proof=True, network_scan=True, allow_unproven=True).certificate
    critical = c.network.critical_loss_rate
    label = f" (gamma {case.loss_gamma:g})" if case.loss_gamma is not None else ""
    if critical is None or critical >= 1.0:
        return [_row(name, f"critical loss rate{label}: {critical}, no sweep", critical, None)]
    grid = np.round(critical * np.array(LOSS_FACTORS), 4)
    base = _still(s, spread=MS_SPREAD)
    cycle = cycle_of(prepare(base, allow_unproven=True).loop).seconds
    base = base.with_values({"duration": case.ms_cycles * cycle, "transient": case.ms_cycles * cycle / 2,
                             "recording.rate": 10.0})
    predicted = mean_square_growth_rates(prepare(base, allow_unproven=True).loop, s.network.delay, grid)
    rows, measured = [], []
    for loss, rate in zip(grid, predicted):
        found, error = _mean_square_rate(_runs(_draws(base.with_values({"network.loss": float(loss)}), SEEDS_MS)), cycle, case.ms_from)
        measured.append(found)
        rows.append(_row(name, f"loss {loss:g}{label}: mean-square growth, {SEEDS_MS} draws [1/s]", float(rate), found,
                         f"standard error {error:.2g}"))
    threshold = _crossing(grid, np.array(measured))
    rows.append(_row(name, f"Monte-Carlo threshold{label} (the grid's own crossing of the predicted rates: "
                           f"{_crossing(grid, predicted)})", critical, threshold))
    return rows


def window_expectation(p: Prepared) -> float | None:
    """The exact mean over the window of the noise's mean-square error, from the run's start (no loss), per m^2 of noise.

    The run starts from its first (noisy) measurement ``y~_0 = y_0 + w_0``:
    the law's state from ``s_{-1} = init y~_0`` and, with delay, every slot of
    the delay line from the first broadcast ``y~_0``; step 0 reads the same
    ``w_0``. So ``X_0 = G w_0``, ``X_1 = (A0 G + B0) w_0``, and the covariance
    builds up from there (the certificate's prediction is the stationary one).
    """
    loop = p.loop
    if loop.network.loss > 0:
        return None
    blocks, links = agent_blocks(loop.closed, reduced=False), links_of(loop.graphs)
    modes = np.asarray(loop.modes).tolist()
    maps = {m: lift_mode(blocks, loop.graphs[m], links, m, delay=loop.network.delay, lossy=False) for m in set(modes)}
    n, r, d = loop.n_agents, blocks.dim, loop.network.delay
    plant_rows = r - len(loop.law.init)
    G = np.zeros((maps[modes[0]].dim, n))
    for i in range(n):
        G[i * r + plant_rows:(i + 1) * r, i] = loop.law.init
        G[n * r + np.arange(d) * n + i, i] = 1.0
    first, last = evaluation_window(p.scenario)
    total, P = 0.0, G @ G.T
    for k in range(last + 1):
        lifted = maps[modes[min(k, len(modes) - 1)]]
        if k >= first:
            total += float(np.einsum("ij,jk,ik->", lifted.position, P, lifted.position)) / n
        if k == 0:
            F = lifted.A0 @ G + lifted.B0
            P = F @ F.T
        else:
            P = lifted.A0 @ P @ lifted.A0.T + lifted.B0 @ lifted.B0.T
    return total / (last + 1 - first)


def noise_check(name: str, case: Case, s) -> list[str]:
    sigma = case.noise if case.noise is not None else s.sensing.position_noise
    window = max(s.duration - s.transient, NOISE_WINDOW)
    prepared = _draws(_still(s, spread=0.0, noise=sigma).with_values({"duration": s.transient + window}), SEEDS_NOISE)
    predicted = prepared[0].certificate.noise.predicted_rms_tracking
    squares = np.array([r.metrics.tracking.rms_after_transient ** 2 for r in _runs(prepared, store=False)])
    error = squares.std(ddof=1) / math.sqrt(len(squares))
    exact = window_expectation(prepared[0])
    note = (f"per-draw relative sd {squares.std(ddof=1) / squares.mean():.3f}, standard error of the mean "
            f"{100 * error / squares.mean():.2f} %"
            + (f"; exact window expectation {exact * sigma ** 2:.5g} ({100 * (exact * sigma ** 2 / predicted ** 2 - 1):+.2f} %)"
               if exact is not None else ""))
    rows = [_row(name, f"noise {sigma:g} m, at rest, window [{s.transient:g}, {s.transient + window:g}] s: mean rms^2 over {SEEDS_NOISE} "
                       f"draws [m^2]", predicted ** 2,
                 float(squares.mean()), note)]
    moving = s.with_values({"sensing.position_noise": sigma})
    clean, noisy = (np.array([r.metrics.tracking.rms_after_transient ** 2 for r in _runs(_draws(point, SEEDS_QUAD), store=False)])
                    for point in (moving.with_values({"sensing.position_noise": 0.0}), moving))
    excess = noisy - clean  # paired: draw i's losses are the same in both (their own stream), the cross term averages out
    rows.append(_row(name, f"noise {sigma:g} m with the reference and the wind: mean rms^2 over {SEEDS_QUAD} draws "
                           f"against clean^2 + predicted^2 (clean^2 {clean.mean():.4g}) [m^2]",
                     float(clean.mean() + predicted ** 2), float(noisy.mean())))
    rows.append(_row(name, f"noise {sigma:g} m with the reference and the wind: the noise's share, mean over the draws of "
                           f"noisy rms^2 - clean rms^2, against predicted^2 [m^2]", predicted ** 2, float(excess.mean()),
                     f"standard error of the mean {100 * excess.std(ddof=1) / math.sqrt(len(excess)) / predicted ** 2:.2g} % "
                     f"of predicted^2"))
    return rows


def main() -> int:
    names = sys.argv[1:] or list(CASES)
    for name in names:
        case = CASES[name]
        s = case.scenario()
        started = time.perf_counter()
        certificate, rows = certificates(name, s)
        for row in rows:
            print(row, flush=True)
        checks = [lambda: delay_check(name, case, s, certificate.network.delay_margin_steps),
                  lambda: loss_check(name, case, s), lambda: noise_check(name, case, s)]
        for check in checks:
            for row in check():
                print(row, flush=True)
        print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
