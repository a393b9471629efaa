"""The sampled-data law and observer against independent computations."""

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from consensus_mj import load_scenario
from consensus_mj.control.dobc import consensus_term, control_law, observer_update
from consensus_mj.model.exosystem import Exosystem, expm_and_integral
from consensus_mj.sim.pipeline import execute, prepare_setup
from consensus_mj.plants.ideal import IdealPlant
from consensus_mj.model.topology import random_spanning_graph

W = np.array([[0.0, 2.0], [-2.0, 0.0]])
C = np.array([1.0, 0.0])
K = np.array([-3.0, 1.0])
F = W + np.outer(K, C)


def test_vectorized_law_equals_a_per_agent_loop():
    rng = np.random.default_rng(11)
    n, n_axes = 30, 2
    graph = random_spanning_graph(n, rng, extra_edges=60)
    weights = rng.uniform(0.2, 3.0, size=graph.weights.shape)
    graph = type(graph)(n, graph.receivers, graph.senders, weights, rng.uniform(0, 2, n) * (rng.random(n) < 0.3))
    x, v, d_hat = (rng.normal(size=(n, n_axes)) for _ in range(3))
    x0 = rng.normal(size=n_axes)
    u = control_law(consensus_term(graph, x, x0), v, d_hat)
    A = np.zeros((n, n))
    A[graph.receivers, graph.senders] = graph.weights
    expected = np.zeros((n, n_axes))
    for i in range(n):  # law (26), one agent at a time
        for axis in range(n_axes):
            total = 0.0
            for j in range(n):
                total -= A[i, j] * (x[i, axis] - x[j, axis])
            total -= graph.pinning[i] * (x[i, axis] - x0[axis])
            expected[i, axis] = total + v[i, axis] - d_hat[i, axis]
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-14)


def test_continuous_observer_error_is_expm_whatever_the_input():
    """(21) as corrected (NOTES 1-2) gives (24) exactly, for any u(t)."""
    rng = np.random.default_rng(5)
    amps, freqs = rng.normal(size=4), rng.uniform(0.3, 7.0, size=4)

    def u(t):
        return float(np.sum(amps * np.sin(freqs * t))) + 3.0 * np.sign(np.sin(1.3 * t))

    def rhs(t, s):
        x, xi, z = s[0], s[1:3], s[3:5]
        ui = u(t)
        return np.concatenate([[ui + C @ xi], W @ xi, F @ (z - K * x) + K * ui])

    x0, xi0 = 1.7, np.array([0.4, -0.3])
    z0 = K * x0  # xihat(0) = 0
    t_eval = np.linspace(0.0, 6.0, 61)
    sol = solve_ivp(rhs, (0, 6.0), np.concatenate([[x0], xi0, z0]), t_eval=t_eval, rtol=1e-11, atol=1e-13, max_step=0.01)
    e = sol.y[1:3] - (sol.y[3:5] - K[:, None] * sol.y[0])
    expected = np.stack([expm(F * t) @ xi0 for t in t_eval], axis=1)
    np.testing.assert_allclose(e, expected, atol=1e-8)


def _observer_errors(h, commands_seed, duration=4.0):
    """Observer update (21) on the exact plant driven by a random held input."""
    exo = Exosystem(W, C)
    n, n_axes = 3, 2
    rng = np.random.default_rng(commands_seed)
    plant = IdealPlant(exo, h)
    xi0 = np.random.default_rng(0).normal(size=(n, n_axes, 2))
    plant.reset(np.zeros((n, n_axes)), xi0)
    transition, integral = expm_and_integral(F, h)
    xi_hat = np.zeros_like(xi0)
    steps = int(round(duration / h))
    errors = [plant.xi - xi_hat]
    for _ in range(steps):
        u = rng.normal(scale=5.0, size=(n, n_axes))  # not the law: any input
        x_before = plant.positions()
        plant.advance(u)
        xi_hat = observer_update(
            xi_hat, plant.positions() - x_before, u, h=h, transition=transition, input_gain=integral @ K
        )
        errors.append(plant.xi - xi_hat)
    t = np.arange(steps + 1) * h
    exact = np.stack([xi0 @ expm(F * tk).T for tk in t])
    return np.array(errors), exact


