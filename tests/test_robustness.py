"""Extreme but valid inputs, output faults, atomic files, determinism."""

import dataclasses
import errno
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_mj import load_scenario, simulate
from consensus_mj.io import outputs
from consensus_mj.cli import main
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.pipeline import apply_overrides

BUNDLED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))
SLOW = pytest.mark.slow
BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()


def _cli(tmp_path, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "consensus_mj", *args], cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


@SLOW
@pytest.mark.parametrize(
    "label, edits, args",
    [
        # 0.999 of the gate's bound 15.8651 (h = 10 ms, intersample model, ideal plant): the sampled loop over the
        # cycle of the four modes (each mode alone is Schur stable only below 12.614; 4 s: mode a only)
        ("gamma at 0.999 of the sampled bound", [("gamma = 2.0", "gamma = 15.8492")], ["--plant", "ideal", "--duration", "4"]),
        ("1e-4 s physics step", [("timestep = 0.002 ", "timestep = 0.0001 ")], ["--duration", "1"]),
        ("1000 agents", [("agents = 4", "agents = 1000")], ["--duration", "1", "--no-record"]),
    ],
)
def test_extreme_but_valid_inputs_run(tmp_path, label, edits, args):
    text = BASE
    for old, new in edits:
        assert old in text, label
        text = text.replace(old, new, 1)
    if label == "1000 agents":  # replace the four explicit graphs with a generated one
        start = text.index("# The four switching graphs")
        end = text.index("[controller]")
        text = text[:start] + "[topology]\ngenerate = { modes = 1, extra_edges = 2000, pinned = 100 }\n\n" + text[end:]
    path = tmp_path / "extreme.toml"
    path.write_text(text)
    proc = _cli(tmp_path, "run", str(path), "--out", str(tmp_path / "out"), *args)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"] == "ok"
    assert (tmp_path / "out" / "recording.rrd").is_file() == ("--no-record" not in args)
    if label.startswith("gamma"):  # and the gate's edge is there: 1.001 of the bound is refused
        path.write_text(text.replace("gamma = 15.8492", "gamma = 15.8810"))
        proc = _cli(tmp_path, "run", str(path), "--out", str(tmp_path / "refused"), *args)
        assert proc.returncode == 2 and "controller.gamma: 15.881 is not below the sampled-data schedule bound" in proc.stderr, proc.stderr


