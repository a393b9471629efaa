"""Network impairments: the format, the loop that runs them, and their certificates against runs (docs/network.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_mj import load_scenario
from consensus_mj.control.compiled import DenseController
from consensus_mj.control.network import NetworkController
from consensus_mj.model.netcert import agent_blocks, delay_growth_rates, noise_gain
from consensus_mj.model.network import Impairments, lift_mode, links_of
from consensus_mj.sim.pipeline import execute, execute_batch, prepare
from consensus_mj.sim.proof import Unproven
from consensus_mj.spec.scenario import ScenarioError


def _paper(**values):
    base = {"plant.kind": "ideal", "duration": 4.0, "transient": 2.0}
    return load_scenario("paper-case2-dobc").with_values({**base, **values})


def _still(s, positions):
    """At rest: the reference at its offset, no wind (the loop alone)."""
    return s.with_values({"reference.x.sines": [], "reference.y.sines": [], "reference.x.offset": 1.0,
                          "reference.y.offset": 1.0, "disturbance.enabled": False, "initial.positions": positions})


def test_zero_impairments_run_exactly_todays_arrays():
    plain = execute(prepare(_paper()))
    zeros = execute(prepare(_paper(**{"network.delay": 0, "network.loss": 0.0, "sensing.position_noise": 0.0})))
    for key in ("x", "v", "u", "d", "d_hat"):
        assert np.array_equal(getattr(plain, key), getattr(zeros, key)), key
    assert zeros.metrics.network is None


LAWS = ["dobc", "law7", "eso", "pi", "imp"]


@pytest.mark.parametrize("law", LAWS)
def test_the_network_controller_without_impairments_executes_the_dense_map(law):
    p = prepare(_paper(**{"controller.law": law}))
    network = NetworkController([p.loop], [p.setup.reference], [p.setup.impairment_seed])
    dense = DenseController([p.loop], [p.setup.reference])
    y = np.random.default_rng(3).normal(size=(40, 1, 4, 2))
    network.reset(y[0])
    dense.reset(y[0])
    for k in range(40):
        mode = int(p.loop.modes[k])
        a, b = network.update(k, y[k], mode), dense.update(k, y[k], mode)
        for name in ("u", "v", "d_hat"):
            np.testing.assert_allclose(network.select(a, name), dense.select(b, name), rtol=0, atol=1e-12)


@pytest.mark.parametrize("key,value,message", [
    ("network.loss", 1.0, "network.loss: expected a number < 1, got 1.0"),
    ("network.delay", 1.5, "network.delay: expected an integer, got a number (1.5)"),
    ("sensing.position_noise", -0.1, "sensing.position_noise: expected a number >= 0, got -0.1"),
])
def test_bad_impairments_are_one_line_errors(key, value, message):
    with pytest.raises(ScenarioError) as error:
        _paper(**{key: value})
    assert str(error.value) == f"paper-case2-dobc.toml: {message}"


@pytest.mark.parametrize("law", LAWS)
def test_a_delayed_run_follows_the_lifted_map_exactly(law):
    """With the reference at rest the error of a run with delay is the lifted loop's response (the same map)."""
    s = _still(_paper(**{"network.delay": 3, "topology.period": 0.5, "controller.law": law}), {"uniform": [0.0, 2.0]})
    p = prepare(s)
    run = execute(p)
    loop = p.loop
    blocks, links = agent_blocks(loop.closed, reduced=False), links_of(loop.graphs)
    maps = {m: lift_mode(blocks, loop.graphs[m], links, m, delay=3, lossy=False) for m in range(4)}
    n, r = 4, blocks.dim
    error = run.x - run.x_ref[:, None, :]
    for axis in range(2):
        X = np.zeros(maps[0].dim)
        for i in range(n):  # plant at the error, estimates at zero (the law's init), the delay line primed
            X[i * r:(i + 1) * r] = np.concatenate([[error[0, i, axis]], loop.law.init * error[0, i, axis]])
        X[n * r:] = np.tile(error[0, :, axis], 3)
        for k in range(len(run.t) - 1):
            np.testing.assert_allclose(maps[0].position @ X, error[k, :, axis], rtol=0, atol=1e-9)
            X = maps[int(loop.modes[k])].A0 @ X


