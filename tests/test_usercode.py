"""A user's law is a hostile party: whatever it raises, exits with, returns or writes is one line naming
controller.object, exit 2; a declared map is what runs, in every mode, at every sample (real processes and signals)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from consensus_mj import load_scenario, simulate
from consensus_mj.cli import main
from consensus_mj.core.errors import UserCodeError
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.usercode import check_samples, frozen_copy

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()

LAWS = '''
import os, sys, time
import numpy as np
from dataclasses import replace
from consensus_mj.control.compiled import DenseController
from consensus_mj.core.enums import LawKind
from consensus_mj.model.law import LinearMap, compile_law


def _seven(spec):
    return replace(spec, kind=LawKind.LAW7, user=None, user_name="")


class Declared(DenseController):
    """Law (7) through the protocol, declaring its map."""

    @staticmethod
    def linear_map(spec):
        law = compile_law(_seven(spec))
        return LinearMap(M=law.M, init=law.init, shift=law.shift, exogenous=law.exogenous)

    def __init__(self, loops, references):
        super().__init__([replace(loop, spec=_seven(loop.spec)) for loop in loops], references)


class Hostile(Declared):
    WHAT, WHEN = None, 0

    def update(self, k, y, mode):
        if k >= self.WHEN:
            what = self.WHAT
            if what == "kbi":
                raise KeyboardInterrupt
            if what in ("exit0", "exit3"):
                sys.exit(int(what[-1]))
            if what == "raise":
                raise RuntimeError("boom")
            if what == "memory":
                raise MemoryError
            if what == "list":
                return [1.0, 2.0]
            if what == "inf":
                Z = super().update(k, y, mode)
                Z[...] = np.inf
                return Z
            if what == "write":
                y += 1.0
            if what == "slow":
                mark = os.environ.get("HOSTILE_MARK")
                if mark and not os.path.exists(mark):
                    open(mark, "w").close()
                time.sleep(0.2)
        return super().update(k, y, mode)


def _make(what, when=0):
    return type(what, (Hostile,), {"WHAT": what, "WHEN": when})


Kbi, Exit0, Exit3, Raise, Memory, List, Inf, Write = (_make(w) for w in
                                                      ("kbi", "exit0", "exit3", "raise", "memory", "list", "inf", "write"))
RaiseAt1000, Exit0At500, SlowAt500 = _make("raise", 1000), _make("exit0", 500), _make("slow", 500)
SlowFromStart = _make("slow", 0)


class Swallow(Declared):
    """Tries to move the robots through its input, swallows the refusal, then runs law (7)."""

    def update(self, k, y, mode):
        try:
            y[...] = 0.0
        except ValueError:
            pass
        try:
            y.setflags(write=True)
            y[...] = 0.0
        except ValueError:
            pass
        return super().update(k, y, mode)


class LieLater(Declared):
    """Law (7) until sample 500 (beyond the start check), then 1.5 times its command."""

    def update(self, k, y, mode):
        Z = super().update(k, y, mode)
        if k >= 500:
            Z[:, self.rows["u"]] *= 1.5
        return Z


class LieInModeB(Declared):
    def update(self, k, y, mode):
        Z = super().update(k, y, mode)
        if mode == 1:
            Z[:, self.rows["u"]] *= 3.0
        return Z


class LieThroughU(Declared):
    @property
    def u(self):
        return 3.0 * super().u


class MapRaises(Declared):
    @staticmethod
    def linear_map(spec):
        raise RuntimeError("no map today")


class MapNotAMap(Declared):
    @staticmethod
    def linear_map(spec):
        return 42


class MapNaN(Declared):
    @staticmethod
    def linear_map(spec):
        law = compile_law(_seven(spec))
        M = law.M.copy()
        M[0, 0] = np.nan
        return LinearMap(M=M, init=law.init, shift=law.shift, exogenous=law.exogenous)
'''


@pytest.fixture
def laws(tmp_path):
    (tmp_path / "hostile_laws.py").write_text(LAWS)
    (tmp_path / "exits_at_import.py").write_text("import sys\nsys.exit(3)\n")
    yield tmp_path
    for name in ("hostile_laws", "exits_at_import"):
        sys.modules.pop(name, None)


def _scenario(folder: Path, law: str, *, duration: float = 2.0, name: str | None = None) -> Path:
    text = (BASE.replace("duration = 60.0", f"duration = {duration}").replace("transient = 30.0", f"transient = {duration / 2}")
            .replace('kind = "mujoco"', 'kind = "ideal"')
            .replace("[controller]\n", f'[controller]\nlaw = "python"\nobject = "{law}"\n'))
    path = folder / f"{name or law.replace(':', '_')}.toml"
    path.write_text(text)
    return path


def _cli(cwd: Path, *args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "consensus_mj", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "CONSENSUS_MJ_CACHE_DIR": "off", **(env or {})})


@pytest.mark.parametrize("law, words", [
    ("hostile_laws:Kbi", "update(k=0) raised KeyboardInterrupt (not a signal"),
    ("hostile_laws:Exit0", "update(k=0) called sys.exit(0)"),
    ("hostile_laws:Exit3", "update(k=0) called sys.exit(3)"),
    ("hostile_laws:Raise", "update(k=0) raised RuntimeError: boom"),
    ("hostile_laws:Memory", "update(k=0) ran out of memory (MemoryError)"),
    ("hostile_laws:List", "update(k=0) returned a list, expected an array"),
    ("hostile_laws:Inf", "at sample 0 is not finite"),
    ("hostile_laws:Write", "update(k=0) raised ValueError: output array is read-only"),
    ("hostile_laws:MapRaises", "linear_map(spec) raised RuntimeError: no map today"),
    ("hostile_laws:MapNotAMap", "linear_map(spec) returned an object of type int, expected"),
    ("hostile_laws:MapNaN", "linear_map(spec): M must be finite"),
    ("hostile_laws:LieInModeB", "does not execute the linear map it declares: u differs at sample 64 (topology mode 'b', "
                                "in the start check"),
    ("hostile_laws:LieThroughU", ".u differs from the u of the block update returned at sample 0"),
    ("exits_at_import:X", "importing 'exits_at_import' called sys.exit(3)"),
])
def test_what_a_law_raises_exits_or_returns_before_the_run_is_one_line_exit_2_nothing_written(laws, capsys, law, words):
    path = _scenario(laws, law, duration=12.0)
    out = laws / "out"
    assert main(["run", str(path), "--out", str(out), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path.name}: controller.object: " in err and words in err, err
    assert not out.exists() and not (laws / ".out.lock").exists()


def test_a_law_failing_in_the_loop_ends_status_error_at_its_sample_and_the_line_names_it(laws):
    """Raises at sample 1000 (t = 10 s, where the schedule switches to mode 'c'): a real process, exit 2."""
    path = _scenario(laws, "hostile_laws:RaiseAt1000", duration=12.0)
    done = _cli(laws, "-q", "run", str(path), "--out", "out", "--no-record")
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "controller.object: hostile_laws:RaiseAt1000: update(k=1000) raised RuntimeError: boom" \
        in lines[0] and "at t = 10 s" in lines[0] and "status error" in lines[0], lines
    metrics = json.loads((laws / "out" / "metrics.json").read_text())
    assert metrics["status"] == "error" and metrics["simulated_time"] == pytest.approx(9.99)
    last, before = metrics["events"][-1], metrics["events"][-2]
    assert last["kind"] == "error" and last["t"] == pytest.approx(10.0) and "update(k=1000)" in last["text"]
    assert before["kind"] == "switch" and before["t"] == pytest.approx(10.0)


def test_a_declared_map_is_held_at_every_sample_not_only_in_the_start_check(laws, capsys):
    path = _scenario(laws, "hostile_laws:LieLater", duration=12.0)
    # The start check: every used mode held 64 samples, then as many switching; the lie at sample 500 is beyond it.
    assert check_samples(np.zeros(1201, dtype=int)) == [0] * 128
    assert check_samples(np.repeat([0, 1, 2], [500, 500, 201])) == [0] * 64 + [1] * 64 + [2] * 64 + [0, 1, 2] * 64
    assert main(["run", str(path), "--out", str(laws / "out"), "--no-record"]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert "does not execute the linear map it declares: u differs at sample 500 (t = 5 s, topology mode 'b')" in err, err
    assert json.loads((laws / "out" / "metrics.json").read_text())["status"] == "error"


def test_a_law_cannot_move_the_robots_through_its_inputs(laws):
    """Its positions are read-only copies (over immutable memory): the run is law (7)'s, bit for bit."""
    mine = simulate(_scenario(laws, "hostile_laws:Swallow"))
    seven = simulate(load_scenario(_scenario(laws, "hostile_laws:Swallow")).with_values({"controller.law": "law7"}))
    assert mine.status.value == "ok"
    np.testing.assert_array_equal(mine.x, seven.x)
    copy = frozen_copy(np.ones((1, 2, 2)))
    with pytest.raises(ValueError):
        copy.setflags(write=True)


