"""``run`` and ``compare`` as a service: check everything that needs no simulation, prepare, simulate, write.

The command line (and anything else) calls :func:`run_to_directory`; it
returns a typed :class:`RunOutcome` that the caller maps to an exit code.
Everything that can be refused without simulating is refused first, before
the proof and the model build: the output directory, the render options, GL,
the observer a comparison needs.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..core.enums import EventKind, LawKind, PlantKind, RunStatus
from ..core.errors import BadInput, MissingEnvironment
from ..sim.pipeline import Prepared, apply_overrides, compare, execute, make_plant, prepare_setup
from ..sim.results import CompareMetrics, RunResult
from ..sim.proof import law_kind
from ..spec.points import set_values
from ..spec.scenario import load_scenario
from ..spec.schema import Scenario
from ..spec.setup import realize
from .provenance import provenance
from .rundir import OutputOptions, RunDirectory, Written, check_target, write_run
from .signals import SignalGuard

log = logging.getLogger(__name__)

__all__ = ["RunRequest", "RunOutcome", "run_to_directory", "default_target"]


@dataclass(frozen=True)
class RunRequest:
    """What ``run`` / ``compare`` were asked to do."""

    scenario: str | Path | Scenario
    compare: bool = False
    dobc: bool = True
    plant: str | None = None
    seed: int | None = None
    duration: float | None = None
    allow_unproven: bool = False
    out: Path | None = None
    force: bool = False
    options: OutputOptions = OutputOptions()
    argv: list[str] | None = None
    labels: dict[str, str] = field(default_factory=dict)  # the flag or keyword of each override, for messages
    sets: tuple[str, ...] = ()  # --set KEY=VALUE, applied after the other overrides (what it sets is what runs)


@dataclass
class RunOutcome:
    """How a run (or comparison) ended once written."""

    target: Path
    results: dict[str, RunResult]
    combined: CompareMetrics | None
    written: Written
    removed_stale: list[str]


def default_target(scenario: Scenario, *, comparing: bool) -> Path:
    """``runs/<name>/`` (``runs/<name>-compare/`` for a comparison)."""
    return Path("runs") / (f"{scenario.name}-compare" if comparing else str(scenario.name))


def _check_render(options: OutputOptions, scenario: Scenario) -> None:
    """``--render`` needs the MuJoCo plant, GL and PyAV: refused before any work (exit 2)."""
    if options.render is None:
        return
    if scenario.plant.kind != PlantKind.MUJOCO:
        raise BadInput("--render: needs the mujoco plant (the video replays the run through its MuJoCo model)")
    from .video import RenderFailed, probe

    try:
        probe()
    except RenderFailed as error:
        raise MissingEnvironment(f"--render: {error}") from None


def _prepare(request: RunRequest, scenario: Scenario) -> tuple[Prepared, Prepared | None]:
    """The run(s) to execute, each gated on the certificate of its own law."""
    setup = realize(scenario)
    started = time.perf_counter()
    if request.compare:
        dobc = prepare_setup(setup, law=LawKind.DOBC, allow_unproven=request.allow_unproven)
        open_loop = prepare_setup(setup, law=LawKind.LAW7, allow_unproven=request.allow_unproven)
    else:
        law = law_kind(scenario, dobc=request.dobc)
        dobc, open_loop = prepare_setup(setup, law=law, allow_unproven=request.allow_unproven), None
    log.info("proof %.2f s", time.perf_counter() - started)
    return dobc, open_loop


def run_to_directory(request: RunRequest, signals: SignalGuard, *, say: Callable[[str], None] = lambda _: None,
                     progress: Callable[[int], Callable[[str, int], None] | None] | None = None) -> RunOutcome:
    """Check, prepare, simulate and write a run or comparison (module docstring).

    ``progress(total)`` may return a callback ``(label, samples done)``.

    Raises
    ------
    BadInput, MissingEnvironment
        Before anything is simulated or written.
    Interrupted
        A signal during start-up (nothing written).
    """
    with signals.interruptible():
        started = time.perf_counter()
        scenario = request.scenario if isinstance(request.scenario, Scenario) else load_scenario(request.scenario)
        scenario = apply_overrides(scenario, plant=request.plant, seed=request.seed, duration=request.duration,
                                   labels=request.labels)
        # --set last: what it sets is what runs (--duration rescales the file's transient, not a --set one)
        scenario, _ = set_values(scenario, request.sets, command="compare" if request.compare else "run")
        target = request.out or default_target(scenario, comparing=request.compare)
        check_target(target, force=request.force)
        if request.compare and not scenario.observer.enabled:
            raise BadInput(f"{scenario.source}: observer.enabled: compare needs the observer on (it runs with and without it)")
        _check_render(request.options, scenario)
        log.info("load and checks %.2f s", time.perf_counter() - started)
    if scenario.plant.kind == PlantKind.MUJOCO:
        signals.import_quietly("mujoco", "consensus_mj.plants.mujoco")  # a signal in its initialization: still orderly
    with RunDirectory(target, force=request.force) as rundir:  # the lock: a second writer is refused before any work
        with signals.interruptible():
            prepared, open_loop = _prepare(request, scenario)
            started = time.perf_counter()
            plant = make_plant(prepared)  # builds (and for MuJoCo compiles) the team
        log.info("plant %.2f s", time.perf_counter() - started)  # logged after the raising window: the loop polls from here
        written, combined = _simulate_and_write(request, signals, rundir, prepared, open_loop, plant, say=say,
                                                progress=progress)
    return RunOutcome(target=target, results=written.results, combined=combined, written=written,
                      removed_stale=rundir.removed_stale)


def _simulate_and_write(request: RunRequest, signals: SignalGuard, rundir: RunDirectory, prepared: Prepared,
                        open_loop: Prepared | None, plant, *, say, progress) -> tuple[Written, CompareMetrics | None]:
    """The loop (signals polled) and the outputs (signals held)."""
    scenario = prepared.scenario
    overrides = dict(prepared.overrides) | {k: v for k, v in (("plant", request.plant), ("seed", request.seed),
                                                              ("duration", request.duration)) if v is not None}
    if not request.compare and not request.dobc:
        overrides["dobc"] = False
    if request.sets:
        overrides["set"] = list(request.sets)
    say(f"{scenario.name}: simulating {scenario.duration:g} s of {scenario.agents} agents on the "
        f"{scenario.plant.kind.value} plant -> {rundir.target}/")
    steps = scenario.n_control_steps() + 1
    tick = progress(steps * (2 if request.compare else 1)) if progress is not None else None
    started = time.perf_counter()
    combined: CompareMetrics | None = None
    if request.compare:
        results, combined = compare(prepared, plant=plant, open_loop=open_loop, should_stop=signals.pending, progress=tick)
        runs = {"dobc": (prepared, results["dobc"])}
        if "open" in results and open_loop is not None:
            runs["open"] = (open_loop, results["open"])
    else:
        result = execute(prepared, plant=plant, should_stop=signals.pending,
                         progress=None if tick is None else (lambda done: tick("", done)))
        runs = {"": (prepared, result)}
    log.info("simulation %.2f s", time.perf_counter() - started)
    if request.options.render is not None:
        (width, height), fps = request.options.render
        frames = int(scenario.duration * fps) + 1
        say(f"{scenario.name}: rendering {frames} frames of the MuJoCo camera ({width}x{height}, {fps:g} fps) to video "
            "(offscreen GL: a minute or more for a long run)...")
    started = time.perf_counter()
    written = write_run(rundir, runs, combined=combined, model_xml=getattr(plant, "model_xml", None),
                        options=request.options, provenance=provenance(argv=request.argv, overrides=overrides),
                        signals=signals)
    log.info("outputs %.2f s", time.perf_counter() - started)
    return written, combined


def exit_status(outcome: RunOutcome, signals: SignalGuard) -> tuple[int, str | None]:
    """The exit code of a written run, and the one error line to print (if any)."""
    from .signals import signal_exit

    results = list(outcome.results.values())
    where = f"{outcome.target}/" if outcome.written.files else "nothing written"
    for result in results:
        if result.status == RunStatus.INTERRUPTED:
            name = result.interrupted_by or signals.pending()
            t = result.metrics.simulated_time
            return signal_exit(name), f"interrupted by {name} at t = {t:.6g} s; the run so far: {where} (status interrupted)"
    if signals.pending():
        return signal_exit(signals.pending()), f"interrupted by {signals.pending()} after the run; its outputs: {where}"
    if outcome.written.failure is not None:
        return 1, outcome.written.failure
    for result in results:
        if result.status == RunStatus.ERROR:
            return _error_status(result, outcome.target)
    if any(result.status == RunStatus.DIVERGED for result in results):
        return 3, None
    return 0, None


def _error_status(result: RunResult, target: Path) -> tuple[int, str]:
    """A run that ended in an error: its own exit code (2 for the user's law) and its one line, at the failing sample."""
    from ..core.errors import ConsensusError, exit_code

    event = next((e for e in reversed(result.events) if e.kind == EventKind.ERROR), None)
    when = f"at t = {event.t:.6g} s; " if event is not None else ""
    failure = result.failure
    if isinstance(failure, ConsensusError):
        return exit_code(failure), f"{failure} ({when}the run so far is in {target}/, status error)"
    what = f"{type(failure).__name__}: {failure}" if failure is not None else "unknown error"
    return 1, f"the run stopped: {what} ({when}the run so far is in {target}/, status error)"