def test_sampled_observer_error_does_not_depend_on_the_input():
    a, _ = _observer_errors(0.01, commands_seed=1)
    b, _ = _observer_errors(0.01, commands_seed=2)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_sampled_observer_error_converges_to_expm_at_second_order():
    """Holding x' at its interval mean leaves an O(h^3) residual per step."""
    gaps = []
    for h in (0.04, 0.02, 0.01, 0.005):
        errors, exact = _observer_errors(h, commands_seed=3)
        gaps.append(np.max(np.abs(errors - exact)))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert np.all(ratios > 3.6) and np.all(ratios < 4.4), (gaps, ratios)


def _continuous_run(setup, t_end):
    """solve_ivp of the continuous closed loop (3), (4), (21), (26)."""
    s = setup.scenario
    n, A, m = s.n_agents, s.n_axes, 2
    ref = setup.reference
    # Switching: the mode is piecewise constant between the schedule's switch times.
    times = [0.0] + [t for t in setup.schedule.switch_times if t < t_end] + [t_end]
    state = np.concatenate(
        [setup.initial_positions.ravel(), np.zeros(n * A), s.xi0.ravel(), (setup.initial_positions[..., None] * s.K).ravel()]
    )
    out_t, out_x = [], []
    for piece, (t0, t1) in enumerate(zip(times[:-1], times[1:])):
        graph = setup.graphs[setup.schedule.sequence[piece]]
        Lbar = graph.pinned_laplacian.toarray()
        b = graph.pinning

        def rhs(t, y, Lbar=Lbar, b=b):
            x = y[: n * A].reshape(n, A)
            v = y[n * A : 2 * n * A].reshape(n, A)
            xi = y[2 * n * A : 2 * n * A + n * A * m].reshape(n, A, m)
            z = y[2 * n * A + n * A * m :].reshape(n, A, m)
            x0 = ref.position(t)
            c = -(Lbar @ x) + b[:, None] * x0[None, :]
            d_hat = (z - x[..., None] * s.K) @ s.C
            u = c + v - d_hat
            dx = u + xi @ s.C
            dv = ref.acceleration(t)[None, :] + s.gamma * c
            dxi = xi @ s.W.T
            dz = (z - x[..., None] * s.K) @ (s.W + np.outer(s.K, s.C)).T + u[..., None] * s.K
            return np.concatenate([dx.ravel(), dv.ravel(), dxi.ravel(), dz.ravel()])

        t_eval = np.arange(round(t0 / 0.04), round(t1 / 0.04) + 1) * 0.04
        sol = solve_ivp(rhs, (t0, t1), state, t_eval=t_eval, rtol=1e-10, atol=1e-12)
        state = sol.y[:, -1]
        out_t.append(sol.t[:-1] if piece < len(times) - 2 else sol.t)
        out_x.append((sol.y[: n * A, :-1] if piece < len(times) - 2 else sol.y[: n * A]).T.reshape(-1, n, A))
    return np.concatenate(out_t), np.concatenate(out_x)


def test_sampled_run_converges_to_continuous_solution_at_first_order():
    scenario = load_scenario("paper-case2-dobc")
    scenario = scenario.replace(duration=8.0, switch_period=2.0, plant=type(scenario.plant)(kind="ideal"))
    setup = scenario.realize()
    t_ref, x_ref = _continuous_run(setup, 8.0)
    gaps = []
    for h in (0.04, 0.02, 0.01, 0.005):
        s_h = setup.scenario.replace(control_period=h)
        setup_h = type(setup)(s_h, setup.graphs, setup.schedule, setup.initial_positions, setup.reference)
        result = execute(prepare_setup(setup_h), plant=IdealPlant(s_h.exosystem, h))
        stride = int(round(0.04 / h))
        assert result.t[::stride].shape == t_ref.shape
        gaps.append(np.max(np.abs(result.x[::stride] - x_ref)))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert gaps[-1] < 0.05
    assert np.all(ratios > 1.7) and np.all(ratios < 2.3), (gaps, ratios)
