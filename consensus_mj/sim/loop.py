"""The one simulation loop: sample, control, hold, record.

It joins a plant (``ideal`` or ``mujoco``, same small interface) with the
sampled-data DOBC. The controller never sees the plant's disturbance; the
loop reads it only to record it.

Plant interface::

    reset(positions (n, A), xi0 (n, A, m)); positions() -> (n, A);
    disturbance() -> (n, A); advance(u (n, A)); warning() -> str | None
    (called every 50 ms of simulated time);
    physics_steps: int; kind: str
    optional: headings() -> (n,) yaw [rad] or None
    Returned arrays may be views, valid until the next advance: the loop copies them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..control.dobc import make_controller
from .metrics import MetricsAccumulator
from ..spec.setup import Setup

__all__ = ["RunResult", "run_loop", "Interrupted", "ARRAY_KEYS"]

ARRAY_KEYS = ("t", "x", "x_ref", "v", "u", "d", "d_hat", "mode")


class Interrupted(Exception):
    """Raised (by a signal handler) to stop a run and keep what it has."""

    def __init__(self, signal_name: str = "SIGINT") -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@dataclass
class RunResult:
    """Arrays recorded at the control samples, plus run facts.

    Attributes
    ----------
    t : (T,)  sample times [s]
    x : (T, n, A)  positions [m];  x_ref : (T, A) reference [m]
    v : (T, n, A)  leader-velocity estimates [m/s]
    u : (T, n, A)  commands held from each sample [m/s]
    d, d_hat : (T, n, A)  true and estimated disturbance [m/s]
    mode : (T,)  topology mode index
    status : "ok", "diverged", "interrupted" or "error" (an exception in the loop)
    events : list of (time, text)
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    v: np.ndarray
    u: np.ndarray
    d: np.ndarray
    d_hat: np.ndarray
    mode: np.ndarray
    status: str
    physics_steps: int
    control_steps: int
    wall_time_s: float
    plant: str
    dobc: bool
    events: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    interrupted_by: str | None = None
    heading: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded arrays by name (``heading (T, n)`` too for planar robots)."""
        arrays = {key: getattr(self, key) for key in ARRAY_KEYS}
        if self.heading is not None:
            arrays["heading"] = self.heading
        return arrays


BLOCK_SAMPLES = 512  # samples buffered at full rate before metrics and decimation


def run_loop(setup: Setup, plant, *, dobc: bool, notes: tuple[str, ...] = ()) -> RunResult:
    """Run ``setup`` on ``plant`` with the DOBC (or law (7) alone).

    Every control sample goes through the metrics; the arrays keep every
    ``recording.rate``-th sample (and the last one). Divergence is checked
    every 50 ms of simulated time on the buffered samples; the run is cut at
    the first sample beyond ``metrics.divergence_limit`` or not finite.

    Parameters
    ----------
    setup : Setup
        Realized scenario.
    plant : object
        Implements the plant interface of this module.
    dobc : bool
        Use the disturbance observer (law (26)); False gives law (7).
    notes : tuple of str
        Extra events at t = 0 (e.g. that unproven gains were allowed).

    Returns
    -------
    RunResult
        Arrays up to the last valid sample; ``status`` says why it ended.
    """
    s = setup.scenario
    n, A, h = s.n_agents, s.n_axes, s.control_period
    n_steps = s.n_control_steps()
    T = n_steps + 1
    modes = setup.modes()
    t = np.arange(T) * h
    controller = make_controller(
        graphs=setup.graphs,
        reference=setup.reference,
        exosystem=s.exosystem,
        K=s.K,
        gamma=s.gamma,
        control_period=h,
        observer=dobc and s.observer,
    )
    plant.reset(setup.initial_positions, s.xi0)
    controller.reset(plant.positions(), A, n_steps)
    x_ref = controller.x_ref
    metrics = MetricsAccumulator(n, A, transient=s.transient, tolerance=s.settling_tolerance, axes=s.axes)
    select = controller.select
    keys = ("x", "v", "u", "d_hat")

    stride = s.record_stride
    capacity = (T - 1) // stride + 2  # every stride-th sample, plus the last one
    rec = {key: np.zeros((capacity, n, A)) for key in keys + ("d",)}
    rec_index = np.zeros(capacity, dtype=np.int64)
    headings = getattr(plant, "headings", None)
    has_heading = headings is not None and headings() is not None
    rec_heading = np.zeros((capacity, n)) if has_heading else None
    B = min(BLOCK_SAMPLES, T)
    # Full-rate buffers: the controller's output block Z (holds x, v, u, dhat) and d.
    buf_z = np.zeros((B,) + controller.output_shape)
    buf_d = np.zeros((B, n, A))
    buf_heading = np.zeros((B, n)) if has_heading else None
    check_every = max(1, int(round(0.05 / h)))  # divergence and warnings: every 50 ms
    limit = s.divergence_limit
    mode_list = [int(m) for m in modes]

    events: list[tuple[float, str]] = [(0.0, note) for note in notes]
    events.append((0.0, f"start in topology mode {setup.graphs[modes[0]].name!r}"))
    status, interrupted_by = "ok", None
    stored = 0  # rows of rec filled
    block = 0  # sample index of buffer row 0
    checked = 0  # samples checked for divergence
    done = 0  # samples completely written

    def flush(count: int, *, final: bool = False) -> None:
        """Metrics over buffer rows [0, count), then keep the recorded ones."""
        nonlocal stored, block, checked
        span = slice(block, block + count)
        z = buf_z[:count]
        metrics.update(t[span], select(z, "x"), x_ref[span], buf_d[:count], select(z, "d_hat"))
        chosen = np.arange(block, block + count)
        chosen = chosen[chosen % stride == 0]
        if final and count and (block + count - 1) % stride:
            chosen = np.append(chosen, block + count - 1)  # the last sample of a run is always kept
        at = slice(stored, stored + len(chosen))
        rec_index[at] = chosen
        for key in keys:
            rec[key][at] = select(buf_z[chosen - block], key)
        rec["d"][at] = buf_d[chosen - block]
        if rec_heading is not None:
            rec_heading[at] = buf_heading[chosen - block]
        stored += len(chosen)
        block += count
        checked = block

    def first_bad(count: int) -> int | None:
        """Check buffer rows since the last check up to ``count``; return how many rows to keep."""
        nonlocal checked
        lo = checked - block
        error = select(buf_z[lo:count], "x") - x_ref[block + lo : block + count, None, :]
        worst = np.max(np.abs(error), axis=(1, 2))
        checked = block + count
        bad = np.flatnonzero(~(worst <= limit))  # NaN compares False: caught too
        if bad.size == 0:
            return None
        row = lo + int(bad[0])
        if np.isfinite(worst[bad[0]]):
            events.append((t[block + row], f"diverged: tracking error {worst[bad[0]]:.3g} m exceeds metrics.divergence_limit = {limit} m"))
            return row + 1  # keep the first sample beyond the limit
        events.append((t[block + row], "diverged: non-finite position"))
        return row

    update, positions, disturbance, advance = controller.update, plant.positions, plant.disturbance, plant.advance
    started = time.perf_counter()
    try:
        for k in range(T):
            j = k - block
            mode = mode_list[k]
            if k and mode != mode_list[k - 1]:
                events.append((t[k], f"switch to topology mode {setup.graphs[mode].name!r}"))
            buf_z[j] = update(k, positions(), mode)
            buf_d[j] = disturbance()
            if has_heading:
                buf_heading[j] = headings()
            done = k + 1
            if done % check_every == 0 or k == n_steps or j == B - 1:
                warning = plant.warning()
                if warning:
                    # MuJoCo resets a bad state: keep only what the previous check vouched for.
                    status = "diverged"
                    events.append((t[checked - 1] if checked else 0.0, f"diverged: {warning}"))
                    done = checked
                    break
                keep = first_bad(j + 1)
                if keep is not None:
                    status = "diverged"
                    done = block + keep
                    break
            if k == n_steps:
                break
            if j == B - 1:
                flush(B)
            advance(controller.u)
    except Interrupted as stop:
        status, interrupted_by = "interrupted", stop.signal_name
        events.append((t[max(done - 1, 0)], f"interrupted by {stop.signal_name}"))
    except Exception as error:  # noqa: BLE001 - keep what was simulated, report the cause
        status = "error"
        events.append((t[max(done - 1, 0)], f"error: {type(error).__name__}: {error}"))
    wall = time.perf_counter() - started
    if done > block:  # (a cut never reaches behind a flush: flushing is a check)
        flush(done - block, final=True)

    index = rec_index[:stored]
    result = RunResult(
        t=t[index],
        x=rec["x"][:stored],
        x_ref=x_ref[index],
        v=rec["v"][:stored],
        u=rec["u"][:stored],
        d=rec["d"][:stored],
        d_hat=rec["d_hat"][:stored],
        mode=modes[index],
        status=status,
        physics_steps=plant.physics_steps,
        control_steps=max(done - 1, 0),
        wall_time_s=wall,
        plant=plant.kind,
        dobc=dobc and s.observer,
        events=events,
        interrupted_by=interrupted_by,
        heading=None if rec_heading is None else rec_heading[:stored],
    )
    result.metrics = metrics.result()
    return result
