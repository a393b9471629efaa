"""Sweeps: points, packing equals single runs, the sweep directory, resume, divergence, executors.

The sweep is tested through its Python services (``validate_points``,
``make_batches``, ``run_batch``, ``run_sweep``); the command-line tests at the
end wait for the CLI port (skipped) and use the command lines of the README.
"""

from __future__ import annotations

import csv
import json
import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from consensus_mj.core.enums import RunStatus
from consensus_mj.core.errors import BadInput
from consensus_mj.io.sweepdir import SweepRefused, run_sweep, worst_point
from consensus_mj.io.sweepout import ADDED_0_4, as_written, read_sweep_rows
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim import sweep as sw
from consensus_mj.sim.pipeline import execute, prepare
from consensus_mj.sim.proof import Unproven
from consensus_mj.spec.points import parse_seeds, plan_points
from consensus_mj.spec.scenario import ScenarioError, load_scenario

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()
ROW_METRICS = (*sw.METRICS, "dobc_improvement")


def short(tmp_path: Path, *, plant: str = "ideal", duration: float = 4.0, extra: str = "") -> Path:
    """The paper case, shortened (one topology mode up to 5 s), on ``plant``, without the bundled bounds."""
    text = BASE.split("[regression]")[0].replace('kind = "mujoco"', f'kind = "{plant}"')
    text = text.replace("duration = 60.0 ", f"duration = {duration} ").replace("transient = 30.0", f"transient = {duration / 2}")
    path = tmp_path / "short.toml"
    path.write_text(text + extra)
    return path


