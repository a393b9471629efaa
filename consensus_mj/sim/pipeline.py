"""The run pipeline every entry point uses: load -> realize -> prove -> gate -> plant -> loop -> metrics.

``run``, ``compare`` and ``check`` on the command line, the Python API
(:func:`simulate`), the benchmarks and the sweeps all go through
:func:`prepare` and :func:`execute`; the output stage (files, recording)
is :mod:`consensus_mj.io.rundir` on top of it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..control.dobc import make_controller, reference_samples
from ..plants.base import Plant
from ..spec.scenario import PLANT_KINDS, Scenario, ScenarioError, load_scenario
from ..spec.setup import Setup, physics_substeps, realize
from .eigenstore import ensure_eigenvalues
from .events import Event, EventKind
from .metrics import MetricsAccumulator
from .proof import Proof, gate, prove
from .results import CompareMetrics, RunMetrics, RunResult, dobc_improvement

log = logging.getLogger(__name__)

__all__ = ["Prepared", "prepare", "prepare_setup", "controller_parameters", "apply_overrides", "make_plant", "execute", "simulate", "compare"]


@dataclass(frozen=True)
class Prepared:
    """A scenario ready to run: realized, proven (or allowed unproven), plant chosen.

    Attributes
    ----------
    scenario : Scenario
        With overrides applied.
    setup : Setup
    proof : Proof
        Computed once; reused by the gate, ``analyze``, the summary and the recording.
    plant : {"ideal", "mujoco"}
    allow_unproven : bool
    overrides : dict
        The overrides given (for provenance), None values left out.
    """

    scenario: Scenario
    setup: Setup
    proof: Proof
    plant: str
    allow_unproven: bool = False
    overrides: dict = field(default_factory=dict)


def apply_overrides(scenario: Scenario, *, seed: int | None = None, duration: float | None = None) -> Scenario:
    """``scenario`` with ``seed`` and ``duration`` replaced (None leaves a field).

    Raises
    ------
    ScenarioError
        One line naming the flag and what was expected.
    """
    changes: dict[str, Any] = {}
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0 or seed >= 2**63:
            raise ScenarioError(f"--seed: expected an integer in [0, 2^63), got {seed!r}")
        changes["seed"] = int(seed)
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, (int, float, np.floating)) or not math.isfinite(duration) or not duration > 0:
            raise ScenarioError(f"--duration: expected a finite number > 0, got {duration!r}")
        changes["duration"] = float(duration)
    return scenario.replace(**changes) if changes else scenario


def prepare(
    scenario: Scenario | str | Path,
    *,
    plant: str | None = None,
    seed: int | None = None,
    duration: float | None = None,
    allow_unproven: bool = False,
    full_proof: bool = False,
) -> Prepared:
    """Load (a path or bundled name), apply overrides, realize, prove and gate.

    ``full_proof`` also computes what only informs (``consensus-mj analyze``):
    see :func:`~consensus_mj.sim.proof.prove`.

    Raises
    ------
    ScenarioError
        Bad input or unproven gains (unless ``allow_unproven``): one line.
    """
    started = time.perf_counter()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = apply_overrides(scenario, seed=seed, duration=duration)
    kind = plant or scenario.plant.kind
    if kind not in PLANT_KINDS:
        raise ScenarioError(f"--plant: expected one of {', '.join(PLANT_KINDS)}, got {kind!r}")
    if kind == "mujoco":
        physics_substeps(scenario)
    setup = realize(scenario)
    loaded = time.perf_counter()
    ensure_eigenvalues(setup.graphs)
    proof = prove(setup, plant=kind, full=full_proof)
    log.debug("load and realize %.3f s, proof %.3f s: %s", loaded - started, time.perf_counter() - loaded, proof.verdict)
    gate(proof, allow_unproven=allow_unproven)
    overrides = {k: v for k, v in (("plant", plant), ("seed", seed), ("duration", duration)) if v is not None}
    return Prepared(scenario=scenario, setup=setup, proof=proof, plant=kind, allow_unproven=allow_unproven, overrides=overrides)


def controller_parameters(setup: Setup, *, dobc: bool = True) -> dict:
    """Keyword arguments of the controllers (:func:`~consensus_mj.control.dobc.make_controller`) for a set-up.

    ``dobc=False`` turns the observer off (law (7)); it is on only if the scenario has it on.
    """
    s = setup.scenario
    return dict(graphs=setup.graphs, reference=setup.reference, exosystem=s.exosystem, K=s.K, gamma=s.gamma,
                control_period=s.control_period, observer=dobc and s.observer, intersample=s.intersample)


def prepare_setup(setup: Setup, *, plant: str = "ideal", allow_unproven: bool = False) -> Prepared:
    """A :class:`Prepared` from an already realized set-up (tests, sweeps), proven and gated."""
    if plant == "mujoco":
        physics_substeps(setup.scenario)
    ensure_eigenvalues(setup.graphs)
    proof = prove(setup, plant=plant, full=False)
    gate(proof, allow_unproven=allow_unproven)
    return Prepared(scenario=setup.scenario, setup=setup, proof=proof, plant=plant, allow_unproven=allow_unproven)


def make_plant(setup: Setup, kind: str) -> Plant:
    """Build the plant ``kind`` ("ideal" or "mujoco") for a realized scenario."""
    s = setup.scenario
    started = time.perf_counter()
    if kind == "ideal":
        from ..plants.ideal import IdealPlant

        plant = IdealPlant(s.exosystem, s.control_period)
    elif kind == "mujoco":
        from ..plants.mujoco import MujocoPlant  # the only module that imports mujoco

        plant = MujocoPlant(setup)
    else:
        raise ValueError(f"plant must be one of {', '.join(PLANT_KINDS)}, got {kind!r}")
    log.debug("%s plant built in %.3f s", kind, time.perf_counter() - started)
    return plant


def execute(
    prepared: Prepared,
    *,
    dobc: bool = True,
    plant: Plant | None = None,
    readable_controller: bool = False,
    progress: Callable[[int], None] | None = None,
    should_stop: Callable[[], str | None] | None = None,
) -> RunResult:
    """Run a prepared scenario once.

    Parameters
    ----------
    dobc : bool
        Use the observer (law (26)) if the scenario has it on; False runs law (7).
    plant : Plant, optional
        A plant built by :func:`make_plant` (e.g. to keep its model); default a new one.
    readable_controller : bool
        Run the reference :class:`~consensus_mj.control.dobc.DOBCController`
        instead of the compiled maps (same numbers to 1e-12, slower).
    progress : callable, optional
        Called with the number of control samples done.
    should_stop : callable, optional
        Polled by the loop; a signal name stops the run as ``interrupted``.

    Returns
    -------
    RunResult
        Arrays at the stored samples and :class:`RunMetrics`.
    """
    setup, s = prepared.setup, prepared.scenario
    plant = plant if plant is not None else make_plant(setup, prepared.plant)
    observer = dobc and s.observer
    controller = make_controller(readable=readable_controller, **controller_parameters(setup, dobc=dobc))
    n_steps = s.n_control_steps()
    x_ref, _ = reference_samples(setup.reference, s.control_period, n_steps)
    modes = setup.modes()
    events = [] if prepared.proof.proven else [
        Event(0.0, EventKind.UNPROVEN, f"refused without --allow-unproven: {prepared.proof.verdict}")
    ]
    accumulator = MetricsAccumulator(s.n_agents, s.n_axes, transient=s.transient, tolerance=s.settling_tolerance, axes=s.axes)
    out = execute_loop(controller, plant, setup=setup, x_ref=x_ref, modes=modes, metrics=accumulator, events=events, progress=progress, should_stop=should_stop)
    t = out.index * s.control_period
    log.debug("loop %.3f s, status %s", out.wall_time_s, out.status)
    tracking, disturbance = accumulator.result()
    simulated = float(t[-1]) if len(t) else 0.0
    metrics = RunMetrics(
        scenario=s.name,
        source=s.source,
        plant=plant.kind,
        dobc=observer,
        seed=s.seed,
        duration=s.duration,
        simulated_time=simulated,
        status=out.status,
        transient_s=s.transient,
        agents=s.n_agents,
        axes=list(s.axes),
        gamma=s.gamma,
        K=[float(k) for k in s.K],
        control_period=s.control_period,
        physics_timestep=s.plant.timestep if plant.kind == "mujoco" else None,
        tracking=tracking,
        disturbance=disturbance,
        wall_time_s=out.wall_time_s,
        real_time_factor=simulated / out.wall_time_s if out.wall_time_s > 0 and simulated > 0 else None,
        physics_steps=plant.physics_steps,
        control_steps=max(out.samples - 1, 0),
        events=out.events,
    )
    return RunResult(
        t=t,
        x=out.arrays["x"],
        x_ref=x_ref[out.index],
        v=out.arrays["v"],
        u=out.arrays["u"],
        d=out.arrays["d"],
        d_hat=out.arrays["d_hat"],
        mode=modes[out.index],
        status=out.status,
        metrics=metrics,
        interrupted_by=out.interrupted_by,
        heading=out.arrays.get("heading"),
        events=out.events,
    )


def execute_loop(controller, plant, *, setup: Setup, x_ref, modes, metrics, events, progress, should_stop=None):
    """:func:`~consensus_mj.sim.loop.run_loop` with the set-up's arrays."""
    from .loop import run_loop

    s = setup.scenario
    return run_loop(
        controller,
        plant,
        x0=setup.initial_positions,
        xi0=s.xi0,
        modes=modes,
        mode_names=[g.name for g in setup.graphs],
        x_ref=x_ref,
        control_period=s.control_period,
        metrics=metrics,
        stride=s.record_stride,
        divergence_limit=s.divergence_limit,
        events=events,
        progress=progress,
        should_stop=should_stop,
    )


