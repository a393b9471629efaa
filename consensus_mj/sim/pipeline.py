"""The run pipeline every entry point uses: load -> override -> realize -> compile -> certify -> gate -> plant -> loop -> metrics.

``run``, ``compare``, ``check`` and ``sweep`` on the command line, the Python
API, the benchmarks all go through :func:`prepare` and :func:`execute_batch`
(a single run is a batch of one: one execute path, one loop, one metrics
path). The output stage (files, recording) is :mod:`consensus_mj.io` on top.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..control.compiled import DENSE_MAX_AGENTS, DenseController, StructuredController
from ..control.network import NetworkController
from ..control.protocol import Controller
from ..control.readable import ReadableDOBC
from ..core.enums import EventKind, LawKind, PlantKind, RunStatus
from ..core.errors import UserCodeError
from ..core.memo import IdentityMemo
from ..model.certificate import Certificate
from ..model.certify import TRANSIENT_WARNING_RATIO
from ..model.closedloop import CompiledLoop
from ..model.formation import Formation
from ..plants.base import Plant, Teams
from ..spec.scenario import ScenarioError, load_scenario
from ..spec.schema import Scenario
from ..spec.checks import footprint
from ..spec.setup import Setup, realize
from .envelope import TrackingEnvelope, envelope_terms
from .events import Event
from .bodies import BodyGuard
from .bodymetrics import body_results
from .loop import Schedule, run_loop
from .metrics import MetricsAccumulator, settling_warning
from .proof import compile_loop, gate, law_kind, prove, verdict_text
from .results import (CompareMetrics, LimitHits, LimitSaturation, LinkCounts, NetworkMetrics, RunMetrics, RunResult,
                      SaturationMetrics, dobc_improvement)
from .usercode import check_user_law, user_controller

log = logging.getLogger(__name__)

__all__ = ["Prepared", "prepare", "prepare_setup", "apply_overrides", "make_plant", "make_controller", "execute",
           "execute_batch", "compare", "require_observer", "batch_key", "API_LABELS", "FLAG_LABELS"]

# What the user typed for each overridable key, by entry point (errors name it).
API_LABELS = {"plant.kind": "keyword plant", "seed": "keyword seed", "duration": "keyword duration"}
FLAG_LABELS = {"plant.kind": "--plant", "seed": "--seed", "duration": "--duration"}


@dataclass(frozen=True)
class Prepared:
    """A run ready to execute: realized, its loop compiled and certified (or allowed unproven), the plant chosen.

    Attributes
    ----------
    scenario : Scenario
        With overrides applied.
    setup : Setup
    loop : CompiledLoop
        The law the controller executes and the gate certified.
    certificate : Certificate
        Of ``loop``; reused by ``analyze``, the summary and the recording.
    allow_unproven : bool
    overrides : dict
        The overrides given (for provenance).
    """

    scenario: Scenario
    setup: Setup
    loop: CompiledLoop
    certificate: Certificate
    allow_unproven: bool = False
    overrides: dict = field(default_factory=dict)

    @property
    def plant(self) -> PlantKind:
        return self.scenario.plant.kind

    @property
    def law(self) -> LawKind:
        return self.loop.spec.kind


def apply_overrides(scenario: Scenario, *, plant: str | None = None, seed: int | None = None, duration: float | None = None,
                    labels: dict[str, str] | None = None) -> Scenario:
    """``scenario`` with ``plant.kind``, ``seed`` and ``duration`` replaced (None leaves a key), validated like a file.

    A changed ``duration`` keeps a ``transient`` given in the file at the same fraction of the run.

    Raises
    ------
    ScenarioError
        One line naming what the user typed (``labels``: the flag or keyword of each key).
    """
    labels = {**API_LABELS, **(labels or {})}
    values: dict[str, Any] = {k: v for k, v in (("plant.kind", plant), ("seed", seed), ("duration", duration)) if v is not None}
    if not values:
        return scenario
    if "duration" in values and "transient" in scenario.data and isinstance(duration, (int, float)) \
            and not isinstance(duration, bool) and duration > 0:
        assert scenario.transient is not None  # settled by spec.checks.settle
        values["transient"] = scenario.transient * float(duration) / scenario.duration
        labels = {**labels, "transient": labels["duration"]}
    return scenario.with_values(values, labels={k: labels[k] for k in values})


def prepare(scenario: Scenario | str | Path, *, plant: str | None = None, seed: int | None = None,
            duration: float | None = None, dobc: bool = True, allow_unproven: bool = False, full_proof: bool = False,
            network_scan: bool = False, labels: dict[str, str] | None = None) -> Prepared:
    """Load (a path or bundled name), apply overrides, realize, compile the law the run executes, certify it and gate it.

    ``dobc=False`` runs law (7) (the observer off), gated on its own
    certificate. ``full_proof`` also computes what only informs
    (``consensus-mj analyze``); ``network_scan`` the delay margin and the
    critical loss rate over their whole ranges (``analyze --network``).

    Raises
    ------
    ScenarioError
        Bad input, or a law the gate refuses (unless ``allow_unproven``): one line.
    """
    started = time.perf_counter()
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scenario = apply_overrides(scenario, plant=plant, seed=seed, duration=duration, labels=labels)
    setup = realize(scenario)
    log.info("load and realize %.2f s", time.perf_counter() - started)
    started = time.perf_counter()
    prepared = prepare_setup(setup, law=law_kind(scenario, dobc=dobc), allow_unproven=allow_unproven, full=full_proof,
                             network_scan=network_scan)
    log.info("proof %.2f s", time.perf_counter() - started)
    overrides = {k: v for k, v in (("plant", plant), ("seed", seed), ("duration", duration)) if v is not None}
    if not dobc:
        overrides["dobc"] = False
    return Prepared(scenario=prepared.scenario, setup=setup, loop=prepared.loop, certificate=prepared.certificate,
                    allow_unproven=allow_unproven, overrides=overrides)


def prepare_setup(setup: Setup, *, law: LawKind, allow_unproven: bool = False, full: bool = False,
                  network_scan: bool = False) -> Prepared:
    """A :class:`Prepared` from a realized set-up: compile ``law`` on the scenario's plant, certify, gate."""
    started = time.perf_counter()
    s = setup.scenario
    loop = compile_loop(setup, plant=s.plant.kind, law=law)
    if law == LawKind.PYTHON and loop.spec.declares_map:
        try:
            loop.law  # the user's linear_map, called (and checked) once here
        except UserCodeError as error:
            raise UserCodeError(f"{s.source}: {error}") from None
    certificate = prove(setup, loop, full=full, network_scan=network_scan)
    if log.isEnabledFor(logging.DEBUG):  # the verdict's text is not free: a sweep proves thousands of points
        log.debug("proof %.3f s: %s", time.perf_counter() - started, verdict_text(certificate))
    gate(certificate, s, allow_unproven=allow_unproven)
    if law == LawKind.PYTHON:  # user code: run through its guard before any work (a signal raises here)
        _CHECKED.get((loop, setup.reference), None,
                     lambda: check_user_law([loop], [setup.reference], source=s.source, axes=len(s.axes)))
    return Prepared(scenario=s, setup=setup, loop=loop, certificate=certificate, allow_unproven=allow_unproven)


