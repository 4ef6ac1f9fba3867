"""Stage two of the paper's Remark (dc_designer.core.affine) against closed forms and rollouts."""

from dc_designer.core.acceptance import AcceptanceConfig
from dc_designer.core.affine import (check_offset_mode, design_offset, mean_model, stage_two,
                                     unscented_points)
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest
from scipy.linalg import solve_discrete_lyapunov
from scipy.optimize import minimize

A = np.array([[0.9, 0.2], [0.0, 0.8]])
B = np.array([[0.0], [1.0]])
K = np.array([[-0.4, -0.5]])
Q = np.diag([1.0, 0.5])
R = np.array([[1.0]])
V = np.array([[0.05]])
W = np.diag([0.02, 0.02])


def test_unscented_points_carry_the_mean_and_covariance():
    rng = np.random.default_rng(3)
    root = rng.standard_normal((3, 3))
    Gamma = root @ root.T + 0.1 * np.eye(3)
    mu = np.array([0.5, -1.0, 2.0])
    points = unscented_points(mu, Gamma)
    assert points.shape == (6, 3)
    np.testing.assert_allclose(points.mean(axis=0), mu, atol=1e-12)
    np.testing.assert_allclose((points - mu).T @ (points - mu) / len(points), Gamma, atol=1e-12)


def test_mean_model_is_exact_for_an_affine_drift_and_a_quadratic_mean():
    c = np.array([0.3, -0.1])
    Gamma = np.diag([0.5, 0.4, 0.2])
    mu = np.array([0.1, -0.2, 0.3])
    A_fit, B_fit, c_fit = mean_model(lambda X, U: X @ A.T + U @ B.T + c, mu, Gamma, 2)
    np.testing.assert_allclose(A_fit, A, atol=1e-12)
    np.testing.assert_allclose(B_fit, B, atol=1e-12)
    np.testing.assert_allclose(c_fit, c, atol=1e-12)
    # E[.25 x2^2] = .25 (Sigma_22 + mu_2^2): the mean the paper's plant's drift adds.
    paper = make_model('paper_example')
    A_p, B_p, c_p = mean_model(paper.drift, mu, Gamma, 2)
    mean_x1 = (A_p @ mu[:2] + B_p @ mu[2:] + c_p)[0]
    assert mean_x1 == pytest.approx(0.98 * mu[0] + 0.1 * mu[1]
                                    + 0.25 * (mu[1] ** 2 + Gamma[1, 1]), abs=1e-12)
    assert A_p[0, 1] == pytest.approx(0.1 + 0.5 * mu[1], abs=1e-12)


def _independent_offset(c, gamma, mu_data, Gamma_data):
    """Minimise the stage-two objective of an affine plant by a generic optimiser."""
    Sigma = solve_discrete_lyapunov(A + B @ K, B @ V @ B.T + W)
    Gamma = np.block([[Sigma, Sigma @ K.T], [K @ Sigma, K @ Sigma @ K.T + V]])
    M = np.linalg.inv(Gamma_data) + np.linalg.inv(Gamma)

    def objective(u_bar):
        x_bar = np.linalg.solve(np.eye(2) - A - B @ K, B @ u_bar + c)
        u_mean = K @ x_bar + u_bar
        mu = np.concatenate([x_bar, u_mean])
        gap = mu - mu_data
        return x_bar @ Q @ x_bar + u_mean @ R @ u_mean + gamma * gap @ M @ gap
    return minimize(objective, np.zeros(1), method='BFGS', options={'gtol': 1e-12}).x


@pytest.mark.parametrize('c, gamma, mu_data', [
    (np.array([0.3, -0.1]), 0.0, np.zeros(3)),
    (np.array([0.3, -0.1]), 5.0, np.zeros(3)),
    (np.array([0.0, 0.0]), 5.0, np.array([0.2, -0.1, 0.4])),
], ids=['drift-lq', 'drift-dc', 'data-mean-dc'])
def test_stage_two_matches_an_independent_minimiser_on_an_affine_plant(c, gamma, mu_data):
    Gamma_data = np.diag([0.5, 0.5, 0.5])
    u_bar, x_bar, rounds, _, objective, reason = stage_two(
        lambda X, U: X @ A.T + U @ B.T + c, K, np.eye(2), V, W, Q, R, gamma, mu_data,
        Gamma_data)
    assert reason is None and rounds > 1
    np.testing.assert_allclose(u_bar, _independent_offset(c, gamma, mu_data, Gamma_data),
                               atol=1e-6)
    np.testing.assert_allclose(x_bar, np.linalg.solve(np.eye(2) - A - B @ K, B @ u_bar + c),
                               atol=1e-8)


