"""The distributed internal-model law ('imp'): its sampled map against the continuous law it discretizes, its
steady-state rejection of the exosystem wind against the DOBC's (runs), its certificate's tightness (runs at 0.98
and 1.02 of its bound), its design table's one-line errors, and a continuous line that borrows no Theorem 4."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from consensus_mj import load_scenario
from consensus_mj.cli import main
from consensus_mj.core.enums import Intersample, LawKind
from consensus_mj.model import analysis
from consensus_mj.model.certify import continuous_poles
from consensus_mj.model.law import LawSpec, compile_law
from consensus_mj.sim.pipeline import execute, prepare, prepare_setup
from consensus_mj.sim.proof import verdict_text
from consensus_mj.spec.checks import default_imp_poles
from consensus_mj.spec.setup import realize

from test_sampled import _envelope, _one_mode
from tomlw import dumps

W = np.array([[0.0, 2.0], [-2.0, 0.0]])
C = np.array([1.0, 0.0])


def _spec(intersample: Intersample, gamma: float = 1.7, h: float = 0.05) -> LawSpec:
    G = analysis.place_observer(W, C, np.array([-1.0, -3.0], dtype=complex))
    return LawSpec(kind=LawKind.IMP, gamma=gamma, h=h, W=W, C=C, K=np.zeros(2), intersample=intersample,
                   imp_G=np.asarray(G, dtype=float))


@pytest.mark.parametrize("intersample", [Intersample.HOLD, Intersample.MODEL])
def test_the_map_is_the_continuous_internal_model_integrated_over_the_hold(intersample):
    """eta' = W eta + G c with c held, v' = u0 + gamma c: solve_ivp over one hold against the map's rows.

    The command is C eta at the sample ('hold') or the exact mean of c + v - C eta over the hold ('model').
    """
    spec = _spec(intersample)
    law = compile_law(spec)
    h, G = spec.h, np.asarray(spec.imp_G)
    rng = np.random.default_rng(5)
    p_prev, eta, y, c = rng.normal(), rng.normal(size=2), rng.normal(), rng.normal()
    dv0, rho = 0.0, 0.0  # the leader at rest: v is law (7)'s integrator alone
    columns = np.concatenate([[p_prev], eta, [y, c, dv0], [rho] if intersample == Intersample.MODEL else []])
    out = law.M @ columns
    v = p_prev  # v_k = p_{k-1} + dv0_k

    def f(t, z):  # z = [eta (2), v, int (c + v - C eta) dt]
        e, vv = z[:2], z[2]
        return np.concatenate([W @ e + G * c, [spec.gamma * c], [c + vv - C @ e]])

    sol = solve_ivp(f, (0.0, h), np.concatenate([eta, [v, 0.0]]), rtol=1e-12, atol=1e-14)
    end = sol.y[:, -1]
    np.testing.assert_allclose(out[1:3], end[:2], rtol=0, atol=1e-11)  # zeta_k = eta_{k+1}
    np.testing.assert_allclose(out[0], end[2], rtol=0, atol=1e-12)  # p_k = v_{k+1}
    assert out[law.row_v] == pytest.approx(v, abs=1e-15)
    assert out[law.row_dhat] == pytest.approx(C @ eta, abs=1e-15)  # the internal model's implicit estimate
    expected_u = end[3] / h if intersample == Intersample.MODEL else c + v - C @ eta
    assert out[law.row_u] == pytest.approx(expected_u, abs=1e-11)


def test_the_continuous_limit_has_the_placed_polynomial_and_shares_law7s_decay_budget():
    """Per mode lambda the continuous loop's poles are the roots of (s^2 + gamma lambda) a(s) + lambda s p(s):
    their sum is -lambda whatever G is (the trace), so the internal model's poles and law (7)'s share it."""
    spec = _spec(Intersample.MODEL)
    G = np.asarray(spec.imp_G)
    for lam in (0.3044, 1.0, 2.3478 + 1.0289j):
        A = np.block([[np.array([[-lam, 1.0]]), -C[None, :].astype(complex)],
                      [np.array([[-spec.gamma * lam, 0.0]]), np.zeros((1, 2))],
                      [-lam * G[:, None], np.zeros((2, 1)), W.astype(complex)]])
        poles = continuous_poles(spec, np.array([lam]))
        distance = np.abs(poles[:, None] - np.linalg.eigvals(A)[None, :])
        assert distance.min(axis=1).max() < 1e-9 and distance.min(axis=0).max() < 1e-9
        assert np.sum(continuous_poles(spec, np.array([lam]))) == pytest.approx(-lam, abs=1e-9)
    np.testing.assert_allclose(default_imp_poles(W), [-1.0, -3.0])


@pytest.mark.slow
def test_the_internal_model_rejects_the_exosystem_wind_like_the_dobc_at_steady_state():
    """Paper case, window [180, 240] s (the transients gone). Measured: MuJoCo DOBC 0.00727 m, imp 0.00440 m,
    law (7) 0.218 m; ideal plant 1.3e-5, 3.4e-6, 0.217 m. Tolerance: imp within 2x of the DOBC, both below 5 %
    of law (7)'s (which rejects nothing: its error is the wind's own 0.35 m/s filtered)."""
    rms = {}
    for plant in ("mujoco", "ideal"):
        for law in ("dobc", "imp", "law7"):
            s = load_scenario("paper-case2-dobc").with_values({"controller.law": law, "plant.kind": plant,
                                                               "duration": 240.0, "transient": 180.0})
            run = execute(prepare(s))
            assert run.status == "ok"
            rms[plant, law] = run.metrics.tracking.rms_after_transient
    for plant in ("mujoco", "ideal"):
        assert rms[plant, "imp"] < 2.0 * rms[plant, "dobc"], rms
        assert max(rms[plant, "imp"], rms[plant, "dobc"]) < 0.05 * rms[plant, "law7"], rms
    assert rms["mujoco", "imp"] > 0.3 * rms["mujoco", "dobc"], rms  # the same order, not an artefact


@pytest.mark.slow
def test_the_imp_certificate_is_tight_in_runs():
    """Graph 'a' alone, still reference, no wind, h = 0.05 s, plain hold: at 0.98 of the per-mode bound the error
    decays, at 1.02 it grows (growth rate -/+0.0045/s: 1000 s)."""
    paper = load_scenario("paper-case2-dobc").with_values({"controller.intersample": "hold", "plant.kind": "ideal",
                                                           "controller.law": "imp"})
    certificate = prepare_setup(realize(_one_mode(paper, 1.0, duration=1000.0)), law=LawKind.IMP, full=True).certificate
    bound = certificate.sampled.gamma_bound_per_mode.first_crossing
    assert bound is not None and 1.5 < bound < 2.5
    below = execute(prepare_setup(realize(_one_mode(paper, 0.98 * bound, duration=1000.0)), law=LawKind.IMP))
    early, late = _envelope(below)
    assert below.status == "ok" and late < 0.1 * early
    above = prepare_setup(realize(_one_mode(paper, 1.02 * bound, duration=1000.0)), law=LawKind.IMP,
                          allow_unproven=True)
    assert not above.certificate.proven
    run = execute(above)
    early, late = _envelope(run)
    assert run.status == "diverged" or late > 2 * early


def _paper_with(tmp_path, controller: dict, observer: dict | None = None):
    s = load_scenario("paper-case2-dobc")
    data = dict(s.data)
    data["controller"] = {**data["controller"], "law": "imp", **controller}
    if observer is not None:
        data["observer"] = {**data["observer"], **observer}
    data.pop("regression", None)
    path = tmp_path / "imp.toml"
    path.write_text(dumps(data))
    return path


@pytest.mark.parametrize("controller,observer,words", [
    ({"imp_poles": [-1.0, -2.0, -3.0]}, None, "controller.imp_poles: expected 2 poles to match the observer's W (2x2), got 3"),
    ({"imp_poles": [-1.0, 0.5]}, None, "controller.imp_poles: expected poles in the open left half plane, got [-1, 0.5]"),
    ({"imp_poles": [-1.0, -1.0]}, None, "controller.imp_poles: expected distinct poles"),
    ({"imp_poles": [[-1.0, 1.0], [-2.0, 0.0]]}, None, "controller.imp_poles: expected poles closed under complex conjugation"),
    # (a simple eigenvalue at 0: a Jordan block there is refused before, as a growing mode of W)
    ({}, {"W": [[0.0, 0.0], [1.0, -1.0]], "C": [1.0, 1.0], "K": [-2.0, 0.0]},
     "controller.law: 'imp': the observer's W has an eigenvalue at 0"),
    ({}, {"C": [0.0, 0.0]}, "controller.imp_poles: (W, C) of the observer's model is not observable"),
])
def test_a_bad_imp_design_table_is_one_line_exit_2(tmp_path, capsys, controller, observer, words):
    path = _paper_with(tmp_path, controller, observer)
    assert main(["analyze", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_the_verdicts_continuous_line_is_each_laws_own():
    """imp: (10) is law (7)'s and says nothing about it; PI: its continuous limit is law (7) at gamma + ki."""
    s = load_scenario("paper-case2-dobc")
    imp = prepare(s.with_values({"controller.law": "imp"})).certificate
    text = verdict_text(imp)
    assert imp.proven and imp.continuous.law7_gain is None and "gamma < 14" not in text
    assert "Theorem 4's bound (10) is law (7)'s and says nothing about law (7) + distributed internal model" in text
    assert imp.internal_model is not None
    np.testing.assert_allclose(np.sort(imp.internal_model.poles.real), [-3.0, -1.0], atol=1e-9)
    pi = prepare(s.with_values({"controller.law": "pi", "controller.ki": 1.5})).certificate
    assert pi.continuous.law7_gain == 3.5 and "gamma + ki = 3.5 < 14.57" in verdict_text(pi)
    dobc = prepare(s).certificate
    assert "continuous (paper): gamma < 14.57 (exact bound (10)) in every mode used" in verdict_text(dobc)