def require_observer(prepared: Prepared) -> None:
    """A comparison needs the observer on (it runs with and without it); else a one-line ScenarioError."""
    if not prepared.scenario.observer.enabled:
        s = prepared.scenario
        raise ScenarioError(f"{s.source}: observer.enabled: compare needs the observer on (it runs with and without it)",
                            where=s.source, key="observer.enabled")


# ------------------------------------------------------------------ batches --


# The two costly parts of a batch key, by the identity of the (frozen) objects they describe:
# a sweep's points share their plant table and their mode sequence.
_PLANT_KEYS: IdentityMemo[tuple] = IdentityMemo()
_CHECKED: IdentityMemo[None] = IdentityMemo()  # user laws checked, by (loop, reference)
_MODE_DIGESTS: IdentityMemo[bytes] = IdentityMemo()


def _modes_digest(modes: np.ndarray) -> bytes:
    def make() -> bytes:
        return hashlib.blake2b(np.ascontiguousarray(modes, dtype=np.int64).tobytes(), digest_size=32).digest()

    if isinstance(modes, np.ndarray) and not modes.flags.writeable:  # shared and read-only (Setup.modes)
        return _MODE_DIGESTS.get((modes,), None, make)
    return make()


def batch_key(prepared: Prepared) -> tuple:
    """What runs must share to be one batch: one plant model (every plant key), timing, wind model, schedule, law sizes.

    The mode sequence enters as its digest (blake2b-256).
    """
    s = prepared.scenario
    plant = _PLANT_KEYS.get((s.plant,), None, lambda: tuple(sorted((k, str(v)) for k, v in s.plant.model_dump().items())))
    d = s.disturbance
    assert d.C is not None  # settled by spec.checks.settle
    spec, network = prepared.loop.spec, prepared.loop.network
    sizes = (prepared.loop.law.q, prepared.loop.law.exogenous) if spec.kind != LawKind.PYTHON else ("python", spec.user_name)
    return (plant, s.agents, tuple(s.axes), s.controller.control_period, s.duration, d.W.tobytes(), d.W.shape,
            d.C.tobytes(), _modes_digest(prepared.loop.modes), len(prepared.setup.graphs),
            s.metrics.divergence_limit, s.record_stride, repr([c.model_dump() for c in d.extra]),
            network.active, network.delay, s.formation.offsets is not None, repr(s.safety.model_dump())) + sizes


