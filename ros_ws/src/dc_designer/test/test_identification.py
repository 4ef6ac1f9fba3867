"""Models learned from transitions (``dc_designer.core.identification``)."""

from dc_designer.core.identification import (bootstrap_jacobians,
                                             certainty_equivalence_gain, fit_transitions,
                                             LearnedModel, monomial_exponents,
                                             PolynomialLibrary, select_degree)
from dc_plant.model.models import make_model
import numpy as np
import pytest
import scipy.linalg


def polynomial_system(X, U):
    """Return the successors of a degree-2 system: the paper example with x1 for tanh x1."""
    x1, x2, u = X[:, 0], X[:, 1], U[:, 0]
    return np.stack([0.98 * x1 + 0.1 * x2 + 0.25 * x2 ** 2,
                     0.95 * x2 + (0.1 + 0.25 * x1) * u], axis=1)


def grid(n=500, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * np.sqrt(0.5), rng.normal(size=(n, 1)) * np.sqrt(0.5)


def test_the_library_has_every_monomial_once():
    exponents = monomial_exponents(3, 2)
    assert exponents.shape == (10, 3)  # 1 + 3 + 6
    assert np.array_equal(exponents[0], [0, 0, 0])
    assert len({tuple(row) for row in exponents}) == 10
    assert exponents.sum(axis=1).max() == 2
    with pytest.raises(ValueError, match='degree: expected an integer >= 0'):
        monomial_exponents(2, -1)


def test_feature_gradients_match_finite_differences():
    library = PolynomialLibrary.of(2, 1, 3)
    Z = np.random.default_rng(1).normal(size=(7, 3))
    step = 1e-6
    for k in range(3):
        shift = np.zeros(3)
        shift[k] = step
        numeric = (library.features(Z + shift) - library.features(Z - shift)) / (2 * step)
        np.testing.assert_allclose(library.gradients(Z)[:, :, k], numeric, atol=1e-8)


def test_a_polynomial_system_is_recovered_exactly_without_noise():
    X, U = grid()
    model = fit_transitions(X, U, polynomial_system(X, U), degree=2)
    X_test, U_test = grid(50, seed=3)
    np.testing.assert_allclose(model.predict(X_test, U_test),
                               polynomial_system(X_test, U_test), atol=1e-10)
    A, B = model.jacobians(X_test, U_test)
    x1, x2, u = X_test[:, 0], X_test[:, 1], U_test[:, 0]
    np.testing.assert_allclose(A[:, 0, 1], 0.1 + 0.5 * x2, atol=1e-10)
    np.testing.assert_allclose(A[:, 1, 0], 0.25 * u, atol=1e-10)
    np.testing.assert_allclose(B[:, 1, 0], 0.1 + 0.25 * x1, atol=1e-10)
    assert np.max(np.abs(model.residual_covariance)) < 1e-18


def test_jacobians_of_a_noisy_fit_match_finite_differences_of_its_prediction():
    paper = make_model('paper_example')
    X, U = grid()
    noise = np.random.default_rng(2).multivariate_normal(np.zeros(2), paper.W, len(X))
    model = fit_transitions(X, U, paper.drift(X, U) + noise, degree=3)
    A, B = model.jacobians(X[:5], U[:5])
    step = 1e-6
    for k in range(2):
        shift = np.zeros(2)
        shift[k] = step
        numeric = (model.predict(X[:5] + shift, U[:5])
                   - model.predict(X[:5] - shift, U[:5])) / (2 * step)
        np.testing.assert_allclose(A[:, :, k], numeric, atol=1e-7)
    numeric = (model.predict(X[:5], U[:5] + step) - model.predict(X[:5], U[:5] - step)) \
        / (2 * step)
    np.testing.assert_allclose(B[:, :, 0], numeric, atol=1e-7)


def test_the_paper_grid_with_one_noisy_step_each_gives_close_jacobians():
    # The measured starting point of the learned-designer issue: degree 2 on the 500-point
    # grid, one noisy step each, Jacobian entries within a median of about 0.04.
    paper = make_model('paper_example')
    X, U = grid()
    noise = np.random.default_rng(4).multivariate_normal(np.zeros(2), paper.W, len(X))
    X_next = paper.drift(X, U) + noise
    model = fit_transitions(X, U, X_next, degree=2)
    A_fit, B_fit = model.jacobians(X, U)
    A, B = paper.jacobians(X, U)
    errors = np.concatenate([np.abs(A_fit - A).reshape(len(X), -1),
                             np.abs(B_fit - B).reshape(len(X), -1)], axis=1)
    assert np.median(errors) < 0.08, np.median(errors)
    # The residual covariance estimates W.
    np.testing.assert_allclose(np.diag(model.residual_covariance), np.diag(paper.W), rtol=0.3)


def test_cross_validation_chooses_the_degree_of_the_system():
    X, U = grid()
    rng = np.random.default_rng(5)
    noisy = polynomial_system(X, U) + 0.05 * rng.normal(size=X.shape)
    degree, errors = select_degree(X, U, noisy, degrees=(1, 2, 3))
    assert degree == 2 and set(errors) == {1, 2, 3}
    linear = X @ np.array([[0.9, 0.1], [0.0, 0.8]]).T + U @ np.array([[0.0, 0.5]]) \
        + 0.05 * rng.normal(size=X.shape)
    assert select_degree(X, U, linear, degrees=(1, 2, 3))[0] == 1


def test_bootstrap_refits_spread_around_the_fit():
    X, U = grid()
    rng = np.random.default_rng(6)
    noisy = polynomial_system(X, U) + 0.05 * rng.normal(size=X.shape)
    A, B = bootstrap_jacobians(X, U, noisy, 2, X[:10], U[:10], refits=8, seed=1)
    assert A.shape == (80, 2, 2) and B.shape == (80, 2, 1)
    spread = np.std(A.reshape(8, 10, 2, 2), axis=0)
    assert 0 < np.max(spread) < 0.1


@pytest.mark.parametrize('change, words', [
    ('few', 'at least 5 transitions are needed but found 4'),
    ('constant_u', 'features have rank'),
    ('nan', 'X_next: expected finite values; 1 rows are not'),
    ('shape', 'X, U, X_next: expected shapes'),
])
def test_bad_transitions_are_refused_saying_why(change, words):
    X, U = grid(50)
    X_next = polynomial_system(X, U)
    if change == 'few':
        X, U, X_next = X[:4], U[:4], X_next[:4]
    elif change == 'constant_u':
        U = np.zeros_like(U)
    elif change == 'nan':
        X_next[3, 0] = np.nan
    else:
        X_next = X_next[:, :1]
    with pytest.raises(ValueError) as raised:
        fit_transitions(X, U, X_next, degree=1 if change == 'few' else 2)
    assert words in str(raised.value)


def test_the_learned_model_is_a_plant_model_with_the_residual_noise():
    X, U = grid()
    rng = np.random.default_rng(7)
    noisy = polynomial_system(X, U) + 0.05 * rng.normal(size=X.shape)
    fitted = fit_transitions(X, U, noisy, degree=2)
    model = LearnedModel([fitted], Q=np.eye(2), R=[1.0], V=[0.05])
    assert (model.n_x, model.n_u) == (2, 1)
    np.testing.assert_allclose(model.W, fitted.residual_covariance)
    np.testing.assert_allclose(np.diag(model.W), [0.0025, 0.0025], rtol=0.25)
    cube = X[:6].reshape(2, 3, 2), U[:6].reshape(2, 3, 1)
    assert model.drift(*cube).shape == (2, 3, 2)
    A, B = model.jacobians(*cube)
    assert A.shape == (2, 3, 2, 2) and B.shape == (2, 3, 2, 1)
    np.testing.assert_allclose(model.step(X[0], U[0]), fitted.predict(X[:1], U[:1])[0])


def test_the_fit_is_extended_by_its_tangent_beyond_the_box_of_the_data():
    X, U = grid()
    fitted = fit_transitions(X, U, polynomial_system(X, U), degree=2)
    inside_X, inside_U = X[:20], U[:20]
    np.testing.assert_allclose(fitted.extended_predict(inside_X, inside_U),
                               fitted.predict(inside_X, inside_U), atol=1e-12)
    edge = np.array([[0.0, fitted.z_high[1]]])
    far = edge + [[0.0, 3.0]]
    u = np.zeros((1, 1))
    A_edge, B_edge = fitted.jacobians(edge, u)
    # Linear growth at the boundary's rate, not the quadratic growth of the polynomial.
    expected = fitted.predict(edge, u) + (far - edge) @ A_edge[0].T
    np.testing.assert_allclose(fitted.extended_predict(far, u), expected, atol=1e-12)
    A_far, B_far = fitted.boundary_jacobians(far, u)
    np.testing.assert_allclose(A_far, A_edge, atol=1e-12)
    assert fitted.predict(far, u)[0, 0] > fitted.extended_predict(far, u)[0, 0] + 1.0


def test_rollouts_of_a_learned_model_spread_over_its_members():
    X, U = grid()
    rng = np.random.default_rng(9)
    fits = [fit_transitions(X, U, polynomial_system(X, U) + 0.1 * rng.normal(size=X.shape),
                            degree=2) for _ in range(3)]
    model = LearnedModel(fits, Q=np.eye(2), R=[1.0], V=[0.05])
    batch_X, batch_U = X[:7], U[:7]
    out = model.drift(batch_X, batch_U)
    for row in range(7):
        member = fits[row % 3]
        np.testing.assert_allclose(out[row], member.predict(batch_X[row:row + 1],
                                                            batch_U[row:row + 1])[0])
    A, B = model.candidate_models(X[:4], U[:4])
    assert A.shape == (12, 2, 2) and B.shape == (12, 2, 1)
    np.testing.assert_allclose(A[4:8], fits[1].jacobians(X[:4], U[:4])[0])


def test_certainty_equivalence_recovers_the_riccati_gain_of_a_linear_plant():
    A = np.array([[1.02, 0.1], [0.0, 0.95]])
    B = np.array([[0.0], [0.5]])
    Q, R = np.eye(2), np.eye(1)
    rng = np.random.default_rng(8)
    X = rng.normal(size=(4000, 2))
    U = rng.normal(size=(4000, 1))
    X_next = X @ A.T + U @ B.T + 0.01 * rng.normal(size=X.shape)
    K, A_fit, B_fit = certainty_equivalence_gain(X, U, X_next, Q, R)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_true = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    # 4000 transitions with noise 0.01: the fitted entries within 1e-3, the gain within 1e-2.
    np.testing.assert_allclose(A_fit, A, atol=1e-3)
    np.testing.assert_allclose(K, K_true, atol=1e-2)


def test_the_normal_equations_agree_with_the_svd_and_defer_to_it_when_ill_conditioned():
    from dc_designer.core.identification import _fit_features, _weighted_fit, least_squares
    rng = np.random.default_rng(12)
    library = PolynomialLibrary.of(2, 1, 3)
    Z = rng.normal(size=(800, 3))
    Phi = library.features(Z)
    Y = rng.normal(size=(800, 2))
    Theta, rank = least_squares(Phi, Y)
    reference = np.linalg.lstsq(Phi, Y, rcond=None)[0]
    assert rank == library.size
    np.testing.assert_allclose(Theta, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
    # A constant input makes the features rank deficient: the SVD's rank is reported.
    Z_flat = Z.copy()
    Z_flat[:, 2] = 0.5
    _, rank = least_squares(library.features(Z_flat), Y)
    assert rank < library.size
    # Weighted by bootstrap counts: the fit on the drawn rows.
    rows = rng.integers(0, 800, 800)
    counts = np.bincount(rows, minlength=800)
    weighted = _weighted_fit(library, Phi, Z, Y, counts)
    drawn = _fit_features(library, Phi[rows], Z[rows], Y[rows])
    np.testing.assert_allclose(weighted.coefficients, drawn.coefficients, atol=1e-12)
    np.testing.assert_allclose(weighted.residual_covariance, drawn.residual_covariance,
                               atol=1e-12)
    np.testing.assert_array_equal(weighted.z_low, drawn.z_low)
    assert weighted.n_transitions == drawn.n_transitions == 800
