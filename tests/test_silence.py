"""Nothing dropped in silence: extra winds with the exosystem off blow, a scorecard variant cannot change its row's
law, and the documented [scorecard] laws list is taken."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_mj import load_scenario, simulate
from consensus_mj.cli import main
from consensus_mj.core.enums import LawKind
from consensus_mj.resources import scenarios_dir
from consensus_mj.spec.scorecard import scorecard_plan
from consensus_mj.spec.setup import realize

BASE = ((scenarios_dir() / "paper-case2-dobc.toml").read_text().replace('kind = "mujoco"', 'kind = "ideal"')
        .replace("duration = 60.0", "duration = 2.0").replace("transient = 30.0", "transient = 1.0"))
GUST = {"kind": "gust", "amplitude": 1.0, "duration": 0.5, "times": [0.5], "direction": [1.0, 0.0]}


def _write(tmp_path, text: str):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_extra_winds_blow_with_the_exosystem_off(tmp_path):
    s = load_scenario(_write(tmp_path, BASE)).with_values({"disturbance.enabled": False, "disturbance.extra": [GUST]})
    run = simulate(s)
    assert np.abs(run.d).max() == pytest.approx(1.0, rel=1e-9)  # the gust's amplitude, nothing of the exosystem
    assert np.abs(run.d[run.t < 0.5]).max() == 0.0
    # The scorecard's gust and turbulence cells of such a scenario are their winds, not copies of the exosystem cell.
    off = load_scenario(_write(tmp_path, BASE)).with_values({"disturbance.enabled": False})
    plan = scorecard_plan(off, laws="dobc", disturbances="exosystem,turbulence,gust", seeds="1")
    winds = {point.values[1]: realize(plan.scenario_of(off, point)).winds for point in plan.iter_points()}
    assert winds["exosystem"] == () and len(winds["turbulence"]) == 1 and len(winds["gust"]) == 1


@pytest.mark.parametrize("variant", ['"controller.law" = "law7"', '"controller.object" = "mine:Law"',
                                     '"observer.enabled" = false', 'controller = { law = "law7" }'])
def test_a_scorecard_variant_cannot_change_the_law_of_its_row(tmp_path, capsys, variant):
    path = _write(tmp_path, BASE + f"\n[scorecard.variants.sneaky]\n{variant}\n")
    assert main(["scorecard", str(path), "--seeds", "1", "--workers", "1", "--out", str(tmp_path / "card")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "s.toml: scorecard.variants.sneaky." in err and "may not change the law of its row" in err
    assert not (tmp_path / "card").exists()


def test_the_documented_scorecard_laws_list_is_taken_and_a_wrong_one_named(tmp_path, capsys):
    path = _write(tmp_path, BASE + '\n[scorecard]\nlaws = ["dobc", "eso"]\n')
    plan = scorecard_plan(load_scenario(path), disturbances="exosystem", seeds="1")
    assert [law for law, _ in plan.cells] == [LawKind.DOBC, LawKind.ESO]
    bad = _write(tmp_path, BASE + '\n[scorecard]\nlaws = ["dobc", "pid"]\n')
    assert main(["scorecard", str(bad), "--out", str(tmp_path / "card")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scorecard.laws[1]: expected a law among dobc, law7, eso, pi, imp, python, got" in err