def rows_of(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def without_wall(rows):
    """Rows (dicts or SweepRows) without their wall time, the one column that differs between equal runs."""
    return [{k: v for k, v in r.items() if k != "wall_time_share_s"} if isinstance(r, dict) else replace(r, wall_time_share_s=0.0)
            for r in rows]


def single_run(scenario, *, dobc: bool = True):
    """The metrics of ``consensus-mj run`` of a point: the pipeline, a batch of one."""
    return execute(prepare(scenario, dobc=dobc, allow_unproven=True)).metrics


def wait_until(condition, *, timeout: float, what: str) -> None:
    """Poll ``condition`` until it holds (a condition, not a duration, ends the wait)."""
    deadline = time.monotonic() + timeout
    event = threading.Event()
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        event.wait(0.02)


# ------------------------------------------------------------------ points ---


def test_seeds_and_the_product_of_values():
    assert parse_seeds("1-4") == (1, 2, 3, 4) and parse_seeds("1,5,9") == (1, 5, 9) and parse_seeds("3") == (3,)
    assert parse_seeds("1-4,9,2") == (1, 2, 3, 4, 9)
    plan = plan_points("1-3", ["controller.gamma=0.5,1,2", "plant.kv=50,200"])
    points = plan.points()
    assert len(plan) == len(points) == 18 and plan.keys == ("controller.gamma", "plant.kv")
    assert [p.index for p in points] == list(range(18))
    assert [(p.values, p.seed) for p in points[:4]] == [((0.5, 50), 1), ((0.5, 50), 2), ((0.5, 50), 3), ((0.5, 200), 1)]
    assert len({(p.values, p.seed) for p in points}) == 18
    assert plan.values_of(points[-1]) == {"controller.gamma": 2, "plant.kv": 200, "seed": 3}
    assert plan.labels_of(points[0])["controller.gamma"] == "--set controller.gamma=0.5"
    for bad in ("1-", "a", "5-2"):
        with pytest.raises(ScenarioError, match="--seeds"):
            parse_seeds(bad)
    for sets, match in ((["seed=1,2"], "sweep seeds with --seeds"), (["plant.kv=1", "plant.kv=2"], "given twice"),
                        (["controller.gamma"], "expected KEY=V1,V2"), (["controller.gamma=1,,2"], "no empty values")):
        with pytest.raises(ScenarioError, match=match):
            plan_points("1", sets)
    with pytest.raises(ScenarioError, match="--plant: --set plant.kind sweeps the plant already"):
        plan_points("1", ["plant.kind=ideal,mujoco"], plant="ideal")


def test_a_point_is_the_scenario_with_its_keys_set_and_validated(tmp_path):
    base = load_scenario(short(tmp_path))
    plan = plan_points("7", ["controller.gamma=1.5", "topology.graphs[0].pinned=[2]"], plant="mujoco")
    point = plan.scenario_of(base, plan.points()[0])
    assert (point.seed, point.controller.gamma, point.plant.kind.value) == (7, 1.5, "mujoco")
    assert point.topology.graphs[0].pinned == ((2, 1.0),)
    assert point.source_bytes == base.source_bytes and base.seed == 1  # the base is unchanged (frozen)


@pytest.mark.parametrize("flag, message", [
    ("controller.gamma=1,-2", "--set controller.gamma=-2: expected a number > 0, got -2"),
    ("controller.gammma=1", "--set controller.gammma=1: unknown key"),
    ("plant.kind=ideal,wheels", "--set plant.kind=wheels: expected one of"),
    ("topology.graphs[9].pinned=[2]", "--set topology.graphs[9].pinned=[2]: no entry [9] in the scenario file"),
])
def test_a_bad_set_value_is_one_line_naming_what_was_typed_and_nothing_is_written(tmp_path, flag, message):
    out = tmp_path / "out"
    with pytest.raises(ScenarioError) as caught:
        run_sweep(load_scenario(short(tmp_path)), plan_points("1-2", [flag]), out=out, workers=1)
    text = str(caught.value)
    assert text.startswith(message) and "\n" not in text, text
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["short.toml"]


def test_a_point_the_gate_refuses_stops_the_sweep_before_anything_runs(tmp_path):
    out = tmp_path / "no"
    with pytest.raises(Unproven, match=r"^sweep point controller.gamma=40, seed 1: short.toml: controller.gamma: 40 is not"):
        run_sweep(load_scenario(short(tmp_path)), plan_points("1", ["controller.gamma=40"]), out=out, workers=1)
    assert not out.exists()


# ---------------------------------------------------------- exactness ---


def _packed_rows(scenario, plan, **options):
    """(point scenario, row) of every point, all run as one packed batch."""
    points = sw.validate_points(scenario, plan, **options)
    batches = sw.make_batches(scenario, points, workers=1, **options)
    assert len(batches) == 1 and batches[0].packed and len(batches[0].points) == len(points)
    rows = dict(sw.run_batch(batches[0]))
    return [(p.scenario_of(scenario), rows[p.point.index]) for p in points]


def _assert_rows_equal_single_runs(pairs, *, compare: bool = False):
    for point, row in pairs:
        single = single_run(point)
        assert row.status == single.status == RunStatus.OK
        assert row.rms_after_transient == single.tracking.rms_after_transient  # bit for bit
        assert row.max_abs_after_transient == single.tracking.max_abs_after_transient
        assert row.settling_time == single.tracking.settling_time
        assert row.rms_estimation_error == single.disturbance.rms_estimation_error_after_transient
        if compare:
            law7 = single_run(point, dobc=False)
            assert row.dobc_improvement == law7.tracking.rms_after_transient / single.tracking.rms_after_transient


def test_packed_rows_equal_single_runs_bit_for_bit_ideal(tmp_path):
    base = load_scenario(short(tmp_path, duration=4.0))
    pairs = _packed_rows(base, plan_points("1-3", ["controller.gamma=1.0,2.0"]), compare=True)  # gamma differs per team
    _assert_rows_equal_single_runs(pairs, compare=True)


def test_packed_rows_equal_single_runs_bit_for_bit_on_mujoco(tmp_path):
    base = load_scenario(short(tmp_path, plant="mujoco", duration=2.0))
    _assert_rows_equal_single_runs(_packed_rows(base, plan_points("1-3", ["controller.gamma=1.5,2.0"])))


def test_a_packed_batch_with_a_diverging_run_is_run_again_point_by_point(tmp_path, monkeypatch):
    base = load_scenario(short(tmp_path, duration=4.0))
    plan = plan_points("1-2", ["controller.gamma=2,40", "metrics.divergence_limit=20"])
    calls = []
    packed, single = sw.execute_batch, sw.execute
    monkeypatch.setattr(sw, "execute_batch", lambda batch, **k: calls.append(len(batch)) or packed(batch, **k))
    monkeypatch.setattr(sw, "execute", lambda p, **k: calls.append(1) or single(p, **k))
    pairs = _packed_rows(base, plan, allow_unproven=True)
    assert calls == [4, 1, 1, 1, 1]  # the packed simulation, then one run per point
    status = {(row.values[0], row.seed): row.status for _, row in pairs}
    assert status == {("2", 1): RunStatus.OK, ("2", 2): RunStatus.OK,
                      ("40", 1): RunStatus.DIVERGED, ("40", 2): RunStatus.DIVERGED}
    _assert_rows_equal_single_runs([(p, row) for p, row in pairs if row.status == RunStatus.OK])


def test_points_that_differ_in_any_plant_key_are_never_packed_together():
    """A packed model holds one robot: a wheel_kv (or friction, handle_offset, kv) sweep must not share point 0's physics."""
    base = load_scenario("diffdrive-team").with_values({"duration": 2.0, "transient": 1.0})
    for key, values in (("wheel_kv", "0.0033,0.002"), ("friction", "1.0,0.6"), ("handle_offset", "0.08,0.04"),
                        ("kv", "200.0,50.0"), ("contacts", "false,true")):
        points = sw.validate_points(base, plan_points("1", [f"plant.{key}={values}"]))
        assert points[0].structure != points[1].structure, key
        assert all(len(batch.points) == 1 for batch in sw.make_batches(base, points, workers=1)), key
    same = sw.validate_points(base, plan_points("1-3"))  # the control: seeds alone share one model
    assert [len(b.points) for b in sw.make_batches(base, same, workers=1)] == [3]


def test_batches_hold_at_most_the_agent_limit_and_feed_every_worker(tmp_path):
    base = load_scenario(short(tmp_path))
    points = sw.validate_points(base, plan_points("1-10"))
    assert [len(b.points) for b in sw.make_batches(base, points, workers=1, agents_per_batch=12)] == [3, 3, 3, 1]
    assert len(sw.make_batches(base, points, workers=4)) >= 4
    assert [len(b.points) for b in sw.make_batches(base, points, workers=1)] == [10]
    assert len(pickle.dumps(sw.make_batches(base, points, workers=1)[0])) < 20_000  # plain data: one scenario, 10 points


# ------------------------------------------------------------- directory ---


def test_sweep_directory_rows_equal_pipeline_runs_and_summary(tmp_path):
    path = short(tmp_path)
    scenario = load_scenario(path)
    out = tmp_path / "sw"
    progress = []
    outcome = run_sweep(scenario, plan_points("1-3", ["controller.gamma=1,2"]), out=out, workers=1, compare=True,
                        argv=["consensus-mj", "sweep", "..."], on_progress=lambda done, planned: progress.append(done))
    assert outcome.complete and outcome.planned == 6 and outcome.ran == 6 and outcome.interrupted_by is None
    assert progress[0] == 0 and progress[-1] == 6
    rows = rows_of(out / "runs.csv")
    assert [r["seed"] for r in rows] == ["1", "2", "3"] * 2 and {r["status"] for r in rows} == {"ok"}
    assert list(rows[0])[:3] == ["controller.gamma", "seed", "status"] and "dobc_improvement" in rows[0]
    assert read_sweep_rows(out / "runs.csv", ("controller.gamma",), compare=True) == list(outcome.rows)
    for row in outcome.rows:
        point = scenario.with_values({"seed": row.seed, "controller.gamma": float(row.values[0])})
        on, off = single_run(point), single_run(point, dobc=False)
        expected = sw.SweepRow(values=row.values, seed=row.seed, status=on.status,
                               rms_after_transient=on.tracking.rms_after_transient,
                               max_abs_after_transient=on.tracking.max_abs_after_transient,
                               settling_time=on.tracking.settling_time,
                               rms_estimation_error=on.disturbance.rms_estimation_error_after_transient,
                               dobc_improvement=off.tracking.rms_after_transient / on.tracking.rms_after_transient,
                               control_energy=on.control_energy, min_clearance=on.safety.min_clearance,
                               contact_periods=float(on.safety.contact_periods),
                               filter_active_fraction=on.safety.filter_active_fraction, deadlocks=float(on.safety.deadlocks))
        assert without_wall([row]) == without_wall([as_written(expected)])  # equal at the precision written
    summary = json.loads((out / "summary.json").read_text())
    stats = summary["overall"]["metrics"]["rms_after_transient"]
    assert set(stats) >= {"mean", "std", "min", "p50", "p95", "max"} and stats["count"] == 6
    assert set(summary["by"]["controller.gamma"]) == {"1", "2"} and summary["complete"] and summary["planned_runs"] == 6
    assert summary == outcome.summary
    assert (out / "scenario.toml").read_bytes() == path.read_bytes()
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["argv"][:2] == ["consensus-mj", "sweep"] and provenance["overrides"]["set"] == ["controller.gamma=1,2"]


def test_an_existing_sweep_is_refused_unless_resumed_or_forced(tmp_path):
    scenario, plan = load_scenario(short(tmp_path, duration=1.0)), plan_points("1-2")
    out = tmp_path / "sw"
    first = run_sweep(scenario, plan, out=out, workers=1)
    with pytest.raises(SweepRefused, match="a sweep is there already"):
        run_sweep(scenario, plan, out=out, workers=1)
    assert run_sweep(scenario, plan, out=out, workers=1, resume=True).ran == 0
    forced = run_sweep(scenario, plan, out=out, workers=1, force=True)
    assert forced.ran == 2 and without_wall(forced.rows) == without_wall(first.rows)
    with pytest.raises(SweepRefused, match="another plan .*keys"):
        run_sweep(scenario, plan_points("1-2", ["controller.gamma=1"]), out=out, workers=1, resume=True)
    other = tmp_path / "other.toml"
    other.write_text(short(tmp_path, duration=1.0).read_text().replace("gamma = 2.0", "gamma = 1.0"))
    with pytest.raises(SweepRefused, match="another plan .*scenario_sha256"):
        run_sweep(load_scenario(other), plan, out=out, workers=1, resume=True)
    with pytest.raises(SweepRefused, match="another plan .*plant"):
        run_sweep(scenario, plan_points("1-2", plant="mujoco"), out=out, workers=1, resume=True)


def _set_cell(text, line, column, value):
    lines = text.splitlines()
    header = lines[0].split(",")
    cells = lines[line].split(",")
    cells[header.index(column)] = value
    lines[line] = ",".join(cells)
    return "\n".join(lines) + "\n"


def test_a_resume_with_fewer_points_keeps_the_other_rows(tmp_path):
    """Resuming 1-4 as 1-2 never deletes work: rows 3 and 4 stay in runs.csv, after the plan's."""
    scenario = load_scenario(short(tmp_path, duration=1.0))
    out = tmp_path / "sw"
    first = (run_sweep(scenario, plan_points("1-4"), out=out, workers=1), (out / "runs.csv").read_text())
    again = run_sweep(scenario, plan_points("1-2"), out=out, workers=1, resume=True)
    assert again.ran == 0 and again.complete and [r.seed for r in again.rows] == [1, 2]
    assert again.summary["rows_outside_plan"] == 2 and again.summary["planned_runs"] == 2
    assert (out / "runs.csv").read_text() == first[1]  # the same rows, the same order
    assert without_wall(run_sweep(scenario, plan_points("1-4"), out=out, workers=1, resume=True).rows) == \
        without_wall(first[0].rows)


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace(",ok,", ",running,", 1), "runs.csv:2: status: expected one of ok, diverged, error"),
    (lambda t: t.replace("\n2,ok,", "\nx,ok,", 1), "runs.csv:3: seed: expected an integer"),
    (lambda t: t + t.splitlines()[1] + "\n", "runs.csv:4: the point seed 1 is there twice"),
    (lambda t: t + "1,ok\n", "runs.csv:4: expected 14 cells, got 2"),
    (lambda t: _set_cell(t, 1, "rms_after_transient", "banana"), "runs.csv:2: rms_after_transient: expected a number or nothing"),
    (lambda t: _set_cell(t, 1, "rms_after_transient", "1e999"), "runs.csv:2: rms_after_transient: expected a finite number"),
    (lambda t: _set_cell(t, 2, "rms_after_transient", "-5"), "runs.csv:3: rms_after_transient: expected a number >= 0"),
    (lambda t: _set_cell(t, 1, "settling_time", "-0.5"), "runs.csv:2: settling_time: expected a number >= 0"),
    (lambda t: _set_cell(t, 1, "rms_after_transient", ""), "runs.csv:2: rms_after_transient: expected a number for a run that ended ok"),
])
def test_resume_checks_every_row_it_reads(tmp_path, edit, match):
    scenario, plan = load_scenario(short(tmp_path, duration=1.0)), plan_points("1-2")
    out = tmp_path / "sw"
    run_sweep(scenario, plan, out=out, workers=1)
    csv_path = out / "runs.csv"
    csv_path.write_text(edit(csv_path.read_text()))
    with pytest.raises(BadInput, match=match):
        run_sweep(scenario, plan, out=out, workers=1, resume=True)


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path):
    scenario = load_scenario(short(tmp_path, duration=3.0))
    plan = plan_points("1-6", ["controller.gamma=1,2"])
    full = run_sweep(scenario, plan, out=tmp_path / "full", workers=1)
    stop = {"signal": None}

    def after_two_batches(done: int, planned: int) -> None:
        if done >= 4:  # 2 teams per batch: the third batch is never started
            stop["signal"] = "SIGTERM"

    part = tmp_path / "part"
    cut = run_sweep(scenario, plan, out=part, workers=1, agents_per_batch=8, should_stop=lambda: stop["signal"],
                    on_progress=after_two_batches)
    assert cut.interrupted_by == "SIGTERM" and not cut.complete and len(cut.rows) == 4
    assert all(r["status"] == "ok" for r in rows_of(part / "runs.csv")) and len(rows_of(part / "runs.csv")) == 4
    assert json.loads((part / "summary.json").read_text())["interrupted_by"] == "SIGTERM"
    resumed = run_sweep(scenario, plan, out=part, workers=1, agents_per_batch=8, resume=True)
    assert resumed.complete and resumed.resumed == 4 and resumed.ran == 8
    assert without_wall(resumed.rows) == without_wall(full.rows)
    assert without_wall(rows_of(part / "runs.csv")) == without_wall(rows_of(tmp_path / "full" / "runs.csv"))
    a, b = (json.loads((d / "summary.json").read_text()) for d in (part, tmp_path / "full"))
    assert (a["overall"]["metrics"]["rms_after_transient"] == b["overall"]["metrics"]["rms_after_transient"]
            and a["by"]["controller.gamma"]["2"]["metrics"]["settling_time"] == b["by"]["controller.gamma"]["2"]["metrics"]["settling_time"])


