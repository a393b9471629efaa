"""Certificates that must not lie: a growing exosystem is refused, and a run that ends ok stayed within what its
certificate predicts (the tracking envelope)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from consensus_mj.cli import main
from consensus_mj.core.enums import RunStatus
from consensus_mj.model.exosystem import growing_mode
from consensus_mj.resources import scenarios_dir
from consensus_mj.sim.envelope import ENVELOPE_RATIO, envelope_terms
from consensus_mj.sim.pipeline import execute, prepare

BASE = (scenarios_dir() / "paper-case2-dobc.toml").read_text().replace('kind = "mujoco"', 'kind = "ideal"')
ROTATION = "W = [[0.0, 2.0], [-2.0, 0.0]]"


@pytest.mark.parametrize("edit, words", [
    ((ROTATION, "W = [[0.5, 2.0], [-2.0, 0.5]]"), "disturbance.W: eigenvalue 0.5+2j has a positive real part"),
    ((ROTATION, "W = [[0.0, 1.0], [0.0, 0.0]]"), "disturbance.W: eigenvalue 0+0j on the imaginary axis is repeated"),
    (("[observer]\n", "[observer]\nW = [[1e-3, 2.0], [-2.0, 0.0]]\n"), "observer.W: eigenvalue 0.0005+2j has a positive"),
    (("[observer]\n", "[observer]\nW = [[0.0, 0.0], [0.0, 0.0]]\n"),
     "observer.W: (observer.W, disturbance.C) is not observable"),
])
def test_an_exosystem_the_paper_does_not_model_is_one_line_naming_its_key(tmp_path, capsys, edit, words):
    path = tmp_path / "s.toml"
    assert edit[0] in BASE
    path.write_text(BASE.replace(edit[0], edit[1], 1))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"s.toml: {words}" in err, err
    assert not (tmp_path / "out").exists()


def test_neutrally_stable_exosystems_are_accepted():
    rotation = np.array([[0.0, 2.0], [-2.0, 0.0]])
    for W in (rotation, np.kron(np.eye(2), rotation), np.zeros((2, 2)), np.diag([-1.0, -2.0]), np.zeros((1, 1)),
              np.block([[rotation, np.zeros((2, 2))], [np.zeros((2, 2)), 2 * rotation]])):
        assert growing_mode(W) is None, W
    jordan = np.block([[rotation, np.eye(2)], [np.zeros((2, 2)), rotation]])  # t sin(2t): a resonance
    assert "Jordan block" in growing_mode(jordan)


def test_a_run_that_ends_ok_stayed_within_its_certificates_envelope_and_a_run_beyond_it_is_diverged(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace("duration = 60.0", "duration = 20.0").replace("transient = 30.0", "transient = 10.0"))
    prepared = prepare(path)
    run = execute(prepared)
    peak, tau = envelope_terms(prepared.certificate, h=0.01, impaired=False)
    assert run.status == RunStatus.OK and np.isfinite(peak) and tau > 0
    error = np.abs(run.x - run.x_ref[:, None, :]).max()
    wind = np.abs(run.d).max()
    assert error <= ENVELOPE_RATIO * (peak + wind * tau)
    # The same run held to a certificate that predicted a response 100 times smaller and faster: beyond it.
    sd = prepared.certificate.sampled
    faster = replace(sd, predicted_peak_error=peak / 100, schedule_growth_rate_per_s=100 * sd.schedule_growth_rate_per_s)
    forged = replace(prepared, certificate=replace(prepared.certificate, sampled=faster))
    cut = execute(forged)
    assert cut.status == RunStatus.DIVERGED
    assert "beyond the certificate's envelope" in cut.events[-1].text and "the run does not behave" in cut.events[-1].text
