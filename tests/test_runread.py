"""Readers of run directories refuse corrupt or foreign ones in one line (exit 2)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from consensus_mj.cli import main


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "run"
    assert main(["run", "--plant", "ideal", "--duration", "2", "--no-record", "-q", "--out", str(out)]) == 0
    return out


def _copy(good_run, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(good_run, bad)
    return bad


def _metrics(run):
    return json.loads((run / "metrics.json").read_text())


CORRUPTIONS = {
    "metrics not JSON": (lambda run: (run / "metrics.json").write_text("{"), "metrics.json: cannot read run metrics"),
    "metrics a list": (lambda run: (run / "metrics.json").write_text("[1, 2]"), "metrics.json: not consensus-mj run metrics"),
    "metrics missing a field": (
        lambda run: (run / "metrics.json").write_text(json.dumps({k: v for k, v in _metrics(run).items() if k != "axes"})),
        "metrics.json: axes: missing"),
    "metrics wrong type": (
        lambda run: (run / "metrics.json").write_text(json.dumps({**_metrics(run), "agents": "four"})),
        "metrics.json: agents: expected int"),
    "trajectory not a zip": (lambda run: (run / "trajectory.npz").write_bytes(b"PK\x03\x04 garbage"), "trajectory.npz: cannot read trajectory"),
    "trajectory missing": (lambda run: (run / "trajectory.npz").unlink(), "trajectory.npz: cannot read trajectory (no such file)"),
    "trajectory foreign": (lambda run: np.savez(run / "trajectory.npz", a=np.zeros(3)), "trajectory.npz: not a consensus-mj trajectory"),
    "no samples (a run that diverged at once)": (
        lambda run: np.savez(run / "trajectory.npz", **{k: np.zeros((0,) + s) for k, s in
                                                        {"t": (), "x": (4, 2), "x_ref": (2,), "v": (4, 2), "u": (4, 2),
                                                         "d": (4, 2), "d_hat": (4, 2), "mode": ()}.items()}),
        "the run stored no samples"),
    "shapes disagree with metrics": (
        lambda run: (run / "metrics.json").write_text(json.dumps({**_metrics(run), "agents": 7})),
        "trajectory.npz: x: expected shape"),
    "compare with foreign runs": (
        lambda run: (run / "metrics.json").write_text(json.dumps({"runs": {"mine": {}}})), "runs: expected the runs 'dobc' and 'open'"),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_plot_refuses_a_corrupt_run_directory_in_one_line(good_run, tmp_path, capsys, name):
    corrupt, expected = CORRUPTIONS[name]
    bad = _copy(good_run, tmp_path)
    corrupt(bad)
    assert main(["plot", str(bad), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and expected in err, err
    assert not (tmp_path / "figs").exists() or not any((tmp_path / "figs").iterdir())


def test_render_refuses_a_corrupt_run_directory_in_one_line(good_run, tmp_path, capsys):
    bad = _copy(good_run, tmp_path)
    (bad / "metrics.json").write_text("[]")
    assert main(["render", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
