import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from consensus_mj.model import analysis
from conftest import complex_hurwitz

W = np.array([[0.0, 2.0], [-2.0, 0.0]])
C = np.array([1.0, 0.0])
K = np.array([-3.0, 1.0])


def test_reconstructed_graphs_give_the_quoted_and_exact_bounds(paper_setup):
    for graph in paper_setup.graphs:
        eig = analysis.pinned_laplacian_eigenvalues(graph)
        np.testing.assert_allclose(
            np.sort_complex(eig), np.sort_complex([0.3044, 1.0, 2.3478 - 1.0289j, 2.3478 + 1.0289j]), atol=1e-4
        )
        assert analysis.paper_quoted_bound(eig) == pytest.approx(2.218, abs=5e-4)
        assert analysis.theorem4_bound(eig) == pytest.approx(14.574, abs=5e-4)


@given(a=st.floats(0.05, 20.0), b=st.floats(0.05, 20.0))
@settings(max_examples=200, deadline=None)
def test_theorem4_bound_is_sharp(a, b):
    lam = complex(a, b)
    bound = analysis.theorem4_bound(np.array([lam, lam.conjugate()]))
    assert bound == pytest.approx(a * abs(lam) ** 2 / b**2, rel=1e-12)
    # s^2 + lambda s + gamma lambda, eq. (16): Hurwitz just below, not just above.
    assert complex_hurwitz([1.0, lam, 0.99 * bound * lam])
    assert not complex_hurwitz([1.0, lam, 1.01 * bound * lam])


def test_sharpness_on_the_paper_graphs(paper_setup):
    eig = analysis.pinned_laplacian_eigenvalues(paper_setup.graphs[0])
    bound = analysis.theorem4_bound(eig)
    below = analysis.tracking_poles(eig, 0.999 * bound)
    above = analysis.tracking_poles(eig, 1.001 * bound)
    assert np.all(below.real < 0)
    assert np.max(above.real) > 0
    # The paper's form is conservative: at 2.22 < gamma < 14.57 still stable.
    assert np.all(analysis.tracking_poles(eig, 5.0).real < 0)


def test_real_eigenvalues_give_no_bound():
    assert analysis.theorem4_bound(np.array([1.0, 2.0 + 0j])) == np.inf


def test_theta_structure_matches_dense_matrix(paper_setup):
    graph = paper_setup.graphs[1]
    theta = analysis.theta_matrix(graph, 2.0, W, C, K)
    assert theta.shape == (2 * 4 + 2 * 4,) * 2
    dense = np.sort_complex(np.linalg.eigvals(theta))
    structured = np.sort_complex(
        analysis.theta_eigenvalues(analysis.pinned_laplacian_eigenvalues(graph), 2.0, W, C, K, 4)
    )
    np.testing.assert_allclose(dense, structured, atol=1e-8)
    assert analysis.spectral_abscissa(dense) == pytest.approx(-0.1522, abs=1e-4)


def test_observer_facts_of_the_paper():
    np.testing.assert_allclose(analysis.observer_poles(W, C, K), [-2.0, -1.0], atol=1e-12)
    sym = analysis.lemma7_symmetric_eigenvalues(W, C, K)
    np.testing.assert_allclose(sym, [-3.0811, 0.0811], atol=1e-4)
    report = analysis.observer_report(W, C, K)
    assert report["hurwitz"] and not report["lemma7_negative_definite"] and report["observable"]


def test_pole_placement_recovers_the_paper_gain():
    np.testing.assert_allclose(analysis.place_observer(W, C, np.array([-1.0, -2.0])), K, atol=1e-10)
    poles = np.array([-1.0 + 2.0j, -1.0 - 2.0j])
    K2 = analysis.place_observer(W, C, poles)
    np.testing.assert_allclose(np.sort_complex(analysis.observer_poles(W, C, K2)), np.sort_complex(poles), atol=1e-10)


def test_observability():
    assert analysis.is_observable(W, C)
    assert not analysis.is_observable(np.diag([1.0, 2.0]), np.array([1.0, 0.0]))
