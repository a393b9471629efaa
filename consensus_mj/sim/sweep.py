"""Monte-Carlo sweeps: many runs of one scenario, packed into few simulations.

Batching. Points that share structure (team size, axes, plant kind and every
``[plant]`` key, control period, exosystem ``W`` and ``C``, schedule,
duration, divergence limit) are packed side by side: one MuJoCo model (or
ideal plant) holding ``B`` independent copies of the team (no contacts, so
the copies never interact) and one :class:`~consensus_mj.control.packed.PackedDOBC`
that keeps every copy's own maps (graphs, reference, gamma, observer gain K
may differ per copy). Metrics are one
:class:`~consensus_mj.sim.metrics.MetricsAccumulator` per copy, fed the
copy's slice of every sample block. Teams of more than 16 agents, and
batches of one point, run through :func:`~consensus_mj.sim.pipeline.execute`
unchanged. A packed batch in which any copy diverges (or MuJoCo warns) is
run again one point at a time, so that every row is what ``consensus-mj run``
of that point gives.

Executors. :func:`run_batch` is a plain, picklable function of plain data;
an executor (:class:`InlineExecutor`, :class:`LocalExecutor` for worker
processes, :class:`DaskExecutor` for a Dask distributed cluster) submits it
and hands back futures; :func:`sweep_rows` drives any of them.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import math
import multiprocessing
import os
import signal
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..control.dobc import SampledDOBC, reference_samples
from ..spec.scenario import Scenario, ScenarioError
from ..spec.setup import Setup, physics_substeps, realize
from .loop import DivergenceGuard, Interrupted, run_loop
from .metrics import MetricsAccumulator
from .pipeline import controller_parameters, execute, make_plant, prepare_setup
from .results import rms_ratio

__all__ = [
    "METRICS", "SweepPoint", "structure_key", "make_batches", "run_batch", "execute_packed",
    "InlineExecutor", "LocalExecutor", "DaskExecutor", "sweep_rows", "make_points", "make_executor", "check_points", "AGENTS_PER_BATCH", "PACK_MAX_AGENTS",
]

METRICS = ("rms_after_transient", "max_abs_after_transient", "settling_time", "rms_estimation_error")
AGENTS_PER_BATCH = 256  # MuJoCo steps fastest per agent around 100-300 bodies per model
PACK_MAX_AGENTS = SampledDOBC.DENSE_MAX_AGENTS  # teams up to this size are packed (their single-run maps are dense)


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: its index in the plan, swept values, seed and validated scenario."""

    index: int
    values: tuple
    seed: int
    scenario: Scenario


def structure_key(s: Scenario, plant: str) -> tuple:
    """What runs must share to be packed into one simulation."""
    p = s.plant
    # Every plant key (robot, servo, wheels, friction, ...): one packed model holds one robot kind.
    physics = tuple(getattr(p, f.name) for f in dataclasses.fields(p) if f.name != "kind") if plant == "mujoco" else ()
    return (
        plant, physics, s.n_agents, s.axes, s.control_period, s.duration, s.W.tobytes(), s.W.shape, s.C.tobytes(),
        s.switch_period, s.switch_times, s.switch_sequence, len(s.graphs) or (s.generated.modes if s.generated else 0),
        s.divergence_limit,
    )