def test_no_drift_and_zero_mean_data_give_no_offset():
    u_bar, x_bar, *_ = stage_two(lambda X, U: X @ A.T + U @ B.T, K, np.eye(2), V, W, Q, R, 10.0,
                                 np.zeros(3), np.eye(3))
    np.testing.assert_allclose(u_bar, 0.0, atol=1e-12)
    np.testing.assert_allclose(x_bar, 0.0, atol=1e-12)


def test_unstable_mean_model_gives_no_fixed_point():
    u_bar, _, _, _, _, reason = stage_two(lambda X, U: 1.2 * X + U @ B.T, np.zeros((1, 2)),
                                          np.eye(2), V, W, Q, R, 0.0, np.zeros(3), np.eye(3))
    assert u_bar is None and 'not Schur stable' in reason


def test_simulated_affine_policy_settles_at_the_mean_the_closed_form_gives():
    model = make_model('linear', A=A, B=B, W=W)
    u_bar = np.array([0.3])
    run = simulate_closed_loop(model, K, 4000, np.random.default_rng(5), trials=50,
                               offset=u_bar)
    expected = np.linalg.solve(np.eye(2) - A - B @ K, B @ u_bar)
    np.testing.assert_allclose(run.X[:, 500:].mean(axis=(0, 1)), expected, atol=0.01)
    with pytest.raises(ValueError, match='offset: expected shape'):
        simulate_closed_loop(model, K, 3, np.random.default_rng(0), offset=[1.0, 2.0])


def test_paper_plant_offset_counters_the_drift_and_the_guard_judges_it():
    """
    The yardstick gain on the paper's plant: the noise drives ``x1`` up; ``u_bar < 0``.

    The guard keeps a step only when its own paired rollouts find it cheaper; the kept offset
    is then cheaper on independent noise too (the median over 400 fresh closed loops).
    """
    model = make_model('paper_example')
    K_yard = np.array([[-0.1026, -1.7815]])
    rng = np.random.default_rng(11)
    X = np.sqrt(0.5) * rng.standard_normal((500, 2))
    U = np.sqrt(0.5) * rng.standard_normal((500, 1))
    A0, B0 = model.jacobians(np.zeros(2), np.zeros(1))
    Sigma = solve_discrete_lyapunov(A0 + B0 @ K_yard, B0 @ model.V @ B0.T + model.W)
    config = AcceptanceConfig(rollouts=200, horizon=500, starts=1)
    design = design_offset(model, K_yard, Sigma, model.V, X, U, 10.0, np.zeros((1, 2)), config,
                           seed=4)
    assert design.candidate is not None and design.candidate[0] < 0.0
    assert design.x_bar[0] > 0.5  # the drift the mean model sees
    assert design.status == 'applied', design.to_json_dict()
    kept = [c for c in design.guard['candidates'] if c['passes']]
    assert kept and all(c['wins'] > 100 and c['diverged'] == 0 for c in kept)

    def median_cost(offset):
        run = simulate_closed_loop(model, K_yard, 500, np.random.default_rng(99), trials=400,
                                   offset=offset)
        assert run.stable.all()
        return np.median(run.cost)
    assert median_cost(design.u_bar) < median_cost(np.zeros(1))


def test_too_few_samples_and_bad_modes_are_refused():
    model = make_model('linear', A=A, B=B, W=W)
    design = design_offset(model, K, np.eye(2), V, np.zeros((2, 2)), np.zeros((2, 1)), 1.0,
                           np.zeros((1, 2)), AcceptanceConfig(rollouts=10, horizon=10), seed=0)
    assert design.status == 'bad_input' and 'at least 4 samples' in design.reason
    assert not design.applied and design.u_bar.tolist() == [0.0]
    with pytest.raises(ValueError, match='offset: expected one of'):
        check_offset_mode('three_stage')
