"""consensus-mj check: bundled bounds hold, tightened bounds fail, JUnit output."""

import re
import xml.etree.ElementTree as ET

import pytest

from consensus_mj.check import check_scenario
from consensus_mj.cli import main
from consensus_mj import load_scenario
from consensus_mj.resources import scenarios_dir

BUNDLED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def test_every_bundled_scenario_carries_bounds():
    for name in BUNDLED:
        assert load_scenario(name).regression, name


def test_check_passes_on_every_bundled_scenario(tmp_path, capsys):
    report = tmp_path / "check.xml"
    code = main(["check", "--junit", str(report)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "FAIL" not in out
    for name in BUNDLED:
        assert name in out
    suite = ET.parse(report).getroot()
    assert suite.tag == "testsuite" and suite.get("failures") == "0"
    assert int(suite.get("tests")) == len(suite.findall("testcase")) >= len(BUNDLED)


def test_a_bound_tightened_below_the_measured_value_fails(tmp_path, capsys):
    scenario = load_scenario("paper-case2-dobc")
    measured = {row.key: row.value for row in check_scenario(scenario)}
    text = (scenarios_dir() / "paper-case2-dobc.toml").read_text()
    bound = measured["max_rms_after_transient"] * 0.5
    text, replaced = re.subn(r"max_rms_after_transient = [0-9.]+", f"max_rms_after_transient = {bound:.6g}", text)
    text, replaced_too = re.subn(r"min_dobc_improvement = [0-9.]+", f"min_dobc_improvement = {measured['min_dobc_improvement'] * 2:.6g}", text)
    assert replaced == replaced_too == 1
    path = tmp_path / "tight.toml"
    path.write_text(text)
    report = tmp_path / "tight.xml"
    code = main(["check", str(path), "--junit", str(report)])
    out = capsys.readouterr().out
    assert code == 1
    failing = [line for line in out.splitlines() if "FAIL" in line]
    assert len(failing) == 2
    assert any("max_rms_after_transient" in line and f"{measured['max_rms_after_transient']:.4g}" in line for line in failing)
    assert any("min_dobc_improvement" in line for line in failing)
    assert "2 failed" in out
    failures = ET.parse(report).getroot().findall("testcase/failure")
    assert len(failures) == 2 and "bound" in failures[0].get("message")


def test_a_run_that_never_settles_fails_its_settling_bound(tmp_path, capsys):
    text = (scenarios_dir() / "paper-case2-open.toml").read_text() + "max_settling_time = 50.0\n"
    path = tmp_path / "open.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 1
    row = next(line for line in capsys.readouterr().out.splitlines() if "max_settling_time" in line)
    assert "FAIL" in row and " - " in row


def test_check_refuses_a_bad_file_before_running_anything(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("agents = 0\n")
    assert main(["check", "paper-case1", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "bad.toml: agents: expected an integer >= 1" in captured.err


@pytest.mark.parametrize("key", ["max_rms_after_transient", "min_dobc_improvement"])
def test_regression_bounds_must_be_positive_numbers(tmp_path, capsys, key):
    text = (scenarios_dir() / "paper-case2-dobc.toml").read_text()
    text = text.replace("[regression]\n", f"[regression]\n{key}_x = 1.0\n", 1)
    path = tmp_path / "r.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    assert f"regression.{key}_x: unknown key" in capsys.readouterr().err
