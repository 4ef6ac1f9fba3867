"""
Several inputs (``n_u`` = 2 and 3): the designs, every relaxation, ``iterate``, ``design``.

The plant is linear with four states, one unstable mode and ``n_u`` independent inputs, so
there are closed forms to hold the designs to: on its one-point hull the LQR and robust
designs are the Riccati gain (scipy's solver). The loops run in learned-vertex mode, where the
hull is the bootstrap ensemble of the fitted models and so not one point, with the
acceptance test, and each relaxation.
"""

import json

from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.core.identification import riccati_gain
from dc_designer.core.relaxations import available_relaxations
from dc_designer.experiments.design_cli import main as design_main
from dc_designer.experiments.iterate import IterateSettings, run_seed
from dc_plant.model.base import PlantModel
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest
import scipy.linalg

A = np.array([[1.03, 0.10, 0.00, 0.00],
              [0.00, 0.95, 0.10, 0.00],
              [0.00, 0.00, 0.90, 0.05],
              [0.02, 0.00, 0.00, 0.85]])
B_COLUMNS = np.array([[0.0, 0.1, 0.0, 0.0],
                      [0.0, 0.0, 0.0, 0.1],
                      [0.1, 0.0, 0.05, 0.0]]).T


def plant(n_u):
    """Return the linear plant with the first ``n_u`` input columns."""
    return make_model('linear', A=A, B=B_COLUMNS[:, :n_u], W=0.01 * np.eye(4))


def cautious_start(model):
    """Return the Riccati gain with 100 R: a slow gain that stabilises the plant."""
    return riccati_gain(model.A, model.B, model.Q, 100.0 * model.R)


def dare_gain(model):
    """Return the LQR gain from scipy's Riccati solver, ``u = K x``."""
    P = scipy.linalg.solve_discrete_are(model.A, model.B, model.Q, model.R)
    return -np.linalg.solve(model.R + model.B.T @ P @ model.B, model.B.T @ P @ model.A)


def spectral_radius(model, K):
    return float(np.max(np.abs(np.linalg.eigvals(model.A + model.B @ K))))


@pytest.mark.parametrize('n_u', [2, 3])
@pytest.mark.parametrize('formulation', ['lqr', 'robust'])
def test_on_a_one_point_hull_the_design_is_the_riccati_gain(n_u, formulation):
    model = plant(n_u)
    run = simulate_closed_loop(model, cautious_start(model), 400, np.random.default_rng(n_u))
    X, U = run.X[0, :-1], run.U[0]
    result = design_from_data(X, U, model, DesignConfig(formulation=formulation))
    assert result.status == 'optimal' and result.has_gain and result.certified, result.reason
    assert result.K.shape == (n_u, 4) and result.n_vertices == 1
    expected = dare_gain(model)
    np.testing.assert_allclose(result.K, expected, atol=1e-4 * np.max(np.abs(expected)))


@pytest.mark.parametrize('n_u', [2, 3])
@pytest.mark.parametrize('relax', available_relaxations())
def test_every_relaxation_runs_the_learned_loop_at_several_inputs(n_u, relax):
    model = plant(n_u)
    K0 = cautious_start(model)
    # The scenario bound needs i.i.d. models, which learned vertices are not: it takes the
    # Jacobians (one point here).
    vertices = 'jacobians' if relax == 'scenario' else 'learned'
    settings = IterateSettings(model_name='linear', model_params=model.params(),
                               k0=K0.tolist(), seeds=1, redesigns=2, steps=300, relax=relax,
                               vertices=vertices, accept='simulate', accept_rollouts=20,
                               accept_horizon=200)
    outcome = run_seed(settings, 0)
    assert outcome.diverged_block is None and len(outcome.designs) == 2
    for index, (record, K) in enumerate(zip(outcome.designs, outcome.K_path[1:])):
        if vertices == 'learned':
            assert record['learned_model']['n_transitions'] == 300 * (index + 1)
        if record['has_gain']:
            assert np.shape(record['accept']['K_design']) == (n_u, 4)
            assert np.shape(record['accept']['K_incumbent']) == (n_u, 4)
        assert np.shape(K) == (n_u, 4)
        # Every gain in force stabilises the true plant, whatever the model said.
        assert spectral_radius(model, np.array(K)) < 1.0
    applied = [record for record in outcome.designs if record['applied']]
    assert applied, outcome.designs
    for record in applied:
        assert record['status'] == 'optimal' and record['accept']['accepted'], record