@pytest.mark.slow
def test_sys_exit_0_in_a_sweep_worker_stops_the_sweep_with_one_line_and_keeps_its_files(laws):
    path = _scenario(laws, "hostile_laws:Exit0At500", duration=6.0)
    done = _cli(laws, "sweep", str(path), "--seeds", "1-2", "--workers", "2", "--out", "sw")
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("consensus-mj:")]
    assert len(lines) == 1 and "update(k=500) called sys.exit(0)" in lines[0] and "sweep stopped" in lines[0], done.stderr
    summary = json.loads((laws / "sw" / "summary.json").read_text())
    assert summary["complete"] is False and "sys.exit(0)" in summary["user_code_error"]


@pytest.mark.slow
def test_sigint_while_the_start_check_runs_a_slow_law_stops_at_once(laws):
    path = _scenario(laws, "hostile_laws:SlowFromStart")
    mark = laws / "started"
    proc = subprocess.Popen([sys.executable, "-m", "consensus_mj", "run", str(path), "--out", "out"], cwd=laws,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "CONSENSUS_MJ_CACHE_DIR": "off", "HOSTILE_MARK": str(mark)})
    deadline = time.monotonic() + 120
    while not mark.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert mark.exists(), proc.communicate()
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert time.monotonic() - sent < 3.0  # the check alone would take 128 x 0.2 s
    assert stderr == "consensus-mj: error: interrupted by SIGINT; nothing written\n"
    assert not (laws / "out").exists()


