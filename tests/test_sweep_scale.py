"""Sweeps at scale: one proof per distinct loop, a plan checked in constant memory, batches in equal rounds,
workers that start early and persist (issue 20; the timings are benchmarks/bench_sweep.py's)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from consensus_mj.model import certify as certify_module
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim import sweep as sw
from consensus_mj.spec.points import plan_points
from consensus_mj.spec.scenario import load_scenario
from consensus_mj.spec.setup import realize
from consensus_mj.model.analysis import graph_key

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text().split("[regression]")[0]


def short(tmp_path: Path, *, topology: str | None = None, duration: float = 2.0) -> Path:
    """The paper case on the ideal plant, shortened; ``topology`` replaces its [topology] tables."""
    text = BASE.replace('kind = "mujoco"', 'kind = "ideal"').replace("duration = 60.0 ", f"duration = {duration} ")
    text = text.replace("transient = 30.0", f"transient = {duration / 2}")
    if topology is not None:
        head, rest = text.split("[topology]", 1)
        text = head + topology + "\n[controller]" + rest.split("[controller]", 1)[1]
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


@pytest.fixture
def counted_certificates(monkeypatch):
    """The number of certificates computed (not looked up), from an empty memo."""
    calls = []
    real = certify_module._certify
    monkeypatch.setattr(certify_module, "_MEMO", {})
    monkeypatch.setattr(certify_module, "_certify", lambda loop, **k: calls.append(loop.key()) or real(loop, **k))
    return calls


def test_points_that_differ_in_their_seed_share_one_loop_and_one_certificate(tmp_path, counted_certificates):
    base = load_scenario(short(tmp_path))
    checked = sw.check_plan(base, plan_points("1-40", ["controller.gamma=1.0,2.0"]), compare=True)
    assert len(counted_certificates) == 4  # two gains x two laws (the DOBC, law (7) for --compare)
    assert len(checked) == 80 and len(checked.structures) == 1 and checked.ids.itemsize == 4
    plan = plan_points("1-5")
    runs = [sw.prepare_runs(plan.scenario_of(base, p), compare=False, allow_unproven=False)[0] for p in plan.points()]
    assert all(r.loop is runs[0].loop for r in runs)  # one compiled loop: one law, one set of team maps
    assert len({r.setup.initial_positions.tobytes() for r in runs}) == 5  # and each seed its own draws


def test_generated_graphs_that_come_out_equal_share_one_certificate(tmp_path, counted_certificates):
    """Three agents, one random spanning tree each: 30 seeds draw few distinct graphs; one proof per distinct graph."""
    text = short(tmp_path, topology='[topology]\ngenerate = { modes = 1, extra_edges = 0, pinned = 1 }\n').read_text()
    path = tmp_path / "three.toml"
    path.write_text(text.replace("agents = 4", "agents = 3").replace("gamma = 2.0 ", "gamma = 0.5 "))
    base = load_scenario(path)
    plan = plan_points("1-30")
    distinct = {graph_key(realize(plan.scenario_of(base, p)).graphs[0]) for p in plan.points()}
    counted_certificates.clear()
    sw.check_plan(base, plan, allow_unproven=True)
    assert 1 < len(distinct) < 30
    assert len(counted_certificates) == len(distinct), (len(counted_certificates), len(distinct))


def test_batches_come_in_rounds_of_equal_size_one_per_worker(tmp_path):
    base = load_scenario(short(tmp_path))
    points = sw.validate_points(base, plan_points("1-300"))
    assert [len(b.points) for b in sw.make_batches(base, points, workers=2)] == [75] * 4  # two rounds of two
    assert [len(b.points) for b in sw.make_batches(base, points, workers=1)] == [128, 128, 44]  # one worker: full ones
    assert [len(b.points) for b in sw.make_batches(base, points[:64], workers=2)] == [32, 32]  # 128 agents at least
    sizes = sw.batch_sizes(10_000, agents=4, workers=2, agents_per_batch=sw.AGENTS_PER_BATCH)
    assert len(sizes) % 2 == 0 and set(sizes) == {125} and sum(sizes) == 10_000  # 40 rounds, each worker one per round
    sizes = sw.batch_sizes(1001, agents=4, workers=3, agents_per_batch=sw.AGENTS_PER_BATCH)
    assert len(sizes) % 3 == 0 and max(sizes) - min(sizes) <= 1 and sum(sizes) == 1001
    indices = [p.index for b in sw.make_batches(base, points, workers=2) for p in b.points]
    assert indices == list(range(300))


def test_batches_cut_from_a_checked_plan_equal_those_of_the_validated_points(tmp_path):
    """plan_batches reads the plan again (nothing per point kept): the same batches, also when rows are kept (--resume)."""
    base = load_scenario(short(tmp_path))
    plan = plan_points("1-30", ["plant.kv=100,200", "controller.gamma=1,2"])  # two structures (kv), two laws' gains
    checked = sw.check_plan(base, plan)
    assert len(checked.structures) == 2
    points = sw.validate_points(base, plan)
    for workers in (1, 2, 3):
        listed = sw.make_batches(base, points, workers=workers, agents_per_batch=32)
        streamed = list(sw.plan_batches(base, checked, workers=workers, agents_per_batch=32))
        assert [[p.index for p in b.points] for b in streamed] == [[p.index for p in b.points] for b in listed]
        assert [b.packed for b in streamed] == [b.packed for b in listed]
    todo = [p for p in points if p.point.index % 3]
    listed = sw.make_batches(base, todo, workers=2)
    streamed = list(sw.plan_batches(base, checked, workers=2, todo=lambda i: bool(i % 3)))
    assert [[p.index for p in b.points] for b in streamed] == [[p.index for p in b.points] for b in listed]


@pytest.mark.slow
def test_worker_processes_start_before_the_first_batch_and_serve_every_batch(tmp_path):
    base = load_scenario(short(tmp_path, duration=1.0))
    points = sw.validate_points(base, plan_points("1-12"))
    executor = sw.ProcessExecutor(2)
    try:
        deadline = time.monotonic() + 120
        event = threading.Event()
        while len(executor.worker_pids()) < 2:  # started by the executor itself: no batch was submitted
            assert time.monotonic() < deadline, "the workers did not start"
            event.wait(0.02)
        started = executor.worker_pids()
        tasks = sw.make_batches(base, points, workers=2, agents_per_batch=8)  # 6 batches of 2 points
        rows = [row for batch in executor.results(tasks) for row in batch]
        assert sorted(index for index, _ in rows) == list(range(12))
        assert executor.worker_pids() == started  # the same processes ran every batch
    finally:
        executor.close()
    inline = dict(row for task in tasks for row in sw.run_batch(task))
    assert {i: r.rms_after_transient for i, r in rows} == {i: r.rms_after_transient for i, r in inline.items()}


def test_a_plan_of_a_point_refused_by_the_gate_is_refused_before_any_worker_runs(tmp_path):
    """Checking the plan while the workers start: a refused point is still a refusal with nothing written."""
    from consensus_mj.io.sweepdir import run_sweep
    from consensus_mj.sim.proof import Unproven

    out = tmp_path / "no"
    with pytest.raises(Unproven, match=r"^sweep point controller.gamma=40, seed 1: short.toml: controller.gamma: 40 is not"):
        run_sweep(load_scenario(short(tmp_path)), plan_points("1-3", ["controller.gamma=2,40"]), out=out, workers=2)
    assert not out.exists()


@pytest.mark.slow
def test_workers_run_the_drivers_package_whatever_the_working_directory_holds(tmp_path):
    """A decoy consensus_mj in the working directory: the forkserver must not preload it (3.11 puts the cwd first)."""
    import subprocess
    import sys

    script = Path(sys.executable).with_name("consensus-mj")
    if not script.exists():
        pytest.skip("the consensus-mj console script is not installed beside this interpreter")
    decoy = tmp_path / "consensus_mj" / "sim"
    decoy.mkdir(parents=True)
    for name in ("__init__.py", "sim/__init__.py", "sim/sweep.py"):
        (tmp_path / "consensus_mj" / name).write_text("# a decoy: not the package the driver runs\n")
    path = short(tmp_path, duration=1.0)
    done = subprocess.run([str(script), "sweep", str(path), "--seeds", "1-4", "--workers", "2", "--out", str(tmp_path / "sw")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert len((tmp_path / "sw" / "runs.csv").read_text().splitlines()) == 5


def test_batch_sizes_never_exceed_the_agent_limit_and_cover_every_point():
    """The minimum batch size never overrides the agent limit (the scorecard's 64-agent batches once held 96)."""
    from consensus_mj.sim.sweep import batch_sizes

    for count in (1, 2, 3, 7, 47, 48, 256, 1000):
        for agents in (1, 3, 4, 16):
            for workers in (1, 2, 3):
                for limit in (16, 64, 512):
                    sizes = batch_sizes(count, agents=agents, workers=workers, agents_per_batch=limit)
                    assert sum(sizes) == count and min(sizes) >= 1, (count, agents, workers, limit, sizes)
                    assert max(sizes) <= max(1, limit // agents), (count, agents, workers, limit, sizes)
    assert batch_sizes(47, agents=4, workers=2, agents_per_batch=64) == [12, 12, 12, 11]  # whole rounds of 2
