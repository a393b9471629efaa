"""The one simulation loop: sample, control, hold, record; for a batch of teams (a single run is a batch of one).

It joins a :class:`~consensus_mj.plants.base.Plant` with a sampled-data
:class:`~consensus_mj.control.protocol.Controller`, both of batch shape
``(B, n, A)``. The controller never sees the plant's disturbance; the loop
reads it only to record it. The loop itself only sequences three small parts:
:class:`SampleBuffer` (full-rate samples of one block, then metrics and
decimated storage), :class:`DivergenceGuard` (the tracking-error and
finiteness check) and the plant's own warning check.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..control.protocol import Controller
from ..core.enums import EventKind, RunStatus
from ..core.errors import ConsensusError, Interrupted
from ..plants.base import Plant
from .bodies import BodyGuard
from .events import Event
from .metrics import MetricsAccumulator

__all__ = ["Interrupted", "LoopOutput", "SampleBuffer", "DivergenceGuard", "SaturationCounter", "run_loop", "BLOCK_SAMPLES"]

BLOCK_SAMPLES = 512  # samples buffered at full rate before metrics and decimation
CHECK_INTERVAL_S = 0.05  # divergence and solver warnings are checked this often
STORED = ("x", "v", "u", "d_hat", "d")


@dataclass
class LoopOutput:
    """What :func:`run_loop` returns: stored arrays, metrics and how the run ended."""

    index: np.ndarray  # (T,) control-sample index of each stored row
    arrays: dict[str, np.ndarray]  # "x", "v", "u", "d_hat", "d" (T, B, n, A); "heading" (T, B, n) if any
    metrics: MetricsAccumulator
    status: RunStatus
    events: list[Event]
    interrupted_by: str | None
    samples: int  # control samples completely taken
    wall_time_s: float
    saturation: "SaturationCounter | None" = None  # None: the plant reports no actuator limits
    bodies: "BodyGuard | None" = None  # formation, safety filter, clearance and contacts (None: the loop had no body guard)
    failure: Exception | None = None  # what ended a run of status ERROR (a UserCodeError: the user's law)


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

    def __init__(self, controller: Controller, *, n_samples: int, stride: int, headings: bool,
                 metrics: MetricsAccumulator, t: np.ndarray, x_ref: np.ndarray, bodies: BodyGuard | None = None) -> None:
        self.select, self.stride, self.metrics, self.t, self.x_ref = controller.select, stride, metrics, t, x_ref
        shape = tuple(controller.batch_shape)
        rows = min(BLOCK_SAMPLES, n_samples)
        self.block = np.zeros((rows,) + tuple(controller.output_shape))
        self.x = np.zeros((rows,) + shape)
        # What the law tracks (formation frame: y - delta(t_k)) and what the plant was given, when they differ.
        self.z = np.zeros((rows,) + shape) if bodies is not None and bodies.formation is not None else self.x
        self.applied = np.zeros((rows,) + shape) if bodies is not None else None
        self.nominal = np.zeros((rows,) + shape) if bodies is not None and bodies.filters else None
        self.d = np.zeros((rows,) + shape)
        self.heading = np.zeros((rows,) + shape[:2]) if headings else None
        capacity = (n_samples - 1) // stride + 2  # every stride-th sample, plus the last one
        self.stored = {key: np.zeros((capacity,) + shape) for key in STORED}
        if self.nominal is not None:
            self.stored["u_nominal"] = np.zeros((capacity,) + shape)
        if headings:
            self.stored["heading"] = np.zeros((capacity,) + shape[:2])
        self.index = np.zeros(capacity, dtype=np.int64)
        self.count = 0  # stored rows
        self.start = 0  # sample index of buffer row 0
        self.rows = rows

    def flush(self, count: int, *, final: bool = False) -> None:
        """Metrics over buffer rows ``[0, count)``, then store the kept ones and start a new block."""
        start = self.start
        span = slice(start, start + count)
        blocks = self.block[:count]
        commands = self.applied[:count] if self.applied is not None else self.select(blocks, "u")
        self.metrics.update(self.t[span], self.z[:count], self.x_ref[span], self.d[:count], self.select(blocks, "d_hat"),
                            commands)
        chosen = np.arange(start, start + count)
        chosen = chosen[chosen % self.stride == 0]
        if final and count and (start + count - 1) % self.stride:
            chosen = np.append(chosen, start + count - 1)  # the last sample of a run is always kept
        at = slice(self.count, self.count + len(chosen))
        self.index[at] = chosen
        rows = chosen - start
        for key in ("v", "u", "d_hat"):
            self.stored[key][at] = self.select(self.block[rows], key)
        if self.applied is not None:
            self.stored["u"][at] = self.applied[rows]
        if self.nominal is not None:
            self.stored["u_nominal"][at] = self.nominal[rows]
        self.stored["x"][at] = self.x[rows]
        self.stored["d"][at] = self.d[rows]
        if self.heading is not None:
            self.stored["heading"][at] = self.heading[rows]
        self.count += len(chosen)
        self.start += count

    def result(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.index[: self.count], {key: value[: self.count] for key, value in self.stored.items()}


class DivergenceGuard:
    """Finds the first sample at which any team's tracking error is beyond ``limit`` or not finite."""

    def __init__(self, *, limit: float, t: np.ndarray, x_ref: np.ndarray, envelope=None) -> None:
        self.limit, self.t, self.x_ref = limit, t, x_ref
        self.envelope = envelope if envelope is not None and envelope.active else None  # sim.envelope.TrackingEnvelope

    def check(self, x: np.ndarray, first: int, d: np.ndarray | None = None) -> tuple[int, Event] | None:
        """Check samples ``first, first + 1, ...`` with positions ``x`` (k, B, n, A).

        Returns
        -------
        (samples to keep, event) or None
            A finite error beyond the limit keeps that sample; a non-finite one does not.
        """
        error = x - self.x_ref[first : first + len(x), :, None, :]
        worst = np.max(np.abs(error.reshape(len(error), -1)), axis=1)
        bad = np.flatnonzero(~(worst <= self.limit))  # NaN compares False: caught too
        if bad.size == 0:
            return self.envelope.check(x, d, first) if self.envelope is not None and d is not None else None
        at = first + int(bad[0])
        if np.isfinite(worst[bad[0]]):
            text = f"diverged: tracking error {worst[bad[0]]:.3g} m exceeds metrics.divergence_limit = {self.limit} m"
            return at + 1, Event(float(self.t[at]), EventKind.DIVERGED, text)
        return at, Event(float(self.t[at]), EventKind.DIVERGED, "diverged: non-finite position")


