"""Sampled-data truth (consensus_mj.model.sampled): exact error maps, bounds, the gate, certificates."""

import copy
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from consensus_mj import load_scenario
from consensus_mj.control.dobc import DOBCController
from consensus_mj.model import sampled as S
from consensus_mj.model.analysis import pinned_laplacian_eigenvalues, place_observer
from consensus_mj.model.topology import Schedule, random_spanning_graph
from consensus_mj.plants.ideal import IdealPlant
from consensus_mj.sim.pipeline import execute, prepare_setup
from consensus_mj.sim.proof import prove, sampled_loop
from consensus_mj.spec.scenario import ScenarioError
from consensus_mj.spec.setup import Setup


def with_intersample(scenario, mode):
    """``dataclasses.replace(scenario, intersample=mode)`` once the spec has the key; a patched copy until then."""
    try:
        return dataclasses.replace(scenario, intersample=mode)
    except TypeError:
        out = copy.copy(scenario)
        object.__setattr__(out, "intersample", mode)
        return out


def _setup(scenario, base, schedule=None, graphs=None):
    return Setup(scenario, graphs or base.graphs, schedule or base.schedule, base.initial_positions, base.reference)


@pytest.fixture(scope="module")
def paper():
    """The paper case with the plain zero-order hold: the reviewer's reference numbers are for it."""
    return load_scenario("paper-case2-dobc").replace(intersample="hold").realize()


def _law7_radius(Lbar, gamma, h):
    n = Lbar.shape[0]
    M = np.block([[np.eye(n) - h * Lbar, h * np.eye(n)], [-h * gamma * Lbar, np.eye(n)]])
    return M


def _bisect(stable, lo, hi, tol=1e-4):
    while hi - lo > tol * hi:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def test_bounds_match_explicitly_built_law7_loop(paper):
    h = 0.01
    Ls = [g.pinned_laplacian.toarray() for g in paper.graphs]
    rho = lambda M: max(abs(np.linalg.eigvals(M)))  # noqa: E731
    per_mode = _bisect(lambda g: max(rho(_law7_radius(L, g, h)) for L in Ls) < 1, 1.0, 30.0)
    cycle = lambda g: np.linalg.multi_dot([np.linalg.matrix_power(_law7_radius(L, g, h), 500) for L in Ls[::-1]])  # noqa: E731
    schedule = _bisect(lambda g: rho(cycle(g)) < 1, 1.0, 30.0)
    assert per_mode == pytest.approx(11.31, abs=0.01) and schedule == pytest.approx(13.68, abs=0.01)
    s = paper.scenario
    eigs = [pinned_laplacian_eigenvalues(g) for g in paper.graphs]
    laps = {i: g.pinned_laplacian for i, g in enumerate(paper.graphs)}
    seg = S.schedule_segments(paper.modes(), 4, paper.schedule.period, h)
    for observer in (False, True):
        loop = S.SampledLoop(gamma=s.gamma, h=h, W=s.W, C=s.C, K=s.K, observer=observer)
        assert S.gamma_bound_per_mode(loop, eigs) == pytest.approx(per_mode, rel=2e-4)
        assert S.gamma_bound_schedule(loop, laps, seg) == pytest.approx(schedule, rel=3e-4)
    # Continuous loop cycled every 5 s: stable up to 17.86.
    assert S.continuous_gamma_bound_schedule(laps, seg, h) == pytest.approx(17.86, abs=0.01)


def _pack(dx, dv, dxi, dw=None):
    """Per axis, agent-major ``[delta, v_tilde, eps (m), w]`` (eps = -xihat difference)."""
    parts = [dx[:, None], dv[:, None], -dxi] + ([] if dw is None else [dw[:, None]])
    return np.hstack(parts).reshape(-1)


def _difference_check(setup, plant_kind, intersample, steps, make_plant, velocity=None):
    """Two runs from different initial positions, same reference and wind: their difference obeys the map."""
    s = with_intersample(setup.scenario, intersample)
    loop, _ = sampled_loop(_setup(s, setup), plant_kind)
    M0, M1 = loop.blocks()
    mats = {i: S.mode_matrix(g.pinned_laplacian, M0, M1) for i, g in enumerate(setup.graphs)}
    modes = setup.modes()
    traces = []
    for shift in (0.0, 1.0):
        x0 = setup.initial_positions + shift * np.arange(s.n_agents)[:, None]
        plant = make_plant(s)
        plant.reset(x0, s.xi0)
        ctrl = DOBCController(graphs=setup.graphs, reference=setup.reference, exosystem=s.exosystem, K=s.K, gamma=s.gamma,
                              control_period=s.control_period, observer=True, intersample=intersample)
        ctrl.reset(x0, steps)
        states = []
        for k in range(steps + 1):
            x = np.array(plant.positions(), copy=True)
            out = ctrl.step(k * s.control_period, x, int(modes[k]))
            w = velocity(plant) if velocity else None
            states.append((x, out.v.copy(), ctrl.xi_hat.copy(), w))
            plant.advance(out.u)
        traces.append(states)
    worst = 0.0
    for axis in range(s.n_axes):
        def diff(k):
            a, b = traces[1][k], traces[0][k]
            dw = None if a[3] is None else (a[3] - b[3])[:, axis]
            return _pack((a[0] - b[0])[:, axis], (a[1] - b[1])[:, axis], (a[2] - b[2])[:, axis], dw)
        z = diff(0)
        for k in range(steps):
            z = mats[int(modes[k])] @ z
        worst = max(worst, np.max(np.abs(z - diff(steps))))
    return worst