def simulate(
    scenario: Scenario | str | Path,
    plant: str | None = None,
    *,
    allow_unproven: bool = False,
    seed: int | None = None,
    duration: float | None = None,
    dobc: bool = True,
    readable_controller: bool = False,
) -> RunResult:
    """Run a scenario and return its arrays and metrics (the Python API).

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario, a path, or a bundled scenario's name.
    plant : {"ideal", "mujoco"} or None
        None uses the scenario's ``plant.kind``.
    allow_unproven : bool
        Run gains outside the proven region.
    seed, duration : optional overrides
    dobc : bool
        False runs law (7) without the observer.

    Returns
    -------
    RunResult
        ``t (T,)``, ``x, v, u, d, d_hat (T, n, A)``, ``x_ref (T, A)``,
        ``mode (T,)``, ``status`` and ``metrics`` (:class:`RunMetrics`).
    """
    prepared = prepare(scenario, plant=plant, seed=seed, duration=duration, allow_unproven=allow_unproven)
    return execute(prepared, dobc=dobc, readable_controller=readable_controller)


def require_observer(prepared: Prepared) -> None:
    """A comparison needs the observer on (it runs with and without it); else a one-line ScenarioError."""
    if not prepared.scenario.observer:
        raise ScenarioError(
            f"{prepared.scenario.source}: observer.enabled: compare needs the observer on (it runs with and without it)"
        )


