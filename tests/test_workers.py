"""Worker loss costs time, not rows: real worker processes killed mid-sweep, and a sweep killed under its workers.

The conditions waited on are files and processes (``runs.csv`` rows, ``/proc``), never durations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from consensus_mj import load_scenario
from consensus_mj.io.sweepdir import run_sweep
from consensus_mj.spec.points import plan_points
from test_sweep import rows_of, short, wait_until, without_wall


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` (zombies are dead: their exit is only not reaped yet)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # gone meanwhile
            continue
        fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ...
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _forkserver_workers(driver: int) -> tuple[int, list[int]]:
    """The forkserver a driver started and the sweep workers it forked (``(0, [])`` before it exists)."""
    for child in _children(driver):
        try:
            command = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"multiprocessing.forkserver" in command:
            return child, _children(child)
    return 0, []


def _data_rows(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _long_sweep(tmp_path: Path, out: Path) -> subprocess.Popen:
    """``consensus-mj sweep`` of 2000 MuJoCo seeds on 2 workers (minutes: the tests stop it long before)."""
    path = short(tmp_path, plant="mujoco", duration=10.0)
    return subprocess.Popen([sys.executable, "-m", "consensus_mj", "sweep", str(path), "--seeds", "1-2000",
                             "--workers", "2", "--out", str(out), "-q"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_a_local_worker_killed_mid_sweep_keeps_the_rows_done_and_resume_finishes(tmp_path):
    """SIGKILL of one worker process after the first batch: the sweep stops with the rows done, marked incomplete."""
    scenario = load_scenario(short(tmp_path, duration=2.0))
    plan = plan_points("1-24")
    killed: list[int] = []

    def kill_a_worker(done: int, planned: int) -> None:
        if done and not killed:
            _, workers = _forkserver_workers(os.getpid())
            assert workers, "no worker process found"
            os.kill(workers[0], signal.SIGKILL)
            killed.append(workers[0])

    out = tmp_path / "sw"
    cut = run_sweep(scenario, plan, out=out, workers=2, agents_per_batch=8, on_progress=kill_a_worker)
    # The forkserver reports the signal, or 255 when it lost the race to the worker's end: the pid is named either way.
    assert killed and cut.worker_lost is not None and f"pid {killed[0]}: " in cut.worker_lost, cut.worker_lost
    assert cut.worker_lost.startswith("a worker process died while it ran a batch"), cut.worker_lost
    assert cut.interrupted_by is None and not cut.complete and 0 < len(cut.rows) < 24
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["worker_lost"] == cut.worker_lost
    assert len(rows_of(out / "runs.csv")) == len(cut.rows)  # every row done is in runs.csv
    resumed = run_sweep(scenario, plan, out=out, workers=2, agents_per_batch=8, resume=True)
    whole = run_sweep(scenario, plan, out=tmp_path / "whole", workers=1)
    assert resumed.complete and resumed.resumed == len(cut.rows) and resumed.worker_lost is None
    assert without_wall(rows_of(out / "runs.csv")) == without_wall(rows_of(tmp_path / "whole" / "runs.csv"))
    assert whole.complete


@pytest.mark.slow
def test_the_command_says_in_one_line_how_to_resume_after_a_worker_died(tmp_path):
    out = tmp_path / "sw"
    sweep = _long_sweep(tmp_path, out)
    try:
        wait_until(lambda: _data_rows(out / "runs.csv") > 0 or sweep.poll() is not None, timeout=120, what="a row")
        assert sweep.poll() is None, sweep.communicate()
        _, workers = _forkserver_workers(sweep.pid)
        os.kill(workers[0], signal.SIGKILL)
        _, err = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "a worker process died" in lines[0] and f"pid {workers[0]}: " in lines[0], err
    assert "of 2000 rows written to" in lines[0] and lines[0].endswith("(finish with --resume)"), err
    assert json.loads((out / "summary.json").read_text())["complete"] is False
    assert 0 < len(rows_of(out / "runs.csv")) < 2000


def test_the_workers_exit_when_the_sweep_is_killed(tmp_path):
    """SIGKILL of the sweep's own process leaves no forkserver and no worker computing for nobody."""
    out = tmp_path / "sw"
    sweep = _long_sweep(tmp_path, out)
    try:
        wait_until(lambda: len(_forkserver_workers(sweep.pid)[1]) == 2 or sweep.poll() is not None, timeout=120,
                   what="two workers")
        server, workers = _forkserver_workers(sweep.pid)
        assert sweep.poll() is None and server and len(workers) == 2
        sweep.kill()
        sweep.wait(timeout=30)
        wait_until(lambda: not any(_alive(pid) for pid in (server, *workers)), timeout=30,
                   what="the forkserver and the workers to exit")
        assert sweep.stderr is not None
        left = sweep.stderr.read()  # at its end once every process holding the terminal has exited
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert left == "", left  # the resource tracker frees the pool's semaphores without a warning


