"""The failure set: the bound, the per-state limits, non-finite states, and what they say."""

import math

from dc_common.failure import as_failure_set, check_state_limits, FailureSet
from dc_common.validation import NamedValueError
import numpy as np
import pytest


def test_without_limits_it_is_the_divergence_bound():
    failure = FailureSet(100.0)
    X = np.array([[99.999, -99.999], [100.0, 0.0], [0.0, -100.0], [np.nan, 0.0],
                  [np.inf, 0.0]])
    assert failure.failed(X).tolist() == [False, True, True, True, True]
    assert not failure.limited
    assert failure.reason([1.0, 2.0]) is None
    assert 'divergence bound 100' in failure.reason([0.0, -100.0])
    assert failure.reason([np.nan, 0.0]) == 'a state entry is not finite'


def test_a_state_past_its_limit_fails_and_the_reason_names_it():
    failure = FailureSet(100.0, [1.0, 0.5, math.inf])
    X = np.array([[1.0, 0.5, 99.0],      # on the limits: not past them
                  [1.0, -0.5000001, 0.0],
                  [-1.2, 0.0, 0.0],
                  [0.0, 0.0, 100.0]])
    assert failure.failed(X).tolist() == [False, True, True, True]
    assert failure.reason(X[1]) == '|x_2| = 0.5 passed its limit 0.5'
    assert failure.reason(X[2]) == '|x_1| = 1.2 passed its limit 1'
    assert 'divergence bound' in failure.reason(X[3])
    assert failure.describe() == '|x|_inf >= 100 or |x_i| > [1, 0.5, inf]'
    # Any leading shape: a batch of trajectories.
    assert failure.failed(np.stack([X, X])).shape == (2, 4)


def test_fraction_is_one_on_the_boundary():
    failure = FailureSet(10.0, [1.0, math.inf])
    phi = failure.fraction(np.array([[0.5, 0.0], [0.0, 5.0], [1.0, 10.0], [np.nan, 0.0]]))
    np.testing.assert_allclose(phi[:3], [0.5, 0.5, 1.0], rtol=0, atol=1e-15)
    assert phi[3] == np.inf
    np.testing.assert_allclose(FailureSet(4.0).fraction([3.0, -2.0]), 0.75)


def test_failed_finite_skips_non_finite_states():
    failure = FailureSet(100.0, [1.0, math.inf])
    X = np.array([[np.nan, np.nan], [2.0, 0.0], [0.0, 0.0]])
    assert failure.failed_finite(X).tolist() == [False, True, False]


def test_limits_are_checked_naming_the_argument():
    assert check_state_limits('state_limits', [], 3) is None
    assert check_state_limits('state_limits', None, 3) is None
    assert check_state_limits('state_limits', [math.inf, math.inf], 2) is None
    with pytest.raises(NamedValueError, match=r'^state_limits: expected 3 positive numbers'):
        check_state_limits('state_limits', [1.0, 2.0], 3)
    for bad in ([1.0, 0.0], [1.0, -1.0], [1.0, math.nan]):
        with pytest.raises(NamedValueError, match=r'^lims: expected 2 positive numbers'):
            check_state_limits('lims', bad, 2)
    with pytest.raises(NamedValueError, match=r'^bound: expected a positive number'):
        FailureSet(0.0)


def test_a_model_brings_its_own_limits():
    class Model:
        n_x = 2
        state_limits = [0.3, math.inf]

    class Unlimited:
        n_x = 2

    assert as_failure_set(Model(), 50.0) == FailureSet(50.0, [0.3, math.inf])
    assert as_failure_set(Unlimited(), 50.0) == FailureSet(50.0)
    given = FailureSet(np.inf)
    assert as_failure_set(Model(), given) is given
