"""The one simulation loop: sample, control, hold, record.

It joins a :class:`~consensus_mj.plants.base.Plant` with a sampled-data
:class:`~consensus_mj.control.protocol.Controller`. The controller never
sees the plant's disturbance; the loop reads it only to record it. The loop
itself only sequences three small parts: :class:`SampleBuffer` (full-rate
samples of one block, then metrics and decimated storage),
:class:`DivergenceGuard` (the tracking-error and finiteness check) and the
plant's own warning check.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..control.protocol import Controller
from ..plants.base import Plant
from .events import Event, EventKind
from .metrics import MetricsAccumulator

__all__ = ["Interrupted", "LoopOutput", "SampleBuffer", "DivergenceGuard", "run_loop", "BLOCK_SAMPLES"]

BLOCK_SAMPLES = 512  # samples buffered at full rate before metrics and decimation
CHECK_INTERVAL_S = 0.05  # divergence and solver warnings are checked this often


class Interrupted(BaseException):
    """A signal stopped the work (raised outside the loop only: the loop polls ``should_stop``).

    A BaseException, like KeyboardInterrupt, so that no ``except Exception`` swallows it.
    """

    def __init__(self, signal_name: str = "SIGINT") -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


@dataclass
class LoopOutput:
    """What :func:`run_loop` returns: stored arrays, metrics and how the run ended."""

    index: np.ndarray  # (T,) control-sample index of each stored row
    arrays: dict[str, np.ndarray]  # "x", "v", "u", "d_hat", "d" (T, n, A); "heading" (T, n) if any
    metrics: MetricsAccumulator
    status: str
    events: list[Event]
    interrupted_by: str | None
    samples: int  # control samples completely taken
    wall_time_s: float


class SampleBuffer:
    """Full-rate samples of one block; :meth:`flush` feeds the metrics and keeps every ``stride``-th.

    Parameters
    ----------
    controller : Controller
        Gives the output-block shape and :meth:`~Controller.select`.
    n_samples : int
        Samples of the whole run (``n_steps + 1``).
    stride : int
        Keep every ``stride``-th sample (and the last one of the run).
    """

    def __init__(self, controller: Controller, *, n_agents: int, n_axes: int, n_samples: int, stride: int,
                 headings: bool, metrics: MetricsAccumulator, t: np.ndarray, x_ref: np.ndarray) -> None:
        self.select, self.stride, self.metrics, self.t, self.x_ref = controller.select, stride, metrics, t, x_ref
        rows = min(BLOCK_SAMPLES, n_samples)
        self.block = np.zeros((rows,) + tuple(controller.output_shape))
        self.d = np.zeros((rows, n_agents, n_axes))
        self.heading = np.zeros((rows, n_agents)) if headings else None
        capacity = (n_samples - 1) // stride + 2  # every stride-th sample, plus the last one
        self.stored = {key: np.zeros((capacity, n_agents, n_axes)) for key in ("x", "v", "u", "d_hat", "d")}
        if headings:
            self.stored["heading"] = np.zeros((capacity, n_agents))
        self.index = np.zeros(capacity, dtype=np.int64)
        self.count = 0  # stored rows
        self.start = 0  # sample index of buffer row 0
        self.rows = rows

    def flush(self, count: int, *, final: bool = False) -> None:
        """Metrics over buffer rows ``[0, count)``, then store the kept ones and start a new block."""
        start = self.start
        span = slice(start, start + count)
        blocks = self.block[:count]
        self.metrics.update(self.t[span], self.select(blocks, "x"), self.x_ref[span], self.d[:count], self.select(blocks, "d_hat"))
        chosen = np.arange(start, start + count)
        chosen = chosen[chosen % self.stride == 0]
        if final and count and (start + count - 1) % self.stride:
            chosen = np.append(chosen, start + count - 1)  # the last sample of a run is always kept
        at = slice(self.count, self.count + len(chosen))
        self.index[at] = chosen
        rows = chosen - start
        for key in ("x", "v", "u", "d_hat"):
            self.stored[key][at] = self.select(self.block[rows], key)
        self.stored["d"][at] = self.d[rows]
        if self.heading is not None:
            self.stored["heading"][at] = self.heading[rows]
        self.count += len(chosen)
        self.start += count

    def result(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.index[: self.count], {key: value[: self.count] for key, value in self.stored.items()}


class DivergenceGuard:
    """Finds the first sample whose tracking error is beyond ``limit`` or not finite."""

    def __init__(self, *, limit: float, t: np.ndarray, x_ref: np.ndarray) -> None:
        self.limit, self.t, self.x_ref = limit, t, x_ref

    def check(self, x: np.ndarray, first: int) -> tuple[int, Event] | None:
        """Check samples ``first, first + 1, ...`` with positions ``x`` (k, n, A).

        Returns
        -------
        (samples to keep, event) or None
            A finite error beyond the limit keeps that sample; a non-finite one does not.
        """
        return self.first_cut(x - self.x_ref[first : first + len(x), None, :], first)

    def first_cut(self, error: np.ndarray, first: int) -> tuple[int, Event] | None:
        """The first of samples ``first, first + 1, ...`` whose tracking errors ``error`` (k, ...) go wrong."""
        worst = np.max(np.abs(error.reshape(len(error), -1)), axis=1)
        bad = np.flatnonzero(~(worst <= self.limit))  # NaN compares False: caught too
        if bad.size == 0:
            return None
        at = first + int(bad[0])
        if np.isfinite(worst[bad[0]]):
            text = f"diverged: tracking error {worst[bad[0]]:.3g} m exceeds metrics.divergence_limit = {self.limit} m"
            return at + 1, Event(float(self.t[at]), EventKind.DIVERGED, text)
        return at, Event(float(self.t[at]), EventKind.DIVERGED, "diverged: non-finite position")


def run_loop(
    controller: Controller,
    plant: Plant,
    *,
    x0: np.ndarray,
    xi0: np.ndarray,
    modes: np.ndarray,
    mode_names: list[str],
    x_ref: np.ndarray,
    control_period: float,
    metrics: MetricsAccumulator,
    stride: int = 1,
    divergence_limit: float,
    events: list[Event] | None = None,
    progress: Callable[[int], None] | None = None,
    should_stop: Callable[[], str | None] | None = None,
    guard: DivergenceGuard | None = None,
) -> LoopOutput:
    """Run ``controller`` on ``plant`` for ``len(modes) - 1`` hold intervals.

    Every control sample goes through ``metrics``; the arrays keep every
    ``stride``-th sample (and the last one). Divergence and plant warnings
    are checked every 50 ms of simulated time; the run is cut at the first
    sample beyond ``divergence_limit`` or not finite.

    Parameters
    ----------
    x0 : ndarray, shape (n, A)
        Initial positions.
    xi0 : ndarray, shape (n, A, m)
        Exosystem states at t = 0.
    modes : ndarray of int, shape (K + 1,)
        Topology mode at each sample.
    x_ref : ndarray, shape (K + 1, A)
        Reference position at each sample.
    events : list of Event, optional
        Events to start with (e.g. that unproven gains were allowed).
    progress : callable, optional
        Called with the number of samples done after each block.
    should_stop : callable, optional
        Polled every 50 ms of simulated time; a signal name (e.g. "SIGINT")
        ends the run as ``interrupted`` after the samples already checked.
    guard : DivergenceGuard, optional
        Replaces the default guard (a sweep's packed teams: one reference per team).

    Returns
    -------
    LoopOutput
        Arrays up to the last valid sample; ``status`` says why it ended.
    """
    n, A = np.shape(x0)
    n_steps = len(modes) - 1
    t = np.arange(n_steps + 1) * control_period
    mode_list = [int(m) for m in modes]
    plant.reset(x0, xi0)
    controller.reset(plant.positions(), n_steps)
    has_heading = plant.headings() is not None
    buffer = SampleBuffer(controller, n_agents=n, n_axes=A, n_samples=n_steps + 1, stride=stride,
                          headings=has_heading, metrics=metrics, t=t, x_ref=x_ref)
    guard = guard if guard is not None else DivergenceGuard(limit=divergence_limit, t=t, x_ref=x_ref)
    check_every = max(1, int(round(CHECK_INTERVAL_S / control_period)))
    events = list(events or [])
    events.append(Event(0.0, EventKind.START, f"start in topology mode {mode_names[mode_list[0]]!r}"))
    status, interrupted_by = "ok", None
    checked = 0  # samples vouched for by the divergence and warning checks
    done = 0  # samples completely taken
    update, positions, disturbance, advance, headings = (
        controller.update, plant.positions, plant.disturbance, plant.advance, plant.headings
    )
    started = time.perf_counter()
    try:
        for k in range(n_steps + 1):
            j = k - buffer.start
            if k and mode_list[k] != mode_list[k - 1]:
                events.append(Event(float(t[k]), EventKind.SWITCH, f"switch to topology mode {mode_names[mode_list[k]]!r}"))
            buffer.block[j] = update(k, positions(), mode_list[k])
            buffer.d[j] = disturbance()
            if has_heading:
                buffer.heading[j] = headings()
            done = k + 1
            if done % check_every == 0 or k == n_steps or j == buffer.rows - 1:
                stop = should_stop() if should_stop is not None else None
                if stop:
                    raise Interrupted(stop)
                warning = plant.warning()
                if warning:
                    # A solver reset its state: keep only what the previous check vouched for.
                    status, done = "diverged", checked
                    events.append(Event(float(t[checked - 1]) if checked else 0.0, EventKind.DIVERGED, f"diverged: {warning}"))
                    break
                lo = checked - buffer.start
                cut = guard.check(buffer.select(buffer.block[lo : j + 1], "x"), checked)
                if cut is not None:
                    status, (done, event) = "diverged", cut
                    events.append(event)
                    break
                checked = done
            if k == n_steps:
                break
            if j == buffer.rows - 1:
                buffer.flush(buffer.rows)
                if progress is not None:
                    progress(done)
            advance(controller.u)
    except Interrupted as stop:
        status, interrupted_by = "interrupted", stop.signal_name
        events.append(Event(float(t[max(done - 1, 0)]), EventKind.INTERRUPTED, f"interrupted by {stop.signal_name}"))
    except Exception as error:  # noqa: BLE001 - keep what was simulated, report the cause
        status = "error"
        events.append(Event(float(t[max(done - 1, 0)]), EventKind.ERROR, f"error: {type(error).__name__}: {error}"))
    wall = time.perf_counter() - started
    if done > buffer.start:  # (a cut never reaches behind a flush: flushing follows a check)
        buffer.flush(done - buffer.start, final=True)
    if progress is not None:
        progress(done)
    index, arrays = buffer.result()
    return LoopOutput(index=index, arrays=arrays, metrics=metrics, status=status, events=events,
                      interrupted_by=interrupted_by, samples=done, wall_time_s=wall)