def test_a_diverging_run_is_a_row_not_a_failed_sweep(tmp_path):
    out = tmp_path / "div"
    outcome = run_sweep(load_scenario(short(tmp_path, duration=4.0)),
                        plan_points("1-2", ["controller.gamma=2,40", "metrics.divergence_limit=20"]),
                        allow_unproven=True, out=out, workers=1)
    assert outcome.complete and outcome.failed == 2
    status = {(r["controller.gamma"], r["seed"]): r["status"] for r in rows_of(out / "runs.csv")}
    assert status == {("2", "1"): "ok", ("2", "2"): "ok", ("40", "1"): "diverged", ("40", "2"): "diverged"}


def test_the_worst_point_is_the_largest_rms_as_a_scenario_to_run(tmp_path):
    scenario = load_scenario(short(tmp_path, duration=2.0))
    plan = plan_points("1-3", ["controller.gamma=1,2"])
    outcome = run_sweep(scenario, plan, out=tmp_path / "sw", workers=1)
    worst = worst_point(scenario, plan, outcome.rows)
    assert worst is not None and worst.row.rms_after_transient == max(r.rms_after_transient for r in outcome.rows)
    assert (worst.scenario.seed, worst.scenario.controller.gamma) == (worst.row.seed, float(worst.row.values[0]))
    assert worst.overrides == {"controller.gamma": int(worst.row.values[0]), "seed": worst.row.seed}
    rms = single_run(worst.scenario).tracking.rms_after_transient
    assert as_written(replace(worst.row, rms_after_transient=rms)) == worst.row  # the same run, at the precision written
    assert worst_point(scenario, plan, []) is None


