"""Design core against closed forms and independent algorithms (no rclpy)."""

from datasets import noisy_jacobian_cloud
from dc_designer.core import hull
from dc_designer.core.certificate import certify, spectral_radii
from dc_designer.core.design import (design_from_vertices, design_on_models, hull_of_models,
                                     hull_selection_of_models, model_points, model_vertices)
from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.core.moments import data_statistics, jeffreys_divergence
from dc_designer.core.sdp.spec import dc_regulariser_value
from dc_plant.model.models import make_model
import numpy as np
import pytest
import scipy.linalg


def riccati_gain(A, B, Q, R):
    """Return the discrete LQR gain in our convention u = K x."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def paper_protocol_data(rng, n=500):
    """Return the paper's grid: x ~ N(0, .5 I), u ~ N(0, .5), independent."""
    return rng.normal(size=(n, 2)) * np.sqrt(0.5), rng.normal(size=(n, 1)) * np.sqrt(0.5)


def small_region_data(seed=9, scale=0.096, n=500):
    """
    Return a data cloud near the origin where the paper example's strict SDPs are feasible.

    Feasibility is asserted by the tests that use it.
    """
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * scale, rng.normal(size=(n, 1)) * scale


def test_statistics_normalisation_and_blocks():
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(7, 2)), rng.normal(size=(7, 1))
    stats = data_statistics(X, U)
    Z = np.hstack([X, U])
    np.testing.assert_allclose(stats.Gamma, Z.T @ Z / 8)
    np.testing.assert_allclose(stats.Sigma, X.T @ X / 8)
    np.testing.assert_allclose(stats.H, X.T @ U / 8)
    np.testing.assert_allclose(stats.M, U.T @ U / 8)
    np.testing.assert_allclose(data_statistics(X, U, 'n').Gamma, Z.T @ Z / 7)
    with pytest.raises(ValueError, match='normalisation'):
        data_statistics(X, U, 'mean')


def test_jeffreys_divergence_zero_at_equality_and_positive_otherwise():
    G = np.array([[2.0, 0.3], [0.3, 1.0]])
    assert abs(jeffreys_divergence(G, G)) < 1e-12
    assert jeffreys_divergence(G, 2 * G) > 0
    # closed form for scalars: 1/2 (a/b + b/a) - 1
    assert jeffreys_divergence(np.array([[1.0]]), np.array([[4.0]])) == pytest.approx(
        0.5 * (4 + 0.25) - 1)


@pytest.mark.parametrize('backend', ['clarabel', 'cvxpy'])
@pytest.mark.parametrize('seed', range(4))
def test_single_vertex_robust_lqr_equals_riccati(seed, backend):
    rng = np.random.default_rng(seed)
    n_x, n_u = 3, 2
    A = rng.normal(size=(n_x, n_x)) * 0.6
    B = rng.normal(size=(n_x, n_u))
    Q = np.diag(rng.uniform(0.5, 2, n_x))
    R = np.diag(rng.uniform(0.5, 2, n_u))
    V = 0.05 * np.eye(n_u)
    W = 0.1 * np.eye(n_x)
    stats = data_statistics(rng.normal(size=(50, n_x)), rng.normal(size=(50, n_u)))
    config = DesignConfig(formulation='robust', backend=backend)
    result = design_from_vertices(A[None], B[None], stats, (Q, R, V, W), config)
    assert result.status == 'optimal' and result.has_gain
    np.testing.assert_allclose(result.K, riccati_gain(A, B, Q, R), atol=1e-4)


def test_lqr_formulation_uses_origin_jacobian_of_paper_example():
    model = make_model('paper_example')
    X, U = paper_protocol_data(np.random.default_rng(1))
    result = design_from_data(X, U, model, DesignConfig(formulation='lqr'))
    A0 = np.array([[0.98, 0.1], [0.0, 0.95]])
    B0 = np.array([[0.0], [0.1]])
    assert result.has_gain and result.n_vertices == 1
    np.testing.assert_allclose(result.K, riccati_gain(A0, B0, model.Q, model.R), atol=1e-4)


@pytest.mark.parametrize('backend', ['clarabel', 'cvxpy'])
def test_dc_with_gamma_zero_equals_robust(backend):
    model = make_model('paper_example')
    X, U = small_region_data()
    robust = design_from_data(X, U, model, DesignConfig(formulation='robust', backend=backend))
    dc = design_from_data(X, U, model, DesignConfig(formulation='dc', gamma=0.0,
                                                    backend=backend))
    assert robust.has_gain and dc.has_gain
    assert robust.n_vertices == dc.n_vertices > 10
    np.testing.assert_allclose(dc.K, robust.K, atol=1e-4)