@pytest.mark.slow
def test_packed_teams_draw_exactly_what_their_single_runs_draw():
    base = _paper(**{"network.delay": 1, "network.loss": 0.1, "sensing.position_noise": 0.01})
    prepared = [prepare(base.with_values({"seed": seed, "sensing.position_noise": noise}))
                for seed, noise in ((1, 0.01), (2, 0.03), (3, 0.01))]
    packed = execute_batch(prepared)
    for p, together in zip(prepared, packed):
        alone = execute(p)
        for key in ("x", "u", "v", "d_hat"):
            assert np.array_equal(getattr(alone, key), getattr(together, key)), key
        assert alone.metrics.network == together.metrics.network


@pytest.mark.slow
def test_message_counts_and_the_realized_loss_rate():
    p = prepare(_paper(**{"network.loss": 0.2, "network.delay": 1}))
    m = execute(p).metrics.network
    links = links_of(p.loop.graphs)
    assert len(m.per_link) == links.n_all == 12 + 4
    assert m.messages_sent == links.n_all * 401
    assert m.messages_delayed == m.messages_sent - m.messages_lost
    assert abs(m.realized_loss_rate - 0.2) < 3 * math.sqrt(0.2 * 0.8 / m.messages_sent)


def test_the_gate_refuses_a_delay_beyond_the_margin_and_allow_unproven_runs_it():
    s = _paper(**{"controller.gamma": 12.0})
    rates = delay_growth_rates(prepare(s).loop, np.arange(30))
    margin = int(np.argmax(~(rates < 0))) - 1
    assert 0 <= margin < 29
    prepare(s.with_values({"network.delay": margin}))
    with pytest.raises(Unproven) as error:
        prepare(s.with_values({"network.delay": margin + 1}))
    assert error.value.exit_code == 2
    assert f"network.delay: delay {margin + 1} step(s) is beyond the delay margin {margin}" in str(error.value)
    assert not prepare(s.with_values({"network.delay": margin + 1}), allow_unproven=True).certificate.proven


@pytest.mark.slow
def test_the_noise_covariance_is_the_lyapunov_solution():
    """One mode: the predicted rms from the doubling equals python-control's dlyap (an independent solver)."""
    control = pytest.importorskip("control")
    s = _paper(**{"topology.graphs": [{"name": "a", "edges": [[1, 2], [1, 4], [2, 3], [3, 1], [4, 3]], "pinned": [3]}],
                  "topology.period": None, "network.delay": 2})
    loop = prepare(s).loop
    blocks, links = agent_blocks(loop.closed, reduced=False), links_of(loop.graphs)
    mode = lift_mode(blocks, loop.graphs[0], links, 0, delay=2, lossy=False)
    P = control.dlyap(mode.A0, mode.B0 @ mode.B0.T)
    expected = math.sqrt(np.trace(mode.position @ P @ mode.position.T) / 4)
    assert abs(noise_gain(loop, (200, 400)) - expected) <= 1e-9 * expected


def test_analyze_says_the_margins_were_not_scanned_without_network(capsys):
    from consensus_mj.cli import main

    assert main(["analyze", "fixed-ring"]) == 0
    out = capsys.readouterr().out
    assert "network: no delay, no loss (the loop above)" in out
    assert "delay margin [steps]: n/a (not scanned; consensus-mj analyze --network scans every delay and loss rate)" in out


@pytest.mark.slow
def test_analyze_network_scans_the_margin_the_gate_uses():
    """``analyze --network`` finds the margin that the per-delay rates give, and says it scanned to its limit."""
    s = _paper(**{"controller.gamma": 12.0})
    rates = delay_growth_rates(prepare(s).loop, np.arange(30))
    margin = int(np.argmax(~(rates < 0))) - 1
    facts = prepare(s, full_proof=True, network_scan=True).certificate.network
    assert facts is not None and facts.delay_scanned and facts.delay_margin_steps == margin
    assert facts.delay_scan_limit_steps is not None and facts.delay_scan_limit_steps > margin
    gate_only = prepare(s.with_values({"network.delay": margin})).certificate.network
    assert gate_only is not None and not gate_only.delay_scanned and gate_only.delay_margin_steps == margin