class SaturationCounter:
    """Per team and per actuator limit: the control periods in which a robot began a hold at the limit.

    Fed by the plant's ``actuator_saturation(u)`` before every hold: None when
    no robot is at a limit, else a tuple of (B, n) masks or None, one per
    ``actuator_limits()``.
    """

    def __init__(self, limits: tuple[str, ...], teams: int) -> None:
        self.limits = limits
        shape = (len(limits), teams)
        self.periods = np.zeros(shape, dtype=np.int64)
        self.any_periods = np.zeros(teams, dtype=np.int64)
        self.first = np.full(shape, -1, dtype=np.int64)  # control step index, -1: never
        self.last = np.full(shape, -1, dtype=np.int64)
        self.max_agents = np.zeros(shape, dtype=np.int64)
        self.hit_steps: list[int] = []  # holds in which some robot of some team was at a limit
        self.hit_robots: list[np.ndarray] = []  # (limits, B) robots at each limit in that hold

    def add(self, k: int, masks: tuple[np.ndarray | None, ...]) -> None:
        """Hold ``k``: the masks (B, n) of robots at each limit (None: none)."""
        hit_any = None
        for j, mask in enumerate(masks):
            if mask is None:
                continue
            if hit_any is None:
                self.hit_steps.append(k)
                self.hit_robots.append(np.zeros(self.periods.shape, dtype=np.int64))
            self.hit_robots[-1][j] = mask.sum(axis=1)
            teams = mask.any(axis=1)
            self.periods[j] += teams
            self.first[j] = np.where(teams & (self.first[j] < 0), k, self.first[j])
            self.last[j] = np.where(teams, k, self.last[j])
            np.maximum(self.max_agents[j], mask.sum(axis=1), out=self.max_agents[j])
            hit_any = teams if hit_any is None else hit_any | teams
        if hit_any is not None:
            self.any_periods += hit_any


