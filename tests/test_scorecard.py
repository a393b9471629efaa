"""consensus-mj scorecard: every law against every disturbance on the same seeds, through the sweep machinery, with
the table, the CSV's exact columns, the gate, the JUnit report; and a user's python law, covered or not."""

from __future__ import annotations

import csv
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from consensus_mj import load_scenario
from consensus_mj.cli import main
from consensus_mj.core.enums import LawKind
from consensus_mj.io.scorecard import COLUMNS
from consensus_mj.sim.pipeline import execute, prepare
from consensus_mj.spec.scorecard import derived_variants, exosystem_rms, scorecard_plan

from tomlw import dumps

SMALL = {
    "agents": 3, "duration": 10.0, "transient": 6.0, "seed": 1,
    "initial": {"positions": {"uniform": [0.0, 2.0]}},
    "reference": {"x": {"sines": [{"amplitude": 1.0, "frequency": 1.0}]}},
    "topology": {"graphs": [{"edges": [[2, 1], [3, 2], [1, 3]], "pinned": [[1, 2.0], [2, 2.0], [3, 2.0]]}]},
    "controller": {"gamma": 2.0, "control_period": 0.01},
    "disturbance": {"W": [[0.0, 2.0], [-2.0, 0.0]], "xi0": [0.3, 0.2]},
    "observer": {"K": [-3.0, 1.0]},
    "plant": {"kind": "ideal"},
}


def _write(tmp_path: Path, data: dict, name: str = "small.toml") -> Path:
    path = tmp_path / name
    path.write_text(dumps(data))
    return path


