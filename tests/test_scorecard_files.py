"""The scorecard owns only its own files: it writes its table under the sweep directory's lock, only into a
directory a sweep may use, only when the plan is complete; a JUnit report is never one of its files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from consensus_mj.cli import main
from consensus_mj.core.errors import BadInput, MissingEnvironment
from consensus_mj.io import figures, scorecard
from consensus_mj.io.rundir import lock_directory
from consensus_mj.resources import scenarios_dir

BASE = ((scenarios_dir() / "paper-case2-dobc.toml").read_text().replace('kind = "mujoco"', 'kind = "ideal"')
        .replace("duration = 60.0", "duration = 2.0").replace("transient = 30.0", "transient = 1.0"))
REFUSED = BASE.replace("gamma = 2.0 ", "gamma = 900.0 ")  # every cell refused by the gate


def _write(tmp_path, text: str, name: str = "s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_scorecard_whose_cells_are_all_refused_never_writes_into_a_foreign_directory(tmp_path, capsys):
    path = _write(tmp_path, REFUSED)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "scorecard.csv").write_text("my own table\n")
    assert main(["scorecard", str(path), "--seeds", "1", "--workers", "1", "--out", str(foreign)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("exists and is not a sweep directory (pass --force to write the sweep's files into it, or --out DIR)")
    assert (foreign / "scorecard.csv").read_text() == "my own table\n" and sorted(os.listdir(foreign)) == ["scorecard.csv"]
    fresh = tmp_path / "card"
    assert main(["scorecard", str(path), "--seeds", "1", "--workers", "1", "--out", str(fresh)]) == 0
    assert (fresh / "scorecard.csv").read_text().count("\n") == 21  # the header and 20 cells (5 laws), each with runs = 0


@pytest.mark.parametrize("junit", ["card/runs.csv", "card/scorecard.csv", "card/summary.json", "card"])
def test_a_junit_report_that_is_one_of_the_scorecards_files_is_refused_before_any_work(tmp_path, capsys, monkeypatch,
                                                                                      junit):
    path = _write(tmp_path, BASE)
    monkeypatch.chdir(tmp_path)
    if junit == "card":
        (tmp_path / "card").mkdir()
    started = time.monotonic()
    assert main(["scorecard", str(path), "--seeds", "1", "--workers", "1", "--out", "card", "--junit", junit]) == 2
    assert time.monotonic() - started < 5.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and (f"--junit {junit}: is the scorecard's directory or one of its files" in err
                                      or f"{junit}: is a directory, not a regular file" in err), err
    assert not (tmp_path / "card").exists() or os.listdir(tmp_path / "card") == []


def test_the_table_and_heat_map_are_written_under_the_lock_and_without_matplotlib_the_table_still(tmp_path, capsys,
                                                                                                 monkeypatch):
    path = _write(tmp_path, BASE)
    out, junit = tmp_path / "card", tmp_path / "card.xml"
    locked = []

    def no_matplotlib():
        try:
            os.close(lock_directory(out, writer="run"))
        except BadInput:
            locked.append(True)  # the scorecard holds the directory while it writes its figure
        raise MissingEnvironment("consensus-mj plot needs matplotlib: python -m pip install -e '.[plot]'")

    monkeypatch.setattr(figures, "_pyplot", no_matplotlib)
    code = main(["scorecard", str(path), "--laws", "dobc,law7", "--disturbances", "exosystem", "--seeds", "1",
                 "--workers", "1", "--out", str(out), "--junit", str(junit)])
    captured = capsys.readouterr()
    assert code == 0 and locked == [True]
    assert "| dobc | exosystem | 1 |" in captured.out and junit.exists() and (out / "scorecard.csv").exists()
    assert not (out / "scorecard.png").exists()
    assert "heat map not written: consensus-mj plot needs matplotlib" in captured.err


def test_a_scorecard_of_a_million_seeds_or_under_a_file_is_refused_at_once(tmp_path, capsys):
    path = _write(tmp_path, BASE)
    started = time.monotonic()
    assert main(["scorecard", str(path), "--seeds", "1-1000000", "--out", str(tmp_path / "card")]) == 2
    assert time.monotonic() - started < 10.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seeds: 20 cells x 1000000 seeds is 20000000 runs, at most 100000" in err
    (tmp_path / "afile").write_text("")
    assert main(["scorecard", str(path), "--seeds", "1", "--workers", "1", "--out", str(tmp_path / "afile" / "sub")]) == 2
    assert capsys.readouterr().err.strip().endswith("afile/sub: " + str(tmp_path / "afile") + " is not a directory")


@pytest.mark.slow
def test_an_interrupted_scorecard_leaves_its_rows_and_no_table(tmp_path):
    path = _write(tmp_path, BASE.replace("duration = 2.0", "duration = 20.0").replace("transient = 1.0", "transient = 10.0"))
    out = tmp_path / "card"
    proc = subprocess.Popen([sys.executable, "-m", "consensus_mj", "scorecard", str(path), "--seeds", "1-8",
                             "--workers", "1", "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "CONSENSUS_MJ_CACHE_DIR": "off"})
    deadline = time.monotonic() + 120
    while not (out / "runs.csv").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "scorecard interrupted by SIGINT" in stderr and "finish with --resume" in stderr
    assert (out / "runs.csv").exists() and not (out / scorecard.SCORECARD_CSV).exists()
    assert not (out / scorecard.SCORECARD_PNG).exists()
