"""The fast paths compute exactly what the reference implementations compute."""

import dataclasses

import numpy as np
import pytest

from consensus_mj import load_scenario, simulate
from consensus_mj.control.dobc import DOBCController, SampledDOBC, StructuredDOBC, make_controller
from consensus_mj.sim.metrics import MetricsAccumulator, tracking_metrics
from consensus_mj.spec.scenario import ScenarioError


@pytest.mark.parametrize("intersample", ["hold", "model"])
@pytest.mark.parametrize("implementation", [SampledDOBC, StructuredDOBC])
@pytest.mark.parametrize("name, dobc", [("paper-case2-dobc", True), ("paper-case2-dobc", False), ("planar-team", True), ("swarm-100", True)])
def test_compiled_controllers_equal_the_reference(implementation, name, dobc, intersample):
    scenario = load_scenario(name)
    setup = scenario.realize()
    params = dict(graphs=setup.graphs, reference=setup.reference, exosystem=scenario.exosystem, K=scenario.K,
                  gamma=scenario.gamma, control_period=scenario.control_period, observer=dobc, intersample=intersample)
    reference, fast = DOBCController(**params), implementation(**params)
    steps = 1200  # 12 s: two switches in the paper scenarios
    x = setup.initial_positions.copy()
    reference.reset(x, steps)
    fast.reset(x, steps)
    modes = setup.modes()
    rng = np.random.default_rng(3)
    for k in range(steps):
        expected = reference.step(k * scenario.control_period, x, int(modes[k]))
        z = fast.update(k, x, int(modes[k]))
        for key in ("u", "v", "d_hat"):
            np.testing.assert_allclose(fast.select(z, key), getattr(expected, key), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fast.select(z, "x"), x)
        np.testing.assert_allclose(fast.u, expected.u, rtol=1e-12, atol=1e-12)
        # Any plant: the controller only sees positions.
        x = x + scenario.control_period * expected.u + rng.normal(scale=0.01, size=x.shape)


def test_make_controller_picks_by_team_size():
    small, large = load_scenario("paper-case2-dobc").realize(), load_scenario("swarm-100").realize()
    for setup, kind in ((small, SampledDOBC), (large, StructuredDOBC)):
        s = setup.scenario
        controller = make_controller(graphs=setup.graphs, reference=setup.reference, exosystem=s.exosystem, K=s.K,
                                     gamma=s.gamma, control_period=s.control_period, observer=True)
        assert isinstance(controller, kind)


def test_blockwise_metrics_equal_one_shot_metrics():
    run = simulate("paper-case2-dobc", plant="ideal")
    args = dict(transient=30.0, tolerance=0.05, axes=("x", "y"))
    one_shot = tracking_metrics(t=run.t, x=run.x, x_ref=run.x_ref, d=run.d, d_hat=run.d_hat, **args)
    acc = MetricsAccumulator(4, 2, **args)
    for start in range(0, len(run.t), 333):
        rows = slice(start, start + 333)
        acc.update(run.t[rows], run.x[rows], run.x_ref[rows], run.d[rows], run.d_hat[rows])
    blocked = acc.result()
    assert blocked[0].settling_time == one_shot[0].settling_time
    for section, key in [(0, "rms_after_transient"), (0, "max_abs_final"), (1, "rms_estimation_error_after_transient")]:
        assert getattr(blocked[section], key) == pytest.approx(getattr(one_shot[section], key), rel=1e-12)
    # The loop's own metrics are the same computation.
    assert run.metrics.tracking.rms_after_transient == pytest.approx(one_shot[0].rms_after_transient, rel=1e-12)


def test_settling_time_across_a_block_boundary():
    t = np.arange(10) * 0.1
    error = np.zeros((10, 1, 1))
    error[4] = 1.0  # last sample outside the band: index 4, so settled from t[5]
    acc = MetricsAccumulator(1, 1, transient=0.0, tolerance=0.5, axes=("x",))
    acc.update(t[:5], error[:5], np.zeros((5, 1)), np.zeros((5, 1, 1)), np.zeros((5, 1, 1)))
    acc.update(t[5:], error[5:], np.zeros((5, 1)), np.zeros((5, 1, 1)), np.zeros((5, 1, 1)))
    assert acc.settling_time() == pytest.approx(0.5)


def test_recording_rate_stores_fewer_samples_with_full_rate_metrics():
    base = load_scenario("paper-case2-dobc").replace(duration=10.0)
    full = simulate(base)
    sparse = simulate(base.replace(recording_rate=10.0))
    np.testing.assert_array_equal(sparse.t, full.t[::10])
    for key in ("x", "u", "v", "d", "d_hat"):
        np.testing.assert_array_equal(getattr(sparse, key), getattr(full, key)[::10])
    assert _without_wall_time(sparse.metrics) == _without_wall_time(full.metrics)


def _without_wall_time(metrics):
    return dataclasses.replace(metrics, wall_time_s=0.0, real_time_factor=None)


def test_recording_rate_must_divide_the_control_rate():
    scenario = load_scenario("paper-case2-dobc")
    with pytest.raises(ScenarioError, match=r"recording.rate: expected the control rate 100 Hz divided by a whole number, got 30 Hz"):
        scenario.replace(recording_rate=30.0)
    with pytest.raises(ScenarioError, match=r"recording.rate"):
        scenario.replace(recording_rate=200.0)


def test_last_sample_is_kept_when_the_rate_does_not_land_on_it():
    run = simulate(load_scenario("paper-case2-dobc").replace(duration=1.05, recording_rate=10.0))
    assert run.t[-1] == pytest.approx(1.05) and run.t[-2] == pytest.approx(1.0)
