"""Relaxations: strict data give the strict gain; infeasible data give a scoped answer."""

from datasets import paper_protocol_data, small_region_data
from dc_designer.core.certificate import certify
from dc_designer.core.full_design import design_from_data, DesignConfig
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


def passes_everywhere(result, model, X, U):
    """Return, per recorded point, the independent certificate's verdict on the result."""
    A, B = model.jacobians(X, U)
    Q, R, V, W = DesignConfig().weights(model)
    return certify(result.K, result.Sigma, A, B, V, W).passed


@pytest.mark.parametrize('relax', ['soft', 'scenario', 'trim'])
def test_infeasible_data_give_an_uncertified_gain_and_no_small_coverage(relax):
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation='dc', relax=relax))
    assert result.has_gain and np.all(np.isfinite(result.K))
    assert not result.certified and not result.full_hull_certified
    assert result.basis == 'none' and result.scope.kind == 'none'
    # Far below half of the points: no coverage is shown.
    assert np.mean(passes_everywhere(result, model, X, U)) < 0.5
    assert result.lyapunov_scope is None
    payload = result.to_json_dict()
    assert payload['has_gain'] and payload['certified'] is False
    assert payload['basis'] == 'none' and payload['lyapunov_scope'] is None
    assert payload['validation'] is None
    assert payload['relaxation'] == relax
    assert payload['details']['strict_status'] == 'infeasible'
    assert 0.0 <= payload['details']['stable_point_fraction'] <= 1.0


@pytest.mark.parametrize('relax', ['soft', 'scenario', 'trim'])
def test_the_coverage_is_the_independent_count_of_points_the_gain_passes(relax):
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation='robust', relax=relax,
                                                        coverage_min=0.0))
    passed = passes_everywhere(result, model, X, U)
    assert 0 < passed.sum() < len(X)
    assert result.lyapunov_scope.points == passed.sum() and result.lyapunov_scope.of == len(X)
    assert result.lyapunov_scope.data == 'recorded' and not result.certified
    assert result.statement() == 'Lyapunov coverage %d of %d recorded points' % (
        passed.sum(), len(X))


def test_soft_gain_is_judged_with_its_own_lyapunov_matrix():
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation='robust', relax='soft',
                                                        coverage_min=0.0))
    assert result.has_gain and result.max_violation > 0 and result.discarded == 0
    details = result.to_json_dict()['details']
    # The prefix its Lyapunov matrix was found on passes, with that matrix.
    assert details['scope_point_count'] <= result.lyapunov_scope.points


def test_campi_garatti_bound_matches_its_definition():
    n, k, d, beta = 500, 20, 6, 1e-6
    eps = campi_garatti_epsilon(n, k, d, beta)
    value = comb(k + d - 1, k) * binom.cdf(k + d - 1, n, eps)
    assert value == pytest.approx(beta, rel=1e-6)
    assert campi_garatti_epsilon(n, 0, d, beta) < eps < campi_garatti_epsilon(n, 40, d, beta)
    assert campi_garatti_epsilon(10, 10, d, beta) == 1.0
    assert decision_variable_count('robust', 2, 1) == 3 + 2 + 1
    assert decision_variable_count('dc', 2, 1) == 6 + 6 + 1 + 3


@pytest.mark.parametrize('formulation, justified', [('robust', True), ('dc', False)])
def test_the_scenario_bound_says_whether_the_theorem_justifies_it(formulation, justified):
    # The theorem needs an objective fixed before sampling: the DC regulariser's moments
    # come from the sample itself.
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    result = design_from_data(X, U, model, DesignConfig(formulation=formulation,
                                                        relax='scenario'))
    bound = result.to_json_dict()['details']['violation_bound']
    assert bound['justified'] is justified
    assert ('not justified' in bound['justification']) is not justified
    assert 0.0 < bound['epsilon'] <= 1.0 and bound['N'] == len(X)