def compare(
    prepared: Prepared,
    *,
    plant: Plant | None = None,
    progress: Callable[[str, int], None] | None = None,
    should_stop: Callable[[], str | None] | None = None,
) -> tuple[dict[str, RunResult], CompareMetrics]:
    """Run with the observer and without it from the same set-up (initial conditions, graphs, wind).

    Returns
    -------
    results : dict
        ``"dobc"`` and (unless the first run was interrupted) ``"open"``.
    metrics : CompareMetrics
    """
    require_observer(prepared)
    results: dict[str, RunResult] = {}
    plant = plant if plant is not None else make_plant(prepared.setup, prepared.plant)  # reset by each run
    for label, dobc in (("dobc", True), ("open", False)):
        results[label] = execute(
            prepared,
            dobc=dobc,
            plant=plant,
            progress=None if progress is None else (lambda done, label=label: progress(label, done)),
            should_stop=should_stop,
        )
        if results[label].status == "interrupted":
            break
    runs = {label: result.metrics for label, result in results.items()}
    improvement = dobc_improvement(runs["dobc"], runs["open"]) if len(runs) == 2 else None
    s = prepared.scenario
    return results, CompareMetrics(scenario=s.name, plant=prepared.plant, seed=s.seed, runs=runs, dobc_improvement=improvement)
