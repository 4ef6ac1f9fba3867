"""Relaxations: strict data give the strict gain; infeasible data give a scoped answer."""

from datasets import paper_protocol_data, small_region_data
from dc_designer.core.certificate import certify
from dc_designer.core.design import design_from_data, DesignConfig
from dc_designer.core.relaxations.scenario import campi_garatti_epsilon, decision_variable_count
from dc_plant.model.models import make_model
import numpy as np
import pytest
from scipy.special import comb
from scipy.stats import binom


@pytest.mark.parametrize('relax', ['soft', 'scenario', 'trim'])
def test_strict_feasible_data_give_the_strict_gain(relax):
    model = make_model('paper_example')
    X, U = small_region_data()
    strict = design_from_data(X, U, model, DesignConfig(formulation='dc'))
    relaxed = design_from_data(X, U, model, DesignConfig(formulation='dc', relax=relax))
    assert strict.has_gain and relaxed.has_gain
    np.testing.assert_allclose(relaxed.K, strict.K, atol=1e-9)
    assert relaxed.discarded == 0 and relaxed.max_violation == 0.0
    assert relaxed.full_hull_certified and relaxed.certified_scope.startswith('full hull')


@pytest.mark.parametrize('relax', ['soft', 'scenario', 'trim'])
def test_infeasible_data_give_a_finite_gain_with_scope(relax):
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation='dc', relax=relax))
    assert result.has_gain and np.all(np.isfinite(result.K))
    assert not result.full_hull_certified
    assert 0 < result.discarded < X.shape[0]
    assert 'discarded' in result.certified_scope
    payload = result.to_json_dict()
    assert payload['relaxation'] == relax and payload['discarded'] == result.discarded
    assert payload['details']['strict_status'] == 'infeasible'
    assert 0.0 <= payload['details']['stable_point_fraction'] <= 1.0


def test_soft_gain_is_certified_on_its_scope_with_its_own_lyapunov_matrix():
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation='robust', relax='soft'))
    assert result.has_gain and result.max_violation > 0
    A, B = model.jacobians(X, U)
    Q, R, V, W = DesignConfig().weights(model)
    check = certify(result.K, result.Sigma, A[result.vertex_indices],
                    B[result.vertex_indices], V, W)
    assert check.certified
    assert result.scope.points == X.shape[0] - result.discarded
    assert result.to_json_dict()['details']['scope_point_count'] == result.scope.points


def test_campi_garatti_bound_matches_its_definition():
    n, k, d, beta = 500, 20, 6, 1e-6
    eps = campi_garatti_epsilon(n, k, d, beta)
    value = comb(k + d - 1, k) * binom.cdf(k + d - 1, n, eps)
    assert value == pytest.approx(beta, rel=1e-6)
    assert campi_garatti_epsilon(n, 0, d, beta) < eps < campi_garatti_epsilon(n, 40, d, beta)
    assert campi_garatti_epsilon(10, 10, d, beta) == 1.0
    assert decision_variable_count('robust', 2, 1) == 3 + 2 + 1
    assert decision_variable_count('dc', 2, 1) == 6 + 6 + 1 + 3
