"""Designs whose candidate models are learned from transitions (``vertices='learned'``)."""

from dataclasses import replace
import json

from dc_common.validation import psd_factor
from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.core.identification import LEARNED_W_STATEMENT
from dc_designer.experiments import design_cli
from dc_plant.model.models import make_model, PlantModel
import numpy as np
import pytest
import scipy.linalg

A_TRUE = np.array([[1.01, 0.1], [0.0, 0.97]])
B_TRUE = np.array([[0.0], [0.1]])


def transitions(model, n, seed):
    """Return ``n`` open-loop transitions of ``model`` from ``x, u ~ N(0, I)``."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, model.n_x))
    U = rng.normal(size=(n, model.n_u))
    return X, U, model.step(X, U, rng.standard_normal(X.shape) @ psd_factor(model.W).T)


def learned_config(model, **fields):
    return DesignConfig(vertices='learned', Q=model.Q, R=model.R, V=model.V, **fields)


class UnknownPlant(PlantModel):
    """A plant whose equations the designer must not touch."""

    name = 'unknown'
    n_x, n_u = 2, 1

    def drift(self, x, u):
        raise AssertionError('learned mode called drift')

    def jacobians(self, x, u):
        raise AssertionError('learned mode called jacobians')

    def defaults(self):
        raise AssertionError('learned mode asked for default weights')


def test_the_learned_robust_gain_approaches_the_true_riccati_gain_as_data_grow():
    model = make_model('linear', A=A_TRUE, B=B_TRUE)
    P = scipy.linalg.solve_discrete_are(A_TRUE, B_TRUE, model.Q, model.R)
    K_true = -np.linalg.solve(model.R + B_TRUE.T @ P @ B_TRUE, B_TRUE.T @ P @ A_TRUE)
    errors = {}
    for n in (200, 5000):
        X, U, X_next = transitions(model, n, seed=n)
        result = design_from_data(X, U, UnknownPlant(), learned_config(
            model, formulation='robust', gamma=0.0), X_next=X_next)
        assert result.has_gain and result.status == 'optimal', result.reason
        assert result.learned_model['degree'] == 1  # cross-validation finds the linear class
        errors[n] = np.linalg.norm(result.K - K_true) / np.linalg.norm(K_true)
    # Measured: 0.18 at 200 transitions, 0.057 at 5000 (the bootstrap hull shrinks).
    assert errors[5000] < 0.10
    assert errors[5000] < errors[200]


def test_a_learned_design_reports_its_fit_and_says_what_w_is():
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 500, seed=1)
    result = design_from_data(X, U, None, learned_config(model, relax='soft'), X_next=X_next)
    assert result.has_gain
    body = json.loads(json.dumps(result.to_json_dict()))
    fit = body['learned_model']
    assert body['vertices'] == 'learned'
    assert fit['W'] == LEARNED_W_STATEMENT
    assert fit['degree'] in (1, 2, 3) and set(fit['cv_mse']) == {'1', '2', '3'}
    assert fit['cv_mse'][str(fit['degree'])] == min(fit['cv_mse'].values())
    assert fit['n_transitions'] == 500 and fit['refits'] == 20
    # The residual covariance estimates the plant's W = diag(.2, .1).
    np.testing.assert_allclose(np.diag(fit['residual_covariance']), [0.2, 0.1], rtol=0.25)
    # The candidate models: the fit's and 20 refits' Jacobians at each of the 500 points.
    assert result.n_points == 21 * 500


def test_pairs_without_a_successor_are_left_out_of_the_fit():
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 500, seed=2)
    X_next[::5] = np.nan
    result = design_from_data(X, U, None, learned_config(model, relax='soft'), X_next=X_next)
    assert result.learned_model['n_transitions'] == 400
    assert result.n_samples == 500


@pytest.mark.parametrize('change, message', [
    (lambda X, U, Xn: (X, U, None), 'X_next: learned vertices need the successor state'),
    (lambda X, U, Xn: (X, U, Xn[:-1]), 'X_next: expected the shape of X'),
    (lambda X, U, Xn: (X, U, np.where(np.arange(len(Xn))[:, None] == 3, np.inf, Xn)),
     'found Inf in 1 rows'),
    (lambda X, U, Xn: (X, U, np.where(np.arange(len(Xn))[:, None] * [1, 0] == 3, np.nan, Xn)),
     'NaN in part'),
    (lambda X, U, Xn: (X[:8], U[:8], Xn[:8]),
     'needs at least 7 transitions for its 5-fold cross-validation but found 4'),
    (lambda X, U, Xn: (X, np.ones_like(U), Xn), 'rank'),
])
def test_bad_transitions_are_refused_with_the_reason_and_no_gain(change, message):
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 300, seed=3)
    X, U, X_next = change(X, U, X_next)
    if message.startswith('needs'):
        X_next[4:] = np.nan  # 8 pairs, 4 transitions: too few even for degree 1
    result = design_from_data(X, U, None, learned_config(model), X_next=X_next)
    assert result.status == 'bad_input' and not result.has_gain and result.K is None
    assert message in result.reason


def test_learned_vertices_take_q_r_v_from_the_settings_and_never_w():
    with pytest.raises(ValueError, match='Q: learned vertices take the weights .* but Q, V '
                                         'are unset'):
        DesignConfig(vertices='learned', R=[1.0])
    with pytest.raises(ValueError, match='W: with learned vertices W is the residual'):
        DesignConfig(vertices='learned', Q=np.eye(2), R=[1.0], V=[0.05], W=np.eye(2))
    with pytest.raises(ValueError, match='vertices: expected one of'):
        DesignConfig(vertices='fitted')
    with pytest.raises(ValueError, match='relax: the scenario bound needs i.i.d. samples'):
        DesignConfig(vertices='learned', Q=np.eye(2), R=[1.0], V=[0.05], relax='scenario')


def test_design_cli_learns_from_a_file_and_refuses_without_weights(tmp_path, capsys):
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 500, seed=4)
    path = tmp_path / 'data.npz'
    np.savez(path, X=X, U=U, X_next=X_next)
    status = design_cli.main([str(path), '--vertices', 'learned', '--relax', 'soft',
                              '--refits', '5', '--Q', '1,0,0,.5', '--R', '1', '--V', '.05',
                              '--json'])
    body = json.loads(capsys.readouterr().out)
    assert status == design_cli.EXIT_GAIN and body['has_gain']
    assert body['learned_model']['refits'] == 5 and body['vertices'] == 'learned'
    status = design_cli.main([str(path), '--vertices', 'learned'])
    assert status == design_cli.EXIT_BAD_INPUT
    assert 'learned vertices take the weights' in capsys.readouterr().err


@pytest.mark.parametrize('degree', [1, 2, 3])
def test_the_learned_hull_from_its_candidates_is_the_hull_of_every_model(degree):
    """Up to degree 2 from the candidates; from degree 3 every model is searched."""
    from dc_designer.core.design import hull_candidates, hull_of_models, model_vertices
    from dc_designer.core.identification import bootstrap_fits, fit_transitions, LearnedModel
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 300, seed=5)
    nominal = fit_transitions(X, U, X_next, degree)
    members = [nominal] + bootstrap_fits(X, U, X_next, degree, refits=4, seed=1)
    learned = LearnedModel([replace(m, z_low=nominal.z_low, z_high=nominal.z_high)
                            for m in members], model.Q, model.R, model.V)
    # Points beyond the box too (a closed loop's), where the Jacobians are clipped.
    X_far = np.concatenate([X, 3.0 * X[:50]])
    U_far = np.concatenate([U, 3.0 * U[:50]])
    A, B = model_vertices(learned, X_far, U_far, 'dc')
    candidates = hull_candidates(learned, X_far, U_far, 'dc')
    assert (candidates is None) == (degree == 3)
    fast = hull_of_models(A, B, candidates)
    slow = hull_of_models(A, B)
    points = np.concatenate([A.reshape(len(A), -1), B.reshape(len(B), -1)], axis=1)
    # The same vertex set (as points: duplicates may be represented by either index).
    assert {tuple(row) for row in np.round(points[fast], 12)} == \
        {tuple(row) for row in np.round(points[slow], 12)}


@pytest.mark.parametrize('relax', ['soft', 'trim'])
def test_a_relaxed_learned_certificate_names_the_learned_inclusion(relax):
    """The scope a relaxation's judgement writes says which models it was proved on."""
    from dc_designer.core.design import (_checked, hull_candidates, hull_of_models,
                                         learned_model_for, model_vertices,
                                         RelaxationProblem)
    from dc_designer.core.full_design import load_relaxation
    model = make_model('linear', A=A_TRUE.tolist(), B=B_TRUE.tolist())
    X, U, X_next = transitions(model, 1000, seed=9)
    config = learned_config(model, formulation='robust', gamma=0.0, relax=relax)
    strict = design_from_data(X, U, None, config, X_next=X_next)
    learned = learned_model_for(X, U, X_next, config)
    X, U, stats, weights = _checked(X, U, learned, config)
    A_all, B_all = model_vertices(learned, X, U, config.formulation)
    indices = hull_of_models(A_all, B_all, hull_candidates(learned, X, U, 'robust'))
    problem = RelaxationProblem(X=X, U=U, model=learned, config=config, stats=stats,
                                weights=weights, A_all=A_all, B_all=B_all,
                                hull_indices=indices, started=0.0)
    result = load_relaxation(relax).design(problem, strict)
    assert result.certified, result.reason
    assert 'learned inclusion' in result.scope.text, result.scope
    # The scope counts the recorded points, not the 21 models at each.
    assert result.scope.points == len(X) == problem.n_points // 21
    assert result.scope.text.startswith('full hull (all %d recorded points' % len(X))


