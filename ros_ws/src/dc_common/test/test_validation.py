"""Tests of dc_common.validation: argument checks and the covariance factors."""

from dc_common.parameters import limits_parameters, ParameterError
from dc_common.validation import (as_matrix, as_vector, check_bound, check_psd,
                                  DimensionError, input_limits, NamedValueError, psd_factor,
                                  psd_sqrt)
import numpy as np
import pytest


def test_validation_helpers():
    assert as_matrix('M', 2.0).shape == (1, 1)
    assert as_matrix('M', [1.0, 2.0], rows=2).shape == (2, 1)
    assert as_matrix('M', [1.0, 2.0]).shape == (1, 2)
    with pytest.raises(DimensionError, match=r'M: expected shape \(3, 3\) but found \(2, 2\)'):
        as_matrix('M', np.eye(2), 3, 3)
    with pytest.raises(ValueError, match='M: expected finite'):
        as_matrix('M', [[np.nan]])
    with pytest.raises(ValueError, match='M: expected a numeric matrix'):
        as_matrix('M', [['a']])
    with pytest.raises(DimensionError, match='v: expected 3 values but found 2'):
        as_vector('v', [1, 2], 3)
    np.testing.assert_array_equal(check_psd('S', [1.0, 2.0], 2), np.diag([1.0, 2.0]))
    np.testing.assert_array_equal(check_psd('S', [1, 0, 0, 0], 2), np.diag([1.0, 0.0]))
    with pytest.raises(ValueError, match='S: expected a positive definite'):
        check_psd('S', np.diag([1.0, 0.0]), 2, strict=True)
    assert issubclass(DimensionError, ValueError)


@pytest.mark.parametrize('call, parameter', [
    (lambda: as_matrix('M', [[np.inf]]), 'M'),
    (lambda: as_vector('v', [1, 2], 3), 'v'),
    (lambda: check_psd('S', -np.eye(2), 2), 'S'),
    (lambda: check_bound('bound', -1.0), 'bound'),
    (lambda: input_limits([1.0], [2.0, 3.0], 1), 'u_max'),
    (lambda: input_limits([np.nan], [], 1), 'u_min'),
    (lambda: input_limits([2.0], [1.0], 1), 'u_max'),
])
def test_a_refusal_carries_the_name_of_what_it_refuses(call, parameter):
    # The name is an attribute, so a caller maps it without reading the message.
    with pytest.raises(NamedValueError) as raised:
        call()
    assert raised.value.parameter == parameter
    assert str(raised.value) == '%s: %s' % (parameter, raised.value.expectation)


def test_the_limits_parameters_name_the_side_they_refuse():
    # u_min's message mentions u_max and the other way round: the name is not in the text.
    for u_min, u_max, name in (([2.0, 2.0], [1.0], 'u_max'), ([1.0, np.nan], [], 'u_min'),
                               ([], [1.0, 2.0, 3.0], 'u_max')):
        with pytest.raises(ParameterError) as raised:
            limits_parameters(u_min, u_max, 2)
        assert raised.value.name == raised.value.parameter == name, raised.value


def test_check_bound_refuses_what_is_not_a_positive_finite_number():
    assert check_bound('gain_bound', 5) == 5.0
    for bad in (0.0, -1.0, np.inf, np.nan, 'x', '5', True, None):
        with pytest.raises(ValueError, match='gain_bound: expected a positive finite number'):
            check_bound('gain_bound', bad)


@pytest.mark.parametrize('matrix', [np.diag([2.0, 0.0]), [[1.0, 0.5], [0.5, 1.0]],
                                    np.zeros((3, 3)), [[0.05]]])
def test_factor_and_symmetric_root_reproduce_the_matrix(matrix):
    matrix = np.asarray(matrix, dtype=float)
    factor, root = psd_factor(matrix), psd_sqrt(matrix)
    np.testing.assert_allclose(factor @ factor.T, matrix, atol=1e-14)
    np.testing.assert_allclose(root @ root, matrix, atol=1e-14)
    np.testing.assert_allclose(root, root.T, atol=0)
