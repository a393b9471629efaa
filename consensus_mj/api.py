"""The Python API: the same pipeline as the command line.

>>> import consensus_mj
>>> run = consensus_mj.simulate("paper-case2-dobc", plant="ideal")  # 60 s on the paper's model (3), DOBC
>>> run.status, run.x.shape
(<RunStatus.OK: 'ok'>, (6001, 4, 2))
>>> round(run.metrics.tracking.rms_after_transient, 4)  # m, over [30, 60] s
0.011

A study, without writing a directory (rows are typed; ``.dataframe()`` needs pandas):

>>> study = consensus_mj.sweep("paper-case2-dobc", seeds="1-4", set={"controller.gamma": [1.0, 2.0]},
...                            plant="ideal", duration=10.0, workers=1)
>>> len(study.rows), study.keys
(8, ('controller.gamma',))
>>> sorted({row.status for row in study.rows})
[<RunStatus.OK: 'ok'>]
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .core.enums import Intersample, LawKind, PlantKind, Robot, RunStatus
from .core.errors import BadInput, ConsensusError, Interrupted, MissingEnvironment, WriteFault
from .model.certificate import Certificate
from .sim.pipeline import Prepared, apply_overrides, compare, execute_batch, make_plant, prepare
from .sim.results import CompareMetrics, RunMetrics, RunResult
from .sim.sweep import SweepRow
from .spec.scenario import ScenarioError, load_scenario, parse_scenario
from .spec.schema import Scenario

__all__ = [
    "load_scenario", "parse_scenario", "prepare", "execute", "execute_batch", "simulate", "compare", "sweep",
    "make_plant", "apply_overrides", "Prepared", "Run", "RunResult", "RunMetrics", "CompareMetrics", "Study",
    "SweepRow", "Certificate", "Scenario", "ScenarioError", "ConsensusError", "BadInput", "MissingEnvironment",
    "WriteFault", "Interrupted", "PlantKind", "Robot", "Intersample", "LawKind", "RunStatus",
]


def _shown(value: Any) -> str:
    kind = type(value).__name__
    return f"{value!r} (of type {kind})" if len(repr(value)) <= 60 else f"a value of type {kind}"


def _flag(name: str, value: Any) -> bool:
    """A boolean keyword: True or False, nothing taken for one (``dobc='no'`` is not True)."""
    if not isinstance(value, bool):
        raise BadInput(f"keyword {name}: expected True or False, got {_shown(value)}")
    return value


def _path(name: str, value: Any) -> Path:
    if isinstance(value, bytes) or not isinstance(value, (str, os.PathLike)):
        raise BadInput(f"keyword {name}: expected a path, got {_shown(value)}")
    return Path(value)


def _scenario_arg(value: Any) -> None:
    if isinstance(value, bytes) or not isinstance(value, (Scenario, str, os.PathLike)):
        raise BadInput(f"keyword scenario: expected a Scenario, a path or a bundled scenario's name, got {_shown(value)}")


def _optional(name: str, value: Any, kinds: tuple[type, ...], what: str) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, kinds)):
        raise BadInput(f"keyword {name}: expected {what} or None, got {_shown(value)}")


@dataclass
class Run(RunResult):
    """A :class:`~consensus_mj.sim.results.RunResult` that knows its prepared run: it can write itself.

    >>> run = simulate("paper-case2-dobc", plant="ideal", duration=2.0)
    >>> import tempfile, os
    >>> out = run.write(os.path.join(tempfile.mkdtemp(), "run"))
    >>> sorted(p.name for p in out.iterdir())
    ['metrics.json', 'recording.rrd', 'scenario.toml', 'trajectory.npz']
    """

    prepared: Prepared | None = None

    def _prepared(self) -> Prepared:
        if self.prepared is None:
            raise BadInput("this result has no prepared run to write (make it with consensus_mj.simulate or execute)")
        return self.prepared

    def write(self, run_dir: str | Path, *, force: bool = False, record: bool = True) -> Path:
        """Write the run directory ``run_dir`` exactly as ``consensus-mj run`` does; returns it.

        Raises
        ------
        BadInput
            ``run_dir`` exists (without ``force``) or cannot be a run directory.
        WriteFault
            A file could not be written (what was complete is kept).
        """
        from .io.provenance import provenance
        from .io.rundir import OutputOptions, RunDirectory, write_run

        run_dir = _path("run_dir", run_dir)
        force, record = _flag("force", force), _flag("record", record)
        prepared = self._prepared()
        model_xml = getattr(make_plant(prepared), "model_xml", None) if prepared.plant == PlantKind.MUJOCO else None
        with RunDirectory(Path(run_dir), force=force) as rundir:
            written = write_run(rundir, {"": (prepared, self)}, combined=None, model_xml=model_xml,
                                options=OutputOptions(record=record), provenance=provenance(argv=None,
                                                                                          overrides=prepared.overrides))
        if written.failure is not None:
            raise WriteFault(written.failure)
        return Path(run_dir)

    def recording(self, path: str | Path) -> Path:
        """Write the rerun recording of this run to ``path`` (an ``.rrd`` file; missing parents are created); returns it."""
        from .io.outputs import check_output_path, make_directories
        from .io.recording import write_recording

        path = _path("path", path)
        prepared = self._prepared()
        check_output_path(path, what="recording")
        try:
            make_directories(path.parent)
        except OSError as error:
            raise WriteFault(f"{path.parent}: cannot create directory ({error.strerror or error})") from None
        write_recording(Path(path), prepared, [("", "", self, prepared.certificate)])
        return Path(path)


def _as_run(result: RunResult, prepared: Prepared) -> Run:
    values = {f.name: getattr(result, f.name) for f in fields(RunResult)}
    return Run(**values, prepared=prepared)


def execute(prepared: Prepared, **options: Any) -> Run:
    """Run one prepared scenario (options as :func:`~consensus_mj.sim.pipeline.execute_batch`)."""
    if not isinstance(prepared, Prepared):
        raise BadInput(f"keyword prepared: expected a Prepared (consensus_mj.prepare), got {_shown(prepared)}")
    return _as_run(execute_batch([prepared], **options)[0], prepared)


def simulate(scenario: Scenario | str | Path, plant: str | None = None, *, allow_unproven: bool = False,
             seed: int | None = None, duration: float | None = None, dobc: bool = True,
             readable_controller: bool = False) -> Run:
    """Run a scenario and return its arrays and metrics.

    Parameters
    ----------
    scenario : Scenario, str or Path
        A loaded scenario, a path, or a bundled scenario's name.
    plant : {"ideal", "mujoco"} or None
        None uses the scenario's ``plant.kind``.
    allow_unproven : bool
        Run a law the gate refuses (recorded as an event).
    seed, duration : optional overrides (a changed duration keeps the evaluation window's fraction)
    dobc : bool
        False runs law (7) without the observer (gated on its own certificate).

    Returns
    -------
    Run
        ``t (T,)``, ``x, v, u, d, d_hat (T, n, A)``, ``x_ref (T, A)``, ``mode (T,)``, ``status``,
        ``metrics`` (:class:`RunMetrics`); ``write(dir)`` and ``recording(path)``.
    """
    _scenario_arg(scenario)
    _optional("plant", plant, (str,), "a plant kind ('ideal', 'mujoco')")
    dobc, allow_unproven = _flag("dobc", dobc), _flag("allow_unproven", allow_unproven)
    readable_controller = _flag("readable_controller", readable_controller)
    prepared = prepare(scenario, plant=plant, seed=seed, duration=duration, dobc=dobc, allow_unproven=allow_unproven)
    return execute(prepared, readable_controller=readable_controller)


@dataclass(frozen=True)
class Study:
    """The rows of a sweep run from Python (:func:`sweep`), in plan order."""

    keys: tuple[str, ...]
    rows: tuple[SweepRow, ...]

    def dataframe(self) -> Any:
        """The rows as a pandas DataFrame (one column per swept key, then seed, status and the metrics)."""
        try:
            import pandas
        except ImportError:
            raise MissingEnvironment("Study.dataframe needs pandas: python -m pip install pandas") from None
        records = [{**dict(zip(self.keys, row.values)), "seed": row.seed,
                    **{f.name: getattr(row, f.name) for f in fields(SweepRow) if f.name not in ("values", "seed")}}
                   for row in self.rows]
        return pandas.DataFrame.from_records(records)


def sweep(scenario: Scenario | str | Path, *, seeds: str | Sequence[int] = "", set: Mapping[str, Sequence[Any]] | None = None,
          plant: str | None = None, duration: float | None = None, workers: int | None = 1, compare: bool = False,
          allow_unproven: bool = False) -> Study:
    """Run a Monte-Carlo sweep in memory (no directory): every seed times the product of the swept values.

    Parameters
    ----------
    seeds : str or sequence of int
        ``"1-256"``, ``"1,5,9"``, or the seeds themselves (default: the scenario's seed).
    set : mapping
        Key path -> values (``{"controller.gamma": [1.0, 2.0]}``), validated like a file.
    plant, duration : optional overrides of every point
    workers : int or None
        Local worker processes (1 runs in this process; None: the CPU count).

    Raises
    ------
    ScenarioError
        A bad point (one line naming the key), before anything runs.
    """
    from .sim.sweep import make_batches, make_executor, run_batches, validate_points
    from .spec.points import API_FLAGS, SweptKey, plan_points

    _scenario_arg(scenario)
    compare, allow_unproven = _flag("compare", compare), _flag("allow_unproven", allow_unproven)
    _optional("plant", plant, (str,), "a plant kind ('ideal', 'mujoco')")
    _optional("workers", workers, (int,), "an integer >= 1")
    if workers is not None and workers < 1:
        raise BadInput(f"keyword workers: expected an integer >= 1 or None, got {workers}")
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    base = apply_overrides(base, duration=duration)
    plan = plan_points(_seeds_text(seeds) or str(base.seed), _swept(set, SweptKey), plant=plant, flags=API_FLAGS)
    points = validate_points(base, plan, compare=compare, allow_unproven=allow_unproven)
    executor = make_executor(workers=workers)
    rows: dict[int, SweepRow] = {}
    try:
        tasks = make_batches(base, points, workers=executor.slots, compare=compare, allow_unproven=allow_unproven)
        stopped = run_batches(tasks, executor, on_batch=lambda batch: rows.update(batch))
    finally:
        executor.close()
    if stopped:
        raise Interrupted(stopped)
    return Study(keys=plan.keys, rows=tuple(rows[p.point.index] for p in points))


def _seeds_text(seeds: Any) -> str:
    """``seeds`` of :func:`sweep` as the seed text ``plan_points`` reads."""
    if isinstance(seeds, str):
        return seeds
    if isinstance(seeds, Sequence) and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        return ",".join(str(s) for s in seeds)
    raise BadInput(f"keyword seeds: expected a text such as '1-256' or a sequence of integer seeds, got {_shown(seeds)}")


def _swept(values: Any, kind: Any) -> list:
    """``set`` of :func:`sweep` as swept keys (each key a text, its values a list or tuple)."""
    if values is None:
        return []
    if not isinstance(values, Mapping):
        raise BadInput(f"keyword set: expected a mapping of key paths to lists of values, got {_shown(values)}")
    out = []
    for key, listed in values.items():
        if not isinstance(key, str):
            raise BadInput(f"keyword set: expected key paths as text, got {_shown(key)}")
        if not isinstance(listed, (list, tuple)):
            raise BadInput(f"keyword set: {key}: expected a list of values, got {_shown(listed)}")
        out.append(kind.of_values(key, list(listed)))
    return out