def make_batches(points: list[SweepPoint], plant: str, *, workers: int, agents_per_batch: int | None = None) -> list[list[SweepPoint]]:
    """Group ``points`` by :func:`structure_key` and cut the groups into batches.

    A batch holds at most ``agents_per_batch`` agents (at least one point),
    and a group is cut into at least ``workers`` batches when it has that many
    points, so that every worker has work.
    """
    agents_per_batch = AGENTS_PER_BATCH if agents_per_batch is None else agents_per_batch
    groups: dict[tuple, list[SweepPoint]] = {}
    for point in points:
        groups.setdefault(structure_key(point.scenario, plant), []).append(point)
    batches = []
    for group in groups.values():
        n = group[0].scenario.n_agents
        if n > PACK_MAX_AGENTS or (group[0].scenario.plant.contacts and plant == "mujoco"):  # copies must not collide
            batches.extend([p] for p in group)
            continue
        size = max(1, min(agents_per_batch // n, math.ceil(len(group) / max(1, workers))))
        batches.extend(group[i : i + size] for i in range(0, len(group), size))
    return batches


# ------------------------------------------------------------ running ---


class BlockMetrics:
    """One :class:`MetricsAccumulator` per packed team, fed its slice of every block of samples."""

    def __init__(self, accumulators: list[MetricsAccumulator], n: int) -> None:
        self.accumulators, self.n = accumulators, n

    def update(self, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, d: np.ndarray, d_hat: np.ndarray) -> None:
        n = self.n
        for b, acc in enumerate(self.accumulators):
            rows = slice(b * n, (b + 1) * n)
            acc.update(t, x[:, rows], x_ref[:, b], d[:, rows], d_hat[:, rows])


class PackedGuard(DivergenceGuard):
    """:class:`DivergenceGuard` with one reference per packed team (``x_ref`` (K + 1, B, A))."""

    def __init__(self, *, limit: float, t: np.ndarray, x_ref: np.ndarray, n: int) -> None:
        super().__init__(limit=limit, t=t, x_ref=x_ref)
        self.n = n

    def check(self, x: np.ndarray, first: int):
        k, B = len(x), self.x_ref.shape[1]
        return self.first_cut(x.reshape(k, B, self.n, -1) - self.x_ref[first : first + k, :, None, :], first)


def _pack_setup(setups: list[Setup]) -> Setup:
    """One set-up holding every team side by side (agents block-major); for the plant."""
    s0 = setups[0].scenario
    xi0 = np.concatenate([su.scenario.xi0 for su in setups], axis=0)
    x0 = np.concatenate([su.initial_positions for su in setups], axis=0)
    packed = dataclasses.replace(s0, n_agents=len(setups) * s0.n_agents, xi0=xi0, name=f"{s0.name}-packed")
    return Setup(scenario=packed, graphs=setups[0].graphs, schedule=setups[0].schedule, initial_positions=x0,
                 reference=setups[0].reference)


def execute_packed(scenarios: list[Scenario], plant: str, *, dobc: bool = True,
                   should_stop: Callable[[], str | None] | None = None) -> tuple[list[dict] | None, float, str]:
    """Run ``scenarios`` (one :func:`structure_key`) as one packed simulation.

    Returns
    -------
    rows : list of dict or None
        The metrics of each scenario; None when the packed run did not end ``ok``.
    wall : float
        Seconds of the loop.
    status : str
    """
    from ..control.packed import PackedDOBC

    setups = [realize(s) for s in scenarios]
    s0 = scenarios[0]
    n, B = s0.n_agents, len(setups)
    if plant == "mujoco":
        physics_substeps(s0)
    controller = PackedDOBC([controller_parameters(su, dobc=dobc) for su in setups])
    packed = _pack_setup(setups)
    plant_ = make_plant(packed, plant)
    n_steps = s0.n_control_steps()
    x_ref = np.ascontiguousarray(np.stack([reference_samples(su.reference, s0.control_period, n_steps)[0] for su in setups], axis=1))
    t = np.arange(n_steps + 1) * s0.control_period
    accs = [MetricsAccumulator(n, s.n_axes, transient=s.transient, tolerance=s.settling_tolerance, axes=s.axes) for s in scenarios]
    modes = setups[0].modes()
    out = run_loop(
        controller, plant_, x0=packed.initial_positions, xi0=packed.scenario.xi0, modes=modes,
        mode_names=[g.name for g in setups[0].graphs], x_ref=x_ref, control_period=s0.control_period,
        metrics=BlockMetrics(accs, n), stride=n_steps + 1, divergence_limit=s0.divergence_limit,
        should_stop=should_stop, guard=PackedGuard(limit=s0.divergence_limit, t=t, x_ref=x_ref, n=n),
    )
    if out.status == "interrupted":
        raise Interrupted(out.interrupted_by or "SIGINT")
    if out.status != "ok":
        return None, out.wall_time_s, out.status
    rows = []
    for acc in accs:
        tracking, disturbance = acc.result()
        rows.append(_row("ok", tracking, disturbance, out.wall_time_s / B))
    return rows, out.wall_time_s, out.status


def _row(status: str, tracking, disturbance, wall: float) -> dict:
    return {
        "status": status,
        "rms_after_transient": tracking.rms_after_transient,
        "max_abs_after_transient": tracking.max_abs_after_transient,
        "settling_time": tracking.settling_time,
        "rms_estimation_error": disturbance.rms_estimation_error_after_transient,
        "wall_time_s": wall,
    }


def _single(s: Scenario, plant: str, *, dobc: bool, should_stop) -> dict:
    prepared = prepare_setup(realize(s), plant=plant, allow_unproven=True)  # every point was gated by check_points
    result = execute(prepared, dobc=dobc and s.observer, should_stop=should_stop)
    if result.status == "interrupted":
        raise Interrupted(result.interrupted_by or "SIGINT")
    m = result.metrics
    return _row(m.status, m.tracking, m.disturbance, m.wall_time_s)


def _run_points(scenarios: list[Scenario], plant: str, *, dobc: bool, should_stop) -> list[dict]:
    if len(scenarios) > 1:
        rows, _, _ = execute_packed(scenarios, plant, dobc=dobc, should_stop=should_stop)
        if rows is not None:
            return rows
    return [_single(s, plant, dobc=dobc, should_stop=should_stop) for s in scenarios]


def run_batch(batch: list[tuple[int, Scenario]], plant: str, compare: bool = False,
              should_stop: Callable[[], str | None] | None = None) -> list[tuple[int, dict]]:
    """Run one batch; returns ``(point index, row)`` for every point (picklable in and out).

    With ``compare`` every point also runs without the observer and its row
    gets ``dobc_improvement`` (rms without / rms with).
    """
    indices = [i for i, _ in batch]
    scenarios = [s for _, s in batch]
    rows = _run_points(scenarios, plant, dobc=True, should_stop=should_stop)
    if compare:
        open_rows = _run_points(scenarios, plant, dobc=False, should_stop=should_stop)
        for row, off in zip(rows, open_rows):
            row["dobc_improvement"] = rms_ratio(off["rms_after_transient"], row["rms_after_transient"]) if off["status"] == "ok" else None
            row["wall_time_s"] += off["wall_time_s"]
    return list(zip(indices, rows))


def check_points(points: list[SweepPoint], plant: str, *, allow_unproven: bool) -> None:
    """Realize, prove and gate every point (eigenvalues cached per distinct graph); raise on the first refused one."""
    for point in points:
        prepare_setup(realize(point.scenario), plant=plant, allow_unproven=allow_unproven)


# ----------------------------------------------------------- executors ---


def _ignore_sigint() -> None:
    """Worker processes leave SIGINT (a terminal's Ctrl-C reaches the whole group) to the driver."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class InlineExecutor:
    """Runs each batch in this process when waited for (``should_stop`` reaches the loop)."""

    slots = 1

    def __init__(self, should_stop: Callable[[], str | None] | None = None) -> None:
        self.should_stop = should_stop

    def submit(self, fn, *args) -> cf.Future:
        future: cf.Future = cf.Future()
        future._call = (fn, args)  # type: ignore[attr-defined]
        return future

    def wait(self, futures: set, timeout: float) -> tuple[set, set]:
        future = next(iter(futures))
        fn, args = future._call  # type: ignore[attr-defined]
        try:
            future.set_result(fn(*args, should_stop=self.should_stop))
        except BaseException as error:  # noqa: BLE001 - Interrupted included: handed to the driver
            future.set_exception(error)
        return {future}, set(futures) - {future}

    def close(self, *, cancel: bool) -> None:
        pass


class LocalExecutor:
    """Worker processes on this machine (``concurrent.futures.ProcessPoolExecutor``, forkserver or spawn)."""

    def __init__(self, workers: int) -> None:
        methods = multiprocessing.get_all_start_methods()
        context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_ignore_sigint)
        self.slots = workers

    def submit(self, fn, *args) -> cf.Future:
        return self.pool.submit(fn, *args)

    def wait(self, futures: set, timeout: float) -> tuple[set, set]:
        done, pending = cf.wait(futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return set(done), set(pending)

    def close(self, *, cancel: bool) -> None:
        if cancel:
            processes = list(getattr(self.pool, "_processes", {}).values())  # the workers this pool started
            self.pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                if process.is_alive():
                    process.terminate()
            for process in processes:
                process.join(timeout=5)
        else:
            self.pool.shutdown(wait=True)


class DaskExecutor:
    """An existing Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

    Each batch is one task submitted with ``retries``: a worker lost
    mid-task (killed, its machine gone) costs the task's time, and the
    scheduler runs it again on another worker.
    """

    def __init__(self, address: str, *, retries: int = 3) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise ScenarioError("--scheduler: needs Dask distributed: python -m pip install 'consensus_mj[distributed]'") from None
        try:
            self.client = Client(address, timeout="10s")
        except (OSError, TimeoutError) as error:
            raise ScenarioError(f"--scheduler: cannot connect to {address} ({' '.join(str(error).split())})") from None
        self.retries = retries
        self.slots = max(1, sum(self.client.nthreads().values()))

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, retries=self.retries, pure=False)

    def wait(self, futures: set, timeout: float) -> tuple[set, set]:
        from distributed import wait
        from distributed.client import FIRST_COMPLETED

        try:
            result = wait(list(futures), timeout=timeout, return_when=FIRST_COMPLETED)
        except TimeoutError:
            return set(), set(futures)
        return set(result.done), set(result.not_done)

    def close(self, *, cancel: bool) -> None:
        self.client.close()


# ------------------------------------------------------------- helpers ---


def make_points(scenario: Scenario, plan, *, plant: str | None = None) -> list[SweepPoint]:
    """Every point of ``plan`` (a :class:`~consensus_mj.spec.points.SweepPlan`) applied to ``scenario`` and validated.

    ``plant`` (``--plant``) overrides each point's ``plant.kind``.

    Raises
    ------
    ScenarioError
        The first invalid point (one line naming the ``--set`` key).
    """
    from ..spec.points import apply_point

    points = []
    for index, (values, seed) in enumerate(plan.points()):
        s = apply_point(scenario, plan.keys, values, seed)
        if plant is not None and plant != s.plant.kind:
            s = s.replace(plant=dataclasses.replace(s.plant, kind=plant))
        points.append(SweepPoint(index=index, values=values, seed=seed, scenario=s))
    return points


def make_executor(*, workers: int | None, scheduler: str | None, should_stop=None):
    """Dask for ``scheduler``; else worker processes (``workers`` > 1) or this process."""
    if scheduler:
        return DaskExecutor(scheduler)
    workers = (os.cpu_count() or 1) if workers is None else workers
    return LocalExecutor(workers) if workers > 1 else InlineExecutor(should_stop)


def sweep_rows(points: list[SweepPoint], *, workers: int | None = None, scheduler: str | None = None, compare: bool = False,
               should_stop=None, on_rows: Callable[[list[tuple[int, dict]]], None] | None = None) -> tuple[dict[int, dict], str | None]:
    """Run ``points`` (grouped into batches per plant kind); returns rows by point index and the stopping signal, if any."""
    executor = make_executor(workers=workers, scheduler=scheduler, should_stop=should_stop)
    n_workers = executor.slots
    by_plant: dict[str, list[SweepPoint]] = {}
    for p in points:
        by_plant.setdefault(p.scenario.plant.kind, []).append(p)
    plan = []
    for plant, group in by_plant.items():
        for batch in make_batches(group, plant, workers=n_workers):
            plan.append((plant, batch))
    rows: dict[int, dict] = {}
    futures = {executor.submit(run_batch, [(p.index, p.scenario) for p in batch], plant, compare) for plant, batch in plan}
    stopped = None
    try:
        while futures:
            if should_stop is not None and should_stop():
                stopped = should_stop()
                break
            done, futures = executor.wait(futures, 0.2)
            for future in done:
                try:
                    result = future.result()
                except Interrupted as stop:
                    stopped = stop.signal_name
                    continue
                rows.update(result)
                if on_rows is not None:
                    on_rows(result)
            if stopped:
                break
    finally:
        executor.close(cancel=bool(futures) or bool(stopped))
    return rows, stopped