@pytest.mark.slow
def test_a_batch_dask_gives_up_is_a_lost_worker_with_the_rows_done_kept(tmp_path):
    """Every worker that takes the batch is killed: once Dask's allowed failures and our retries are spent,
    the scheduler raises KilledWorker; the sweep stops like a lost local worker (rows kept, incomplete)."""
    distributed = pytest.importorskip("distributed", reason="the distributed extra is not installed")
    import dask
    import threading

    scenario = load_scenario(short(tmp_path, plant="mujoco", duration=30.0))
    out, result = tmp_path / "dask", {}
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        def sweep() -> None:
            try:
                result["outcome"] = run_sweep(scenario, plan_points("1-64"), out=out, scheduler=cluster.scheduler_address,
                                              agents_per_batch=8)
            except BaseException as error:  # noqa: BLE001 - reported by the test thread
                result["error"] = error

        thread = threading.Thread(target=sweep)
        thread.start()
        wait_until(lambda: _data_rows(out / "runs.csv") > 0 or not thread.is_alive(), timeout=120, what="a row")
        while thread.is_alive():  # kill whoever runs a batch, until the scheduler gives one up
            busy = [address for address, tasks in client.processing().items() if tasks]
            if busy:
                try:
                    os.kill(client.run(os.getpid, workers=busy[:1])[busy[0]], signal.SIGKILL)
                except (OSError, KeyError, distributed.comm.core.CommClosedError):
                    pass  # that worker is already gone
            thread.join(timeout=0.05)
    assert "error" not in result, result.get("error")
    outcome = result["outcome"]
    assert outcome.worker_lost is not None and "the Dask scheduler gave a batch up" in outcome.worker_lost
    assert not outcome.complete and 0 < len(outcome.rows) == len(rows_of(out / "runs.csv"))
    assert json.loads((out / "summary.json").read_text())["complete"] is False


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.slow
def test_a_plan_of_a_million_points_is_checked_in_constant_memory_with_a_bar_on_the_terminal(tmp_path):
    """--seeds 1-999999: a 'checking' bar appears on the terminal past a second; memory stays flat; SIGINT stops it."""
    import fcntl
    import pty
    import struct
    import termios

    main_fd, child_fd = pty.openpty()
    fcntl.ioctl(child_fd, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a terminal 120 columns wide
    out = tmp_path / "sw"
    sweep = subprocess.Popen([sys.executable, "-m", "consensus_mj", "sweep", str(short(tmp_path)), "--seeds", "1-999999",
                              "--workers", "1", "--out", str(out)],
                             cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=child_fd)
    os.close(child_fd)
    seen = bytearray()

    def bar_at(points: int) -> bool:  # the bar has shown at least ``points`` checked
        import re
        import select

        while select.select([main_fd], [], [], 0.05)[0]:
            try:
                seen.extend(os.read(main_fd, 65536))
            except OSError:
                break
        scale = {b"": 1, b"k": 1e3, b"M": 1e6}  # tqdm's unit_scale: "46.8k/1.00M"
        counts = [float(n) * scale[k] for n, k in re.findall(rb"checking: +[0-9]+%\|[^|]*\| *([0-9.]+)([kM]?)/1\.00M", seen)]
        return (counts and max(counts) >= points) or sweep.poll() is not None

    try:
        wait_until(lambda: bar_at(2_000), timeout=120, what="the checking bar")
        first = _rss_mib(sweep.pid)
        wait_until(lambda: bar_at(40_000), timeout=300, what="38 000 more points checked")
        grown = _rss_mib(sweep.pid) - first
        sweep.send_signal(signal.SIGINT)
        sweep.wait(timeout=60)
    finally:
        if sweep.poll() is None:
            sweep.kill()
        os.close(main_fd)
    assert sweep.returncode == 130, bytes(seen)[-400:]
    assert grown < 8, f"resident memory grew by {grown:.1f} MiB over 38 000 points"  # 474 bytes a point held: 17 MiB
    assert not out.exists()  # a stop while checking writes nothing