# -------------------------------------------------------------- executors ---


@pytest.mark.slow
def test_worker_processes_give_the_same_rows_and_stop_on_a_signal(tmp_path):
    scenario = load_scenario(short(tmp_path, duration=2.0))
    plan = plan_points("1-8", ["controller.gamma=1,2"])
    inline = run_sweep(scenario, plan, out=tmp_path / "inline", workers=1)
    pool = run_sweep(scenario, plan, out=tmp_path / "pool", workers=2, agents_per_batch=16)
    assert without_wall(pool.rows) == without_wall(inline.rows)
    stop = {"signal": None}
    cut = run_sweep(load_scenario(short(tmp_path, duration=60.0, plant="mujoco")), plan_points("1-64"), out=tmp_path / "cut",
                    workers=2, agents_per_batch=16, should_stop=lambda: stop["signal"],
                    on_progress=lambda done, planned: stop.update(signal="SIGINT") if done else None)
    assert cut.interrupted_by == "SIGINT" and 0 < len(cut.rows) < 64  # the batches still queued never ran


@pytest.mark.slow
def test_local_cluster_executor_gives_the_same_rows(tmp_path):
    distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed (extra 'distributed')")
    scenario, plan = load_scenario(short(tmp_path, duration=2.0)), plan_points("1-4")
    inline = run_sweep(scenario, plan, out=tmp_path / "inline", workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        dask = run_sweep(scenario, plan, out=tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert without_wall(dask.rows) == without_wall(inline.rows)
    assert without_wall(rows_of(tmp_path / "dask" / "runs.csv")) == without_wall(rows_of(tmp_path / "inline" / "runs.csv"))


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_is_a_missing_environment_and_nothing_is_written(tmp_path):
    pytest.importorskip("distributed", reason="Dask distributed is not installed (extra 'distributed')")
    from consensus_mj.core.errors import MissingEnvironment

    out = tmp_path / "sw"
    with pytest.raises(MissingEnvironment, match="--scheduler: cannot connect to tcp://127.0.0.1:9"):
        run_sweep(load_scenario(short(tmp_path, duration=1.0)), plan_points("1"), out=out,
                  scheduler="tcp://127.0.0.1:9")
    assert not out.exists()


@pytest.mark.slow
def test_a_dask_worker_killed_mid_sweep_costs_time_not_rows(tmp_path):
    """Kill the worker process holding a batch of a real LocalCluster: the batch is run again, every row arrives."""
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    scenario = load_scenario(short(tmp_path, plant="mujoco", duration=30.0))  # 2 batches of 16 seeds, ~1-2 s each
    out = tmp_path / "dask"
    result: dict = {}
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        def sweep() -> None:
            try:
                result["outcome"] = run_sweep(scenario, plan_points("1-32"), out=out, scheduler=cluster.scheduler_address)
            except BaseException as error:  # noqa: BLE001 - reported by the test thread
                result["error"] = error

        thread = threading.Thread(target=sweep)
        thread.start()
        wait_until(lambda: any(client.processing().values()) or not thread.is_alive(), timeout=120, what="a batch to start")
        assert thread.is_alive(), result
        busy = next(address for address, tasks in client.processing().items() if tasks)
        pid = client.run(os.getpid, workers=[busy])[busy]
        os.kill(pid, signal.SIGKILL)  # the nanny starts a new worker; the scheduler reschedules the batch
        thread.join(timeout=240)
        assert not thread.is_alive() and "error" not in result, result.get("error")
        assert pid not in client.run(os.getpid).values()  # the batch's worker really died (and was replaced)
    outcome = result["outcome"]
    assert outcome.complete and sorted(r.seed for r in outcome.rows) == list(range(1, 33))
    assert all(r.status == RunStatus.OK for r in outcome.rows)


# -------------------------------------------------- command line (pending) ---



@pytest.mark.parametrize("flag, match", [
    ("controller.gamma=1,-2", "--set controller.gamma=-2: expected a number > 0"),
    ("controller.gammma=1", "--set controller.gammma=1: unknown key"),
    ("plant.kind=ideal,wheels", "--set plant.kind=wheels: expected one of"),
])
def test_cli_a_bad_set_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, flag, match):
    from consensus_mj.cli import main

    out = tmp_path / "out"
    assert main(["sweep", str(short(tmp_path)), "--seeds", "1-2", "--set", flag, "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err, err
    assert not out.exists()


def test_cli_sweep_writes_the_directory_of_the_readme(tmp_path):
    from consensus_mj.cli import main

    out = tmp_path / "sw"
    path = short(tmp_path)
    assert main(["sweep", str(path), "--seeds", "1-3", "--set", "controller.gamma=1,2", "--out", str(out), "--workers", "1",
                 "--compare", "-q"]) == 0
    rows = rows_of(out / "runs.csv")
    assert [r["seed"] for r in rows] == ["1", "2", "3"] * 2 and {r["status"] for r in rows} == {"ok"}
    assert list(rows[0])[:3] == ["controller.gamma", "seed", "status"] and "dobc_improvement" in rows[0]
    assert {p.name for p in out.iterdir()} >= {"runs.csv", "summary.json", "scenario.toml", "provenance.json"}


def test_cli_interrupted_then_resumed_equals_uninterrupted(tmp_path, monkeypatch):
    from consensus_mj.cli import main

    path = short(tmp_path, duration=3.0)
    args = ["--seeds", "1-6", "--set", "controller.gamma=1,2", "--workers", "1", "-q"]
    assert main(["sweep", str(path), "--out", str(tmp_path / "full"), *args]) == 0
    monkeypatch.setattr(sw, "AGENTS_PER_BATCH", 8)  # 2 teams per batch: 6 batches
    calls = {"n": 0}
    real = sw.run_batch

    def stop_at_the_third(task, should_stop=None):
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # the CLI remembers it; the loop polls it
        return real(task, should_stop=should_stop)

    monkeypatch.setattr(sw, "run_batch", stop_at_the_third)
    part = tmp_path / "part"
    assert main(["sweep", str(path), "--out", str(part), *args]) == 143
    done = rows_of(part / "runs.csv")
    assert 0 < len(done) < 12 and all(r["status"] == "ok" for r in done)
    monkeypatch.setattr(sw, "run_batch", real)
    assert main(["sweep", str(path), "--out", str(part), "--resume", *args]) == 0
    assert without_wall(rows_of(part / "runs.csv")) == without_wall(rows_of(tmp_path / "full" / "runs.csv"))


def test_cli_a_diverging_run_is_a_row_and_an_unproven_point_exits_2(tmp_path):
    from consensus_mj.cli import main

    path = short(tmp_path, duration=4.0)
    out = tmp_path / "div"
    assert main(["sweep", str(path), "--seeds", "1-2", "--set", "controller.gamma=2,40", "--set", "metrics.divergence_limit=20",
                 "--allow-unproven", "--out", str(out), "--workers", "1", "-q"]) == 0
    status = {(r["controller.gamma"], r["seed"]): r["status"] for r in rows_of(out / "runs.csv")}
    assert status[("40", "1")] == status[("40", "2")] == "diverged" and status[("2", "1")] == "ok"
    assert main(["sweep", str(path), "--seeds", "1", "--set", "controller.gamma=40", "--out", str(tmp_path / "no"), "-q"]) == 2
    assert not (tmp_path / "no").exists()


def test_cli_record_worst_writes_the_worst_run_directory(tmp_path):
    """The old --record-worst re-entered the argument parser and crashed (AttributeError: ... 'quiet')."""
    from consensus_mj.cli import main

    out = tmp_path / "sw"
    assert main(["sweep", str(short(tmp_path, duration=2.0)), "--seeds", "1-3", "--out", str(out), "--workers", "1",
                 "--record-worst", "-q"]) == 0
    rows = rows_of(out / "runs.csv")
    worst = max(rows, key=lambda r: float(r["rms_after_transient"]))
    metrics = json.loads((out / "worst" / "metrics.json").read_text())
    assert metrics["seed"] == int(worst["seed"]) and metrics["status"] == "ok"


def test_cli_local_cluster_executor_gives_the_same_rows(tmp_path):
    from consensus_mj.cli import main

    distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed (extra 'distributed')")
    path = short(tmp_path, duration=2.0)
    args = ["--seeds", "1-4", "-q"]
    assert main(["sweep", str(path), "--out", str(tmp_path / "inline"), "--workers", "1", *args]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(path), "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address, *args]) == 0
    assert without_wall(rows_of(tmp_path / "dask" / "runs.csv")) == without_wall(rows_of(tmp_path / "inline" / "runs.csv"))


@pytest.mark.slow
def test_cli_a_dask_worker_killed_mid_sweep_costs_time_not_rows(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    path = short(tmp_path, plant="mujoco", duration=30.0)
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        sweep = subprocess.Popen(
            [sys.executable, "-m", "consensus_mj", "sweep", str(path), "--seeds", "1-32", "--out", str(out),
             "--scheduler", cluster.scheduler_address, "-q"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        wait_until(lambda: any(client.processing().values()) or sweep.poll() is not None, timeout=120, what="a batch")
        busy = next(address for address, tasks in client.processing().items() if tasks)
        pid = client.run(os.getpid, workers=[busy])[busy]
        os.kill(pid, signal.SIGKILL)
        _, stderr = sweep.communicate(timeout=240)
        assert sweep.returncode == 0, stderr
    rows = rows_of(out / "runs.csv")
    assert sorted(int(r["seed"]) for r in rows) == list(range(1, 33)) and all(r["status"] == "ok" for r in rows)


def _as_older(csv_path, *, rename: bool) -> None:
    """Rewrite runs.csv as 0.3 wrote it (none of the 0.4 columns: proven, rms_after_settling, the body metrics), and with
    ``rename`` as 0.2 (wall_time_s)."""
    import csv as _csv

    with open(csv_path, newline="") as handle:
        table = list(_csv.reader(handle))
    keep = [i for i, name in enumerate(table[0]) if name not in ADDED_0_4]
    rows = [[line[i] for i in keep] for line in table]
    if rename:
        rows[0] = ["wall_time_s" if c == "wall_time_share_s" else c for c in rows[0]]
    csv_path.write_text("".join(",".join(line) + "\n" for line in rows))


@pytest.mark.parametrize("version", ["0.2", "0.3"])
def test_a_sweep_of_an_older_version_resumes_and_takes_the_new_columns(tmp_path, version):
    """0.2 named the time column wall_time_s, 0.3 had no proven and rms_after_settling: both resume (and plot)."""
    from dataclasses import replace

    scenario = load_scenario(short(tmp_path, duration=2.0))
    out = tmp_path / "old"
    first = run_sweep(scenario, plan_points("1-2"), out=out, workers=1)
    csv_path = out / "runs.csv"
    _as_older(csv_path, rename=version == "0.2")
    resumed = run_sweep(scenario, plan_points("1-3"), out=out, workers=1, resume=True)
    assert resumed.resumed == 2 and resumed.complete
    blank = {name: None for name in ("rms_after_settling", *sw.BODY_METRICS)}
    old_rows = [replace(row, **blank) for row in first.rows]  # an older file did not keep them
    assert without_wall(resumed.rows[:2]) == without_wall(old_rows)
    fresh = run_sweep(scenario, plan_points("3"), out=tmp_path / "fresh", workers=1)
    assert without_wall(resumed.rows[2:]) == without_wall(fresh.rows)  # the new row has every column
    header = csv_path.read_text().splitlines()[0]
    assert header.endswith(",rms_after_settling,min_clearance,contact_periods,filter_active_fraction,deadlocks,"
                           "wall_time_share_s") and ",status,proven," in header