def uncertain_linear_example(seed=0, n_vertices=8, spread=0.05):
    """Return a hull of perturbed linear models and data recorded under a cautious gain."""
    rng = np.random.default_rng(seed)
    A0 = np.array([[0.9, 0.2], [0.0, 0.8]])
    B0 = np.array([[0.0], [1.0]])
    A = A0 + spread * rng.uniform(-1, 1, (n_vertices, 2, 2))
    B = B0 + spread * rng.uniform(-1, 1, (n_vertices, 2, 1))
    K0 = np.array([[-0.1, -0.1]])
    X = rng.normal(size=(400, 2)) * np.sqrt([0.05, 0.02])
    U = X @ K0.T + rng.normal(size=(400, 1)) * np.sqrt(0.05)
    weights = (np.eye(2), np.eye(1), 0.05 * np.eye(1), 0.01 * np.eye(2))
    return A, B, data_statistics(X, U), weights


def test_regulariser_non_increasing_in_gamma_and_divergence_drops():
    A, B, stats, weights = uncertain_linear_example()
    V = weights[2]
    values, divergences = [], {}
    for gamma in (0.0, 1.0, 10.0, 100.0):
        result = design_from_vertices(A, B, stats, weights,
                                      DesignConfig(formulation='dc', gamma=gamma))
        assert result.has_gain, result.reason
        if gamma > 0:
            values.append(dc_regulariser_value(result.Sigma, result.K @ result.Sigma, stats, V))
        divergences[gamma] = result.divergence
    # Stated tolerance for solver accuracy: 1e-6 relative.
    for lower, higher in zip(values, values[1:]):
        assert higher <= lower * (1 + 1e-6), values
    assert divergences[10.0] < divergences[0.0] - 0.1, divergences


def test_the_sdp_minimises_the_surrogate_and_the_exact_divergence_is_reported_beside_it():
    # F = 2 J + 2 (n_x + n_u) = surrogate + tr(V^-1 (K - T)(Sigma_data - Sigma)(K - T)')
    #     + tr(V^-1 (M - H' Sigma_data^-1 H)), T = H' Sigma_data^-1 (docs/numerics.md §4):
    # the exact divergence and the surrogate differ by a term that depends on the design.
    A, B, stats, weights = uncertain_linear_example()
    V = weights[2]
    result = design_from_vertices(A, B, stats, weights, DesignConfig(formulation='dc',
                                                                     gamma=10.0))
    assert result.has_gain
    K, Sigma = result.K, result.Sigma
    T = stats.H.T @ np.linalg.inv(stats.Sigma)
    middle = np.trace(np.linalg.solve(V, (K - T) @ (stats.Sigma - Sigma) @ (K - T).T))
    constant = np.trace(np.linalg.solve(V, stats.M - stats.H.T @ np.linalg.solve(
        stats.Sigma, stats.H)))
    F = 2 * result.divergence + 2 * 3
    assert F == pytest.approx(result.dc_regulariser + middle + constant, rel=1e-6)
    assert abs(middle) > 1e-6, 'the surrogate differs from the divergence here'
    payload = result.to_json_dict()
    assert payload['dc_regulariser'] == pytest.approx(result.dc_regulariser)
    robust = design_from_vertices(A, B, stats, weights, DesignConfig(formulation='robust'))
    assert robust.dc_regulariser is None and robust.divergence is not None


def test_paper_example_dc_divergence_not_above_robust():
    model = make_model('paper_example')
    X, U = small_region_data()
    robust = design_from_data(X, U, model, DesignConfig(formulation='dc', gamma=0.0))
    dc = design_from_data(X, U, model, DesignConfig(formulation='dc', gamma=10.0))
    assert dc.divergence <= robust.divergence * (1 + 1e-6)