def test_a_four_state_learned_design_is_certified_at_every_point_without_enumerating_the_hull():
    """
    Four states: the learned models span all 20 entries of ``[A B]``, above Qhull's rank.

    The strict design runs on the support points with constraint generation and is
    certified at every one of the 21 x 500 models; the scope says the vertices were not
    enumerated. The robust gain is near the true Riccati gain (measured: 0.14 relative).
    """
    A = np.array([[1.0, 0.1, 0, 0], [0, 0.95, 0.1, 0], [0, 0, 0.9, 0.1], [0.05, 0, 0, 0.8]])
    B = np.array([[0.0], [0.0], [0.0], [1.0]])
    model = make_model('linear', A=A, B=B)
    X, U, X_next = transitions(model, 500, seed=4)
    result = design_from_data(X, U, None, learned_config(model, formulation='robust'),
                              X_next=X_next)
    assert result.has_gain and result.certified, result.reason
    assert result.n_points == 21 * 500
    assert result.scope.text.startswith('full hull (all 500 recorded points, vertices not '
                                        'enumerated)')
    assert result.solver.constraint_generation.converged
    body = json.loads(json.dumps(result.to_json_dict()))
    assert body['solver']['constraint_generation']['of_points'] == 21 * 500
    assert 'hull not enumerated: %d models constrained' % result.n_vertices \
        in design_cli.summary(result, 'data.npz')
    P = scipy.linalg.solve_discrete_are(A, B, model.Q, model.R)
    K_true = -np.linalg.solve(model.R + B.T @ P @ B, B.T @ P @ A)
    assert np.linalg.norm(result.K - K_true) / np.linalg.norm(K_true) < 0.3


