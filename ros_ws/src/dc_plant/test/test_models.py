"""Tests of dc_plant.model: the models and the closed-loop simulation."""

from dc_plant.model.models import LinearModel, make_model, PaperExample
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest


def central_differences(model, x, u, h=1e-6):
    """Return ``(A, B)`` of ``model.drift`` at ``(x, u)`` by central differences."""
    A = np.empty((model.n_x, model.n_x))
    B = np.empty((model.n_x, model.n_u))
    for j in range(model.n_x):
        e = np.zeros(model.n_x)
        e[j] = h
        A[:, j] = (model.drift(x + e, u) - model.drift(x - e, u)) / (2 * h)
    for j in range(model.n_u):
        e = np.zeros(model.n_u)
        e[j] = h
        B[:, j] = (model.drift(x, u + e) - model.drift(x, u - e)) / (2 * h)
    return A, B


@pytest.mark.parametrize('name, seed', [('paper_example', 1), ('paper_actuator', 3)])
def test_jacobians_match_finite_differences(name, seed):
    model = make_model(name)
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x = rng.uniform(-3.0, 3.0, model.n_x)
        u = rng.uniform(-3.0, 3.0, model.n_u)
        A, B = model.jacobians(x, u)
        A_fd, B_fd = central_differences(model, x, u)
        np.testing.assert_allclose(A, A_fd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(B, B_fd, rtol=0, atol=1e-6)


def test_paper_actuator_is_the_paper_plant_behind_two_unit_lags():
    model = make_model('paper_actuator')
    paper = make_model('paper_example')
    rng = np.random.default_rng(4)
    X, U = rng.normal(size=(50, 4)), rng.normal(size=(50, 1))
    # The first two states: the paper's plant with x3 as its input.
    np.testing.assert_allclose(model.drift(X, U)[:, :2], paper.drift(X[:, :2], X[:, 2:3]),
                               rtol=1e-15)
    # The lags have unit DC gain: a constant input u is x3 = x4 = u at rest.
    np.testing.assert_allclose(model.drift(np.array([0.0, 0.0, 0.7, 0.7]), np.array([0.7]))[2:],
                               [0.7, 0.7], rtol=1e-15)
    A, B = model.jacobians(X.reshape(5, 10, 4), U.reshape(5, 10, 1))
    assert A.shape == (5, 10, 4, 4) and B.shape == (5, 10, 4, 1)
    # Three entries of [A B] vary with the state: its models span a 3-dimensional set.
    flat = np.concatenate([A.reshape(50, -1), B.reshape(50, -1)], axis=1)
    assert np.flatnonzero(np.ptp(flat, axis=0)).size == 3
    weights = model.defaults()
    np.testing.assert_array_equal(weights['Q'], np.diag([1.0, 0.5, 0.0, 0.0]))
    np.testing.assert_array_equal(weights['W'], np.diag([0.1, 0.05, 0.005, 0.005]))


def test_paper_example_dynamics_and_batches():
    model = make_model('paper_example')
    x, u = np.array([0.4, -1.5]), np.array([2.0])
    expected = [0.98 * 0.4 + 0.1 * -1.5 + 0.25 * 1.5 ** 2,
                0.95 * -1.5 + (0.1 + 0.25 * np.tanh(0.4)) * 2.0]
    np.testing.assert_allclose(model.step(x, u), expected, rtol=1e-15)
    np.testing.assert_allclose(model.step(x, u, [0.1, -0.2]),
                               np.array(expected) + [0.1, -0.2], rtol=1e-15)
    rng = np.random.default_rng(2)
    X, U = rng.normal(size=(4, 3, 2)), rng.normal(size=(4, 3, 1))
    A, B = model.jacobians(X, U)
    assert A.shape == (4, 3, 2, 2) and B.shape == (4, 3, 2, 1)
    assert model.step(X, U).shape == (4, 3, 2)
    for i in range(4):
        for j in range(3):
            A_ij, B_ij = model.jacobians(X[i, j], U[i, j])
            np.testing.assert_array_equal(A[i, j], A_ij)
            np.testing.assert_array_equal(B[i, j], B_ij)
            np.testing.assert_array_equal(model.step(X, U)[i, j], model.step(X[i, j], U[i, j]))
    # The input gain changes sign at x1 = atanh(-0.4).
    assert abs(model.jacobians([np.arctanh(-0.4), 0.0], [0.0])[1][1, 0]) < 1e-15
    weights = model.defaults()
    np.testing.assert_array_equal(weights['W'], np.diag([0.2, 0.1]))
    np.testing.assert_array_equal(weights['Q'], np.diag([1.0, 0.5]))
    assert weights['R'][0, 0] == 1.0 and weights['V'][0, 0] == 0.05


def test_linear_model_step_and_jacobians():
    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    model = make_model('linear', A=A.reshape(-1), B=B.reshape(-1))
    assert (model.n_x, model.n_u) == (3, 2)
    np.testing.assert_array_equal(model.A, A)
    np.testing.assert_array_equal(model.B, B)
    x, u, w = rng.normal(size=3), rng.normal(size=2), rng.normal(size=3)
    np.testing.assert_allclose(model.step(x, u, w), A @ x + B @ u + w, rtol=1e-12)
    X, U = rng.normal(size=(5, 3)), rng.normal(size=(5, 2))
    np.testing.assert_allclose(model.step(X, U), X @ A.T + U @ B.T, rtol=1e-12)
    A_batch, B_batch = model.jacobians(X, U)
    assert A_batch.shape == (5, 3, 3) and B_batch.shape == (5, 3, 2)
    np.testing.assert_array_equal(A_batch[4], A)
    A_fd, B_fd = central_differences(model, x, u)
    np.testing.assert_allclose(A_fd, A, atol=1e-6)
    np.testing.assert_allclose(B_fd, B, atol=1e-6)
    np.testing.assert_array_equal(model.W, 0.01 * np.eye(3))
    rebuilt = make_model('linear', **model.params())
    np.testing.assert_array_equal(rebuilt.A, A)


@pytest.mark.parametrize('call, prefix', [
    (lambda: make_model('pendulum'), 'model:'),
    (lambda: make_model('paper_example', A=1), 'model paper_example'),
    (lambda: make_model('linear', A=[1.0]), 'model linear: expected parameters A and B'),
    (lambda: make_model('linear', A=[1.0, 2.0, 3.0], B=[1.0]), 'linear.A:'),
    (lambda: make_model('linear', A=[1.0, 0.0, 0.0, 1.0], B=[1.0, 2.0, 3.0]), 'linear.B:'),
    (lambda: make_model('linear', A=[1.0], B=[1.0], W=[[-1.0]]), 'W:'),
    (lambda: make_model('linear', A=[1.0], B=[1.0], R=[[0.0]]), 'R:'),
    (lambda: LinearModel(A=np.ones((2, 3)), B=np.ones((2, 1))), 'A:'),
    (lambda: LinearModel(A=np.eye(2), B=np.ones((3, 1))), 'B:'),
])
def test_make_model_errors_name_the_parameter(call, prefix):
    with pytest.raises(ValueError) as caught:
        call()
    assert str(caught.value).startswith(prefix)


def test_zero_gain_on_stable_linear_model_stays_bounded():
    model = make_model('linear', A=[0.5, 0.1, 0.0, 0.8], B=[0.0, 1.0])
    run = simulate_closed_loop(model, np.zeros((1, 2)), steps=300,
                               rng=np.random.default_rng(4), trials=50)
    assert run.stable.all()
    assert np.all(np.isfinite(run.X)) and np.max(np.abs(run.X)) < 2.0
    assert np.all(np.isfinite(run.cost))
    assert run.X.shape == (50, 301, 2) and run.U.shape == (50, 300, 1)


def test_unstable_gain_is_flagged_unstable():
    model = make_model('linear', A=[0.5], B=[1.0])
    gains = np.array([[[0.0]], [[2.0]]])  # closed loop 0.5 and 2.5
    run = simulate_closed_loop(model, gains, steps=100, rng=np.random.default_rng(5),
                               trials=2, W=[[0.0]], V=[[0.0]], x0=[1.0])
    assert run.stable.tolist() == [True, False]
    assert run.cost[1] == np.inf and np.isfinite(run.cost[0])
    diverged = run.X[1, :, 0]
    last = np.flatnonzero(np.isfinite(diverged))[-1]
    assert abs(diverged[last]) < 100.0 <= abs(2.5 * diverged[last])
    assert np.all(np.isnan(diverged[last + 1:]))


def test_cost_formula_on_a_deterministic_case():
    model = make_model('linear', A=[0.5], B=[1.0])
    run = simulate_closed_loop(model, [[0.2]], steps=3, rng=np.random.default_rng(6),
                               x0=[1.0], W=[[0.0]], V=[[0.0]], Q=[[1.0]], R=[[2.0]])
    x = np.array([1.0, 0.7, 0.49])  # closed loop 0.5 + 0.2
    u = 0.2 * x
    np.testing.assert_allclose(run.X[0, :, 0], [1.0, 0.7, 0.49, 0.343], rtol=1e-14)
    np.testing.assert_allclose(run.U[0, :, 0], u, rtol=1e-14)
    np.testing.assert_allclose(run.cost[0], np.mean(x ** 2 + 2.0 * u ** 2), rtol=1e-14)


def test_simulation_rejects_wrong_gain_shape():
    model = make_model('paper_example')
    with pytest.raises(ValueError, match='K: expected shape'):
        simulate_closed_loop(model, np.zeros((2, 2)), steps=1, rng=np.random.default_rng(0))


def test_scheduling_parameters_are_the_jacobian_entries():
    rng = np.random.default_rng(2)
    X, U = rng.normal(size=(50, 2)), rng.normal(size=(50, 1))
    A, B = PaperExample().jacobians(X, U)
    a12, b21 = PaperExample.scheduling_parameters(X)
    np.testing.assert_array_equal(A[:, 0, 1], a12)
    np.testing.assert_array_equal(B[:, 1, 0], b21)
    # the sign change of the input gain at x1 = atanh(-0.4)
    assert abs(PaperExample.scheduling_parameters([np.arctanh(-0.4), 0.0])[1]) < 1e-15