def test_certified_gains_are_schur_at_every_vertex_and_perturbed_gain_fails():
    model = make_model('paper_example')
    X, U = small_region_data()
    A_all, B_all = model_vertices(model, X, U, 'robust')
    index = hull_of_models(A_all, B_all)
    A, B = A_all[index], B_all[index]
    for formulation in ('robust', 'dc'):
        result = design_from_data(X, U, model, DesignConfig(formulation=formulation))
        assert result.certified and result.full_hull_certified
        assert np.all(spectral_radii(result.K, A, B) < 1)
        # every recorded point's Jacobian lies in the hull: stable there too
        assert np.all(spectral_radii(result.K, A_all, B_all) < 1)
        Q, R, V, W = DesignConfig().weights(model)
        # push the gain along a direction until some vertex goes unstable
        direction = np.array([[1.0, 1.0]])
        scale = 0.0
        while np.max(spectral_radii(result.K + scale * direction, A, B)) < 1:
            scale += 0.5
            assert scale < 1e3
        failed = certify(result.K + scale * direction, result.Sigma, A, B, V, W)
        assert not failed.certified
        assert 'Lyapunov decrease' in failed.reason and 'model' in failed.reason


def test_paper_protocol_strict_designs_are_infeasible_with_no_gain():
    model = make_model('paper_example')
    X, U = paper_protocol_data(np.random.default_rng(2024))
    B = model.jacobians(X, U)[1]
    assert 0.2 < np.mean(B[:, 1, 0] < 0) < 0.4
    for formulation in ('robust', 'dc'):
        result = design_from_data(X, U, model, DesignConfig(formulation=formulation))
        assert result.status == 'infeasible'
        assert result.K is None and not result.has_gain and not result.certified
        assert 'infeasible' in result.reason
        assert result.to_json_dict()['K'] is None


def test_linear_model_has_one_vertex_and_robust_equals_riccati():
    A = np.array([[1.1, 0.2], [0.0, 0.9]])
    B = np.array([[0.0], [1.0]])
    model = make_model('linear', A=A.ravel(), B=B.ravel(), W=0.05 * np.eye(2))
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(100, 2)), rng.normal(size=(100, 1))
    for formulation in ('lqr', 'robust'):
        result = design_from_data(X, U, model, DesignConfig(formulation=formulation))
        assert result.n_vertices == 1 and result.has_gain
        np.testing.assert_allclose(result.K, riccati_gain(A, B, model.Q, model.R), atol=1e-4)


def test_published_variant_uses_w_zero_and_division_by_n():
    model = make_model('paper_example')
    config = DesignConfig(variant='published')
    assert np.all(config.weights(model)[3] == 0)
    assert config.resolved_normalisation == 'n'
    X, U = small_region_data()
    result = design_from_data(X, U, model, config)
    # Strictly feasible data: the design with W = 0 is optimal and certified on the hull.
    assert result.status == 'optimal' and result.has_gain and result.full_hull_certified
    np.testing.assert_allclose(result.Gamma_data, np.hstack([X, U]).T @ np.hstack([X, U])
                               / X.shape[0])


@pytest.mark.parametrize('field, value, message', [
    ('Q', [1.0, 2.0, 3.0, 1.0], 'Q: expected a symmetric'),
    ('Q', [-1.0, 0.0, 0.0, 1.0], 'Q: expected a positive semidefinite'),
    ('R', [0.0], 'R: expected a positive definite'),
    ('V', [1.0, 2.0], 'V: expected shape'),
    ('W', [float('nan'), 0, 0, 1], 'W: expected finite'),
])
def test_bad_weights_are_bad_input_naming_the_argument(field, value, message):
    model = make_model('paper_example')
    X, U = small_region_data()
    result = design_from_data(X, U, model, DesignConfig(**{field: value}))
    assert result.status == 'bad_input' and result.K is None
    assert message in result.reason


def test_bad_data_and_config_are_refused_with_reasons():
    model = make_model('paper_example')
    X, U = small_region_data()
    X_bad = X.copy()
    X_bad[3, 1] = np.nan
    result = design_from_data(X_bad, U, model, DesignConfig())
    assert result.status == 'bad_input' and 'X: expected finite values but row 3' in \
        result.reason
    result = design_from_data(X[:, :1], U, model, DesignConfig())
    assert result.status == 'bad_input' and 'columns' in result.reason
    result = design_from_data(X[:5], U[:5], model, DesignConfig(min_samples=20))
    assert result.status == 'bad_input' and 'at least 20 samples' in result.reason
    result = design_from_data(X, U[:10], model, DesignConfig())
    assert result.status == 'bad_input' and 'same number of rows' in result.reason
    for kwargs, message in (({'formulation': 'h2'}, 'formulation'),
                            ({'gamma': -1}, 'gamma'), ({'variant': 'x'}, 'variant'),
                            ({'relax': 'magic'}, 'relax')):
        with pytest.raises(ValueError, match=message):
            DesignConfig(**kwargs)


