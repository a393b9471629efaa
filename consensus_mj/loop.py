"""The one simulation loop: sample, control, hold, record.

It joins a plant (``ideal`` or ``mujoco``, same small interface) with the
sampled-data DOBC. The controller never sees the plant's disturbance; the
loop reads it only to record it.

Plant interface::

    reset(positions (n, A), xi0 (n, A, m)); positions() -> (n, A);
    disturbance() -> (n, A); advance(u (n, A)); warning() -> str | None;
    physics_steps_per_control: int; physics_steps: int; kind: str
    optional: headings() -> (n,) yaw [rad] or None
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .control import DOBCController
from .metrics import tracking_metrics
from .scenario import Setup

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


def run_loop(setup: Setup, plant, *, dobc: bool) -> RunResult:
    """Run ``setup`` on ``plant`` with the DOBC (or law (7) alone).

    Parameters
    ----------
    setup : Setup
        Realized scenario.
    plant : object
        Implements the plant interface of this module.
    dobc : bool
        Use the disturbance observer (law (26)); False gives law (7).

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
    x_ref = setup.reference.position(t)

    controller = DOBCController(
        graphs=setup.graphs,
        reference=setup.reference,
        exosystem=s.exosystem,
        K=s.K,
        gamma=s.gamma,
        control_period=h,
        observer=dobc and s.observer,
    )
    controller.reset(n, A)
    plant.reset(setup.initial_positions, s.xi0)

    rec = {key: np.zeros((T, n, A)) for key in ("x", "v", "u", "d", "d_hat")}
    headings = getattr(plant, "headings", None)
    heading = np.zeros((T, n)) if headings is not None and headings() is not None else None
    events: list[tuple[float, str]] = [(0.0, f"start in topology mode {setup.graphs[modes[0]].name!r}")]
    status = "ok"
    interrupted_by = None
    recorded = 0
    started = time.perf_counter()
    try:
        for k in range(T):
            x = plant.positions()
            if not np.all(np.isfinite(x)):
                status = "diverged"
                events.append((t[k], "diverged: non-finite position"))
                break
            if k > 0 and modes[k] != modes[k - 1]:
                events.append((t[k], f"switch to topology mode {setup.graphs[modes[k]].name!r}"))
            out = controller.update(t[k], x, int(modes[k]))
            rec["x"][k] = x
            rec["v"][k] = out.v
            rec["u"][k] = out.u
            rec["d"][k] = plant.disturbance()
            rec["d_hat"][k] = out.d_hat
            if heading is not None:
                heading[k] = headings()
            recorded = k + 1
            worst = float(np.max(np.abs(x - x_ref[k])))
            if worst > s.divergence_limit:
                status = "diverged"
                events.append((t[k], f"diverged: tracking error {worst:.3g} m exceeds metrics.divergence_limit = {s.divergence_limit} m"))
                break
            if k == n_steps:
                break
            plant.advance(out.u)
            warning = plant.warning()
            if warning:
                status = "diverged"
                events.append((t[k] + h, f"diverged: {warning}"))
                break
    except Interrupted as stop:
        status = "interrupted"
        interrupted_by = stop.signal_name
        events.append((t[recorded - 1] if recorded else 0.0, f"interrupted by {stop.signal_name}"))
    except Exception as error:  # noqa: BLE001 - keep what was simulated, report the cause
        status = "error"
        events.append((t[recorded - 1] if recorded else 0.0, f"error: {type(error).__name__}: {error}"))
    wall = time.perf_counter() - started

    result = RunResult(
        t=t[:recorded],
        x=rec["x"][:recorded],
        x_ref=x_ref[:recorded],
        v=rec["v"][:recorded],
        u=rec["u"][:recorded],
        d=rec["d"][:recorded],
        d_hat=rec["d_hat"][:recorded],
        mode=modes[:recorded],
        status=status,
        physics_steps=plant.physics_steps,
        control_steps=max(recorded - 1, 0),
        wall_time_s=wall,
        plant=plant.kind,
        dobc=dobc and s.observer,
        events=events,
        interrupted_by=interrupted_by,
        heading=None if heading is None else heading[:recorded],
    )
    result.metrics = tracking_metrics(
        t=result.t,
        x=result.x,
        x_ref=result.x_ref,
        d=result.d,
        d_hat=result.d_hat,
        transient=s.transient,
        tolerance=s.settling_tolerance,
        axes=s.axes,
    )
    return result