def test_many_learned_models_the_strict_design_generates_and_soft_gets_the_exact_hull():
    """
    Over GENERATION_MIN_MODELS models, strict designs generate and relaxations get the hull.

    21 x 500 learned models: the strict design runs by constraint generation, with the
    verdict of the SDP on the hull's vertices (as Qhull finds them); a relaxation is given
    exactly those vertices.
    """
    from dc_designer.core.design import (design_from_vertices, GENERATION_MIN_MODELS,
                                         hull_of_models, learned_model_for, model_vertices)
    from dc_designer.core.moments import data_statistics
    model = make_model('paper_example')
    X, U, X_next = transitions(model, 500, seed=1)
    config = learned_config(model)
    strict = design_from_data(X, U, None, config, X_next=X_next)
    assert strict.n_points == 21 * 500 > GENERATION_MIN_MODELS
    assert strict.solver.constraint_generation is not None
    learned = learned_model_for(X, U, X_next, config)
    A_all, B_all = model_vertices(learned, X, U, 'dc')
    vertices = hull_of_models(A_all, B_all)
    on_hull = design_from_vertices(A_all[vertices], B_all[vertices], data_statistics(X, U),
                                   config.weights(learned), config)
    assert strict.status == on_hull.status == 'infeasible'
    soft = design_from_data(X, U, None, learned_config(model, relax='soft'), X_next=X_next)
    np.testing.assert_array_equal(soft.vertex_indices, vertices)
