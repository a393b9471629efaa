"""check: bundled bounds hold, tightened bounds fail, every run gated on its own law, no-bounds rows, sweep bounds, JUnit.

Tested through :func:`consensus_mj.check.check_scenario` and its renderers;
the command-line tests at the end wait for the CLI port (skipped).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from consensus_mj import check as chk
from consensus_mj.check import Bound, Outcome, Verdict, check_scenario, format_rows, junit_xml, write_junit
from consensus_mj.core.enums import LawKind
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.proof import Unproven
from consensus_mj.spec.scenario import ScenarioError, load_scenario

BUNDLED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))
PAPER = (scenarios_dir() / "paper-case2-dobc.toml").read_text()


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def short(tmp_path: Path, *, regression: str, duration: float = 4.0, plant: str = "ideal") -> Path:
    """The paper case, shortened, on ``plant``, with ``regression`` as its [regression] table (and what follows)."""
    text = PAPER.split("[regression]")[0].replace('kind = "mujoco"', f'kind = "{plant}"')
    text = text.replace("duration = 60.0 ", f"duration = {duration} ").replace("transient = 30.0", f"transient = {duration / 2}")
    return write(tmp_path, text + regression, "short.toml")


def by_key(rows) -> dict:
    return {row.key: row for row in rows}


def test_every_bundled_scenario_carries_bounds():
    for name in BUNDLED:
        assert load_scenario(name).regression.bounds(), name


def test_a_bound_tightened_below_the_measured_value_fails(tmp_path):
    measured = {row.key: row for row in check_scenario(load_scenario("paper-case2-dobc"))}
    assert all(row.verdict == Verdict.PASS for row in measured.values())
    improvement = measured[Bound.MIN_DOBC_IMPROVEMENT]
    assert [e.what for e in improvement.evidence] == ["DOBC", "law (7)"]  # two runs, each gated on its own certificate
    rms = measured[Bound.MAX_RMS_AFTER_TRANSIENT].value
    text, replaced = re.subn(r"max_rms_after_transient = [0-9.]+", f"max_rms_after_transient = {rms * 0.5:.6g}", PAPER)
    text, replaced_too = re.subn(r"min_dobc_improvement = [0-9.]+",
                                 f"min_dobc_improvement = {improvement.value * 2:.6g}", text)
    assert replaced == replaced_too == 1
    rows = check_scenario(load_scenario(write(tmp_path, text, "tight.toml")))
    failing = [row for row in rows if row.verdict == Verdict.FAIL]
    assert {row.key for row in failing} == {Bound.MAX_RMS_AFTER_TRANSIENT, Bound.MIN_DOBC_IMPROVEMENT}
    table = format_rows(rows)
    assert any("max_rms_after_transient" in line and f"{rms:.4g}" in line and "FAIL" in line for line in table.splitlines())
    assert table.splitlines()[-1] == f"{len(rows) - 2} passed, 2 failed"
    failures = ET.fromstring(junit_xml(rows)).findall("testcase/failure")
    assert len(failures) == 2 and all("bound" in f.get("message") for f in failures)


def test_a_run_that_never_settles_fails_its_settling_bound(tmp_path):
    text = (scenarios_dir() / "paper-case2-open.toml").read_text() + "max_settling_time = 50.0\n"
    row = by_key(check_scenario(load_scenario(write(tmp_path, text))))[Bound.MAX_SETTLING_TIME]
    assert row.verdict == Verdict.FAIL and row.value is None and row.passed is False
    line = next(line for line in format_rows([row]).splitlines() if "max_settling_time" in line)
    assert "FAIL" in line and " - " in line


def test_a_scenario_without_bounds_is_reported_as_no_bounds_not_as_passed(tmp_path):
    rows = check_scenario(load_scenario(short(tmp_path, regression="")))
    assert len(rows) == 1 and rows[0].verdict == Verdict.NO_BOUNDS and rows[0].passed is None and rows[0].key is None
    table = format_rows(rows)
    assert "no bounds" in table and "pass " not in table
    assert table.splitlines()[-1] == "0 passed, 0 failed, 1 scenario(s) without bounds (nothing checked)"
    suite = ET.fromstring(junit_xml(rows))
    assert suite.get("skipped") == "1" and suite.get("failures") == "0" and suite.find("testcase/skipped") is not None


def test_a_dobc_the_gate_refuses_fails_every_bound_without_running(tmp_path, monkeypatch):
    ran = []
    real = chk.execute
    monkeypatch.setattr(chk, "execute", lambda prepared, **k: ran.append(prepared.law) or real(prepared, **k))
    path = short(tmp_path, duration=20.0, regression="[regression]\nmax_rms_after_transient = 10.0\nmin_dobc_improvement = 0.5\n")
    path.write_text(path.read_text().replace("gamma = 2.0 ", "gamma = 40.0 "))
    rows = check_scenario(load_scenario(path))
    assert [row.verdict for row in rows] == [Verdict.FAIL, Verdict.FAIL] and ran == []
    assert all(row.evidence[0].outcome == Outcome.REFUSED and "controller.gamma: 40" in row.evidence[0].detail for row in rows)
    assert "DOBC refused (short.toml: controller.gamma: 40" in format_rows(rows)


def test_law7_the_gate_refuses_fails_min_dobc_improvement_and_is_not_run(tmp_path, monkeypatch):
    """min_dobc_improvement needs law (7): prepared on its own certificate; refused, it is not run unproven."""
    real_prepare, real_execute = chk.prepare_setup, chk.execute
    ran = []

    def refuse_law7(setup, *, law, **options):
        prepared = real_prepare(setup, law=law, allow_unproven=True)
        if law == LawKind.LAW7:
            assert not options.get("allow_unproven")  # check never asks for an unproven run
            raise Unproven("short.toml: controller.gamma: law (7) refused here", prepared.certificate)
        return prepared

    monkeypatch.setattr(chk, "prepare_setup", refuse_law7)
    monkeypatch.setattr(chk, "execute", lambda prepared, **k: ran.append(prepared.law) or real_execute(prepared, **k))
    path = short(tmp_path, regression="[regression]\nmax_rms_after_transient = 10.0\nmin_dobc_improvement = 0.5\n")
    rows = by_key(check_scenario(load_scenario(path)))
    assert ran == [LawKind.DOBC]
    assert rows[Bound.MAX_RMS_AFTER_TRANSIENT].verdict == Verdict.PASS
    improvement = rows[Bound.MIN_DOBC_IMPROVEMENT]
    assert improvement.verdict == Verdict.FAIL and improvement.value is None
    assert [e.outcome for e in improvement.evidence] == [Outcome.OK, Outcome.REFUSED]
    assert improvement.status == "DOBC ok, law (7) refused (short.toml: controller.gamma: law (7) refused here)"


SWEEP = '\n[sweep]\nseeds = "1-3"\nset = { "controller.gamma" = [1.5, 2.0] }\n'


def test_check_runs_the_sweep_bounds(tmp_path):
    loose = short(tmp_path, regression="[regression]\nmax_p95_rms_after_transient = 10.0\nmax_failed_runs = 0\n" + SWEEP)
    rows = by_key(check_scenario(load_scenario(loose), workers=1))
    assert [row.verdict for row in rows.values()] == [Verdict.PASS, Verdict.PASS]
    p95 = rows[Bound.MAX_P95_RMS_AFTER_TRANSIENT]
    assert p95.value > 0 and rows[Bound.MAX_FAILED_RUNS].value == 0.0 and p95.evidence[0].detail == "6 runs"
    tight = write(tmp_path, loose.read_text().replace("max_p95_rms_after_transient = 10.0",
                                                      f"max_p95_rms_after_transient = {p95.value / 2:.6g}"), "tight.toml")
    failing = [row for row in check_scenario(load_scenario(tight), workers=1) if row.verdict == Verdict.FAIL]
    assert [row.key for row in failing] == [Bound.MAX_P95_RMS_AFTER_TRANSIENT]


def test_sweep_bounds_without_a_sweep_table_fail(tmp_path):
    rows = check_scenario(load_scenario(short(tmp_path, regression="[regression]\nmax_failed_runs = 0\n")), workers=1)
    assert rows[0].verdict == Verdict.FAIL and rows[0].evidence[0].outcome == Outcome.NO_SWEEP


def test_a_bad_sweep_value_is_bad_input_before_anything_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(chk, "execute", lambda *a, **k: pytest.fail("ran before the [sweep] was validated"))
    bad = SWEEP.replace("[1.5, 2.0]", "[1.5, -2.0]")
    path = short(tmp_path, regression="[regression]\nmax_rms_after_transient = 1.0\nmax_failed_runs = 0\n" + bad)
    with pytest.raises(ScenarioError, match=r"^short.toml: sweep.set controller.gamma=-2.0: expected a number > 0"):
        check_scenario(load_scenario(path), workers=1)


@pytest.mark.parametrize("key", ["max_rms_after_transient", "min_dobc_improvement"])
def test_regression_bounds_must_be_known_keys(tmp_path, key):
    text = PAPER.replace("[regression]\n", f"[regression]\n{key}_x = 1.0\n", 1)
    with pytest.raises(ScenarioError, match=f"regression.{key}_x: unknown key"):
        load_scenario(write(tmp_path, text))


def test_junit_holds_any_text_and_the_times_add_up(tmp_path):
    rows = check_scenario(load_scenario(short(tmp_path, regression="[regression]\nmax_rms_after_transient = 1e-9\n")))
    odd = [chk.CheckRow("bad\x01name", row.key, row.value, row.bound, row.verdict, row.evidence) for row in rows]
    suite = ET.fromstring(junit_xml(odd))
    assert suite.get("failures") == "1" and "\N{REPLACEMENT CHARACTER}" in suite.find("testcase").get("classname")
    assert float(suite.get("time")) == pytest.approx(sum(float(c.get("time")) for c in suite.findall("testcase")), abs=2e-3)


# -------------------------------------------------- command line (pending) ---



@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)  # one test a scenario: the workers share them out
def test_cli_check_passes_on_every_bundled_scenario(tmp_path, capsys, name):
    from consensus_mj.cli import main

    report = tmp_path / "check.xml"
    code = main(["check", name, "--junit", str(report)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "FAIL" not in out and name in out
    suite = ET.parse(report).getroot()
    assert suite.tag == "testsuite" and suite.get("failures") == "0" and suite.get("skipped") == "0"
    cases = suite.findall("testcase")
    assert int(suite.get("tests")) == len(cases) >= 1
    assert {case.get("classname") for case in cases} == {f"consensus_mj.check.{name}"}


def test_check_without_names_checks_every_bundled_scenario(monkeypatch, capsys):
    """``check`` with no scenario checks the bundled set, in order (each one's own check is the test above)."""
    import consensus_mj.check as check
    from consensus_mj.cli import main

    seen: list[str] = []
    monkeypatch.setattr(check, "check_scenario", lambda scenario, **kw: seen.append(str(scenario.name)) or [])
    assert main(["check", "-q"]) == 0
    assert seen == BUNDLED


def test_cli_a_tightened_bound_exits_1(tmp_path, capsys):
    from consensus_mj.cli import main

    text = re.sub(r"max_rms_after_transient = [0-9.]+", "max_rms_after_transient = 0.001", PAPER)
    report = tmp_path / "tight.xml"
    assert main(["check", str(write(tmp_path, text, "tight.toml")), "--junit", str(report)]) == 1
    out = capsys.readouterr().out
    assert [line for line in out.splitlines() if "FAIL" in line][0].split()[1] == "max_rms_after_transient"
    assert "1 failed" in out and len(ET.parse(report).getroot().findall("testcase/failure")) == 1


def test_cli_a_scenario_without_bounds_exits_0_and_says_so(tmp_path, capsys):
    from consensus_mj.cli import main

    assert main(["check", str(short(tmp_path, regression=""))]) == 0
    assert "without bounds" in capsys.readouterr().out


def test_cli_check_refuses_a_bad_file_before_running_anything(tmp_path, capsys):
    from consensus_mj.cli import main

    assert main(["check", "paper-case1", str(write(tmp_path, "agents = 0\n", "bad.toml"))]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "bad.toml: agents: expected an integer >= 1" in captured.err


def test_cli_check_runs_the_sweep_bounds(tmp_path, capsys):
    from consensus_mj.cli import main

    loose = short(tmp_path, regression="[regression]\nmax_p95_rms_after_transient = 10.0\nmax_failed_runs = 0\n" + SWEEP)
    assert main(["check", str(loose)]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if "max_p95_rms_after_transient" in line)
    tight = write(tmp_path, loose.read_text().replace("= 10.0", f"= {float(line.split()[2]) / 2:.6g}"), "tight.toml")
    assert main(["check", str(tight)]) == 1
    failing = [line for line in capsys.readouterr().out.splitlines() if "FAIL" in line]
    assert len(failing) == 1 and "max_p95_rms_after_transient" in failing[0]
