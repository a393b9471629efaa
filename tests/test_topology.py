import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from consensus_mj.model.topology import Graph, Schedule, laplacian, random_spanning_graph, unreachable_agents


@st.composite
def weighted_digraphs(draw):
    n = draw(st.integers(1, 12))
    mask = draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))
    weights = draw(st.lists(st.floats(0.01, 10.0), min_size=n * n, max_size=n * n))
    A = np.array(mask, dtype=float).reshape(n, n) * np.array(weights).reshape(n, n)
    np.fill_diagonal(A, 0.0)
    return A


@given(weighted_digraphs())
@settings(max_examples=60, deadline=None)
def test_laplacian_rows_sum_to_zero(A):
    L = laplacian(A).toarray()
    np.testing.assert_allclose(L.sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.diag(L), A.sum(axis=1), rtol=1e-12)
    off = L - np.diag(np.diag(L))
    np.testing.assert_array_equal(off, -A)


def test_pinning_adds_to_the_diagonal_only():
    g = Graph(4, np.array([0, 1]), np.array([1, 2]), np.array([1.0, 2.0]), np.array([0.0, 0.0, 3.0, 0.0]))
    difference = (g.pinned_laplacian - g.laplacian).toarray()
    np.testing.assert_array_equal(difference, np.diag([0.0, 0.0, 3.0, 0.0]))


def test_reachability_follows_information_flow():
    # Agent 1 reads agent 2 (a_12 > 0); only agent 2 is pinned: leader -> 2 -> 1.
    A = np.zeros((3, 3))
    A[0, 1] = 1.0
    assert unreachable_agents(A, np.array([0.0, 1.0, 0.0])).tolist() == [2]
    # Reversing the edge cuts agent 1 off as well.
    assert unreachable_agents(A.T, np.array([0.0, 1.0, 0.0])).tolist() == [0, 2]
    A[2, 0] = 1.0
    assert unreachable_agents(A, np.array([0.0, 1.0, 0.0])).size == 0


def test_unreachable_means_singular_pinned_laplacian():
    # Lemma 2: all eigenvalues of L + B in the open RHP iff all agents reachable.
    A = np.zeros((3, 3))
    A[0, 1] = 1.0
    g = Graph(3, np.array([0]), np.array([1]), np.array([1.0]), np.array([0.0, 1.0, 0.0]))
    assert g.unreachable().tolist() == [2]
    assert np.min(np.abs(np.linalg.eigvals(g.pinned_laplacian.toarray()))) < 1e-12


@pytest.mark.parametrize("n", [2, 10, 300])
def test_random_spanning_graph_reaches_everyone(n):
    rng = np.random.default_rng(7)
    g = random_spanning_graph(n, rng, extra_edges=2 * n, root=n // 2)
    assert g.unreachable().size == 0
    assert np.all(g.receivers != g.senders)
    assert len(set(zip(g.receivers.tolist(), g.senders.tolist()))) == len(g.receivers)
    assert g.pinning[n // 2] == 1.0 and np.count_nonzero(g.pinning) == 1


def test_random_spanning_graph_is_seeded():
    a = random_spanning_graph(50, np.random.default_rng(3), extra_edges=60)
    b = random_spanning_graph(50, np.random.default_rng(3), extra_edges=60)
    np.testing.assert_array_equal(a.receivers, b.receivers)
    np.testing.assert_array_equal(a.senders, b.senders)


def test_periodic_schedule_switches_on_samples():
    schedule = Schedule.cycle(4, period=5.0, duration=60.0)
    modes = schedule.modes_at_samples(6001, 0.01)
    assert modes[0] == 0 and modes[499] == 0 and modes[500] == 1
    assert modes[1999] == 3 and modes[2000] == 0
    assert np.count_nonzero(np.diff(modes)) == 12


def test_explicit_switch_takes_effect_at_next_sample():
    schedule = Schedule(switch_times=np.array([0.015, 0.03]), sequence=np.array([0, 2, 1]))
    assert schedule.modes_at_samples(5, 0.01).tolist() == [0, 0, 2, 1, 1]
