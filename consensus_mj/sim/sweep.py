"""Monte-Carlo sweeps: many runs of one scenario, packed into few simulations.

Stages, each a plain function of plain data:

1. :func:`validate_points` (the driver, before anything runs): every point of
   a :class:`~consensus_mj.spec.points.SweepPlan` becomes its scenario
   (validated like a file), is realized, compiled and gated with
   :func:`~consensus_mj.sim.pipeline.prepare_setup` (the DOBC, or law (7) when
   the scenario's observer is off; with ``compare`` also law (7) on its own
   certificate). Certificates are memoized by content, so points that differ
   only in their seed cost a realization each (their graphs, schedule,
   compiled loop and certificate are shared objects). :func:`check_plan`
   keeps a 4-byte structure number per point (a sweep's driver); the list
   of :class:`ValidatedPoint` keeps what a worker needs to make a point
   again (its key paths and values) and the digest of its runs'
   :func:`~consensus_mj.sim.pipeline.batch_key`.
2. :func:`plan_batches` (from a checked plan, read again) or
   :func:`make_batches` (from the list): points of one structure are cut
   into :class:`BatchTask` s of at most :data:`AGENTS_PER_BATCH` agents
   (teams of up to :data:`PACK_MAX_AGENTS` agents are packed (with contacts, at most 29 teams, a collision bit each)
   side by side; others run one at a time), with several workers in rounds
   of equal batches (:func:`batch_sizes`).
3. :func:`run_batch` (a worker, or this process): makes each point's
   scenario from the sweep's (``with_values``) and its
   :class:`~consensus_mj.sim.pipeline.Prepared` again, and runs the batch
   through :func:`~consensus_mj.sim.pipeline.execute_batch`. A packed
   batch in which any run does not end ``ok`` is run again one point at a
   time, so every row is what a single run of that point gives.
4. An executor (:class:`InlineExecutor` in this process,
   :class:`ProcessExecutor` for local worker processes, :class:`DaskExecutor`
   for a Dask distributed cluster) yields the batches' rows as they complete;
   :func:`run_batches` drives any of them and stops them on a signal.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from array import array
from dataclasses import dataclass
from typing import Any, Protocol

from ..control.compiled import DENSE_MAX_AGENTS
from ..core.enums import EventKind, LawKind, PlantKind, RunStatus
from ..core.errors import missing_package, BadInput, Interrupted, MissingEnvironment, UserCodeError, WorkerLost
from ..plants import MAX_CONTACT_TEAMS
from ..spec.points import SweepPlan, SweepPoint, point_scenario, value_text
from ..spec.scenario import ScenarioError
from ..spec.schema import Scenario, one_line
from ..spec.setup import realize
from .pipeline import Prepared, batch_key, execute, execute_batch, prepare_setup, require_observer
from .proof import Unproven, law_kind
from .results import RunMetrics, RunResult, rms_ratio
from .workers import PRELOAD, check_package, exit_with, package_file, start_worker_server, worker_context

log = logging.getLogger(__name__)

__all__ = [
    "METRICS", "BODY_METRICS", "AGENTS_PER_BATCH", "MIN_AGENTS_PER_BATCH", "MIN_ROUNDS", "PACK_MAX_AGENTS", "RowKey", "SweepRow",
    "ValidatedPoint", "PointTask", "Structure", "CheckedPlan", "BatchTask", "BatchRows", "prepare_runs",
    "validate_points", "check_plan", "batch_sizes", "make_batches", "plan_batches", "run_batch", "Executor",
    "InlineExecutor", "ProcessExecutor", "DaskExecutor", "make_executor", "run_batches", "PRELOAD",
]

METRICS = ("rms_after_transient", "max_abs_after_transient", "settling_time", "rms_estimation_error", "control_energy",
           "rms_after_settling", "min_clearance", "contact_periods", "filter_active_fraction", "deadlocks")
# The body columns (consensus_mj 0.4): sweep directories written before them have the other columns only.
BODY_METRICS = ("min_clearance", "contact_periods", "filter_active_fraction", "deadlocks")
AGENTS_PER_BATCH = 512  # a packed run costs least per agent-step around 128-256 teams of 4 (benchmarks/README.md)
MIN_AGENTS_PER_BATCH = 128  # smaller packed models cost more per run (per-step Python; 64 agents: +40 %)
MIN_ROUNDS = 2  # with several workers, batches of at least two rounds: a worker that falls behind takes fewer
PACK_MAX_AGENTS = DENSE_MAX_AGENTS  # teams up to this size are packed (their controller is the stacked dense one)
CHECK_REPORT_EVERY = 200  # points between two calls of check_plan's on_check (about 30 ms of checking)
POLL_S = 0.2  # how often a waiting driver looks at should_stop

# A row's identity in runs.csv: the swept values as written, and the seed.
RowKey = tuple[tuple[str, ...], int]


@dataclass(frozen=True)
class SweepRow:
    """One row of ``runs.csv``: a point and how its run ended.

    Attributes
    ----------
    values : tuple of str
        The swept values as written (:func:`~consensus_mj.spec.points.value_text`), in the plan's key order.
    seed : int
    status : RunStatus
        How the run (the DOBC run with ``compare``) ended.
    rms_after_transient, max_abs_after_transient : float or None
        ``tracking`` of ``metrics.json`` [m].
    settling_time : float or None
        [s]; None: never settled.
    rms_estimation_error : float or None
        ``disturbance.rms_estimation_error_after_transient`` [m/s].
    dobc_improvement : float or None
        rms of law (7) over rms of the DOBC (``compare`` only; None when law (7) did not end ``ok``).
    wall_time_share_s : float
        The run's share of its batch's loop time (both runs with ``compare``): runs packed into one
        model are stepped together, so no run has a wall time of its own.
    control_energy : float or None
        ``control_energy`` of ``metrics.json``: the mean over the evaluation window and the agents of ``|u_i|^2`` [m^2/s^2].
    rms_after_settling : float or None
        ``tracking.rms_after_settling`` [m]: from the run's own settling time to its end (None: never settled).
    proven : bool
        The gate certified the point's law (False: run with ``allow_unproven``; kept out of the statistics).
    min_clearance, contact_periods, filter_active_fraction, deadlocks : float or None
        ``safety`` of ``metrics.json``: the smallest clearance [m] (negative: shells overlapped), the control
        periods with a robot-robot contact, the safety filter's active fraction (None without a filter) and the
        robots it held in deadlock.
    """

    values: tuple[str, ...]
    seed: int
    status: RunStatus
    rms_after_transient: float | None = None
    max_abs_after_transient: float | None = None
    settling_time: float | None = None
    rms_estimation_error: float | None = None
    dobc_improvement: float | None = None
    wall_time_share_s: float = 0.0
    control_energy: float | None = None
    rms_after_settling: float | None = None
    proven: bool = True
    min_clearance: float | None = None
    contact_periods: float | None = None
    filter_active_fraction: float | None = None
    deadlocks: float | None = None

    @property
    def key(self) -> RowKey:
        return (self.values, self.seed)

    def metric(self, name: str) -> float | None:
        """A metric column (:data:`METRICS`, ``dobc_improvement`` or ``wall_time_share_s``) by name."""
        if name not in (*METRICS, "dobc_improvement", "wall_time_share_s"):
            raise KeyError(name)
        value = getattr(self, name)
        return None if value is None else float(value)


def _row(key: RowKey, main: RunMetrics, open_loop: RunMetrics | None) -> SweepRow:
    """The row of a point from its run's metrics (and its law (7) run's, with ``compare``)."""
    improvement, wall = None, main.wall_time_s
    if open_loop is not None:
        wall += open_loop.wall_time_s
        if open_loop.status == RunStatus.OK:
            improvement = rms_ratio(open_loop.tracking.rms_after_transient, main.tracking.rms_after_transient)
    return SweepRow(values=key[0], seed=key[1], status=main.status,
                    rms_after_transient=main.tracking.rms_after_transient,
                    max_abs_after_transient=main.tracking.max_abs_after_transient,
                    settling_time=main.tracking.settling_time,
                    rms_estimation_error=main.disturbance.rms_estimation_error_after_transient,
                    dobc_improvement=improvement, wall_time_share_s=wall, control_energy=main.control_energy,
                    rms_after_settling=main.tracking.rms_after_settling,
                    proven=not any(event.kind == EventKind.UNPROVEN for event in main.events), **_body_columns(main))


def _body_columns(m: RunMetrics) -> dict[str, float | None]:
    """The row's body columns from ``safety`` of the run's metrics."""
    sf = m.safety
    if sf is None:
        return {}
    return {"min_clearance": sf.min_clearance, "contact_periods": float(sf.contact_periods),
            "filter_active_fraction": sf.filter_active_fraction, "deadlocks": float(sf.deadlocks)}


# ---------------------------------------------------------------- points ---


@dataclass(frozen=True)
class PointTask:
    """One point as a worker receives it: plain data, applied to its batch's scenario.

    Attributes
    ----------
    index : int
        The point's place in the plan.
    key : RowKey
    values : dict
        The key paths the point sets (swept keys, ``seed``, ``plant.kind``) and their values.
    labels : dict
        What the user typed for each of them (messages name it).
    """

    index: int
    key: RowKey
    values: dict[str, Any]
    labels: dict[str, str]

    def scenario_of(self, scenario: Scenario) -> Scenario:
        """The point's scenario: ``scenario`` (the sweep's, as loaded) with the point's values set, validated.

        (:func:`~consensus_mj.spec.points.point_scenario`: the points of a batch that differ only in their
        seed share every other table, and with them their compiled loop.)
        """
        return point_scenario(scenario, self.values, self.labels)


@dataclass(frozen=True)
class ValidatedPoint:
    """A point that passed validation and the gate (the driver's record of it: a few hundred bytes).

    Attributes
    ----------
    point : SweepPoint
    task : PointTask
        What a worker receives of it.
    structure : bytes
        Digest of the :func:`~consensus_mj.sim.pipeline.batch_key` of its runs: equal digests run in one batch.
    agents : int
    packable : bool
        Its team may share a simulation with others (at most :data:`PACK_MAX_AGENTS` agents; with contacts on MuJoCo
        at most ``max_teams`` teams to a model).
    """

    point: SweepPoint
    task: PointTask
    structure: bytes
    agents: int
    packable: bool
    max_teams: int = 0  # teams one packed model may hold (0: any; robots with contacts: one collision bit a team)

    @property
    def key(self) -> RowKey:
        return self.task.key

    def scenario_of(self, scenario: Scenario) -> Scenario:
        """The point's scenario (see :meth:`PointTask.scenario_of`)."""
        return self.task.scenario_of(scenario)


def prepare_runs(scenario: Scenario, *, compare: bool, allow_unproven: bool) -> tuple[Prepared, Prepared | None]:
    """The runs of one point, each compiled and gated on its own certificate.

    Returns
    -------
    main : Prepared
        The DOBC (law (7) when the scenario's observer is off).
    open_loop : Prepared or None
        With ``compare``: law (7) from the same set-up.

    Raises
    ------
    BadInput
        A set-up that cannot be realized, a law the gate refuses
        (:class:`~consensus_mj.sim.proof.Unproven`), or ``compare`` with the observer off.
    """
    setup = realize(scenario)
    main = prepare_setup(setup, law=law_kind(scenario), allow_unproven=allow_unproven)
    if not compare:
        return main, None
    require_observer(main)
    return main, prepare_setup(setup, law=LawKind.LAW7, allow_unproven=allow_unproven)


def _structure(runs: Sequence[Prepared | None]) -> bytes:
    """A digest of the runs' batch keys (the keys hold the mode sequence: tens of kB a point, not kept)."""
    digest = hashlib.blake2b(digest_size=20)
    for run in runs:
        for part in (None,) if run is None else batch_key(run):
            digest.update(part if isinstance(part, bytes) else repr(part).encode())
            digest.update(b"\x00")
        digest.update(b"\x01")
    return digest.digest()


def _packable(scenario: Scenario) -> bool:
    user = law_kind(scenario) == LawKind.PYTHON  # a user's controller is given one team
    return scenario.agents <= PACK_MAX_AGENTS and not user


def _max_teams(scenario: Scenario) -> int:
    """Teams one packed model may hold (0: any number): with contacts, each team needs a collision bit of its own."""
    contacts = scenario.plant.kind == PlantKind.MUJOCO and scenario.plant.contacts and scenario.agents > 1
    return MAX_CONTACT_TEAMS if contacts else 0


def _name_point(error: BadInput, plan: SweepPlan, point: SweepPoint) -> BadInput:
    """``error`` of a point's realization or gate, prefixed with the point (its swept values and seed)."""
    labels = plan.labels_of(point)
    shown = ", ".join(labels.get(k, f"{k}={value_text(v)}").removeprefix(f"{plan.origin} ")
                      for k, v in zip(plan.keys, point.values))  # a plan's own columns (the scorecard's) by value
    message = f"sweep point {shown + ', ' if shown else ''}seed {point.seed}: {error}"
    if isinstance(error, Unproven):
        return Unproven(message, error.certificate)
    return ScenarioError(message)


def _check_point(scenario: Scenario, plan: SweepPlan, point: SweepPoint, *, compare: bool,
                 allow_unproven: bool) -> ValidatedPoint:
    """One point validated, realized and gated (its runs are made and dropped: only the record is kept)."""
    point_scenario = plan.scenario_of(scenario, point)
    try:
        runs = prepare_runs(point_scenario, compare=compare, allow_unproven=allow_unproven)
    except BadInput as error:
        raise _name_point(error, plan, point) from None
    task = PointTask(index=point.index, key=(point.texts, point.seed), values=plan.values_of(point),
                     labels=plan.labels_of(point))
    return ValidatedPoint(point=point, task=task, structure=_structure(runs), agents=point_scenario.agents,
                          packable=_packable(point_scenario), max_teams=_max_teams(point_scenario))


def _checked(scenario: Scenario, plan: SweepPlan, *, compare: bool, allow_unproven: bool,
             should_stop: Callable[[], str | None] | None) -> Iterator[ValidatedPoint]:
    for point in plan.iter_points():
        stop = should_stop() if should_stop is not None else None
        if stop:
            raise Interrupted(stop)
        yield _check_point(scenario, plan, point, compare=compare, allow_unproven=allow_unproven)


def validate_points(scenario: Scenario, plan: SweepPlan, *, compare: bool = False, allow_unproven: bool = False,
                    should_stop: Callable[[], str | None] | None = None) -> list[ValidatedPoint]:
    """Every point of ``plan`` applied to ``scenario``, validated, realized and gated (nothing runs).

    (:func:`check_plan` does the same and keeps a few bytes per point: a
    sweep's driver uses it; this list is for callers that want the records.)

    Parameters
    ----------
    compare : bool
        Also gate law (7) of every point (the ``--compare`` run).
    should_stop : callable, optional
        Polled between points; a signal name raises :class:`~consensus_mj.core.errors.Interrupted`.

    Returns
    -------
    list of ValidatedPoint
        In plan order.

    Raises
    ------
    BadInput
        The first bad point: a value the file format refuses (one line under
        its ``--set KEY=VALUE``), or a set-up or law that cannot run, prefixed
        with the point.
    """
    return list(_checked(scenario, plan, compare=compare, allow_unproven=allow_unproven, should_stop=should_stop))


@dataclass(frozen=True)
class Structure:
    """Points that may run as one simulation (equal :func:`~consensus_mj.sim.pipeline.batch_key` digests).

    Attributes
    ----------
    digest : bytes
    agents : int
        Agents of each point's team.
    packable : bool
        See :attr:`ValidatedPoint.packable`.
    """

    digest: bytes
    agents: int
    packable: bool
    max_teams: int = 0


@dataclass(frozen=True)
class CheckedPlan:
    """A plan every point of which passed validation and the gate, as the driver keeps it.

    One :class:`Structure` per distinct structure and one 4-byte structure
    number per point: a plan of 10 000 points costs 40 kB here, however many
    runs it has (the point tasks are made again from the plan when its
    batches are cut: :func:`plan_batches`).

    Attributes
    ----------
    plan : SweepPlan
    structures : tuple of Structure
    ids : array of int
        The structure (index into ``structures``) of each point, in plan order.
    """

    plan: SweepPlan
    structures: tuple[Structure, ...]
    ids: array

    def __len__(self) -> int:
        return len(self.ids)


def check_plan(scenario: Scenario, plan: SweepPlan, *, compare: bool = False, allow_unproven: bool = False,
               should_stop: Callable[[], str | None] | None = None,
               on_check: Callable[[int, int], None] | None = None) -> CheckedPlan:
    """:func:`validate_points` streamed: every point validated, realized and gated, one number kept per point.

    ``on_check(points checked, planned)`` is called every :data:`CHECK_REPORT_EVERY` points and at the end.

    Raises
    ------
    BadInput, Interrupted
        As :func:`validate_points`.
    """
    structures: dict[tuple[bytes, int, bool, int], int] = {}
    ids = array("I")
    planned = len(plan)
    for p in _checked(scenario, plan, compare=compare, allow_unproven=allow_unproven, should_stop=should_stop):
        ids.append(structures.setdefault((p.structure, p.agents, p.packable, p.max_teams), len(structures)))
        if on_check is not None and (len(ids) % CHECK_REPORT_EVERY == 0 or len(ids) == planned):
            on_check(len(ids), planned)
    return CheckedPlan(plan=plan, structures=tuple(Structure(*key) for key in structures), ids=ids)


# --------------------------------------------------------------- batches ---


@dataclass(frozen=True)
class BatchTask:
    """Points of one structure to run as one simulation (``packed``) or one at a time; picklable.

    Attributes
    ----------
    scenario : Scenario
        The sweep's scenario as loaded (a frozen model: it pickles with its
        file data); each point is it with the point's values set.
    points : tuple of PointTask
    packed : bool
    compare : bool
        Also run law (7) of every point.
    allow_unproven : bool
        The driver's gate setting: the worker compiles and gates the same laws
        again (the same verdicts: every point passed the driver's gate).
    """

    scenario: Scenario
    points: tuple[PointTask, ...]
    packed: bool
    compare: bool
    allow_unproven: bool


# The rows a batch produced: (point index, row) for every point of the batch.
BatchRows = list[tuple[int, SweepRow]]


def batch_sizes(count: int, *, agents: int, workers: int, agents_per_batch: int) -> list[int]:
    """How the ``count`` points of one packable structure are cut into batches (in plan order).

    With one worker: batches of at most ``agents_per_batch`` agents (fewer
    simulations: each has a fixed cost). With more, the points are cut into
    ``workers x rounds`` batches of equal size (within one point), so that
    workers running at the same speed all finish together (no straggler
    batch) while a worker that falls behind simply takes fewer of them:
    at least :data:`MIN_ROUNDS` rounds (room to rebalance), as many as the
    agent limit needs, and no more than keeps each batch at
    :data:`MIN_AGENTS_PER_BATCH` agents or more (a smaller packed model costs
    more per run: benchmarks/README.md).
    """
    if count <= 0:
        return []
    agents = max(1, agents)
    cap = max(1, agents_per_batch // agents)
    if workers <= 1:
        return [cap] * (count // cap) + ([count % cap] if count % cap else [])
    floor = min(cap, max(1, MIN_AGENTS_PER_BATCH // agents))
    rounds = max(MIN_ROUNDS, -(-count // (workers * cap)))
    rounds = max(1, min(rounds, count // (workers * floor)))
    needed = -(-count // cap)  # the agent limit holds whatever the minimum size asked: whole rounds of it
    batches = min(count, workers * max(rounds, -(-needed // workers)))
    base, extra = divmod(count, batches)
    return [base + 1] * extra + [base] * (batches - extra)


class _Batcher:
    """Cuts points (in plan order) into batches of their structure: one pending batch per structure.

    ``counts`` holds the number of points of each packable structure (cut by :func:`batch_sizes`).
    """

    def __init__(self, scenario: Scenario, *, counts: dict[Any, tuple[int, int, int]], workers: int, compare: bool,
                 allow_unproven: bool, agents_per_batch: int | None) -> None:
        self.scenario, self.compare, self.allow_unproven = scenario, compare, allow_unproven
        limit = AGENTS_PER_BATCH if agents_per_batch is None else int(agents_per_batch)
        # Per structure: the sizes of its batches still to fill (reversed: the next one last).
        self.sizes = {key: batch_sizes(count, agents=agents, workers=workers,
                                       agents_per_batch=min(limit, teams * agents) if teams else limit)[::-1]
                      for key, (count, agents, teams) in counts.items()}
        self.pending: dict[Any, list[PointTask]] = {}

    def _task(self, tasks: Sequence[PointTask], packed: bool) -> BatchTask:
        return BatchTask(scenario=self.scenario, points=tuple(tasks), packed=packed and len(tasks) > 1,
                         compare=self.compare, allow_unproven=self.allow_unproven)

    def add(self, structure: Any, task: PointTask, *, packable: bool) -> BatchTask | None:
        """Take a point; the batch it completes, if any."""
        if not packable:
            return self._task([task], False)
        tasks = self.pending.setdefault(structure, [])
        tasks.append(task)
        sizes = self.sizes[structure]
        if len(tasks) >= (sizes[-1] if sizes else 1):
            if sizes:
                sizes.pop()
            del self.pending[structure]
            return self._task(tasks, True)
        return None

    def rest(self) -> Iterator[BatchTask]:
        """The batches still pending, in order of their first point (none when the counts were right)."""
        for tasks in sorted(self.pending.values(), key=lambda entry: entry[0].index):
            yield self._task(tasks, True)
        self.pending.clear()


def make_batches(scenario: Scenario, points: Sequence[ValidatedPoint], *, workers: int, compare: bool = False,
                 allow_unproven: bool = False, agents_per_batch: int | None = None) -> list[BatchTask]:
    """Group ``points`` by structure and cut the groups into batches (:func:`batch_sizes`).

    Parameters
    ----------
    scenario : Scenario
        The sweep's scenario, as given to :func:`validate_points`.
    points : sequence of ValidatedPoint
        From :func:`validate_points` with the same ``compare`` and ``allow_unproven``.
    workers : int
        Executor slots: ``len(points) >= workers`` points give at least ``workers`` batches.
    agents_per_batch : int, optional
        At most this many agents per packed batch (default :data:`AGENTS_PER_BATCH`); a batch holds at least one point.

    Returns
    -------
    list of BatchTask
        Points in plan order within a batch.
    """
    counts: dict[Any, tuple[int, int, int]] = {}
    for p in points:
        if p.packable:
            counts[p.structure] = (counts.get(p.structure, (0, 0, 0))[0] + 1, p.agents, p.max_teams)
    batcher = _Batcher(scenario, counts=counts, workers=workers, compare=compare, allow_unproven=allow_unproven,
                       agents_per_batch=agents_per_batch)
    batches = [b for p in points if (b := batcher.add(p.structure, p.task, packable=p.packable)) is not None]
    return batches + list(batcher.rest())


def plan_batches(scenario: Scenario, checked: CheckedPlan, *, workers: int, todo: Callable[[int], bool] | None = None,
                 compare: bool = False, allow_unproven: bool = False,
                 agents_per_batch: int | None = None) -> Iterator[BatchTask]:
    """The batches of a checked plan, cut as the plan is read again (nothing per point is held but the pending batches).

    Parameters
    ----------
    todo : callable, optional
        ``todo(index)``: whether the point still needs its run (``--resume`` skips the rows it keeps).
    compare, allow_unproven, agents_per_batch : as :func:`make_batches`
    """
    plan = checked.plan
    per_structure = [0] * len(checked.structures)
    for index, sid in enumerate(checked.ids):
        if todo is None or todo(index):
            per_structure[sid] += 1
    counts = {sid: (count, checked.structures[sid].agents, checked.structures[sid].max_teams)
              for sid, count in enumerate(per_structure) if checked.structures[sid].packable}
    batcher = _Batcher(scenario, counts=counts, workers=workers, compare=compare, allow_unproven=allow_unproven,
                       agents_per_batch=agents_per_batch)
    for point in plan.iter_points():
        if todo is not None and not todo(point.index):
            continue
        sid = checked.ids[point.index]
        task = PointTask(index=point.index, key=(point.texts, point.seed), values=plan.values_of(point),
                         labels=plan.labels_of(point))
        batch = batcher.add(sid, task, packable=checked.structures[sid].packable)
        if batch is not None:
            yield batch
    yield from batcher.rest()


# ---------------------------------------------------------------- running ---


def _metrics(results: Sequence[RunResult]) -> list[RunMetrics]:
    """The runs' metrics; an interrupted run raises :class:`~consensus_mj.core.errors.Interrupted`, a run the user's law
    ended raises its :class:`~consensus_mj.core.errors.UserCodeError`."""
    for result in results:
        if result.status == RunStatus.INTERRUPTED:
            raise Interrupted(result.interrupted_by or "SIGINT")
        if isinstance(result.failure, UserCodeError):  # the user's law failed: the sweep stops (exit 2), not a row
            raise result.failure
    return [result.metrics for result in results]


def _run_all(prepared: Sequence[Prepared], *, packed: bool,
             should_stop: Callable[[], str | None] | None) -> list[RunMetrics]:
    """Run ``prepared`` as one simulation (``packed``); if any run is not ``ok``, run them one at a time."""
    if packed and len(prepared) > 1:
        metrics = _metrics(execute_batch(prepared, should_stop=should_stop, store=False))
        if all(m.status == RunStatus.OK for m in metrics):
            return metrics
        log.info("a packed batch of %d runs did not end ok: running its points one at a time", len(prepared))
    return [_metrics([execute(p, should_stop=should_stop, store=False)])[0] for p in prepared]


def run_batch(task: BatchTask, should_stop: Callable[[], str | None] | None = None) -> BatchRows:
    """Run one batch (in a worker or this process): one row per point, in the batch's order.

    The points' scenarios are made, and their runs compiled and gated, again
    here (the certificates are memoized per process).

    Raises
    ------
    Interrupted
        ``should_stop`` named a signal while a run was going.
    """
    runs = [prepare_runs(p.scenario_of(task.scenario), compare=task.compare, allow_unproven=task.allow_unproven)
            for p in task.points]
    main = _run_all([m for m, _ in runs], packed=task.packed, should_stop=should_stop)
    opened: list[RunMetrics | None] = [None] * len(runs)
    laws7 = [o for _, o in runs if o is not None]
    if laws7:  # compare: every point has its law (7) run
        opened = list(_run_all(laws7, packed=task.packed, should_stop=should_stop))
    return [(p.index, _row(p.key, m, o)) for p, m, o in zip(task.points, main, opened)]


# -------------------------------------------------------------- executors ---


class Executor(Protocol):
    """Runs batches and yields their rows as they complete.

    :meth:`results` takes the batches as an iterable (read as slots free
    up: a plan's batches are cut while the first ones run) and raises
    :class:`~consensus_mj.core.errors.Interrupted` when its ``should_stop``
    names a signal; :meth:`cancel` stops what is still running or queued;
    :meth:`close` releases the executor (both may be called more than once).
    """

    slots: int

    def results(self, tasks: Iterable[BatchTask]) -> Iterator[BatchRows]: ...

    def cancel(self) -> None: ...

    def close(self) -> None: ...


def _poll(should_stop: Callable[[], str | None] | None) -> None:
    stop = should_stop() if should_stop is not None else None
    if stop:
        raise Interrupted(stop)


class InlineExecutor:
    """Runs the batches one after the other in this process (``should_stop`` reaches the simulation loop)."""

    slots = 1

    def __init__(self, should_stop: Callable[[], str | None] | None = None) -> None:
        self.should_stop = should_stop

    def results(self, tasks: Iterable[BatchTask]) -> Iterator[BatchRows]:
        for task in tasks:
            _poll(self.should_stop)
            yield run_batch(task, should_stop=self.should_stop)

    def cancel(self) -> None:
        pass

    def close(self) -> None:
        pass


# A worker process's stop flag, set by the driver's ProcessExecutor.cancel (see _init_worker).
_worker_stop: Any = None

QUEUED_PER_SLOT = 1  # batches handed to a pool beyond the one each slot runs (the rest are cut as slots free up)


def _init_worker(stop: Any, package: str, driver: int) -> None:
    """A worker process: SIGINT (a terminal's Ctrl-C reaches the process group) is the driver's; keep the stop flag.

    ``package`` is where the driver imported this package from: the worker's must be the same one. The
    worker exits when the ``driver`` process is gone (:func:`~consensus_mj.sim.workers.exit_with`).
    """
    global _worker_stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    check_package(package)
    exit_with(driver)
    _worker_stop = stop


def _ending(exitcode: int) -> str:
    if exitcode == 255:  # the forkserver could not read the status of a worker that vanished
        return "its exit status is unknown (killed, or out of memory)"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"


def _stop_requested() -> str | None:
    return "SIGINT" if _worker_stop is not None and _worker_stop.is_set() else None


def _run_in_worker(task: BatchTask) -> BatchRows:
    return run_batch(task, should_stop=_stop_requested)


def _worker_ready() -> int:
    """A no-op task: submitting one per slot starts every worker process before the first batch."""
    return os.getpid()


def _windowed(submit: Callable[[BatchTask], Any], tasks: Iterable[BatchTask], window: int, wait: Callable,
              should_stop: Callable[[], str | None] | None, result: Callable[[Any], BatchRows]) -> Iterator[BatchRows]:
    """Keep at most ``window`` tasks submitted; yield each one's rows as it completes, then submit the next."""
    source = iter(tasks)
    pending: set = set()

    def refill() -> None:
        while len(pending) < window:
            task = next(source, None)
            if task is None:
                return
            pending.add(submit(task))

    refill()
    while pending:
        _poll(should_stop)
        done = wait(pending)
        pending.difference_update(done)
        for future in done:
            yield result(future)
        refill()


class ProcessExecutor:
    """Worker processes on this machine (``concurrent.futures.ProcessPoolExecutor``, forkserver or spawn).

    The workers are started when the executor is made, from a background
    thread (the driver goes on validating the plan meanwhile), by a
    forkserver that imports :data:`~consensus_mj.sim.workers.PRELOAD` once
    (:mod:`consensus_mj.sim.workers`); they persist for the whole
    sweep, so the imports and the process start-up are paid once per worker,
    and each worker's memos (certificates, compiled loops, team maps) serve
    all of its batches. :meth:`cancel` sets a flag the workers' simulation
    loops poll (a running batch stops within 50 ms of simulated time) and
    drops the queued ones; no process is killed.
    """

    def __init__(self, workers: int, should_stop: Callable[[], str | None] | None = None) -> None:
        context = worker_context()  # forkserver preloading the package (sim/workers.py), else spawn
        start_worker_server()  # (already running when the sweep command started it)
        self._stop = context.Event()
        self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                                           initargs=(self._stop, package_file(), os.getpid()))
        self.slots = workers
        self.should_stop = should_stop
        self._starter = threading.Thread(target=self._start_workers, name="sweep-workers", daemon=True)
        self._starter.start()

    def _start_workers(self) -> None:
        try:
            for _ in range(self.slots):  # each submit starts a process while none is idle
                self.pool.submit(_worker_ready)
        except RuntimeError:  # shut down before they started (a bad plan): nothing to start
            pass

    def results(self, tasks: Iterable[BatchTask]) -> Iterator[BatchRows]:
        def wait(pending: set) -> set:
            return cf.wait(pending, timeout=POLL_S, return_when=cf.FIRST_COMPLETED)[0]

        def lost() -> WorkerLost:
            _poll(self.should_stop)  # a signal to the process group ended the workers too: a stop, not a fault
            return WorkerLost(f"a worker process died while it ran a batch ({self._deaths()})")

        def result(future) -> BatchRows:
            try:
                return future.result()
            except BrokenProcessPool:
                raise lost() from None

        def submit(task: BatchTask):
            try:
                return self.pool.submit(_run_in_worker, task)
            except BrokenProcessPool:  # the pool broke between two batches: the same loss, seen when submitting
                raise lost() from None

        return _windowed(submit, tasks, self.slots * (1 + QUEUED_PER_SLOT), wait, self.should_stop, result)

    def _deaths(self) -> str:
        """How the pool's dead workers ended, as far as the forkserver could tell.

        When one worker dies, the pool terminates the others (SIGTERM): those are named only when no other is.
        """
        ended = [(p.pid, p.exitcode) for p in list((self.pool._processes or {}).values()) if p.exitcode is not None]
        first = [(pid, code) for pid, code in ended if code != -signal.SIGTERM] or ended
        return "; ".join(f"pid {pid}: {_ending(code)}" for pid, code in first) or "killed, or out of memory"

    def worker_pids(self) -> list[int]:
        """The worker processes started so far (every slot's once started: they persist for the sweep)."""
        return sorted(self.pool._processes or {})  # concurrent.futures keeps them by pid

    def cancel(self) -> None:
        self._stop.set()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


class DaskExecutor:
    """An existing Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

    Each batch is one task submitted with ``retries``: a worker lost
    mid-task (killed, its machine gone) costs the task's time, and the
    scheduler runs it again on another worker.

    Raises
    ------
    MissingEnvironment
        Dask distributed is not installed, or nothing answers at ``address``.
    """

    def __init__(self, address: str, *, retries: int = 3, should_stop: Callable[[], str | None] | None = None) -> None:
        from .scheduler import connect  # the address checked, the connection bounded in time

        self.client = connect(address)
        self.retries = retries
        self.should_stop = should_stop
        self.slots = max(1, sum(self.client.nthreads().values()))
        self._pending: set = set()

    def results(self, tasks: Iterable[BatchTask]) -> Iterator[BatchRows]:
        from distributed import wait as dask_wait

        pending = self._pending = set()

        def submit(task: BatchTask):
            future = self.client.submit(run_batch, task, retries=self.retries, pure=False)
            pending.add(future)
            return future

        def wait(waiting: set) -> set:
            try:
                done = set(dask_wait(list(waiting), timeout=POLL_S, return_when="FIRST_COMPLETED").done)
            except TimeoutError:
                return set()
            pending.difference_update(done)
            return done

        # Two batches per thread of the cluster in flight: its scheduler balances them, the rest are cut meanwhile.
        return _windowed(submit, tasks, 2 * self.slots, wait, self.should_stop, _dask_result)

    def cancel(self) -> None:
        if self._pending:
            self.client.cancel(list(self._pending))
            self._pending = set()

    def close(self) -> None:
        self.client.close()


def _dask_result(future) -> BatchRows:
    """A batch's rows; a batch the scheduler gave up (its workers died once too often) is a lost worker."""
    try:
        return future.result()
    except Exception as error:
        if type(error).__name__ != "KilledWorker":  # distributed's, raised when allowed-failures are spent
            raise
        raise WorkerLost(f"the Dask scheduler gave a batch up after its workers died ({one_line(str(error))})") from None


def make_executor(*, workers: int | None = None, scheduler: str | None = None,
                  should_stop: Callable[[], str | None] | None = None) -> Executor:
    """Dask for ``scheduler``; else local worker processes (``workers`` > 1) or this process (``workers`` = 1).

    ``workers`` None is the CPU count.

    Raises
    ------
    BadInput
        ``workers`` below 1.
    MissingEnvironment
        See :class:`DaskExecutor`.
    """
    if scheduler:
        return DaskExecutor(scheduler, should_stop=should_stop)
    count = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise BadInput(f"--workers: expected an integer >= 1, got {workers}")
    return ProcessExecutor(count, should_stop) if count > 1 else InlineExecutor(should_stop)


def run_batches(tasks: Iterable[BatchTask], executor: Executor, *,
                on_batch: Callable[[BatchRows], None] | None = None) -> str | None:
    """Run ``tasks`` on ``executor``, calling ``on_batch`` with each batch's rows as it completes.

    Returns
    -------
    str or None
        The signal that stopped the work (the executor is then cancelled), or None when every batch completed.

    Raises
    ------
    Exception
        Whatever a batch or ``on_batch`` raised (the executor is cancelled first).
    """
    try:
        for rows in executor.results(tasks):
            if on_batch is not None:
                on_batch(rows)
    except Interrupted as stop:
        executor.cancel()
        return stop.signal_name
    except BaseException:
        executor.cancel()
        raise
    return None