@pytest.mark.slow
def test_sigint_while_the_loop_runs_a_slow_law_is_an_orderly_interrupt_with_a_line_even_with_q(laws):
    path = _scenario(laws, "hostile_laws:SlowAt500", duration=12.0)
    mark = laws / "started"
    proc = subprocess.Popen([sys.executable, "-m", "consensus_mj", "-q", "run", str(path), "--out", "out", "--no-record"],
                            cwd=laws, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "CONSENSUS_MJ_CACHE_DIR": "off", "HOSTILE_MARK": str(mark)})
    deadline = time.monotonic() + 120
    while not mark.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert mark.exists(), proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    lines = stderr.splitlines()
    metrics = json.loads((laws / "out" / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and 4.99 <= metrics["simulated_time"] <= 5.1  # within a call of the law
    assert len(lines) == 1 and lines[0] == (f"consensus-mj: error: interrupted by SIGINT at t = {metrics['simulated_time']:.6g} "
                                            "s; the run so far: out/ (status interrupted)"), stderr


def test_under_the_python_api_a_keyboard_interrupt_stays_one(laws):
    """Where Python's own SIGINT handler is installed a Ctrl-C and the law's raise look alike: it is not swallowed."""
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt):
        simulate(_scenario(laws, "hostile_laws:Kbi"))
    with pytest.raises(UserCodeError, match=r"controller.object: hostile_laws:Exit3: update\(k=0\) called sys.exit\(3\)"):
        simulate(_scenario(laws, "hostile_laws:Exit3"))