def _cycle_growth(run, cycle: float, first: float) -> float:
    """The error's growth rate [1/s] between two samples at the same phase of the schedule's cycle.

    ``log(|e(T)| / |e(first)|) / (T - first)``, ``T`` the last whole cycle:
    within a cycle the norm is not the cycle map's (the modes differ), across
    whole cycles it is, once the slower multipliers have died out.
    """
    norm = np.linalg.norm((run.x - run.x_ref[:, None, :]).reshape(len(run.t), -1), axis=1)
    last = first + cycle * math.floor((run.t[-1] + 1e-9 - first) / cycle)
    i0, i1 = (int(np.argmin(np.abs(run.t - t))) for t in (first, last))
    assert abs(run.t[i0] - first) < 1e-9 and abs(run.t[i1] - last) < 1e-9 and last - first >= 3 * cycle
    return math.log(norm[i1] / norm[i0]) / (run.t[i1] - run.t[i0])


def test_a_run_at_the_delay_margin_decays_and_one_step_beyond_grows_at_the_predicted_rate():
    """Gamma 12 (margin 2 steps): the runs at the margin and one step beyond, reference at rest, over 5 cycles of 20 s.

    The multipliers of the cycle map after the dominant one are 0.17 (at the
    margin) and 0.05 (beyond) of it per cycle, so after two cycles they bias
    a fit over three cycles by well under 1 %; the tolerance is the issue's 5 %.
    """
    s = _still(_paper(**{"controller.gamma": 12.0, "duration": 100.0, "transient": 50.0, "recording.rate": 10.0,
                         "metrics.divergence_limit": 1e6}), {"uniform": [0.0, 2.0]})
    beyond = prepare(s.with_values({"network.delay": 3}), allow_unproven=True).certificate.network
    assert beyond is not None and beyond.delay_margin_steps == 2  # delays 0 .. 3 checked: 3 is the first unstable
    margin = beyond.delay_margin_steps
    for delay, sign in ((margin, -1.0), (margin + 1, 1.0)):
        p = prepare(s.with_values({"network.delay": delay}), allow_unproven=delay > margin)
        predicted = p.certificate.network.growth_rate_per_s
        run = execute(p)
        assert run.status == "ok"
        measured = _cycle_growth(run, 20.0, 40.0)
        assert sign * measured > 0 and sign * predicted > 0, (delay, predicted, measured)
        assert abs(measured - predicted) <= 0.05 * abs(predicted), (delay, predicted, measured)


@pytest.mark.slow
def test_the_noise_alone_gives_the_predicted_mean_square_tracking_error():
    """32 seeds of 2 mm noise, reference at rest, no wind, agents on it: mean rms^2 within 5 % of the prediction^2.

    The per-seed rms^2 over this 20 s window has a relative standard deviation
    of 7.0 % (measured over seeds 1-256: their mean is -0.3 % off), so the mean
    of 32 has a standard error of 1.3 % and 5 % is four of them (the sample's
    own is checked too). The prediction is stationary; a run's window expects
    0.4 % more here (the first measurement's noise sets the law's initial
    state, a transient that has not quite died out at 20 s:
    benchmarks/network_mc.py's window_expectation; docs/network.md).
    """
    s = _still(_paper(**{"sensing.position_noise": 0.002, "duration": 40.0, "transient": 20.0}), [[1.0, 1.0]] * 4)
    prepared = [prepare(s.with_values({"seed": seed})) for seed in range(1, 33)]
    predicted = prepared[0].certificate.noise.predicted_rms_tracking
    assert predicted is not None and all(p.certificate.noise.predicted_rms_tracking == predicted for p in prepared)
    squares = np.array([run.metrics.tracking.rms_after_transient ** 2 for run in execute_batch(prepared)])
    standard_error = squares.std(ddof=1) / math.sqrt(len(squares)) / squares.mean()
    assert standard_error < 0.025
    assert abs(squares.mean() / predicted ** 2 - 1.0) <= 0.05, (squares.mean(), predicted ** 2, standard_error)


