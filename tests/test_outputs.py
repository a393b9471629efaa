"""Outputs go only where nothing is, or where a regular file or a directory of ours is: refused before any work.

Real processes and real files: FIFOs, symlinks (dangling, to a file, to a
directory), directories, a character device (as root), run directories
named ``.`` and ``..``, foreign directories under ``sweep --out``, and one
lock shared by run and sweep directories.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from consensus_mj.io.rundir import check_target, lock_name
from consensus_mj.resources import scenarios_dir


def _cli(cwd: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "consensus_mj", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def _snapshot(path: Path) -> tuple:
    """What is at ``path`` (its kind, link target and bytes), to show it is untouched."""
    info = os.lstat(path)
    link = os.readlink(path) if stat.S_ISLNK(info.st_mode) else None
    data = path.read_bytes() if stat.S_ISREG(info.st_mode) else None
    return stat.S_IFMT(info.st_mode), info.st_ino, link, data


def _make(kind: str, path: Path) -> str:
    """Put a ``kind`` at ``path``; returns how the refusal names it."""
    if kind == "fifo":
        os.mkfifo(path)
        return "is a FIFO"
    if kind == "dangling symlink":
        path.symlink_to(path.parent / "nowhere")
        return "is a symlink"
    if kind == "symlink to a file":
        (path.parent / "precious.txt").write_text("keep me")
        path.symlink_to(path.parent / "precious.txt")
        return "is a symlink"
    if kind == "directory":
        path.mkdir()
        return "is a directory"
    if kind == "character device":
        if os.geteuid() != 0:
            pytest.skip("making a device node needs root")
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a private /dev/null
        return "is a character device"
    raise AssertionError(kind)


KINDS = ["fifo", "dangling symlink", "symlink to a file", "directory", "character device"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_junit_report_onto_what_is_not_a_regular_file_is_refused_before_any_check(tmp_path, kind):
    report = tmp_path / "check.xml"
    named = _make(kind, report)
    before = _snapshot(report)
    proc = _cli(tmp_path, "check", "fixed-ring", "--junit", str(report))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and f"check.xml: {named}" in proc.stderr, proc.stderr
    assert "refusing to write the JUnit report there" in proc.stderr and proc.stdout == ""
    assert _snapshot(report) == before
    if kind == "symlink to a file":
        assert (tmp_path / "precious.txt").read_text() == "keep me"


def test_a_junit_report_into_a_missing_directory_is_written(tmp_path):
    report = tmp_path / "reports" / "deep" / "check.xml"
    proc = _cli(tmp_path, "check", "fixed-ring", "--junit", str(report), "-q")
    assert proc.returncode == 0, proc.stderr
    assert report.read_text().startswith("<?xml")


@pytest.mark.parametrize("kind", ["fifo", "dangling symlink", "directory"])
def test_init_onto_what_is_not_a_regular_file_is_refused(tmp_path, kind):
    target = tmp_path / "fixed-ring.toml"
    named = _make(kind, target)
    before = _snapshot(target)
    proc = _cli(tmp_path, "init", "fixed-ring", str(tmp_path), "--force")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and named in proc.stderr, proc.stderr
    assert _snapshot(target) == before


@pytest.mark.parametrize("out, expected", [
    ("dangling", "dangling: is a symlink: refusing to replace it"),
    ("link", "link: is a symlink: refusing to replace it"),
    (".", "--out .: expected a directory of its own"),
    ("..", "--out ..: expected a directory of its own"),
    ("file/run", "cannot use as the output directory (Not a directory)"),
])
def test_a_run_directory_that_cannot_be_swapped_into_place_is_refused_before_any_work(tmp_path, out, expected):
    work = tmp_path / "work"
    work.mkdir()
    (work / "dangling").symlink_to(work / "nowhere")
    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "keep.txt").write_text("keep me")
    (work / "link").symlink_to(tmp_path / "real")
    (work / "file").write_text("a file")
    before = sorted(os.listdir(work)), sorted(os.listdir(tmp_path))
    proc = _cli(work, "run", "--plant", "ideal", "--duration", "1", "--force", "--out", out)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and expected in proc.stderr, proc.stderr
    assert (sorted(os.listdir(work)), sorted(os.listdir(tmp_path))) == before  # no lock, no partial, no .old left
    assert (tmp_path / "real" / "keep.txt").read_text() == "keep me" and os.listdir(tmp_path / "real") == ["keep.txt"]


@pytest.mark.parametrize("target", ["/", ".", ".."])
def test_the_root_and_the_working_directory_are_never_run_directories(target):
    with pytest.raises(Exception, match="expected a directory of its own"):
        check_target(Path(target), force=True)


def test_sweep_into_a_foreign_directory_needs_force_and_changes_nothing_without_it(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "scenario.toml").write_text("my own notes")
    (foreign / "summary.json").write_text("{\"mine\": true}")
    proc = _cli(tmp_path, "sweep", "fixed-ring", "--plant", "ideal", "--seeds", "1", "--out", str(foreign))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "mine: exists and is not a sweep directory (pass --force" in proc.stderr
    assert sorted(os.listdir(foreign)) == ["scenario.toml", "summary.json"]
    assert (foreign / "scenario.toml").read_text() == "my own notes" and not lock_name(foreign).exists()


def test_sweep_into_a_symlink_is_refused(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    proc = _cli(tmp_path, "sweep", "fixed-ring", "--plant", "ideal", "--seeds", "1", "--out", "link", "--force")
    assert proc.returncode == 2 and "link: is a symlink: refusing to write a sweep there" in proc.stderr, proc.stderr
    assert os.listdir(tmp_path / "real") == []


HOLD = """
import sys
from pathlib import Path
from consensus_mj.io.rundir import lock_directory
lock_directory(Path(sys.argv[1]), writer=sys.argv[2])
print("locked", flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize("holder, command", [
    ("sweep", ["run", "--plant", "ideal", "--duration", "1", "--force"]),
    ("run", ["sweep", "fixed-ring", "--plant", "ideal", "--seeds", "1", "--force"]),
])
def test_run_and_sweep_directories_share_one_lock(tmp_path, holder, command):
    """A run refuses a directory a sweep is writing and the other way round (the same lock file, held by another process)."""
    target = tmp_path / "same"
    with subprocess.Popen([sys.executable, "-c", HOLD, str(target), holder], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True) as other:
        assert other.stdout is not None and other.stdout.readline() == "locked\n"
        proc = _cli(tmp_path, *command, "--out", str(target))
        other.communicate("")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "same: another run or sweep is writing this directory" in proc.stderr
    assert not target.exists()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot") / "run"
    proc = _cli(out.parent, "run", "--plant", "ideal", "--duration", "2", "--no-record", "-q", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("kind", ["symlinked figures directory", "a FIFO among the figures"])
def test_plot_writes_figures_only_into_a_directory_of_its_own(small_run, tmp_path, kind):
    pytest.importorskip("matplotlib")
    run = tmp_path / "run"
    run.mkdir()
    for name in ("metrics.json", "trajectory.npz", "scenario.toml"):
        (run / name).write_bytes((small_run / name).read_bytes())
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    if kind == "symlinked figures directory":
        (run / "figures").symlink_to(elsewhere)
        expected, left = "figures: is a symlink: refusing to write the figures there", []
    else:
        (run / "figures").mkdir()
        os.mkfifo(run / "figures" / "zzz.png")
        expected, left = "zzz.png: is a FIFO, not a regular file: refusing to write the figure there", ["zzz.png"]
    proc = _cli(tmp_path, "plot", str(run))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and expected in proc.stderr, proc.stderr
    assert os.listdir(elsewhere) == [] and sorted(os.listdir(run / "figures")) == left


def test_a_resume_into_a_run_directory_is_refused_and_changes_nothing(tmp_path, capsys):
    """A run directory has a provenance.json but no sweep in it: --resume has nothing to resume there."""
    from consensus_mj.cli import main

    run_dir = tmp_path / "a-run"
    assert main(["run", "fixed-ring", "--plant", "ideal", "--duration", "1", "--no-record", "-q", "--out", str(run_dir)]) == 0
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    capsys.readouterr()
    assert main(["sweep", "paper-case2-dobc", "--plant", "ideal", "--seeds", "1", "--resume", "--out", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exists and is not a sweep directory" in err, err
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before


def test_a_run_the_gate_refuses_leaves_no_directory_behind(tmp_path, capsys, monkeypatch):
    """The lock's directories (runs/, or --out's missing parents) are removed again when nothing was written."""
    from consensus_mj.cli import main

    text = (scenarios_dir() / "paper-case2-dobc.toml").read_text().replace("gamma = 2.0", "gamma = 100.0")
    assert "gamma = 100.0" in text
    (tmp_path / "g.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    for out in ([], ["--out", "a/b/c"]):
        assert main(["run", "g.toml", "--plant", "ideal", *out]) == 2
        err = capsys.readouterr().err
        assert "not below the sampled-data schedule bound" in err, err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["g.toml"]