def _xi0(scenario: Scenario) -> np.ndarray:
    """The initial exosystem states (agents, axes, m), as spec.checks.settle resolves them."""
    xi0 = scenario.disturbance.xi0
    assert isinstance(xi0, np.ndarray)
    return xi0


def _teams(batch: Sequence[Prepared]) -> Teams:
    s = batch[0].scenario
    assert s.disturbance.C is not None  # settled by spec.checks.settle
    duration = s.duration
    leader = batch[0].setup.reference.position(np.linspace(0.0, duration, 200))
    return Teams(config=s.plant, axes=tuple(s.axes), control_period=float(s.controller.control_period),
                 substeps=s.physics_substeps, W=s.disturbance.W, C=s.disturbance.C,
                 positions=np.stack([p.setup.initial_positions for p in batch]),
                 xi0=np.stack([_xi0(p.scenario) for p in batch]), leader_path=leader, source=s.source,
                 winds=tuple(p.setup.winds for p in batch))


def make_plant(batch: Prepared | Sequence[Prepared]) -> Plant:
    """Build the plant of a batch (the scenario's ``plant.kind``), every team side by side."""
    batch = [batch] if isinstance(batch, Prepared) else list(batch)
    started = time.perf_counter()
    teams = _teams(batch)
    kind = batch[0].plant
    if kind == PlantKind.IDEAL:
        from ..plants.ideal import IdealPlant

        plant: Plant = IdealPlant(teams)
    else:
        from ..plants.mujoco import MujocoPlant  # the only module that imports mujoco

        plant = MujocoPlant(teams)
    log.debug("%s plant of %d team(s) built in %.3f s", kind.value, len(batch), time.perf_counter() - started)
    return plant


def make_controller(batch: Sequence[Prepared], *, readable: bool = False,
                    should_stop: Callable[[], str | None] | None = None) -> Controller:
    """The fastest exact implementation of the batch's compiled laws (``readable``: the equation-by-equation one).

    A user's law (``"python"``) runs guarded (:mod:`consensus_mj.sim.usercode`; ``should_stop`` polled before each call).
    """
    loops = [p.loop for p in batch]
    references = [p.setup.reference for p in batch]
    if loops[0].spec.kind == LawKind.PYTHON:
        s = batch[0].scenario
        return user_controller(loops, references, source=s.source, axes=len(s.axes), should_stop=should_stop)
    if any(loop.network.active for loop in loops):  # the delivered consensus term is an explicit input
        if readable:
            raise ValueError("the readable controller runs without network impairments")
        return NetworkController(loops, references, [p.setup.impairment_seed for p in batch])
    if readable:
        return ReadableDOBC(loops, references)
    if loops[0].n_agents <= DENSE_MAX_AGENTS:
        return DenseController(loops, references)
    return StructuredController(loops, references)


def _start_events(prepared: Prepared) -> list[Event]:
    events = []
    c = prepared.certificate
    if not c.proven:
        events.append(Event(0.0, EventKind.UNPROVEN, f"refused without --allow-unproven: {verdict_text(c)}"))
    sd = c.sampled
    peak, initial = sd.predicted_peak_error, sd.initial_error
    floor = prepared.scenario.metrics.settling_tolerance
    if peak is not None and initial is not None and peak > TRANSIENT_WARNING_RATIO * max(initial, floor):
        how = "predicted" if sd.prediction_exact else "bounded by the certified gains at"
        events.append(Event(0.0, EventKind.WARNING,
                            f"warning: large transient: this run's peak tracking error is {how} {peak:.3g} m, more than "
                            f"{TRANSIENT_WARNING_RATIO:g} times its initial {initial:.3g} m (consensus-mj analyze: transient)"))
    return events


