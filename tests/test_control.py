"""The controllers execute the certified map: one step of controller and plant equals the closed-loop map,
the readable and compiled implementations agree, every controller and plant passes one conformance checker,
and the sampled law against independent continuous-time computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from consensus_mj import load_scenario
from consensus_mj.control.compiled import DenseController, StructuredController
from consensus_mj.control.readable import ReadableDOBC, consensus_term
from consensus_mj.core.enums import Intersample, LawKind, PlantKind
from consensus_mj.model.closedloop import mode_matrix
from consensus_mj.model.exosystem import expm_and_integral
from consensus_mj.model.law import LawSpec, compile_law
from consensus_mj.model.topology import Graph, random_spanning_graph
from consensus_mj.sim.conformance import ConformanceError, check_controller, check_plant
from consensus_mj.sim.pipeline import execute, make_plant, prepare_setup
from consensus_mj.spec.scenario import build
from consensus_mj.spec.setup import realize

W = np.array([[0.0, 2.0], [-2.0, 0.0]])
C = np.array([1.0, 0.0])
K = np.array([-3.0, 1.0])
F = W + np.outer(K, C)


def _still_scenario(rng: np.random.Generator, *, plant: str, intersample: str, observer: bool, n: int, wind: bool = False,
                    robot: str = "point_mass", law: str = "dobc"):
    """A random team with the reference at rest at 0 (and no wind unless asked): the loop alone."""
    edges = []
    for i in range(1, n):  # a spanning tree rooted at agent 1, plus a few edges
        edges.append([i + 1, int(rng.integers(1, i + 1)), float(rng.uniform(0.5, 2.0))])
    for _ in range(n):
        r, s = (int(v) for v in rng.integers(1, n + 1, size=2))
        if r != s and all(e[:2] != [r, s] for e in edges):
            edges.append([r, s, float(rng.uniform(0.5, 2.0))])
    data = {
        "agents": n, "duration": 1.0, "seed": int(rng.integers(1000)),
        "initial": {"positions": {"uniform": [-1.0, 1.0]}},
        "topology": {"graphs": [{"name": "g", "edges": edges, "pinned": [[1, float(rng.uniform(0.5, 2.0))]]}]},
        "controller": {"gamma": float(rng.uniform(0.5, 3.0)), "control_period": 0.01, "intersample": intersample,
                       "law": law, "eso_bandwidth": float(rng.uniform(2.0, 30.0)), "ki": float(rng.uniform(0.2, 2.0))},
        "disturbance": {"enabled": wind, "xi0": [0.3, 0.2]} if wind else {"enabled": False},
        "observer": {"enabled": observer, "poles": sorted(rng.uniform(-4.0, -0.5, size=2).tolist())} if observer
        else {"enabled": False},
        # Contacts off: the certified servo model has no contact forces, and these random teams may overlap.
        "plant": {"kind": plant, "robot": robot, "kv": float(rng.uniform(50, 300)), "mass": float(rng.uniform(0.5, 2)),
                  "contacts": False},
    }
    return build(data, source="<test>", default_name="t", base_dir=None, source_bytes=b"")


def _set_plant_state(plant, p: np.ndarray) -> None:
    """Put the plant in per-agent state ``p`` (B, n, A, r): positions, and servo velocities on MuJoCo."""
    if plant.kind == PlantKind.IDEAL:
        plant.x = np.array(p[..., 0])
        return
    import mujoco

    N, A = plant.n_agents, plant.n_axes
    plant.data.qpos[plant.qpos_index.reshape(-1)] = p[..., 0].reshape(N * A)
    plant.data.qvel[plant.qvel_index.reshape(-1)] = p[..., 1].reshape(N * A)
    mujoco.mj_forward(plant.model, plant.data)


def _plant_state(plant, r: int) -> np.ndarray:
    if plant.kind == PlantKind.IDEAL:
        return np.array(plant.x)[..., None]
    B, n, A = plant.batch_shape
    q = plant.data.qpos[plant.qpos_index.reshape(-1)].reshape(B, n, A)
    w = plant.data.qvel[plant.qvel_index.reshape(-1)].reshape(B, n, A)
    return np.stack([q, w], axis=-1)


LAWS = (LawKind.DOBC, LawKind.LAW7, LawKind.ESO, LawKind.PI, LawKind.IMP)
CASES = [(plant, inter, law) for plant in ("ideal", "mujoco") for inter in ("hold", "model") for law in LAWS]


@pytest.mark.parametrize("plant,intersample,law", CASES)
def test_one_controller_step_equals_the_certified_map(plant, intersample, law):
    """For random teams, gains and states: controller + plant over one hold = (I (x) M0 + L_bar (x) M1) X, to 1e-12."""
    rng = np.random.default_rng(abs(hash((plant, intersample, law.value))) % 2**32)
    observer = law == LawKind.DOBC
    for trial in range(3):
        n = int(rng.integers(3, 7))
        scenario = _still_scenario(rng, plant=plant, intersample=intersample, observer=observer, n=n, law=law.value)
        prepared = [prepare_setup(realize(scenario), law=law, allow_unproven=True)]
        loop = prepared[0].loop
        closed = loop.closed
        r, q = closed.plant.r, closed.law.q
        for make in (DenseController, StructuredController):
            controller = make([loop], [prepared[0].setup.reference])
            plant_ = make_plant(prepared)
            plant_.reset()
            controller.reset(plant_.positions())
            # (B, n, A, d): per agent [p; s_{k-1}], small enough that no servo saturates (kv x 25 m/s):
            # the certified map is the unsaturated loop.
            X = 0.05 * rng.normal(size=(1, n, 2, r + q))
            _set_plant_state(plant_, X[..., :r])
            controller.state = X[..., r:]
            controller.update(5, plant_.positions(), 0)
            plant_.advance(controller.u)
            got = np.concatenate([_plant_state(plant_, r), controller.state], axis=-1)
            M = mode_matrix(loop.graphs[0].pinned_laplacian, closed.M0, closed.M1)
            for axis in range(2):
                expected = (M @ X[0, :, axis, :].reshape(-1)).reshape(n, r + q)
                np.testing.assert_allclose(got[0, :, axis, :], expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max(),
                                           err_msg=f"{make.__name__} trial {trial}")


def test_packed_teams_each_follow_their_own_certified_map():
    """Three teams with different graphs and gains in one dense controller: each team's step is its own map."""
    rng = np.random.default_rng(7)
    batch = [prepare_setup(realize(_still_scenario(rng, plant="ideal", intersample="model", observer=True, n=4)),
                           law=LawKind.DOBC, allow_unproven=True) for _ in range(3)]
    controller = DenseController([p.loop for p in batch], [p.setup.reference for p in batch])
    d = batch[0].loop.closed.dim
    X = rng.normal(size=(3, 4, 2, d))
    controller.reset(np.zeros((3, 4, 2)))
    controller.state = X[..., 1:]
    controller.update(3, X[..., 0], 0)
    x_next = X[..., 0] + 0.01 * controller.u  # the ideal plant without wind
    for b, p in enumerate(batch):
        closed = p.loop.closed
        M = mode_matrix(p.loop.graphs[0].pinned_laplacian, closed.M0, closed.M1)
        for axis in range(2):
            expected = (M @ X[b, :, axis].reshape(-1)).reshape(4, d)
            np.testing.assert_allclose(x_next[b, :, axis], expected[:, 0], rtol=1e-12, atol=1e-13)
            np.testing.assert_allclose(controller.state[b, :, axis], expected[:, 1:], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("plant", ["ideal", "mujoco"])
@pytest.mark.parametrize("intersample", ["hold", "model"])
def test_readable_and_compiled_controllers_run_the_same_numbers(plant, intersample):
    s = load_scenario("paper-case2-dobc").with_values({"plant.kind": plant, "duration": 6.0, "transient": 3.0, "topology.period": 1.0,
                                                       "controller.intersample": intersample})
    setup = realize(s)
    for law in (LawKind.DOBC, LawKind.LAW7):
        prepared = prepare_setup(setup, law=law)
        fast = execute(prepared)
        readable = execute(prepared, readable_controller=True)
        for key in ("x", "v", "u", "d_hat"):
            np.testing.assert_allclose(getattr(readable, key), getattr(fast, key), rtol=1e-11, atol=1e-11, err_msg=key)


def test_every_controller_passes_the_conformance_checker():
    rng = np.random.default_rng(3)
    small = [prepare_setup(realize(_still_scenario(rng, plant="ideal", intersample=m, observer=law == LawKind.DOBC, n=5,
                                                   law=law.value)), law=law, allow_unproven=True)
             for m in ("hold", "model") for law in LAWS]
    swarm = prepare_setup(realize(load_scenario("swarm-100").with_values({"plant.kind": "ideal", "duration": 1.0, "transient": 0.5})),
                          law=LawKind.DOBC)
    modes = [0] * 12
    for p in small:
        readable = (ReadableDOBC,) if p.law in (LawKind.DOBC, LawKind.LAW7) else ()  # the DOBC's equations only
        for cls in (*readable, DenseController, StructuredController):
            check_controller(lambda p=p, cls=cls: cls([p.loop], [p.setup.reference]), modes=modes)
    same = [q for q in small if q.loop.law.q == small[0].loop.law.q and q.loop.law.exogenous == small[0].loop.law.exogenous]
    check_controller(lambda: DenseController([q.loop for q in same], [q.setup.reference for q in same]), modes=modes)
    check_controller(lambda: StructuredController([swarm.loop], [swarm.setup.reference]),
                     modes=[int(m) for m in swarm.loop.modes[:12]])


PLANTS = [("point_mass", 1), ("point_mass", 3), ("planar", 2), ("diff_drive", 2)]


@pytest.mark.parametrize("robot,teams", PLANTS)
def test_every_plant_passes_the_conformance_checker(robot, teams):
    rng = np.random.default_rng(5)
    batch = [prepare_setup(realize(_still_scenario(rng, plant="mujoco", intersample="model", observer=True, n=3, wind=True,
                                                   robot=robot)), law=LawKind.DOBC, allow_unproven=True)
             for _ in range(teams)]
    speed = 0.05 if robot == "diff_drive" else 0.5
    check_plant(lambda: make_plant(batch), speed=speed)
    ideal = [prepare_setup(realize(p.scenario.with_values({"plant.kind": "ideal"})), law=LawKind.DOBC, allow_unproven=True)
             for p in batch]
    check_plant(lambda: make_plant(ideal))


def test_the_checker_catches_a_controller_that_keeps_state_across_reset():
    rng = np.random.default_rng(9)
    p = prepare_setup(realize(_still_scenario(rng, plant="ideal", intersample="model", observer=True, n=3)), law=LawKind.DOBC)

    class Leaky(DenseController):
        def reset(self, y0):  # forgets to zero the second buffer's state
            self._buffers[self._current][:, : self.n * self.q] += 0.0
            self._current = 0

    with pytest.raises(ConformanceError, match="reset does not return to the start"):
        check_controller(lambda: Leaky([p.loop], [p.setup.reference]), modes=[0] * 8)


def test_vectorized_consensus_term_equals_a_per_agent_loop():
    rng = np.random.default_rng(11)
    n, n_axes = 30, 2
    graph = random_spanning_graph(n, rng, extra_edges=60)
    weights = rng.uniform(0.2, 3.0, size=graph.weights.shape)
    graph = Graph(n, graph.receivers, graph.senders, weights, rng.uniform(0, 2, n) * (rng.random(n) < 0.3))
    x, x0 = rng.normal(size=(n, n_axes)), rng.normal(size=n_axes)
    c = consensus_term(graph, x, x0)
    A = np.zeros((n, n))
    A[graph.receivers, graph.senders] = graph.weights
    expected = np.array([[sum(A[i, j] * (x[j, a] - x[i, a]) for j in range(n)) - graph.pinning[i] * (x[i, a] - x0[a])
                          for a in range(n_axes)] for i in range(n)])
    np.testing.assert_allclose(c, expected, rtol=1e-12, atol=1e-13)


def test_continuous_observer_error_is_expm_whatever_the_input():
    """(21) as corrected (docs/theory.md, errata 1-2) gives (24) exactly, for any u(t)."""
    rng = np.random.default_rng(5)
    amps, freqs = rng.normal(size=4), rng.uniform(0.3, 7.0, size=4)

    def u(t):
        return float(np.sum(amps * np.sin(freqs * t))) + 3.0 * np.sign(np.sin(1.3 * t))

    def rhs(t, s):
        x, xi, z = s[0], s[1:3], s[3:5]
        ui = u(t)
        return np.concatenate([[ui + C @ xi], W @ xi, F @ (z - K * x) + K * ui])

    xi0 = np.array([0.4, -0.3])
    t_eval = np.linspace(0.0, 6.0, 61)
    sol = solve_ivp(rhs, (0, 6.0), np.concatenate([[1.7], xi0, K * 1.7]), t_eval=t_eval, rtol=1e-11, atol=1e-13, max_step=0.01)
    e = sol.y[1:3] - (sol.y[3:5] - K[:, None] * sol.y[0])
    np.testing.assert_allclose(e, np.stack([expm(F * t) @ xi0 for t in t_eval], axis=1), atol=1e-8)


def _observer_errors(h: float, commands_seed: int, duration: float = 4.0):
    """The compiled law's observer rows on the exact plant (3)-(4) driven by random held commands (not the law)."""
    law = compile_law(LawSpec(LawKind.DOBC, 1.0, h, W, C, K, Intersample.HOLD))
    co = law.coefficients
    rng = np.random.default_rng(commands_seed)
    xi0 = np.random.default_rng(0).normal(size=(3, 2, 2))
    Phi_W, G_W = expm_and_integral(W, h)
    x, xi, xi_hat = np.zeros((3, 2)), xi0.copy(), np.zeros_like(xi0)
    errors = [xi - xi_hat]
    for _ in range(int(round(duration / h))):
        u = rng.normal(scale=5.0, size=(3, 2))
        x_next = x + h * u + xi @ (G_W.T @ C)
        xi = xi @ Phi_W.T
        xi_hat = xi_hat @ co.Phi.T - ((x_next - x - h * u) / h)[..., None] * co.gK
        x = x_next
        errors.append(xi - xi_hat)
    t = np.arange(len(errors)) * h
    return np.array(errors), np.stack([xi0 @ expm(F * tk).T for tk in t])


def test_sampled_observer_error_does_not_depend_on_the_input():
    a, _ = _observer_errors(0.01, commands_seed=1)
    b, _ = _observer_errors(0.01, commands_seed=2)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_sampled_observer_error_converges_to_expm_at_second_order():
    """Holding x' at its interval mean leaves an O(h^3) residual per step."""
    gaps = [np.max(np.abs(np.subtract(*_observer_errors(h, commands_seed=3)))) for h in (0.04, 0.02, 0.01, 0.005)]
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert np.all(ratios > 3.6) and np.all(ratios < 4.4), (gaps, ratios)


def _continuous_run(setup, t_end: float):
    """solve_ivp of the continuous closed loop (3), (4), (21), (26), sampled every 0.04 s."""
    s = setup.scenario
    n, A, m = s.agents, s.n_axes, 2
    ref, d = setup.reference, s.disturbance
    Kv = s.observer.K
    times = [0.0] + [t for t in setup.schedule.switch_times if t < t_end] + [t_end]
    state = np.concatenate([setup.initial_positions.ravel(), np.zeros(n * A), d.xi0.ravel(),
                            (setup.initial_positions[..., None] * Kv).ravel()])
    out_t, out_x = [], []
    for piece, (t0, t1) in enumerate(zip(times[:-1], times[1:])):
        graph = setup.graphs[setup.schedule.sequence[piece]]
        Lbar, b = graph.pinned_laplacian.toarray(), graph.pinning

        def rhs(t, y, Lbar=Lbar, b=b):
            x = y[: n * A].reshape(n, A)
            v = y[n * A : 2 * n * A].reshape(n, A)
            xi = y[2 * n * A : 2 * n * A + n * A * m].reshape(n, A, m)
            z = y[2 * n * A + n * A * m :].reshape(n, A, m)
            c = -(Lbar @ x) + b[:, None] * ref.position(t)[None, :]
            u = c + v - (z - x[..., None] * Kv) @ d.C
            dz = (z - x[..., None] * Kv) @ (d.W + np.outer(Kv, d.C)).T + u[..., None] * Kv
            return np.concatenate([(u + xi @ d.C).ravel(), (ref.acceleration(t)[None, :] + s.controller.gamma * c).ravel(),
                                   (xi @ d.W.T).ravel(), dz.ravel()])

        t_eval = np.arange(round(t0 / 0.04), round(t1 / 0.04) + 1) * 0.04
        sol = solve_ivp(rhs, (t0, t1), state, t_eval=t_eval, rtol=1e-10, atol=1e-12)
        state = sol.y[:, -1]
        last = piece == len(times) - 2
        out_t.append(sol.t if last else sol.t[:-1])
        out_x.append((sol.y[: n * A] if last else sol.y[: n * A, :-1]).T.reshape(-1, n, A))
    return np.concatenate(out_t), np.concatenate(out_x)


@pytest.mark.slow
def test_sampled_run_converges_to_the_continuous_solution_at_first_order():
    base = load_scenario("paper-case2-dobc").with_values({"duration": 8.0, "transient": 4.0, "topology.period": 2.0, "plant.kind": "ideal",
                                                          "controller.intersample": "hold"})
    setup = realize(base)
    t_ref, x_ref = _continuous_run(setup, 8.0)
    gaps = []
    for h in (0.04, 0.02, 0.01, 0.005):
        result = execute(prepare_setup(realize(base.with_values({"controller.control_period": h})), law=LawKind.DOBC))
        stride = int(round(0.04 / h))
        assert result.t[::stride].shape == t_ref.shape
        gaps.append(np.max(np.abs(result.x[::stride] - x_ref)))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert gaps[-1] < 0.05
    assert np.all(ratios > 1.7) and np.all(ratios < 2.3), (gaps, ratios)
