"""Readers of run directories refuse corrupt or foreign ones in one line (exit 2)."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from conftest import require_gl
from rundirs import write_run_dir

from consensus_mj.core.enums import LawKind, PlantKind, RunStatus
from consensus_mj.core.errors import BadInput
from consensus_mj.io.figures import plot_run_dir
from consensus_mj.io.runread import UnreadableRun, load_run_dir
from consensus_mj.sim.pipeline import execute, prepare


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "run"
    result = execute(prepare("paper-case2-dobc", plant="ideal", duration=2))
    return write_run_dir(out, {"": result})


def _copy(good_run, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(good_run, bad)
    return bad


def _metrics(run):
    return json.loads((run / "metrics.json").read_text())


def _set(run, **fields):
    (run / "metrics.json").write_text(json.dumps({**_metrics(run), **fields}))


def _arrays(run):
    with np.load(run / "trajectory.npz") as data:
        return {k: data[k] for k in data.files}


def _forge_header(path):
    """An archive whose ``x`` claims 100 000 000 x 4 x 2 doubles in a few bytes: refused before numpy allocates 6.4 GB."""
    import io
    import zipfile

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (100_000_000, 4, 2)})
    arrays = _arrays(path.parent)
    np.savez(path, **{k: v for k, v in arrays.items() if k != "x"})
    with zipfile.ZipFile(path, "a") as archive:
        archive.writestr("x.npy", header.getvalue() + b"\0" * 64)


CORRUPTIONS = {
    "metrics not JSON": (lambda run: (run / "metrics.json").write_text("{"), "metrics.json: cannot read run metrics"),
    "metrics a list": (lambda run: (run / "metrics.json").write_text("[1, 2]"), "metrics.json: not consensus-mj run metrics"),
    "metrics missing a field": (
        lambda run: (run / "metrics.json").write_text(json.dumps({k: v for k, v in _metrics(run).items() if k != "axes"})),
        "metrics.json: axes: missing"),
    "metrics wrong type": (lambda run: _set(run, agents="four"), "metrics.json: agents: expected int"),
    "status not a run status": (lambda run: _set(run, status="finished"),
                                "metrics.json: status: expected one of ok, diverged, interrupted, error, got 'finished'"),
    "plant not a plant kind": (lambda run: _set(run, plant="gazebo"), "metrics.json: plant: expected one of ideal, mujoco, got 'gazebo'"),
    "law not a law": (lambda run: _set(run, law="pid"), "metrics.json: law: expected one of dobc, law7, eso, pi, imp, python, got 'pid'"),
    "law contradicts dobc": (lambda run: _set(run, law="law7"), "metrics.json: law: 'law7' contradicts dobc = true"),
    "tracking not an object": (lambda run: _set(run, tracking=[1]), "metrics.json: tracking: expected an object, got list"),
    "trajectory not a zip": (lambda run: (run / "trajectory.npz").write_bytes(b"PK\x03\x04 garbage"), "trajectory.npz: cannot read trajectory"),
    "trajectory missing": (lambda run: (run / "trajectory.npz").unlink(), "trajectory.npz: cannot read trajectory (no such file)"),
    "trajectory foreign": (lambda run: np.savez(run / "trajectory.npz", a=np.zeros(3)), "trajectory.npz: not a consensus-mj trajectory"),
    "no samples (a run that diverged at once)": (
        lambda run: np.savez(run / "trajectory.npz", **{k: np.zeros((0,) + s) for k, s in
                                                        {"t": (), "x": (4, 2), "x_ref": (2,), "v": (4, 2), "u": (4, 2),
                                                         "d": (4, 2), "d_hat": (4, 2), "mode": ()}.items()}),
        "the run stored no samples"),
    "shapes disagree with metrics": (lambda run: _set(run, agents=7), "trajectory.npz: x: expected shape"),
    "heading of the wrong shape": (
        lambda run: np.savez(run / "trajectory.npz", **_arrays(run), heading=np.zeros((3, 4))), "trajectory.npz: heading: expected shape"),
    "times not increasing": (
        lambda run: np.savez(run / "trajectory.npz", **{**_arrays(run), "t": np.zeros(len(_arrays(run)["t"]))}),
        "trajectory.npz: t: expected finite, increasing sample times"),
    "a header declaring more than is stored": (lambda run: _forge_header(run / "trajectory.npz"), "x.npy: declares 6400000000 bytes"),
    "compare with foreign runs": (
        lambda run: (run / "metrics.json").write_text(json.dumps({"runs": {"mine": {}}})), "runs: expected the runs 'dobc' and 'open'"),
}


def test_a_good_run_reads_back_typed(good_run):
    (run,) = load_run_dir(good_run)
    assert (run.label, run.name, run.scenario) == ("", "dobc", "paper-case2-dobc")
    assert run.status is RunStatus.OK and run.plant is PlantKind.IDEAL and run.law is LawKind.DOBC and run.dobc
    assert run.axes == ("x", "y") and run.agents == 4 and run.transient_s == pytest.approx(1.0)
    assert run.rms_after_transient == pytest.approx(_metrics(good_run)["tracking"]["rms_after_transient"])
    assert run.arrays["x"].shape == (201, 4, 2) and run.trajectory == good_run / "trajectory.npz"


def test_a_run_without_the_law_field_takes_it_from_dobc(good_run, tmp_path):
    """Directories written before metrics.json had ``law``."""
    old = _copy(good_run, tmp_path)
    (old / "metrics.json").write_text(json.dumps({k: v for k, v in {**_metrics(old), "dobc": False}.items() if k != "law"}))
    (run,) = load_run_dir(old)
    assert run.law is LawKind.LAW7 and run.name == "open"


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_readers_refuse_a_corrupt_run_directory_in_one_line(good_run, tmp_path, name):
    corrupt, expected = CORRUPTIONS[name]
    bad = _copy(good_run, tmp_path)
    corrupt(bad)
    with pytest.raises(UnreadableRun) as refused:
        load_run_dir(bad)
    message = str(refused.value)
    assert isinstance(refused.value, BadInput) and refused.value.exit_code == 2
    assert "\n" not in message and expected in message, message
    # plot reads first: nothing is written for a corrupt directory.
    with pytest.raises(UnreadableRun, match="^" + re.escape(message) + "$"):
        plot_run_dir(bad, tmp_path / "figs", quiet=True)
    assert not (tmp_path / "figs").exists()


def test_a_missing_directory_is_one_line(tmp_path):
    with pytest.raises(UnreadableRun, match=r"nothing: not a run directory \(no such directory\)$"):
        load_run_dir(tmp_path / "nothing")


def test_render_refuses_a_corrupt_run_directory_in_one_line(good_run, tmp_path):
    from consensus_mj.io.video import RenderFailed, render_videos

    require_gl()
    bad = _copy(good_run, tmp_path)
    (bad / "model.xml").write_text("<mujoco/>")  # past the plant check: the reader refuses
    (bad / "metrics.json").write_text("[]")
    with pytest.raises(RenderFailed) as refused:
        render_videos(bad)
    assert "\n" not in str(refused.value) and "metrics.json: not consensus-mj run metrics" in str(refused.value)
    assert not list(bad.glob("*.mp4"))


def test_a_sweep_directory_is_plotted_and_a_foreign_one_refused(tmp_path):
    pytest.importorskip("matplotlib")
    from consensus_mj.io.sweepout import ADDED_0_4, columns

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    # A sweep of 0.3 (none of the columns added in 0.4): gamma, seed, status, the five metrics, wall_time_share_s.
    header = [c for c in columns(["controller.gamma"], False) if c not in ADDED_0_4]
    lines = [",".join(header), "1.0,1,ok,0.1,0.2,3,0.01,0.5,0.2", "1.0,2,ok,0.12,0.2,3,0.01,0.5,0.2",
             "2.0,1,ok,0.2,0.3,4,0.02,0.6,0.3", "2.0,2,diverged,,,,,,0.3"]
    (sweep / "runs.csv").write_text("\n".join(lines) + "\n")
    assert plot_run_dir(sweep, quiet=True) == 0
    metrics = header[3:-1]
    assert {p.name for p in (sweep / "figures").iterdir()} == (
        {f"hist_{m}.png" for m in metrics} | {f"box_{m}_by_controller.gamma.png" for m in metrics})
    (sweep / "runs.csv").write_text("a,b\n1,2\n")
    with pytest.raises(UnreadableRun, match=r"runs.csv: not a consensus-mj sweep \(no seed and status columns\)$"):
        plot_run_dir(sweep, tmp_path / "figs", quiet=True)
    assert not (tmp_path / "figs").exists()


def test_plot_checks_every_row_of_a_sweep_and_says_when_it_is_unfinished(tmp_path, capsys):
    """The rows as --resume checks them: a row cut mid-way is one line; a sweep without its summary is noted."""
    pytest.importorskip("matplotlib")
    from consensus_mj.cli import main
    from consensus_mj.io.sweepout import ADDED_0_4, columns

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    head = ",".join(c for c in columns(["controller.gamma"], False) if c not in ADDED_0_4)  # a sweep of 0.3
    (sweep / "runs.csv").write_text(head + "\n1.0,1,ok,0.1,0.2,3,0.01,0.5,0.2\n1.0,2,ok,0.1\n")  # killed mid-row
    assert main(["plot", str(sweep)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "runs.csv:3: expected 9 cells, got 4" in err, err
    (sweep / "runs.csv").write_text(head + "\n")
    assert main(["plot", str(sweep)]) == 2
    assert "runs.csv: no rows yet: nothing to plot" in capsys.readouterr().err
    (sweep / "runs.csv").write_text(head + "\n1.0,1,ok,0.1,0.2,3,0.01,0.5,0.2\n")
    assert main(["plot", str(sweep)]) == 0
    err = capsys.readouterr().err
    assert "an unfinished sweep (it has no summary.json): plotting its 1 row(s)" in err, err


# ------------------------------------------------------------- the command line (being rewritten) --



@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_plot_refuses_a_corrupt_run_directory_in_one_line(good_run, tmp_path, capsys, name):
    from consensus_mj.cli import main

    corrupt, expected = CORRUPTIONS[name]
    bad = _copy(good_run, tmp_path)
    corrupt(bad)
    assert main(["plot", str(bad), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and expected in err, err
    assert not (tmp_path / "figs").exists() or not any((tmp_path / "figs").iterdir())



def test_cli_render_refuses_a_corrupt_run_directory_in_one_line(good_run, tmp_path, capsys):
    from consensus_mj.cli import main

    bad = _copy(good_run, tmp_path)
    (bad / "metrics.json").write_text("[]")
    assert main(["render", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