def execute_batch(batch: Sequence[Prepared], *, plant: Plant | None = None, readable_controller: bool = False,
                  progress: Callable[[int], None] | None = None, should_stop: Callable[[], str | None] | None = None,
                  store: bool = True) -> list[RunResult]:
    """Run a batch of prepared runs (one :func:`batch_key`) as one simulation; one result per run.

    Parameters
    ----------
    plant : Plant, optional
        A plant built by :func:`make_plant` for this batch (e.g. to keep its model); default a new one.
    readable_controller : bool
        Run the equation-by-equation :class:`~consensus_mj.control.readable.ReadableDOBC`
        (one team) instead of the compiled maps (same numbers to 1e-12, slower).
    progress : callable, optional
        Called with the number of control samples done.
    should_stop : callable, optional
        Polled by the loop; a signal name stops the run as ``interrupted``.
    store : bool
        Keep the arrays at ``recording.rate`` (default); False keeps only the
        first and last samples (the metrics still see every sample: sweeps).
    """
    batch = list(batch)
    keys = {batch_key(p) for p in batch}
    if len(keys) != 1:
        raise ValueError("a batch holds runs of one structure (batch_key)")
    s = batch[0].scenario
    plant = plant if plant is not None else make_plant(batch)
    controller = make_controller(batch, readable=readable_controller, should_stop=should_stop)
    x_ref = np.ascontiguousarray(_x_ref(batch))
    accumulator = MetricsAccumulator(controller.batch_shape, transient=[p.scenario.transient for p in batch],
                                     tolerance=[p.scenario.metrics.settling_tolerance for p in batch], axes=tuple(s.axes))
    schedule = Schedule(modes=batch[0].loop.modes, names=tuple(g.name for g in batch[0].setup.graphs),
                        control_period=float(s.controller.control_period))
    stride = s.record_stride if store else s.n_control_steps() + 1
    bodies = body_guard(batch, x_ref)
    if bodies.design is not None and getattr(controller, "state", None) is not None:
        bodies.applied_input = p_law_applied(batch)
    physical = bodies.design is not None or (s.plant.kind == PlantKind.MUJOCO and s.plant.contacts and s.agents > 1)
    if physical:  # the filter's claim is checked at every physics step; contacts alone at each control sample
        watch = getattr(plant, "watch_bodies", None)
        if watch is not None:
            watch(every_step=bodies.design is not None)
            bodies.watched = bodies.design is not None
    h = float(s.controller.control_period)
    # The tracking envelope rests on the certificate: not for a loop that a filter or contact forces may leave.
    envelope = TrackingEnvelope([envelope_terms(p.certificate, h=h, impaired=p.loop.network.active or physical)
                                 for p in batch], t=np.arange(s.n_control_steps() + 1) * h, x_ref=x_ref)
    out = run_loop(controller, plant, schedule=schedule, x_ref=x_ref, metrics=accumulator, stride=stride,
                   divergence_limit=s.metrics.divergence_limit, progress=progress, should_stop=should_stop,
                   envelope=envelope, bodies=bodies)
    log.debug("loop %.3f s, status %s", out.wall_time_s, out.status.value)
    counts = controller.counts() if isinstance(controller, NetworkController) else [None] * len(batch)
    return [_result(p, b, out, x_ref, plant, len(batch), counts[b]) for b, p in enumerate(batch)]


def p_law_applied(batch: Sequence[Prepared]) -> np.ndarray | None:
    """The batch's ``CompiledLaw.applied_input`` (None: the law does not measure what it applied, or is a user's)."""
    loop = batch[0].loop
    return None if loop.spec.kind == LawKind.PYTHON else loop.law.applied_input


