"""The one pipeline: typed results, the readable controller in the loop, run directories, CLI manners."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from consensus_mj import __version__
from consensus_mj.cli import main
from consensus_mj.io.report import fmt_number as _num, table as _table
from consensus_mj.io.rundir import RunDirectory
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.events import EventKind
from consensus_mj import simulate
from consensus_mj.sim.pipeline import execute, prepare
from conftest import ROOT, run_cli


def test_the_readable_controller_runs_through_the_same_loop_and_equals_the_fast_one():
    prepared = prepare("paper-case2-dobc", plant="ideal", duration=12.0)  # two switches
    fast = execute(prepared)
    readable = execute(prepared, readable_controller=True)
    for key in ("x", "v", "u", "d_hat"):
        np.testing.assert_allclose(getattr(readable, key), getattr(fast, key), rtol=1e-11, atol=1e-11, err_msg=key)
    assert readable.metrics.tracking.rms_after_transient == pytest.approx(fast.metrics.tracking.rms_after_transient, rel=1e-9)


def test_events_are_typed():
    result = simulate("paper-case2-dobc", plant="ideal", duration=11.0)
    kinds = [event.kind for event in result.events]
    assert kinds == [EventKind.START, EventKind.SWITCH, EventKind.SWITCH]
    assert [event.t for event in result.events] == [0.0, 5.0, 10.0]
    assert result.events[1].text == "switch to topology mode 'b'"


def test_metrics_json_is_exactly_the_typed_result(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--plant", "ideal", "--duration", "6", "--no-record", "--out", str(out)]) == 0
    written = json.loads((out / "metrics.json").read_text())
    result = simulate("paper-case2-dobc", plant="ideal", duration=6.0)
    expected = result.metrics.to_json()
    strip = lambda m: {k: v for k, v in m.items() if k not in ("wall_time_s", "real_time_factor", "provenance")}  # noqa: E731
    assert strip(written) == strip(expected)
    assert [e["kind"] for e in written["events"]] == ["start", "switch"]
    assert set(written) == {f.name for f in dataclasses.fields(result.metrics)}


def test_run_directory_holds_the_input_bytes_and_provenance(tmp_path):
    source = tmp_path / "mine.toml"
    text = (scenarios_dir() / "paper-case1.toml").read_bytes() + b"\n# a comment the run keeps\n"
    source.write_bytes(text)
    out = tmp_path / "run"
    assert main(["run", str(source), "--plant", "ideal", "--duration", "2", "--seed", "4", "--no-record", "--out", str(out)]) == 0
    assert (out / "scenario.toml").read_bytes() == text
    provenance = json.loads((out / "metrics.json").read_text())["provenance"]
    assert set(provenance) == {"consensus_mj", "python", "mujoco", "numpy", "scipy", "rerun_sdk", "platform", "git_commit", "argv", "overrides"}
    assert provenance["consensus_mj"] == __version__
    assert provenance["numpy"] == np.__version__
    assert provenance["overrides"] == {"plant": "ideal", "seed": 4, "duration": 2.0}
    assert provenance["argv"][1:4] == ["run", str(source), "--plant"]
    assert provenance["git_commit"] is None or len(provenance["git_commit"]) == 40


def test_force_replaces_the_directory_as_a_whole(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--duration", "2", "--out", str(out)]) == 0  # MuJoCo: model.xml and recording.rrd
    (out / "notes.txt").write_text("left by the user")
    assert {p.name for p in out.iterdir()} >= {"recording.rrd", "model.xml", "notes.txt"}
    assert main(["run", "--plant", "ideal", "--duration", "2", "--no-record", "--force", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"metrics.json", "trajectory.npz", "scenario.toml"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]  # no partial or old directory left


def test_a_second_writer_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "run"
    with RunDirectory(out, force=True):  # another run holds the directory
        assert main(["run", "--plant", "ideal", "--duration", "1", "--force", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "another run or sweep is writing this directory" in err
    assert not out.exists()


def test_stale_partial_directories_of_killed_runs_are_removed(tmp_path, capsys):
    out = tmp_path / "run"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".run.partial-{dead}"
    stale.mkdir()
    (stale / "metrics.json").write_text("{")
    assert main(["run", "--plant", "ideal", "--duration", "1", "--no-record", "--out", str(out)]) == 0
    assert not stale.exists()
    assert f"removed .run.partial-{dead}, left by a run that was killed" in capsys.readouterr().err


def test_help_and_version_import_nothing_heavy(tmp_path):
    probe = (
        "import runpy, sys\n"
        "sys.argv = ['consensus-mj', sys.argv[1]]\n"
        "try:\n    runpy.run_module('consensus_mj', run_name='__main__')\n"
        "except SystemExit:\n    pass\n"
        "heavy = ('numpy', 'scipy', 'mujoco', 'rerun', 'matplotlib', 'pydantic', 'tqdm')\n"
        "print(sorted(m for m in heavy if m in sys.modules), file=sys.stderr)\n"
    )
    for flag in ("--help", "--version"):
        proc = subprocess.run([sys.executable, "-c", probe, flag], capture_output=True, text=True, cwd=tmp_path)
        assert proc.stderr.strip() == "[]", (flag, proc.stderr)
    assert run_cli("--version", cwd=tmp_path).stdout == f"consensus-mj {__version__}\n"
    helptext = run_cli("--help", cwd=tmp_path).stdout
    assert "``" not in helptext and "check" in helptext and "schema" in helptext


def test_quiet_prints_nothing_and_verbose_logs_the_stages(tmp_path):
    quiet = run_cli("run", "--plant", "ideal", "--duration", "1", "--no-record", "-q", "--out", str(tmp_path / "q"), cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
    verbose = run_cli("-v", "run", "--plant", "ideal", "--duration", "1", "--no-record", "--out", str(tmp_path / "v"), cwd=tmp_path)
    assert verbose.returncode == 0
    stages = [line.split(": ", 2)[2].split(" ")[0] for line in verbose.stderr.splitlines() if line.startswith("consensus-mj: info:")]
    assert stages == ["load", "proof", "plant", "simulation", "outputs"], verbose.stderr


def test_summary_columns_never_run_together():
    values = [1004.84081004, 1004.8408, 3.2e7, None, 5e-5]
    table = _table(["", "all", "x", "y"], [["rms", *[_num(v) for v in values[:3]]], ["other", *[_num(v) for v in values[2:]]]],
                   align="<>>>")
    for line in table.splitlines()[1:]:
        cells = line.split()
        assert len(cells) == 4, line  # every value stands apart
    assert "1004.84081004.8408" not in table


def test_schema_command_prints_the_json_schema(tmp_path):
    proc = run_cli("schema", cwd=tmp_path)
    assert proc.returncode == 0
    schema = json.loads(proc.stdout)
    assert schema["additionalProperties"] is False and "controller" in schema["properties"]


@pytest.mark.slow
def test_a_wheel_carries_the_models_and_scenarios(tmp_path):
    """pip install . (not -e): the bundled data ships inside the package."""
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("consensus_mj-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "consensus_mj/models/point_mass_robot.xml" in names and "consensus_mj/scenarios/paper-case2-dobc.toml" in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    where = subprocess.run([sys.executable, "-c", "import consensus_mj, consensus_mj.resources as r; print(consensus_mj.__file__); print(r.models_dir())"],
                           capture_output=True, text=True, cwd=elsewhere, env=env)
    package_file, models = where.stdout.split()
    assert package_file.startswith(str(target)) and models.startswith(str(target))
    proc = subprocess.run([sys.executable, "-m", "consensus_mj", "run", "--duration", "2", "--out", "X"],
                          capture_output=True, text=True, cwd=elsewhere, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((elsewhere / "X" / "metrics.json").read_text())["plant"] == "mujoco"


def test_the_api_examples_run_as_documented():
    """The docstring examples of consensus_mj.api (the README points to them) run and print what they say."""
    import doctest

    import consensus_mj.api as api

    result = doctest.testmod(api, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 8 and result.failed == 0


def test_dir_of_the_package_lists_the_public_api():
    import consensus_mj

    names = dir(consensus_mj)
    for name in ("simulate", "prepare", "execute", "sweep", "Run", "Scenario", "ScenarioError", "RunStatus"):
        assert name in names
        getattr(consensus_mj, name)


def test_a_python_sweep_equals_the_runs_it_stands_for():
    import consensus_mj

    study = consensus_mj.sweep("paper-case2-dobc", seeds=[3, 4], set={"controller.gamma": [1.5]}, plant="ideal",
                               duration=4.0)
    assert [row.seed for row in study.rows] == [3, 4] and study.keys == ("controller.gamma",)
    for row in study.rows:
        single = consensus_mj.simulate(load_scenario_with(gamma=1.5), plant="ideal", seed=row.seed, duration=4.0)
        assert row.rms_after_transient == pytest.approx(single.metrics.tracking.rms_after_transient, rel=1e-11)


def load_scenario_with(*, gamma: float):
    from consensus_mj import load_scenario

    return load_scenario("paper-case2-dobc").with_values({"controller.gamma": gamma})


def test_api_errors_name_the_keyword_not_a_flag():
    import consensus_mj

    with pytest.raises(consensus_mj.ScenarioError, match=r"^keyword plant: expected one of 'ideal' or 'mujoco'"):
        consensus_mj.simulate("paper-case2-dobc", plant="foo")
    with pytest.raises(consensus_mj.ScenarioError, match=r"^keyword duration: expected a number <= 1e6"):
        consensus_mj.simulate("paper-case2-dobc", duration=1e9)


def test_flag_errors_name_the_flag(capsys):
    assert main(["run", "--duration", "1e9", "--no-record"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("consensus-mj: error: --duration: expected a number <= 1e6") and err.count("\n") == 1