@dataclass(frozen=True)
class Schedule:
    """What the loop needs of the run's timing: the mode at each sample and its names."""

    modes: np.ndarray  # (K + 1,)
    names: tuple[str, ...]
    control_period: float


def run_loop(controller: Controller, plant: Plant, *, schedule: Schedule, x_ref: np.ndarray, metrics: MetricsAccumulator,
             stride: int = 1, divergence_limit: float, events: list[Event] | None = None, envelope=None,
             progress: Callable[[int], None] | None = None, should_stop: Callable[[], str | None] | None = None,
             bodies: BodyGuard | None = None) -> LoopOutput:
    """Run ``controller`` on ``plant`` for ``len(schedule.modes) - 1`` hold intervals.

    Every control sample goes through ``metrics``; the arrays keep every
    ``stride``-th sample (and the last one). Divergence and plant warnings
    are checked every 50 ms of simulated time; the run is cut at the first
    sample beyond ``divergence_limit`` or not finite.

    Parameters
    ----------
    x_ref : ndarray, shape (K + 1, B, A)
        Each team's reference position at each sample.
    events : list of Event, optional
        Events to start with.
    envelope : TrackingEnvelope, optional
        Also cut a team beyond its certificate's envelope (:mod:`consensus_mj.sim.envelope`).
    progress : callable, optional
        Called with the number of samples done after each block.
    should_stop : callable, optional
        Polled every 50 ms of simulated time; a signal name (e.g. "SIGINT")
        ends the run as ``interrupted`` after the samples already checked.
    bodies : BodyGuard, optional
        The formation frame, the safety filter and the clearance and contact
        record (:mod:`consensus_mj.sim.bodies`); the metrics and the
        divergence check then see what the law tracks (the formation frame).

    Returns
    -------
    LoopOutput
        Arrays up to the last valid sample; ``status`` says why it ended.
    """
    modes = [int(m) for m in schedule.modes]
    n_steps = len(modes) - 1
    h = schedule.control_period
    t = np.arange(n_steps + 1) * h
    plant.reset()
    if bodies is not None:
        bodies.reset()
    controller.reset(bodies.law_positions(0, plant.positions()) if bodies is not None else plant.positions())
    has_heading = plant.headings() is not None
    buffer = SampleBuffer(controller, n_samples=n_steps + 1, stride=stride, headings=has_heading, metrics=metrics, t=t,
                          x_ref=x_ref, bodies=bodies)
    guard = DivergenceGuard(limit=divergence_limit, t=t, x_ref=x_ref, envelope=envelope)
    events = list(events or [])
    events.append(Event(0.0, EventKind.START, f"start in topology mode {schedule.names[modes[0]]!r}"))
    limits = getattr(plant, "actuator_limits", None)
    saturation = SaturationCounter(limits(), plant.batch_shape[0]) if limits is not None else None
    state = _LoopState(check_every=max(1, int(round(CHECK_INTERVAL_S / h))), saturation=saturation)
    started = time.perf_counter()
    try:
        _steps(controller, plant, buffer, guard, state, modes, schedule.names, t, events, progress, should_stop, bodies)
    except Interrupted as stop:
        state.status, state.interrupted_by = RunStatus.INTERRUPTED, stop.signal_name
        events.append(Event(float(t[max(state.done - 1, 0)]), EventKind.INTERRUPTED, f"interrupted by {stop.signal_name}"))
    except Exception as error:  # noqa: BLE001 - keep what was simulated, report the cause
        state.status, state.failure = RunStatus.ERROR, error
        what = str(error) if isinstance(error, ConsensusError) else f"{type(error).__name__}: {error}"
        events.append(Event(float(t[state.sample]), EventKind.ERROR, f"error: {what}"))  # the sample it failed at
    wall = time.perf_counter() - started
    if state.done > buffer.start:  # (a cut never reaches behind a flush: flushing follows a check)
        buffer.flush(state.done - buffer.start, final=True)
    if progress is not None:
        progress(state.done)
    index, arrays = buffer.result()
    return LoopOutput(index=index, arrays=arrays, metrics=metrics, status=state.status, events=events,
                      interrupted_by=state.interrupted_by, samples=state.done, wall_time_s=wall, saturation=saturation,
                      bodies=bodies, failure=state.failure)