@pytest.mark.slow
def test_the_scorecard_runs_every_law_against_every_disturbance_on_the_same_seeds(tmp_path, capsys):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "card"
    junit = tmp_path / "card.xml"
    code = main(["scorecard", str(path), "--laws", "dobc,eso,pi,law7", "--disturbances", "exosystem,mismatch,gust",
                 "--seeds", "1-2", "--workers", "1", "--out", str(out), "--junit", str(junit)])
    assert code == 0
    printed = capsys.readouterr().out
    with open(out / "scorecard.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert tuple(rows[0]) == COLUMNS
    cells = {(r[0], r[1]): dict(zip(COLUMNS, r)) for r in rows[1:]}
    assert len(cells) == 12 and all(c["runs"] == "2" and c["proven"] == "true" for c in cells.values())
    with open(out / "runs.csv", newline="") as handle:
        runs = list(csv.DictReader(handle))
    assert len(runs) == 24 and {r["seed"] for r in runs} == {"1", "2"}
    assert "control_energy" in runs[0]
    # Each cell's p50 is the median of its own rows of runs.csv (the same seeds in every cell).
    for (law, name), cell in cells.items():
        values = sorted(float(r["rms_after_transient"]) for r in runs if (r["law"], r["disturbance"]) == (law, name))
        assert float(cell["rms_after_transient_p50"]) == pytest.approx(np.median(values), rel=1e-5)
    # The observer built for the wind beats law (7) on it; its advantage shrinks when its model is wrong.
    rms = {key: float(c["rms_after_transient_p50"]) for key, c in cells.items()}
    assert rms[("dobc", "exosystem")] < 0.5 * rms[("law7", "exosystem")]
    assert rms[("dobc", "mismatch")] > 2 * rms[("dobc", "exosystem")]
    assert rms[("law7", "mismatch")] == rms[("law7", "exosystem")]  # law (7) has no model to be wrong
    assert "| dobc | exosystem | 2 |" in printed
    assert (out / "scorecard.png").stat().st_size > 0
    suite = ET.parse(junit).getroot()
    assert suite.get("tests") == "12" and suite.get("failures") == "0"


def test_a_cell_the_gate_refuses_is_not_run_and_says_so(tmp_path, capsys):
    data = {**SMALL, "controller": {**SMALL["controller"], "eso_bandwidth": 1e5}}  # exp(-1e3): a deadbeat ESO
    data["controller"]["gamma"] = 2.0
    path = _write(tmp_path, {**data, "controller": {**data["controller"], "ki": 1e4}})
    out = tmp_path / "card"
    assert main(["scorecard", str(path), "--laws", "dobc,pi", "--disturbances", "exosystem", "--seeds", "1",
                 "--workers", "1", "--out", str(out), "--junit", str(tmp_path / "j.xml")]) == 0
    captured = capsys.readouterr()
    rows = {r["law"]: r for r in csv.DictReader(open(out / "scorecard.csv", newline=""))}
    assert rows["pi"]["runs"] == "0" and rows["pi"]["proven"] == "false" and rows["pi"]["rms_after_transient_p50"] == ""
    assert rows["dobc"]["proven"] == "true" and rows["dobc"]["runs"] == "1"
    assert "not run: pi / exosystem" in captured.out and "controller.gamma" in captured.out
    assert ET.parse(tmp_path / "j.xml").getroot().get("failures") == "1"


@pytest.mark.parametrize("argv,words", [
    (["--laws", "dobc,pid"], "--laws: expected laws among"),
    (["--disturbances", "hurricane"], "--disturbances: no disturbance named 'hurricane'"),
    (["--seeds", "3-1"], "--seeds"),
])
def test_bad_scorecard_arguments_are_one_line_and_write_nothing(tmp_path, capsys, argv, words):
    path = _write(tmp_path, SMALL)
    assert main(["scorecard", str(path), "--out", str(tmp_path / "card"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "card").exists()


def test_the_derived_variants_follow_the_scenario():
    s = load_scenario("paper-case2-dobc")
    rms, peak = exosystem_rms(s)
    assert rms == pytest.approx(0.5 / np.sqrt(2), rel=1e-3) and peak == pytest.approx(0.5, rel=1e-3)
    v = derived_variants(s)
    np.testing.assert_allclose(v["mismatch"]["observer.W"], [[0.0, 2.4], [-2.4, 0.0]])
    turbulence = v["turbulence"]["disturbance.extra"][-1]
    assert turbulence["intensity"] == pytest.approx(rms) and v["turbulence"]["disturbance.xi0"] == [0.0, 0.0]
    gust = v["gust"]["disturbance.extra"][-1]
    assert gust["amplitude"] == pytest.approx(1.0, rel=1e-3) and all(30.0 <= t <= 60.0 for t in gust["times"])
    plan = scorecard_plan(s, laws="dobc,law7", disturbances="exosystem,turbulence", seeds="1-3")
    assert len(plan) == 12 and plan.keys == ("law", "disturbance")


USER_LAW = '''
import numpy as np
from consensus_mj.control.compiled import DenseController
from consensus_mj.model.law import LinearMap, compile_law
from dataclasses import replace
from consensus_mj.core.enums import LawKind


class Declared(DenseController):
    """Law (7) through the protocol, declaring its map."""

    @staticmethod
    def linear_map(spec):
        law = compile_law(replace(spec, kind=LawKind.LAW7, user=None, user_name=""))
        return LinearMap(M=law.M, init=law.init, shift=law.shift, exogenous=law.exogenous)

    def __init__(self, loops, references):
        seven = [replace(loop, spec=replace(loop.spec, kind=LawKind.LAW7, user=None, user_name="")) for loop in loops]
        super().__init__(seven, references)


class Lying(Declared):
    """Declares law (7) but gains more."""

    def update(self, k, y, mode):
        Z = super().update(k, y, mode)
        Z[:, self.rows["u"]] *= 1.5
        return Z


class Undeclared(Declared):
    linear_map = None
'''


def test_a_python_law_with_its_map_is_certified_like_the_others_and_checked_to_run_it(tmp_path):
    (tmp_path / "my_laws.py").write_text(USER_LAW)
    base = {**SMALL, "controller": {**SMALL["controller"], "law": "python"}}
    declared = load_scenario(_write(tmp_path, {**base, "controller": {**base["controller"], "object": "my_laws:Declared"}}))
    prepared = prepare(declared)
    assert prepared.law == LawKind.PYTHON and prepared.certificate.proven
    seven = execute(prepare(declared.with_values({"controller.law": "law7"})))
    mine = execute(prepared)
    np.testing.assert_allclose(mine.x, seven.x, rtol=0, atol=1e-12)
    lying = load_scenario(_write(tmp_path, {**base, "controller": {**base["controller"], "object": "my_laws:Lying"}},
                                 "lying.toml"))
    with pytest.raises(Exception, match="does not execute the linear map it declares"):
        execute(prepare(lying))
    sys.modules.pop("my_laws", None)


def test_a_python_law_without_its_map_is_not_covered_and_an_import_failure_is_one_line(tmp_path, capsys):
    (tmp_path / "my_laws.py").write_text(USER_LAW)
    base = {**SMALL, "controller": {**SMALL["controller"], "law": "python", "object": "my_laws:Undeclared"}}
    path = _write(tmp_path, base)
    assert main(["run", str(path), "--out", str(tmp_path / "r"), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert "controller.object: my_laws:Undeclared declares no linear map" in err and "not covered" in err
    assert main(["run", str(path), "--out", str(tmp_path / "r"), "--no-record", "--allow-unproven"]) == 0
    capsys.readouterr()
    missing = _write(tmp_path, {**base, "controller": {**base["controller"], "object": "no_such_module:Thing"}}, "m.toml")
    assert main(["run", str(missing), "--out", str(tmp_path / "m"), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.object: cannot import 'no_such_module' (ModuleNotFoundError" in err
    sys.modules.pop("my_laws", None)


def test_the_laws_of_a_scorecard_table_are_read_from_their_strings(tmp_path):
    """``[scorecard] laws = ["dobc", "imp"]`` in a file (the items are enum strings, as controller.law)."""
    path = _write(tmp_path, {**SMALL, "scorecard": {"laws": ["dobc", "imp"]}})
    assert load_scenario(path).scorecard.laws == (LawKind.DOBC, LawKind.IMP)
    assert load_scenario(_write(tmp_path, SMALL, "plain.toml")).scorecard.laws == (
        LawKind.DOBC, LawKind.IMP, LawKind.ESO, LawKind.PI, LawKind.LAW7)