def test_result_json_carries_provenance():
    model = make_model('paper_example')
    X, U = small_region_data()
    payload = design_from_data(X, U, model, DesignConfig()).to_json_dict()
    for key in ('status', 'certified', 'certified_scope', 'full_hull_certified', 'K',
                'objective', 'n_samples', 'n_vertices', 'solve_time_s', 'total_time_s',
                'divergence', 'reason', 'solver', 'timings'):
        assert key in payload
    assert payload['status'] == 'optimal' and payload['n_samples'] == 500
    assert payload['solver']['solver'] == 'CLARABEL' and payload['solver']['iterations'] > 0
    assert payload['certified_scope'].startswith('full hull')
    # The scope object: the hull of every recorded point's model, all its vertices.
    assert payload['scope'] == {'kind': 'full_hull', 'points': 500, 'of_points': 500,
                                'vertices': payload['n_vertices']}


def high_dimensional_models(seed=3, n_models=400, spread=0.04):
    """Return models perturbed in every entry of ``[A B]`` (rank 12) and data moments."""
    rng = np.random.default_rng(seed)
    A0 = np.array([[0.9, 0.2, 0.0], [0.0, 0.8, 0.1], [0.1, 0.0, 0.7]])
    B0 = np.array([[0.0], [0.5], [1.0]])
    A = A0 + spread * rng.uniform(-1, 1, (n_models, 3, 3))
    B = B0 + spread * rng.uniform(-1, 1, (n_models, 3, 1))
    X = rng.normal(size=(400, 3)) * 0.3
    U = rng.normal(size=(400, 1)) * 0.3
    weights = (np.eye(3), np.eye(1), 0.05 * np.eye(1), 0.01 * np.eye(3))
    return A, B, data_statistics(X, U), weights


@pytest.mark.parametrize('formulation, gamma', [('robust', 0.0), ('dc', 10.0)])
def test_constraint_generation_gives_the_design_on_every_model(formulation, gamma):
    """
    Constraint generation gives the design on a hull too high-dimensional to enumerate.

    From the support points, it equals the SDP with the LMI at every model (a superset of
    the vertices), and is certified at every model.
    """
    A, B, stats, weights = high_dimensional_models()
    config = DesignConfig(formulation=formulation, gamma=gamma)
    indices, exact = hull_selection_of_models(A, B)
    assert not exact
    generated = design_on_models(A, B, indices, exact, stats, weights, config)
    every = design_from_vertices(A, B, stats, weights, config)
    assert every.has_gain, every.reason
    assert generated.has_gain and generated.certified, generated.reason
    record = generated.solver.constraint_generation
    assert record.converged and record.of_points == len(A)
    assert record.rounds >= 2 and record.final_points > record.initial_points
    assert generated.n_vertices == record.final_points < len(A)
    np.testing.assert_allclose(generated.K, every.K, atol=1e-4)
    assert generated.objective == pytest.approx(every.objective, rel=1e-5)
    assert np.all(certify(generated.K, generated.Sigma, A, B, weights[2], weights[3]).passed)


def noisy_four_state_models(n_models=80):
    """
    Return 4-state, 1-input models with the pendulum's spectrum (``datasets``), and moments.

    Five directions of signal, three of finite-difference noise around a nominal plant
    with an unstable mode (1.02).
    """
    A0 = np.array([[0.9, 0.2, 0.0, 0.0], [0.0, 0.8, 0.1, 0.0], [0.1, 0.0, 0.7, 0.1],
                   [0.0, 0.0, 0.1, 1.02]])
    B0 = np.array([[0.0], [0.5], [1.0], [0.3]])
    points = noisy_jacobian_cloud(n_models, nominal=np.concatenate([A0.ravel(), B0.ravel()]))
    A, B = points[:, :16].reshape(-1, 4, 4), points[:, 16:].reshape(-1, 4, 1)
    rng = np.random.default_rng(0)
    stats = data_statistics(rng.normal(size=(200, 4)) * 0.3, rng.normal(size=(200, 1)) * 0.3)
    weights = (np.eye(4), np.eye(1), 0.05 * np.eye(1), 0.01 * np.eye(4))
    return A, B, stats, weights