def body_guard(batch: Sequence[Prepared], x_ref: np.ndarray) -> BodyGuard:
    """The batch's formation frame, safety filter and clearance record (:mod:`consensus_mj.sim.bodies`)."""
    s = batch[0].scenario
    n, h = s.n_control_steps(), float(s.controller.control_period)
    formation = None
    if s.formation.offsets is not None:
        plane = (s.axes.index("x"), s.axes.index("y")) if {"x", "y"} <= set(s.axes) else None
        formation = Formation(offsets=np.stack([np.asarray(p.scenario.formation.offsets) for p in batch]),
                              rate=np.array([p.scenario.formation.rotation_rate for p in batch]), plane=plane)
    velocity = np.stack([p.setup.reference.sampled(h, n + 2)[1][: n + 1] for p in batch], axis=1)
    return BodyGuard(formation=formation, design=batch[0].certificate.safety, footprint=footprint(s), leader_velocity=velocity,
                     h=h, noise=s.sensing.position_noise, seeds=[p.setup.impairment_seed for p in batch],
                     tolerance=np.array([p.scenario.metrics.settling_tolerance for p in batch]), x_ref=x_ref)


def _network_metrics(p: Prepared, counts) -> NetworkMetrics | None:
    """``network`` of ``metrics.json`` from the controller's counts (None without impairments)."""
    if counts is None:
        return None
    net = p.loop.network
    sent, lost, delayed = int(counts.sent.sum()), int(counts.lost.sum()), int(counts.delayed.sum())
    links = [LinkCounts(link=label, sent=int(a), lost=int(b), delayed=int(c), realized_loss_rate=int(b) / int(a) if a else None)
             for label, a, b, c in zip(counts.labels, counts.sent, counts.lost, counts.delayed)]
    return NetworkMetrics(delay_steps=net.delay, delay_s=net.delay * p.loop.h, loss_rate=net.loss, position_noise=net.noise,
                          messages_sent=sent, messages_lost=lost, messages_delayed=delayed,
                          realized_loss_rate=lost / sent if sent else None, per_link=links)


def _x_ref(batch: Sequence[Prepared]) -> np.ndarray:
    """Each team's ``x0(t_k)``, (K + 1, B, A): the samples its controller took (``Reference.sampled``, computed once)."""
    s = batch[0].scenario
    n, h = s.n_control_steps(), float(s.controller.control_period)
    return np.stack([p.setup.reference.sampled(h, n + 2)[0][: n + 1] for p in batch], axis=1)


def limit_hits(out, b: int, *, h: float) -> LimitHits | None:
    """Team ``b``'s periods at an actuator limit (None when the plant has no limits)."""
    counter = out.saturation
    if counter is None:
        return None
    robots = np.array([r[:, b] for r in counter.hit_robots], dtype=np.int64).reshape(-1, len(counter.limits))
    keep = robots.any(axis=1)
    return LimitHits(t=np.asarray(counter.hit_steps, dtype=float)[keep] * h, robots=robots[keep])


def saturation_metrics(out, b: int, *, h: float, agents: int) -> tuple[SaturationMetrics | None, list[Event]]:
    """Team ``b``'s actuator saturation (None when the plant has no limits) and its ``warning`` event, if any."""
    counter = out.saturation
    if counter is None:
        return None, []
    limits = [LimitSaturation(limit=name, periods=int(counter.periods[j, b]),
                              saturated_time_s=float(counter.periods[j, b] * h),
                              first_t=float(counter.first[j, b] * h) if counter.first[j, b] >= 0 else None,
                              last_t=float(counter.last[j, b] * h) if counter.last[j, b] >= 0 else None,
                              max_agents=int(counter.max_agents[j, b])) for j, name in enumerate(counter.limits)]
    periods = int(counter.any_periods[b])
    metrics = SaturationMetrics(saturated_time_s=float(periods * h), periods=periods, limits=limits)
    reached = [limit for limit in limits if limit.periods]
    if not reached:
        return metrics, []
    parts = [f"{limit.limit} in {limit.periods} control period(s) ({limit.saturated_time_s:.3g} s) between t = "
             f"{limit.first_t:.2f} and {limit.last_t:.2f} s, up to {limit.max_agents} of {agents} robots" for limit in reached]
    text = (f"warning: actuator saturation: {'; '.join(parts)}. The certified loop assumes no saturation: "
            "while an actuator is at its limit the run is outside the linear analysis behind the verdict")
    first = min(limit.first_t for limit in reached if limit.first_t is not None)
    return metrics, [Event(first, EventKind.WARNING, text)]