@pytest.mark.parametrize("intersample", ["hold", "model"])
def test_ideal_error_map_propagates_a_real_run_exactly(paper, intersample):
    base = _setup(paper.scenario.replace(switch_period=1.0, duration=3.0), paper)
    base = _setup(base.scenario, base, schedule=Schedule.cycle(4, 1.0, 3.0))
    err = _difference_check(base, "ideal", intersample, 300, lambda s: IdealPlant(s.exosystem, s.control_period))
    assert err < 1e-10


@pytest.mark.parametrize("intersample", ["hold", "model"])
def test_mujoco_servo_error_map_propagates_a_real_mujoco_run(paper, intersample):
    from consensus_mj.plants.mujoco import MujocoPlant

    s = paper.scenario.replace(duration=2.0)
    base = _setup(s, paper, schedule=Schedule.cycle(4, 0.5, 2.0))

    def make(sc):
        return MujocoPlant(_setup(sc, base))

    velocity = lambda plant: np.array(plant.data.qvel[plant.qvel_index])  # noqa: E731
    err = _difference_check(base, "mujoco", intersample, 150, make, velocity=velocity)
    assert err < 1e-9


def _error_growth(setup, gamma, h=0.05, duration=400.0):
    s = setup.scenario.replace(gamma=gamma, control_period=h, duration=duration)
    one = _setup(s, setup, schedule=Schedule.fixed())
    r = execute(prepare_setup(one, allow_unproven=True), plant=IdealPlant(s.exosystem, h))
    e = np.abs(r.x - r.x_ref[:, None, :]).max(axis=(1, 2))
    n = len(e) // 6
    return r.status, e[:n].max(), e[-n:].max()


def test_per_mode_sampled_bound_is_sharp(paper):
    s = paper.scenario
    loop = S.SampledLoop(gamma=s.gamma, h=0.05, W=s.W, C=s.C, K=s.K)
    bound = S.gamma_bound_per_mode(loop, [pinned_laplacian_eigenvalues(paper.graphs[0])])
    status, early, late = _error_growth(paper, 0.99 * bound)
    assert status == "ok" and late < 0.1 * early
    status, early, late = _error_growth(paper, 1.01 * bound)
    assert status == "diverged" or late > 2 * early  # rho^8000 ~ 40 at 1.01x


def test_gate_refuses_just_above_and_passes_just_below_the_sampled_bound(paper):
    proof = prove(paper)
    bound = proof.report["sampled_data"]["gamma_bound_schedule"]
    assert bound == pytest.approx(13.68, abs=0.01)
    prepare_setup(_setup(paper.scenario.replace(gamma=0.999 * bound), paper))
    with pytest.raises(ScenarioError, match="controller.gamma: .* is not below the sampled-data schedule bound"):
        prepare_setup(_setup(paper.scenario.replace(gamma=1.001 * bound), paper))
    # gamma = 14 was "proven" by the continuous bound 14.574 and diverges: refused now.
    with pytest.raises(ScenarioError, match="controller.gamma: 14.0"):
        prepare_setup(_setup(paper.scenario.replace(gamma=14.0), paper))
    # The MuJoCo servo lowers it.
    mj = prove(paper, plant="mujoco").report["sampled_data"]
    assert mj["plant"].startswith("mujoco point-mass servo kv=200") and mj["gamma_bound_schedule"] < bound


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gate_on_random_graphs(paper, seed):
    rng = np.random.default_rng(seed)
    graph = random_spanning_graph(4, rng, extra_edges=3, root=int(rng.integers(4)), pin_gain=1.0, n_pinned=1, name="r")
    s = paper.scenario
    loop = S.SampledLoop(gamma=s.gamma, h=s.control_period, W=s.W, C=s.C, K=s.K)
    bound = S.gamma_bound_per_mode(loop, [pinned_laplacian_eigenvalues(graph)])
    one = lambda g: _setup(s.replace(gamma=g), paper, schedule=Schedule.fixed(), graphs=(graph,))  # noqa: E731
    assert prepare_setup(one(0.999 * bound)).proof.proven
    with pytest.raises(ScenarioError, match="controller.gamma"):
        prepare_setup(one(1.001 * bound))


