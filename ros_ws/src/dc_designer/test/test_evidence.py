"""Tests of the statements a gain can carry (:mod:`dc_designer.core.evidence`)."""

from dc_designer.core.evidence import (clopper_pearson_upper, coverage_if_reported,
                                       LyapunovCoverage, Validation)
import numpy as np
import pytest
from scipy.stats import binom


def test_no_divergence_has_the_closed_form_bound():
    # P(Bin(n, p) = 0) = (1 - p)^n = 1 - c.
    assert clopper_pearson_upper(0, 64) == pytest.approx(1 - 0.05 ** (1 / 64), rel=1e-12)
    assert clopper_pearson_upper(0, 64) == pytest.approx(0.0457, abs=1e-4)
    assert clopper_pearson_upper(0, 300) < 0.01 < clopper_pearson_upper(0, 200)


@pytest.mark.parametrize('diverged, rollouts', [(1, 64), (5, 300), (30, 100), (99, 100)])
def test_the_bound_is_where_the_binomial_tail_equals_one_minus_the_confidence(
        diverged, rollouts):
    upper = clopper_pearson_upper(diverged, rollouts, confidence=0.95)
    assert diverged / rollouts < upper < 1.0
    assert binom.cdf(diverged, rollouts, upper) == pytest.approx(0.05, rel=1e-6)


def test_every_rollout_diverged_bounds_nothing():
    assert clopper_pearson_upper(7, 7) == 1.0


@pytest.mark.parametrize('diverged, rollouts, confidence, words', [
    (-1, 10, 0.95, 'expected 0 <= diverged <= rollouts'),
    (11, 10, 0.95, 'expected 0 <= diverged <= rollouts'),
    (0, 0, 0.95, 'rollouts >= 1'),
    (0, 10, 1.0, 'confidence: expected a probability in (0, 1)'),
])
def test_bad_counts_are_refused_naming_them(diverged, rollouts, confidence, words):
    with pytest.raises(ValueError) as raised:
        clopper_pearson_upper(diverged, rollouts, confidence)
    assert words in str(raised.value)


def test_a_validation_passes_only_below_its_threshold_and_says_so():
    validation = Validation(rollouts=300, horizon=1000, diverged=0, model='m', starts='x0 = 0',
                            bound=100.0)
    assert validation.passes(0.02) and not validation.passes(0.005)
    assert validation.sentence().startswith('validated: 0 of 300 rollouts of 1000 steps '
                                            'diverged, divergence probability <= 0.00994 at '
                                            '95 %')
    body = validation.to_json_dict()
    assert body['divergence_upper'] == pytest.approx(0.009937, abs=1e-6)
    assert set(body) == {'rollouts', 'horizon', 'diverged', 'divergence_upper', 'confidence',
                         'model', 'starts', 'bound', 'saturated', 'saturates_often'}
    assert body['saturated'] is None and body['saturates_often'] is False


def test_a_coverage_below_the_minimum_is_not_reported():
    passed = np.zeros(2000, dtype=bool)
    passed[:6] = True
    assert coverage_if_reported(passed, 'recorded', 0.5) is None
    assert coverage_if_reported(passed, 'recorded', 0.0) == LyapunovCoverage(6, 2000,
                                                                             'recorded')
    assert coverage_if_reported(np.zeros(5, bool), 'recorded', 0.0) is None
    passed[:1200] = True
    coverage = coverage_if_reported(passed, 'closed_loop_model_samples', 0.5)
    assert coverage.to_json_dict() == {'points': 1200, 'of': 2000, 'fraction': 0.6,
                                       'data': 'closed_loop_model_samples'}
    assert coverage.sentence() == 'Lyapunov coverage 1200 of 2000 closed-loop model samples'
    with pytest.raises(ValueError, match='data: expected one of'):
        LyapunovCoverage(1, 2, 'grid')
