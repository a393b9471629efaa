"""The command line: outputs, analysis, and one-line refusals of bad input."""

import json

import numpy as np
import pytest

from consensus_mj.cli import main
from consensus_mj.resources import scenarios_dir
from conftest import run_cli

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text()


def test_run_writes_metrics_and_trajectory(tmp_path):
    proc = run_cli("run", "--plant", "ideal", "--duration", "6", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "runs" / "paper-case2-dobc"
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("scenario", "plant", "dobc", "seed", "duration", "status", "transient_s", "wall_time_s", "physics_steps", "control_steps"):
        assert key in metrics, key
    assert metrics["status"] == "ok" and metrics["plant"] == "ideal" and metrics["dobc"] is True
    assert metrics["duration"] == 6.0 and metrics["transient_s"] == pytest.approx(3.0)
    assert metrics["control_steps"] == 600
    for key in ("rms_after_transient", "max_abs_final", "settling_time"):
        assert key in metrics["tracking"]
    assert "rms_estimation_error_after_transient" in metrics["disturbance"]
    with np.load(out / "trajectory.npz") as data:
        assert data["t"].shape == (601,) and data["x"].shape == (601, 4, 2) and data["x_ref"].shape == (601, 2)
        for key in ("v", "u", "d", "d_hat"):
            assert data[key].shape == (601, 4, 2)
        assert data["mode"].shape == (601,)
    assert "rms |x - x0|" in proc.stdout
    # An existing directory is refused without --force.
    again = run_cli("run", "--plant", "ideal", "--duration", "6", cwd=tmp_path)
    assert again.returncode == 2 and "--force" in again.stderr
    assert run_cli("run", "--plant", "ideal", "--duration", "6", "--force", cwd=tmp_path).returncode == 0


def test_no_dobc_and_seed_flags(tmp_path):
    assert main(["run", "paper-case2-dobc", "--plant", "ideal", "--duration", "4", "--no-dobc", "--seed", "9", "--out", str(tmp_path / "r")]) == 0
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["dobc"] is False and metrics["seed"] == 9


def test_analyze_prints_the_bounds(capsys):
    from consensus_mj.cli import main

    assert main(["analyze", "paper-case2-dobc", "-q"]) == 0  # -q: no chatter, but the report is the output
    quiet = capsys.readouterr()
    assert quiet.err == "" and "verdict: proven" in quiet.out
    assert main(["analyze", "paper-case2-dobc"]) == 0  # the certificate is memoized: in process, once
    out = capsys.readouterr().out
    assert out == quiet.out
    assert "2.218" in out and "14.574" in out
    assert "Hurwitz" in out and "not negative definite" in out
    assert "verdict: proven" in out
    assert main(["analyze", "paper-case2-dobc", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["continuous"]["theorem4_bound_paper_form"] == pytest.approx(2.218, abs=5e-4)
    assert data["continuous"]["theorem4_bound_exact"] == pytest.approx(14.574, abs=5e-4)
    assert data["observer"]["hurwitz"] is True and data["verdict"]["proven"] is True
    assert data["sampled"]["gamma_bound_schedule"]["first_crossing"] == pytest.approx(13.50, abs=0.01)


def test_observer_poles_design_k(tmp_path, capsys):
    from consensus_mj.cli import main

    text = BASE.replace("K = [-3.0, 1.0]", "poles = [-1.0, -2.0]")
    path = tmp_path / "poles.toml"
    path.write_text(text)
    assert main(["analyze", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(data["observer"]["K"], [-3.0, 1.0], atol=1e-9)


BAD = [
    ("unknown key", ("gamma = 2.0", "gamma = 2.0\ngain = 1.0"), "controller.gain: unknown key"),
    ("wrong type", ("gamma = 2.0", 'gamma = "two"'), "controller.gamma: expected a number"),
    ("bool for number", ("duration = 60.0", "duration = true"), "duration: expected a number"),
    ("agent out of range", ("[4, 3]]\npinned = [3]", "[7, 3]]\npinned = [3]"), "topology.graphs[0].edges[4]: agent 7 does not exist (agents are 1..4)"),
    ("unreachable", ("edges = [[1, 2], [1, 4], [2, 3], [3, 1], [4, 3]]", "edges = [[1, 2], [1, 4], [2, 3], [3, 1]]"), "topology.graphs[0]: agent(s) 4 cannot be reached"),
    ("non-square W", ("W = [[0.0, 2.0], [-2.0, 0.0]]", "W = [[0.0, 2.0, 1.0], [-2.0, 0.0, 1.0]]"), "disturbance.W: expected a square"),
    ("C size", ("C = [1.0, 0.0]", "C = [1.0, 0.0, 0.0]"), "disturbance.C: expected 2 entries"),
    ("K size", ("K = [-3.0, 1.0]", "K = [-3.0]"), "observer.K: expected 2 entries"),
    ("xi0 size", ("x = [0.42", "x = [1.0, 0.42"), "disturbance.xi0.x: expected shape (2,) or (4, 2)"),
    ("zero duration", ("duration = 60.0", "duration = 0.0"), "duration: expected a number > 0"),
    ("negative period", ("period = 5.0", "period = -5.0"), "topology.period: expected a number > 0"),
    ("negative control period", ("control_period = 0.01", "control_period = -0.01"), "controller.control_period: expected a number > 0"),
    ("gamma above bound", ("gamma = 2.0", "gamma = 20.0"), "controller.gamma: 20 is not below the sampled-data schedule bound 15.87"),
    ("non-Hurwitz K", ("K = [-3.0, 1.0]", "K = [3.0, 1.0]"), "observer.K: W + K C is not Hurwitz"),
    ("ragged array", ("W = [[0.0, 2.0], [-2.0, 0.0]]", "W = [[0.0, 2.0], [-2.0]]"), "disturbance.W: expected a rectangular"),
    ("nan", ("gamma = 2.0", "gamma = nan"), "controller.gamma: expected a finite number"),
    ("invalid toml", ("gamma = 2.0", "gamma = = 2.0"), "invalid TOML"),
    ("self loop", ("[4, 3]]\npinned = [3]", "[4, 4]]\npinned = [3]"), "topology.graphs[0].edges[4]: self-loop on agent 4"),
    ("missing required", ("gamma = 2.0", ""), "controller.gamma: missing"),
]


@pytest.mark.parametrize("label, change, expected", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_gives_one_line_and_exit_2(tmp_path, capsys, label, change, expected):
    old, new = change
    assert old in BASE, label
    path = tmp_path / "paper.toml"
    path.write_text(BASE.replace(old, new, 1))
    out = tmp_path / "out"
    code = main(["run", str(path), "--plant", "ideal", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"paper.toml: {expected}" in err
    assert not out.exists()


@pytest.mark.parametrize(
    "change, duration, code, status",
    [
        (("gamma = 2.0", "gamma = 20.0"), "1", 0, "ok"),  # unstable, but 1 s is too short to leave the 1000 m limit
        (("gamma = 2.0", "gamma = 60.0"), "60", 3, "diverged"),
        (("K = [-3.0, 1.0]", "K = [3.0, 1.0]"), "1", 0, "ok"),
    ],
)
def test_allow_unproven_runs_refused_gains(tmp_path, change, duration, code, status):
    path = tmp_path / "paper.toml"
    path.write_text(BASE.replace(*change, 1))
    out = tmp_path / "o"
    assert main(["run", str(path), "--plant", "ideal", "--duration", duration, "--allow-unproven", "--no-record", "--out", str(out)]) == code
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == status
    assert metrics["events"][0]["kind"] == "unproven"


def test_missing_file_and_unknown_name(tmp_path):
    proc = run_cli("run", "no-such-scenario", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "bundled:" in proc.stderr
    proc = run_cli("run", str(tmp_path / "missing.toml"), cwd=tmp_path)
    assert proc.returncode == 2 and "missing.toml: cannot read file" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_bad_flag_is_one_line(tmp_path):
    proc = run_cli("run", "--plant", "warp", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def test_list_names_every_bundled_scenario_on_one_line_each(capsys):
    from consensus_mj import load_scenario

    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = sorted(p.stem for p in scenarios_dir().glob("*.toml"))
    rows = [line for line in lines if line.split(" ", 1)[0] in names]
    assert [row.split()[0] for row in rows] == names
    start = lines[0].index("what")
    for name, row in zip(names, rows):
        first = load_scenario(name).description.split(". ")[0]
        what = row[start:]
        if what.endswith("..."):  # cut to fit: at a word boundary of the description
            kept = what[:-3]
            assert first.startswith(kept) and first[len(kept)] in " ,;:", row
        else:
            assert what == first, row


def test_show_prints_the_bundled_file_and_init_copies_one_that_runs(tmp_path, capsys, monkeypatch):
    source = (scenarios_dir() / "diffdrive-team.toml").read_bytes()
    assert main(["show", "diffdrive-team"]) == 0
    assert capsys.readouterr().out == source.decode().rstrip("\n") + "\n"
    monkeypatch.chdir(tmp_path)
    assert main(["init", "diffdrive-team", "mine"]) == 0
    copied = tmp_path / "mine" / "diffdrive-team.toml"
    assert copied.read_bytes().startswith(b"# Copied by consensus-mj init") and copied.read_bytes().endswith(source)
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["diff_drive_robot.xml", "diffdrive-team.toml"]
    assert main(["init", "diffdrive-team", "mine"]) == 2  # exists: --force to overwrite
    assert "exists (pass --force to overwrite it)" in capsys.readouterr().err
    assert main(["analyze", str(copied)]) == 0  # it loads and proves as is
    assert main(["init", "no-such-scenario"]) == 2
    assert "no bundled scenario of that name" in capsys.readouterr().err