def test_cqlf_on_the_paper_graphs_and_on_unstable_switching(paper):
    Ls = [g.pinned_laplacian for g in paper.graphs]
    s = paper.scenario
    loop = S.SampledLoop(gamma=2.0, h=0.01, W=s.W, C=s.C, K=s.K)
    assert S.cqlf_continuous(2.0, Ls) is True and S.cqlf_sampled(loop, Ls) is True
    assert S.dwell_time_s(loop, Ls) == 0.0
    # Two Schur-stable modes whose switching is unstable.
    A1 = np.array([[0.5, 2.0], [0.0, 0.5]])
    A2 = np.array([[0.5, 0.0], [2.0, 0.5]])
    assert max(abs(np.linalg.eigvals(A1))) < 1 and max(abs(np.linalg.eigvals(A2))) < 1
    assert max(abs(np.linalg.eigvals(A1 @ A2))) > 1
    assert S.common_quadratic_lyapunov([A1, A2], discrete=True, margin=1e-6) is False
    # No CQLF at gamma = 4: a finite, positive dwell-time certificate instead.
    dwell = S.dwell_time_s(loop.with_gamma(4.0), Ls)
    assert S.cqlf_sampled(loop.with_gamma(4.0), Ls) is False and 0 < dwell < 100


def _continuous_rms(setup, t_end, t_from):
    """solve_ivp of the continuous closed loop (3), (4), (21), (26) for any exosystem order."""
    s = setup.scenario
    n, A, m = s.n_agents, s.n_axes, s.W.shape[0]
    ref = setup.reference
    times = [0.0] + [t for t in setup.schedule.switch_times if t < t_end] + [t_end]
    state = np.concatenate([setup.initial_positions.ravel(), np.zeros(n * A), s.xi0.ravel(),
                            (setup.initial_positions[..., None] * s.K).ravel()])
    sq, count = 0.0, 0
    F = s.W + np.outer(s.K, s.C)
    for piece, (t0, t1) in enumerate(zip(times[:-1], times[1:])):
        graph = setup.graphs[setup.schedule.sequence[piece]]
        Lbar, b = graph.pinned_laplacian.toarray(), graph.pinning

        def rhs(t, y, Lbar=Lbar, b=b):
            x = y[: n * A].reshape(n, A)
            v = y[n * A: 2 * n * A].reshape(n, A)
            xi = y[2 * n * A: 2 * n * A + n * A * m].reshape(n, A, m)
            z = y[2 * n * A + n * A * m:].reshape(n, A, m)
            c = -(Lbar @ x) + b[:, None] * ref.position(t)[None, :]
            u = c + v - (z - x[..., None] * s.K) @ s.C
            dz = (z - x[..., None] * s.K) @ F.T + u[..., None] * s.K
            return np.concatenate([(u + xi @ s.C).ravel(), (ref.acceleration(t)[None, :] + s.gamma * c).ravel(),
                                   (xi @ s.W.T).ravel(), dz.ravel()])

        t_eval = np.arange(round(t0 / 0.01), round(t1 / 0.01) + 1) * 0.01
        sol = solve_ivp(rhs, (t0, t1), state, t_eval=t_eval, rtol=1e-9, atol=1e-11)
        state = sol.y[:, -1]
        keep = (sol.t >= t_from - 1e-9) & ((sol.t < t1 - 1e-9) | (piece == len(times) - 2))
        x = sol.y[: n * A, keep].T.reshape(-1, n, A)
        e = x - ref.position(sol.t[keep])[:, None, :]
        sq, count = sq + np.sum(e**2), count + e.size
    return float(np.sqrt(sq / count))


def test_model_intersample_tracks_the_continuous_loop_on_a_biased_drifting_case(paper):
    """Bias + harmonic exosystem (m = 3), a drifting reference: "model" within 1.10x of continuous, "hold" not."""
    W = np.zeros((3, 3))
    W[1, 2], W[2, 1] = 1.5, -1.5
    C = np.array([1.0, 1.0, 0.0])
    K = place_observer(W, C, np.array([-1.0, -1.5, -2.0]))
    xi0 = np.zeros((4, 2, 3))
    xi0[..., 0] = 0.2  # bias
    xi0[..., 1] = 0.3
    s = paper.scenario.replace(W=W, C=C, K=K, xi0=xi0, duration=40.0, transient=20.0,
                               reference_velocities=(0.3, -0.2), plant=dataclasses.replace(paper.scenario.plant, kind="ideal"))
    base = load_scenario("paper-case2-dobc").replace(W=W, C=C, K=K, xi0=xi0, duration=40.0, transient=20.0,
                                                   reference_velocities=(0.3, -0.2)).realize()
    setup = _setup(s, base)
    continuous = _continuous_rms(setup, 40.0, 20.0)
    rms = {}
    for mode in ("hold", "model"):
        sm = with_intersample(s, mode)
        r = execute(prepare_setup(_setup(sm, setup)), plant=IdealPlant(sm.exosystem, sm.control_period))
        rms[mode] = r.metrics.tracking.rms_after_transient
    assert rms["model"] < 1.10 * continuous and rms["model"] < rms["hold"], (rms, continuous)