@pytest.mark.slow
def test_a_loss_sweep_packed_or_not_has_the_rows_of_the_single_runs(tmp_path):
    """``--set network.loss=0,0.1,0.2`` over two seeds: one packed batch, one team a batch, and the single runs agree."""
    from dataclasses import replace

    from consensus_mj.io.sweepdir import run_sweep
    from consensus_mj.io.sweepout import as_written
    from consensus_mj.resources import scenarios_dir
    from consensus_mj.sim.sweep import SweepRow, make_batches, validate_points
    from consensus_mj.spec.points import plan_points

    text = (scenarios_dir() / "paper-case2-dobc.toml").read_text().split("[regression]")[0]
    text = text.replace('kind = "mujoco"', 'kind = "ideal"').replace("duration = 60.0 ", "duration = 3.0 ")
    path = tmp_path / "lossy.toml"
    path.write_text(text.replace("transient = 30.0", "transient = 1.5"))
    scenario = load_scenario(path)
    plan = plan_points("1-2", ["network.loss=0,0.1,0.2"])
    points = validate_points(scenario, plan)
    sizes = [(len(b.points), b.packed) for b in make_batches(scenario, points, workers=1)]
    assert sizes == [(2, True), (4, True)]  # without impairments, and the lossy teams packed together
    assert [len(b.points) for b in make_batches(scenario, points, workers=1, agents_per_batch=4)] == [1] * 6
    packed = run_sweep(scenario, plan, out=tmp_path / "packed", workers=1)
    alone = run_sweep(scenario, plan, out=tmp_path / "alone", workers=1, agents_per_batch=4)

    def rows(found):
        return [replace(row, wall_time_share_s=0.0) for row in found]

    assert [(r.values, r.seed) for r in packed.rows] == [((v,), seed) for v in ("0", "0.1", "0.2") for seed in (1, 2)]
    assert rows(packed.rows) == rows(alone.rows)
    assert len({r.rms_after_transient for r in packed.rows}) == 6  # the loss rate and the seed both change the run
    for row in packed.rows:
        m = execute(prepare(scenario.with_values({"seed": row.seed, "network.loss": float(row.values[0])}))).metrics
        expected = SweepRow(values=row.values, seed=row.seed, status=m.status, rms_after_transient=m.tracking.rms_after_transient,
                            max_abs_after_transient=m.tracking.max_abs_after_transient,
                            settling_time=m.tracking.settling_time,
                            rms_estimation_error=m.disturbance.rms_estimation_error_after_transient,
                            dobc_improvement=None, control_energy=m.control_energy,
                            rms_after_settling=m.tracking.rms_after_settling, min_clearance=m.safety.min_clearance,
                            contact_periods=float(m.safety.contact_periods),
                            filter_active_fraction=m.safety.filter_active_fraction, deadlocks=float(m.safety.deadlocks))
        assert rows([row]) == rows([as_written(expected)])


@pytest.mark.slow
def test_an_unstable_impaired_loop_is_refused_in_one_line_without_numpy_warnings(tmp_path):
    """Its noise covariance overflows while the certificate is made: no RuntimeWarning may reach stderr."""
    import subprocess
    import sys

    from consensus_mj.resources import scenarios_dir

    text = (scenarios_dir() / "paper-case2-network.toml").read_text()
    assert "\ngamma = 2.0" in text
    (tmp_path / "g.toml").write_text(text.replace("\ngamma = 2.0", "\ngamma = 100.0"))
    proc = subprocess.run([sys.executable, "-m", "consensus_mj", "run", "g.toml", "--plant", "ideal"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "controller.gamma: 100 is not below" in proc.stderr


@pytest.mark.slow
def test_analyze_without_the_scan_gives_a_lossy_loop_the_verdict_the_gate_gives():
    """analyze (full proof, no --network) once called a mean-square stable lossy loop unproven ('not below n/a')."""
    from consensus_mj.io.report import analyze_text

    s = load_scenario("paper-case2-network").with_values({"plant.kind": "ideal"})
    assert s.network.loss > 0
    gate, analyzed = prepare(s).certificate, prepare(s, full_proof=True).certificate
    assert gate.proven and analyzed.proven
    assert analyzed.network is not None and analyzed.network.loss_covered
    assert f"critical loss rate: above {s.network.loss:g} (every rate scanned up to it stable" in analyze_text(analyzed)