def test_unwritable_output_directory_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = _cli(tmp_path, "run", "--plant", "ideal", "--duration", "1", "--out", str(blocker / "out"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert f"{blocker / 'out'}: cannot use as the output directory (Not a directory)" in proc.stderr
    assert "Traceback" not in proc.stderr and blocker.read_text() == "not a directory"


@pytest.mark.slow
def test_a_deep_output_path_is_made_or_refused_in_one_line(tmp_path, capsys):
    """1500 missing levels are made one at a time (pathlib's recursion would overflow); past PATH_MAX is one line."""
    deep = tmp_path.joinpath(*["a"] * 1500, "run")
    try:
        assert main(["run", "--plant", "ideal", "--duration", "0.5", "--no-record", "-q", "--out", str(deep)]) == 0
        assert (deep / "metrics.json").is_file()
    finally:
        subprocess.run(["rm", "-rf", str(tmp_path / "a")], check=True)  # pytest's clean-up recurses and overflows on it
    capsys.readouterr()
    deeper = tmp_path.joinpath("b", *["a"] * 2100)
    assert main(["run", "--plant", "ideal", "--duration", "0.5", "-q", "--out", str(deeper)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bytes is longer than 4000 (room is kept for the files inside)" in err, err
    assert not (tmp_path / "b").exists()


def test_full_disk_while_writing_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch, capsys):
    real_fsync = outputs.os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "fsync", full)
    out = tmp_path / "out"
    assert main(["run", "--plant", "ideal", "--duration", "1", "--no-record", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and f"{out}/trajectory.npz" in err
    assert not out.exists()  # nothing was complete: no directory
    assert list(tmp_path.iterdir()) == []  # no temporary file, directory or lock file left behind
    monkeypatch.setattr(outputs.os, "fsync", real_fsync)


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "metrics.json"
    outputs.write_json(target, {"status": "ok"})

    def explode(handle):
        handle.write(b'{"half": ')
        raise RuntimeError("crash mid-write")

    with pytest.raises(RuntimeError, match="crash mid-write"):
        outputs.write_atomic(target, explode)
    assert json.loads(target.read_text()) == {"status": "ok"}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


@SLOW
def test_diverging_run_keeps_a_valid_recording(tmp_path):
    path = tmp_path / "wild.toml"
    path.write_text(BASE.replace("gamma = 2.0", "gamma = 60.0"))
    proc = _cli(tmp_path, "run", str(path), "--allow-unproven", "--plant", "ideal", "--out", str(tmp_path / "out"))
    assert proc.returncode == 3, proc.stderr
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["status"] == "diverged"
    rerun = Path(sys.executable).with_name("rerun")
    assert subprocess.run([str(rerun), "rrd", "verify", str(tmp_path / "out" / "recording.rrd")], capture_output=True).returncode == 0


@pytest.mark.parametrize("name", [pytest.param(n, marks=SLOW) if n.startswith("swarm-") else n for n in BUNDLED])
def test_same_scenario_and_seed_are_bit_identical_on_the_ideal_plant(name):
    # Long enough for every switch of the small scenarios; swarm-1000 (10 s
    # modes) is checked over its first switch, not its whole minute.
    scenario = load_scenario(name)
    scenario = apply_overrides(scenario, duration=min(scenario.duration, 12.0 if scenario.agents >= 1000 else scenario.duration))
    first = simulate(scenario, plant="ideal")
    simulate(scenario, plant="mujoco", duration=1.0)  # a run on the other plant in between
    second = simulate(scenario, plant="ideal")
    for key, value in first.arrays().items():
        assert value.tobytes() == second.arrays()[key].tobytes(), key
    strip = lambda m: dataclasses.replace(m, wall_time_s=0.0, real_time_factor=None)  # noqa: E731
    assert strip(first.metrics) == strip(second.metrics)


def _strip_wall_time(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in ("wall_time_s", "real_time_factor", "provenance")}


def test_default_scenario_is_bit_identical_on_mujoco_through_the_cli(tmp_path):
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert main(["run", "--no-record", "--out", str(out)]) == 0
    with np.load(outs[0] / "trajectory.npz") as a, np.load(outs[1] / "trajectory.npz") as b:
        assert a.files == b.files
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes(), key
    m = [_strip_wall_time(json.loads((out / "metrics.json").read_text())) for out in outs]
    assert m[0] == m[1]
    assert (outs[0] / "model.xml").read_text() == (outs[1] / "model.xml").read_text()


@pytest.mark.parametrize("command", [["schema"], ["analyze", "fixed-ring"], ["show", "fixed-ring"]])
def test_a_full_stdout_is_one_line_and_exit_1(tmp_path, command):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "consensus_mj", *command], stdout=full, stderr=subprocess.PIPE,
                              text=True, cwd=tmp_path, timeout=120)
    # analyze says on stderr that it is certifying when that takes more than a second (a loaded machine): not an error
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("consensus-mj: certifying ")]
    assert proc.returncode == 1 and lines == ["consensus-mj: error: stdout: cannot write (No space left on device)"], proc.stderr


def test_a_run_with_a_full_stdout_still_writes_its_directory(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "consensus_mj", "run", "--plant", "ideal", "--duration", "2",
                               "--no-record", "--out", "out"], stdout=full, stderr=subprocess.PIPE, text=True,
                              cwd=tmp_path, timeout=120)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "the outputs were written" in proc.stderr
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"metrics.json", "trajectory.npz", "scenario.toml"}


@pytest.mark.parametrize("args, message", [
    (["sweep", "paper-case2-dobc", "--set", "recording.rate=1e-17"], "--set recording.rate=1e-17: expected the control rate"),
    (["sweep", "paper-case2-dobc", "--set", "recording.rate=1e-300"], "--set recording.rate=1e-300: expected the control rate"),
    (["sweep", "paper-case2-dobc", "--set", "name=1979-05-27"], "--set name=1979-05-27: expected a string, got a date or time"),
    (["sweep", "paper-case2-dobc", "--set", "initial.positions=" + "[" * 400 + "]" * 400],
     "initial.positions[0][0][0][0]: expected tables and arrays nested at most 6 deep"),
    (["run", "paper-case2-dobc", "--connect", "rerun+http://a\nb"], "argument --connect: expected a viewer URL"),
    (["run", "paper-case2-dobc", "--duration", "1e300"], "--duration: expected a number <= 1e6, got 1e+300"),
    (["sweep", "paper-case2-dobc", "--seeds", "1-99999999999999999999"], "--seeds"),
])
def test_numbers_strings_and_nesting_at_the_edges_are_one_line_and_exit_2(tmp_path, capsys, monkeypatch, args, message):
    """Each once ended in a traceback (OverflowError, a JSON TypeError, RecursionError) or a two-line warning."""
    monkeypatch.chdir(tmp_path)
    try:
        code = main([*args, "--out", str(tmp_path / "out")])
    except SystemExit as stop:  # argparse's own refusals (a flag's type)
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written, not even the output directory