@dataclass
class _LoopState:
    check_every: int
    status: RunStatus = RunStatus.OK
    interrupted_by: str | None = None
    checked: int = 0  # samples vouched for by the divergence and warning checks
    done: int = 0  # samples completely taken
    sample: int = 0  # the sample being taken
    failure: Exception | None = None
    saturation: SaturationCounter | None = None


def _steps(controller, plant, buffer: SampleBuffer, guard: DivergenceGuard, state: _LoopState, modes: list[int],
           names: tuple[str, ...], t: np.ndarray, events: list[Event], progress, should_stop,
           bodies: BodyGuard | None = None) -> None:
    """The loop proper (see :func:`run_loop`); ends by returning or raising Interrupted."""
    n_steps = len(modes) - 1
    update, positions, disturbance, advance, headings = (
        controller.update, plant.positions, plant.disturbance, plant.advance, plant.headings)
    heading = buffer.heading
    saturation = state.saturation
    report = getattr(plant, "body_report", None)
    u = None
    for k in range(n_steps + 1):
        state.sample, j = k, k - buffer.start
        if k and modes[k] != modes[k - 1]:
            events.append(Event(float(t[k]), EventKind.SWITCH, f"switch to topology mode {names[modes[k]]!r}"))
        y = positions()
        buffer.x[j] = y
        if bodies is None:
            buffer.block[j] = update(k, y, modes[k])
        else:
            if k:  # the hold that ended here
                bodies.observe(k, y, report() if report is not None else None)
            z = buffer.z[j] = bodies.law_positions(k, y)
            buffer.block[j] = update(k, z, modes[k])
            u = _body_command(bodies, buffer, k, j, y, z, controller, last=k == n_steps)
        buffer.d[j] = disturbance()
        if heading is not None:
            heading[j] = headings()
        state.done = k + 1
        if state.done % state.check_every == 0 or k == n_steps or j == buffer.rows - 1:
            if _check(plant, buffer, guard, state, t, events, j, should_stop):
                return
        if k == n_steps:
            return
        if j == buffer.rows - 1:
            buffer.flush(buffer.rows)
            if progress is not None:
                progress(state.done)
        command = controller.u if u is None else u
        if saturation is not None:
            masks = plant.actuator_saturation(command)  # the real actuator state, before the hold
            if masks is not None:
                saturation.add(k, masks)
        advance(command)


def _body_command(bodies: BodyGuard, buffer: SampleBuffer, k: int, j: int, y, z, controller, *, last: bool) -> np.ndarray:
    """The command the plant gets from sample ``k`` (feedforward, filter), kept in the buffer; none is filtered at the end.

    A law that measures what it applied (``CompiledLaw.applied_input``) is told how the filter changed its command.
    """
    law_u = controller.u
    if last:
        applied = nominal = bodies.nominal(k, law_u)
    else:
        nominal, applied = bodies.command(k, y, law_u, z)
        told = bodies.applied_input
        if told is not None and applied is not nominal:
            change = applied - nominal
            if change.any():
                controller.state = controller.state + change[..., None] * told
    assert buffer.applied is not None
    buffer.applied[j] = applied
    if buffer.nominal is not None:
        buffer.nominal[j] = nominal
    return buffer.applied[j]


def _check(plant, buffer: SampleBuffer, guard: DivergenceGuard, state: _LoopState, t, events, j: int, should_stop) -> bool:
    """Signals, solver warnings and divergence since the last check; True when the run must end."""
    stop = should_stop() if should_stop is not None else None
    if stop:
        raise Interrupted(stop)
    warning = plant.warning()
    if warning:
        # A solver reset its state: keep only what the previous check vouched for.
        state.status, state.done = RunStatus.DIVERGED, state.checked
        events.append(Event(float(t[state.checked - 1]) if state.checked else 0.0, EventKind.DIVERGED, f"diverged: {warning}"))
        return True
    lo = state.checked - buffer.start
    cut = guard.check(buffer.z[lo : j + 1], state.checked, buffer.d[lo : j + 1])  # what the law tracks (formation frame)
    if cut is not None:
        state.status, (state.done, event) = RunStatus.DIVERGED, cut
        events.append(event)
        return True
    state.checked = state.done
    return False
