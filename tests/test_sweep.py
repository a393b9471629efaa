"""consensus-mj sweep: points, packing equals single runs, resume, divergence, executors, sweep bounds."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from consensus_mj import load_scenario
from consensus_mj.cli import main
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim import sweep as sw
from consensus_mj.spec.points import apply_point, parse_seeds, plan_points
from consensus_mj.spec.scenario import ScenarioError

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()


def short(tmp_path: Path, *, plant: str = "ideal", duration: float = 4.0, extra: str = "") -> Path:
    """The paper case, shortened, on ``plant``, without the bundled bounds."""
    text = BASE.split("[regression]")[0].replace('kind = "mujoco"', f'kind = "{plant}"')
    text = text.replace("duration = 60.0 ", f"duration = {duration} ").replace("transient = 30.0", f"transient = {duration / 2}")
    path = tmp_path / "short.toml"
    path.write_text(text + extra)
    return path


def rows_of(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_seeds_and_the_product_of_values():
    assert parse_seeds("1-4") == (1, 2, 3, 4) and parse_seeds("1,5,9") == (1, 5, 9) and parse_seeds("3") == (3,)
    plan = plan_points("1-3", ["controller.gamma=0.5,1,2", "plant.kv=50,200"])
    points = plan.points()
    assert len(plan) == len(points) == 18 and plan.keys == ("controller.gamma", "plant.kv")
    assert len(set(points)) == 18 and ((0.5, 50), 1) in points and ((2, 200), 3) in points
    for bad in ("1-", "a", "5-2"):
        with pytest.raises(ScenarioError, match="--seeds"):
            parse_seeds(bad)


@pytest.mark.parametrize("flag, match", [
    ("controller.gamma=1,-2", "--set controller.gamma=-2: .*controller.gamma: expected a number > 0"),
    ("controller.gammma=1", "--set controller.gammma=1: .*controller.gammma: unknown key"),
    ("plant.kind=ideal,wheels", "--set plant.kind=\"wheels\": .*plant.kind: expected one of"),
])
def test_a_bad_set_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, flag, match):
    out = tmp_path / "out"
    assert main(["sweep", str(short(tmp_path)), "--seeds", "1-2", "--set", flag, "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and __import__("re").search(match, err), err
    assert not out.exists()


def test_packed_rows_equal_single_runs_bit_for_bit_ideal():
    base = load_scenario("paper-case2-dobc")
    points = [apply_point(base, ("duration", "transient", "plant.kind", "controller.gamma"), (6.0, 3.0, "ideal", g), seed)
              for g in (1.0, 2.0) for seed in (1, 2, 3)]  # gamma differs per packed team
    packed, _, status = sw.execute_packed(points, "ideal")
    assert status == "ok"
    for s, row in zip(points, packed):
        single = sw._single(s, "ideal", dobc=True, should_stop=None)
        assert {k: row[k] for k in sw.METRICS} == {k: single[k] for k in sw.METRICS}


def test_packed_rows_equal_single_runs_on_mujoco():
    base = load_scenario("paper-case2-dobc")
    points = [apply_point(base, ("duration", "transient"), (2.0, 1.0), seed) for seed in (1, 2, 3)]
    packed, _, status = sw.execute_packed(points, "mujoco")
    assert status == "ok"
    for s, row in zip(points, packed):
        single = sw._single(s, "mujoco", dobc=True, should_stop=None)
        assert {k: row[k] for k in sw.METRICS} == {k: single[k] for k in sw.METRICS}  # bit-identical (measured)


def test_cli_rows_equal_pipeline_runs_and_summary(tmp_path):
    from consensus_mj.sim.pipeline import execute, prepare

    out = tmp_path / "sw"
    path = short(tmp_path)
    assert main(["sweep", str(path), "--seeds", "1-3", "--set", "controller.gamma=1,2", "--out", str(out), "--workers", "1",
                 "--compare", "-q"]) == 0
    rows = rows_of(out / "runs.csv")
    assert [r["seed"] for r in rows] == ["1", "2", "3"] * 2 and {r["status"] for r in rows} == {"ok"}
    assert list(rows[0])[:3] == ["controller.gamma", "seed", "status"] and "dobc_improvement" in rows[0]
    scenario = load_scenario(path)
    for row in rows:
        point = scenario.replace(seed=int(row["seed"]), gamma=float(row["controller.gamma"]))
        metrics = execute(prepare(point)).metrics
        assert float(row["rms_after_transient"]) == metrics.tracking.rms_after_transient
        assert float(row["rms_estimation_error"]) == metrics.disturbance.rms_estimation_error_after_transient
    summary = json.loads((out / "summary.json").read_text())
    stats = summary["overall"]["metrics"]["rms_after_transient"]
    assert set(stats) >= {"mean", "std", "min", "p50", "p95", "max"} and stats["count"] == 6
    assert set(summary["by"]["controller.gamma"]) == {"1", "2"}
    assert (out / "scenario.toml").read_bytes() == path.read_bytes() and (out / "provenance.json").exists()


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, monkeypatch):
    path = short(tmp_path, duration=3.0)
    args = ["--seeds", "1-6", "--set", "controller.gamma=1,2", "--workers", "1", "-q"]
    assert main(["sweep", str(path), "--out", str(tmp_path / "full"), *args]) == 0
    monkeypatch.setattr(sw, "AGENTS_PER_BATCH", 8)  # 2 teams per batch: 6 batches
    calls = {"n": 0}
    real = sw.run_batch

    def stop_after_two(*a, should_stop=None, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # the cli's _Signals remembers it; the loop polls it
        return real(*a, should_stop=should_stop, **k)

    monkeypatch.setattr(sw, "run_batch", stop_after_two)
    part = tmp_path / "part"
    assert main(["sweep", str(path), "--out", str(part), *args]) == 143
    done = rows_of(part / "runs.csv")
    assert 0 < len(done) < 12 and all(r["status"] == "ok" for r in done)
    monkeypatch.setattr(sw, "run_batch", real)
    assert main(["sweep", str(path), "--out", str(part), "--resume", *args]) == 0
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    assert strip(rows_of(part / "runs.csv")) == strip(rows_of(tmp_path / "full" / "runs.csv"))


def test_a_diverging_run_is_a_row_not_a_failed_sweep(tmp_path):
    path = short(tmp_path, duration=6.0, extra="")
    out = tmp_path / "div"
    code = main(["sweep", str(path), "--seeds", "1-2", "--set", "controller.gamma=2,40", "--set", "metrics.divergence_limit=20",
                 "--allow-unproven", "--out", str(out), "--workers", "1", "-q"])
    assert code == 0
    status = {(r["controller.gamma"], r["seed"]): r["status"] for r in rows_of(out / "runs.csv")}
    assert status[("2", "1")] == status[("2", "2")] == "ok"
    assert status[("40", "1")] == status[("40", "2")] == "diverged"
    # Without --allow-unproven the gate refuses before anything runs.
    assert main(["sweep", str(path), "--seeds", "1", "--set", "controller.gamma=40", "--out", str(tmp_path / "no"), "-q"]) == 2
    assert not (tmp_path / "no").exists()


def test_local_cluster_executor_gives_the_same_rows(tmp_path):
    distributed = pytest.importorskip("distributed", reason="Dask distributed is not installed (extra 'distributed')")
    path = short(tmp_path, duration=2.0)
    args = ["--seeds", "1-4", "-q"]
    assert main(["sweep", str(path), "--out", str(tmp_path / "inline"), "--workers", "1", *args]) == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(path), "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address, *args]) == 0
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    assert strip(rows_of(tmp_path / "dask" / "runs.csv")) == strip(rows_of(tmp_path / "inline" / "runs.csv"))


def test_check_runs_the_sweep_bounds(tmp_path, capsys):
    sweep = '\n[sweep]\nseeds = "1-3"\nset = { "controller.gamma" = [1.5, 2.0] }\n'
    loose = short(tmp_path, duration=6.0, extra="\n[regression]\nmax_p95_rms_after_transient = 10.0\nmax_failed_runs = 0\n" + sweep)
    assert main(["check", str(loose)]) == 0
    out = capsys.readouterr().out
    p95 = float(next(line for line in out.splitlines() if "max_p95_rms_after_transient" in line).split()[2])
    tight = tmp_path / "tight.toml"
    tight.write_text(loose.read_text().replace("max_p95_rms_after_transient = 10.0", f"max_p95_rms_after_transient = {p95 / 2:.6g}"))
    assert main(["check", str(tight)]) == 1
    failing = [line for line in capsys.readouterr().out.splitlines() if "FAIL" in line]
    assert len(failing) == 1 and "max_p95_rms_after_transient" in failing[0]


def test_a_dask_worker_killed_mid_sweep_costs_time_not_rows(tmp_path):
    """Kill one worker process of a real LocalCluster while its batch runs: every row still arrives."""
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    path = short(tmp_path, plant="mujoco", duration=30.0)  # 2 batches of 16 seeds, each ~1-2 s of MuJoCo
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        sweep = subprocess.Popen(
            [sys.executable, "-m", "consensus_mj", "sweep", str(path), "--seeds", "1-32", "--out", str(out),
             "--scheduler", cluster.scheduler_address, "-q"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        deadline = time.monotonic() + 120
        while not any(client.processing().values()):  # a batch is running somewhere
            assert time.monotonic() < deadline and sweep.poll() is None, "no batch started"
            time.sleep(0.05)
        time.sleep(0.3)
        busy = next(address for address, tasks in client.processing().items() if tasks)
        pid = client.run(os.getpid, workers=[busy])[busy]
        os.kill(pid, signal.SIGKILL)  # the nanny starts a new worker; the scheduler reschedules the batch
        _, stderr = sweep.communicate(timeout=240)
        assert sweep.returncode == 0, stderr
        assert pid not in client.run(os.getpid).values()  # the batch's worker really died (and was replaced)
    rows = rows_of(out / "runs.csv")
    assert sorted(int(r["seed"]) for r in rows) == list(range(1, 33))
    assert all(r["status"] == "ok" for r in rows)


def test_points_that_differ_in_any_plant_key_are_never_packed_together():
    """A packed model holds one robot: a wheel_kv (or friction, handle_offset) sweep must not share point 0's physics."""
    import dataclasses

    base = load_scenario("diffdrive-team")
    for key, value in (("wheel_kv", 0.002), ("friction", 0.6), ("handle_offset", 0.04), ("kv", 50.0)):
        other = base.replace(plant=dataclasses.replace(base.plant, **{key: value}))
        assert sw.structure_key(other, "mujoco") != sw.structure_key(base, "mujoco"), key
        points = [sw.SweepPoint(index=i, values=(i,), seed=1, scenario=s) for i, s in enumerate((base, other))]
        assert all(len(batch) == 1 for batch in sw.make_batches(points, "mujoco", workers=1)), key