def test_the_design_cli_takes_a_three_input_data_file(tmp_path, capsys):
    model = plant(3)
    run = simulate_closed_loop(model, cautious_start(model), 400, np.random.default_rng(5))
    path = tmp_path / 'three_inputs.npz'
    np.savez(path, X=run.X[0, :-1], U=run.U[0])
    arguments = ['--model', 'linear']
    for name, matrix in (('--A', A), ('--B', model.B), ('--W', model.W)):
        arguments += [name, ','.join('%.17g' % v for v in matrix.ravel())]
    assert design_main([str(path), '--formulation', 'robust', '--json'] + arguments) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload['status'] == 'optimal' and payload['certified']
    assert np.shape(payload['K']) == (3, 4) and payload['n_samples'] == 400
    expected = dare_gain(model)
    np.testing.assert_allclose(payload['K'], expected, atol=1e-4 * np.max(np.abs(expected)))


class QuadraticPlant(PlantModel):
    """The linear plant plus quadratic couplings: its Jacobians move with the state."""

    name = 'quadratic'

    def __init__(self, n_u, strength=0.3):
        base = plant(n_u)
        self.A, self.B, self.strength = base.A, base.B, strength
        self.n_x, self.n_u = 4, n_u
        self.W, self.Q, self.R, self.V = base.W, base.Q, base.R, base.V

    def drift(self, x, u):
        x = np.asarray(x, dtype=float)
        quadratic = np.stack([x[..., 0] * x[..., 1], x[..., 1] ** 2, x[..., 2] * x[..., 3],
                              x[..., 0] ** 2], axis=-1)
        return x @ self.A.T + np.asarray(u, dtype=float) @ self.B.T + \
            self.strength * quadratic

    def jacobians(self, x, u):
        x = np.asarray(x, dtype=float)
        batch = np.broadcast_shapes(x.shape[:-1], np.shape(u)[:-1])
        x = np.broadcast_to(x, batch + (4,))
        A = np.broadcast_to(self.A, batch + (4, 4)).copy()
        s = self.strength
        A[..., 0, 0] += s * x[..., 1]
        A[..., 0, 1] += s * x[..., 0]
        A[..., 1, 1] += 2 * s * x[..., 1]
        A[..., 2, 2] += s * x[..., 3]
        A[..., 2, 3] += s * x[..., 2]
        A[..., 3, 0] += 2 * s * x[..., 0]
        return A, np.broadcast_to(self.B, batch + self.B.shape).copy()


@pytest.mark.parametrize('n_u', [2, 3])
def test_every_relaxation_designs_a_multi_input_gain_where_the_strict_design_has_none(n_u):
    # Most points near the origin, one in ten far out where the couplings move the
    # Jacobians: no one quadratic certificate covers the hull.
    model = QuadraticPlant(n_u)
    rng = np.random.default_rng(20 + n_u)
    scale = np.where(rng.random((300, 1)) < 0.1, 0.6, 0.05)
    X = rng.normal(size=(300, 4)) * scale
    U = rng.normal(size=(300, n_u)) * scale
    strict = design_from_data(X, U, model, DesignConfig(formulation='dc'))
    assert not strict.has_gain, 'the hull is too wide for one quadratic certificate'
    A0, B0 = model.jacobians(np.zeros(4), np.zeros(n_u))
    for relax in available_relaxations():
        result = design_from_data(X, U, model, DesignConfig(formulation='dc', relax=relax))
        assert result.has_gain and result.status == 'optimal', (relax, result.reason)
        assert result.K.shape == (n_u, 4) and np.all(np.isfinite(result.K)), relax
        assert result.relaxation_report is not None, relax
        if relax == 'trim':
            # Trimming keeps the points near the origin: the gain stabilises their models.
            assert np.max(np.abs(np.linalg.eigvals(A0 + B0 @ result.K))) < 1.0
            assert result.relaxation_report.stable_point_fraction > 0.9