def _result(p: Prepared, b: int, out, x_ref: np.ndarray, plant: Plant, size: int, counts=None) -> RunResult:
    """Run ``b`` of a batch's loop output as a :class:`RunResult`."""
    s = p.scenario
    assert s.transient is not None and s.observer.K is not None  # settled by spec.checks.settle
    h = s.controller.control_period
    t = out.index * h
    saturation, warnings = saturation_metrics(out, b, h=h, agents=s.agents)
    tracking, disturbance = out.metrics.result(b)
    bodies = body_results(p, out, b, tracking=tracking, saturation=saturation)
    late = settling_warning(tracking, float(s.transient))
    events = sorted(_start_events(p) + list(out.events) + warnings + bodies.events + ([late] if late else []),
                    key=lambda e: e.t)
    simulated = float(t[-1]) if len(t) else 0.0
    wall = out.wall_time_s / size
    ideal = p.plant == PlantKind.IDEAL
    metrics = RunMetrics(
        scenario=str(s.name), source=s.source, plant=p.plant, law=p.law, dobc=p.law == LawKind.DOBC, seed=s.seed,
        duration=s.duration, simulated_time=simulated, status=out.status, transient_s=float(s.transient), agents=s.agents,
        axes=list(s.axes), gamma=float(s.controller.gamma), K=[float(k) for k in s.observer.K], control_period=h,
        physics_timestep=None if ideal else s.plant.timestep, tracking=tracking, disturbance=disturbance,
        wall_time_s=wall, real_time_factor=simulated / wall if wall > 0 and simulated > 0 else None,
        physics_steps=None if ideal else max(out.samples - 1, 0) * s.physics_substeps,
        control_steps=max(out.samples - 1, 0), events=events, control_energy=out.metrics.control_energy(b),
        network=_network_metrics(p, counts), saturation=saturation, safety=bodies.safety, formation=bodies.formation,
        verdict=bodies.verdict,
    )
    arrays = {key: value[:, b] for key, value in out.arrays.items()}
    reference = x_ref[out.index, b]
    target = None
    if out.bodies is not None and out.bodies.formation is not None:
        target = reference[:, None, :] + np.stack([out.bodies.formation.at(float(k) * h)[b] for k in out.index])
    return RunResult(t=t, x=arrays["x"], x_ref=reference, v=arrays["v"], u=arrays["u"], d=arrays["d"],
                     d_hat=arrays["d_hat"], mode=np.asarray(p.loop.modes)[out.index], status=out.status, metrics=metrics,
                     interrupted_by=out.interrupted_by, heading=arrays.get("heading"), events=events,
                     limit_hits=limit_hits(out, b, h=h), target=target, u_nominal=arrays.get("u_nominal"),
                     contact_t=bodies.contact_t, filter_t=bodies.filter_t, failure=out.failure)


def execute(prepared: Prepared, **options) -> RunResult:
    """Run one prepared scenario (a batch of one); options as :func:`execute_batch`."""
    return execute_batch([prepared], **options)[0]


def compare(prepared: Prepared, *, plant: Plant | None = None, progress: Callable[[str, int], None] | None = None,
            should_stop: Callable[[], str | None] | None = None,
            open_loop: Prepared | None = None) -> tuple[dict[str, RunResult], CompareMetrics]:
    """Run with the observer and without it from the same set-up (initial conditions, graphs, wind).

    The open run (law (7)) is gated on its own certificate (``open_loop``, or
    prepared here with the DOBC run's ``allow_unproven``).

    Returns
    -------
    results : dict
        ``"dobc"`` and (unless the first run was interrupted) ``"open"``.
    metrics : CompareMetrics
    """
    require_observer(prepared)
    if open_loop is None:
        open_loop = prepare_setup(prepared.setup, law=LawKind.LAW7, allow_unproven=prepared.allow_unproven)
    results: dict[str, RunResult] = {}
    plant = plant if plant is not None else make_plant(prepared)  # reset by each run
    for label, run in (("dobc", prepared), ("open", open_loop)):
        tick = None if progress is None else (lambda done, label=label: progress(label, done))
        results[label] = execute(run, plant=plant, progress=tick, should_stop=should_stop)
        if results[label].status == RunStatus.INTERRUPTED:
            break
    runs = {label: result.metrics for label, result in results.items()}
    improvement = dobc_improvement(runs["dobc"], runs["open"]) if len(runs) == 2 else None
    s = prepared.scenario
    return results, CompareMetrics(scenario=str(s.name), plant=prepared.plant, seed=s.seed, runs=runs,
                                   dobc_improvement=improvement)