def vertex_lmi_minimum(K, Sigma, A, B, V, W):
    """
    Return ``lambda_min`` of the vertex LMI at each model over ``||Sigma||``, from its blocks.

    The SDP's own form (``docs/numerics.md`` §3) with ``L = K Sigma``, independent of the
    certificate's code: ``[[Sigma - W, A Sigma + B L, B V^1/2], [., Sigma, 0], [., 0, I]]``.
    """
    L = K @ Sigma
    root = scipy.linalg.sqrtm(V).real
    n, m = Sigma.shape[0], V.shape[0]
    minima = []
    for Ai, Bi in zip(A, B):
        top = np.hstack([Sigma - W, Ai @ Sigma + Bi @ L, Bi @ root])
        middle = np.hstack([(Ai @ Sigma + Bi @ L).T, Sigma, np.zeros((n, m))])
        bottom = np.hstack([(Bi @ root).T, np.zeros((m, n)), np.eye(m)])
        block = np.vstack([top, middle, bottom])
        minima.append(np.linalg.eigvalsh(0.5 * (block + block.T))[0])
    return np.array(minima) / np.linalg.norm(Sigma, 2)


@pytest.mark.parametrize('formulation, gamma', [('robust', 0.0), ('dc', 10.0)])
def test_a_noisy_jacobian_cloud_holds_at_every_recorded_model(formulation, gamma):
    """
    Noise directions dropped: the selection is incomplete, the design checks every model.

    The gain and ``Sigma`` satisfy the vertex LMI (checked here from its blocks) and the
    closed loop is Schur at every recorded model, not only at the candidates.
    """
    A, B, stats, weights = noisy_four_state_models()
    selection = hull.select_hull(model_points(A, B))
    assert (selection.rank, selection.exact_rank, selection.complete) == (5, 8, False)
    indices, exact = hull_selection_of_models(A, B)
    np.testing.assert_array_equal(indices, selection.indices)
    assert not exact and len(indices) < len(A)
    config = DesignConfig(formulation=formulation, gamma=gamma)
    result = design_on_models(A, B, indices, exact, stats, weights, config)
    assert result.certified, result.reason
    record = result.solver.constraint_generation
    assert record.converged and record.of_points == len(A)
    V, W = weights[2], weights[3]
    assert np.all(vertex_lmi_minimum(result.K, result.Sigma, A, B, V, W) >= -config.cert_tol)
    assert np.all(spectral_radii(result.K, A, B) < 1.0)


def test_directions_dropped_beyond_the_noise_are_completed_by_constraint_generation():
    """
    A noise rule far too coarse (a rank of 1 for a signal of 5) loses models on purpose.

    The design on the candidates alone fails the vertex LMI at recorded models it never
    saw; constraint generation adds models until every recorded one passes.
    """
    A, B, stats, weights = noisy_four_state_models()
    selection = hull.select_hull(model_points(A, B), noise_rel_tol=0.2)
    assert (selection.rank, selection.complete, len(selection.indices)) == (1, False, 2)
    V, W = weights[2], weights[3]
    config = DesignConfig(formulation='robust')
    alone = design_from_vertices(A[selection.indices], B[selection.indices], stats, weights,
                                 config)
    assert alone.has_gain
    missed = vertex_lmi_minimum(alone.K, alone.Sigma, A, B, V, W) < -config.cert_tol
    assert np.any(missed)
    result = design_on_models(A, B, selection.indices, selection.complete, stats, weights,
                              config)
    assert result.certified, result.reason
    record = result.solver.constraint_generation
    assert record.rounds >= 2 and record.final_points > record.initial_points
    assert np.all(vertex_lmi_minimum(result.K, result.Sigma, A, B, V, W) >= -config.cert_tol)


def test_constraint_generation_reports_an_infeasible_subset_as_infeasible():
    """Models no gain stabilises together: the first subset is already infeasible."""
    A, B, stats, weights = high_dimensional_models(spread=2.0)
    indices, exact = hull_selection_of_models(A, B)
    result = design_on_models(A, B, indices, exact, stats, weights,
                              DesignConfig(formulation='robust'))
    assert result.status == 'infeasible' and result.K is None
    assert result.solver.constraint_generation.rounds == 1
    assert design_from_vertices(A, B, stats, weights,
                                DesignConfig(formulation='robust')).status == 'infeasible'
