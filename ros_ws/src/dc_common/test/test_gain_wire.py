"""The gain's wire format on ``/dc/gain`` (:mod:`dc_common.gain_wire`)."""

import subprocess
import sys

from dc_common.gain_message import gain_message, message_fields
from dc_common.gain_wire import gain_to_fields, GainError, policy_from_fields
import numpy as np
import pytest


def test_a_gain_survives_the_message_round_trip_bit_for_bit():
    K = np.random.default_rng(0).normal(size=(2, 3))
    message = gain_message(K)
    data, dims, offset = message_fields(message)
    assert dims == [('rows', 2, 6), ('cols', 3, 3)] and offset == 0
    K_read, u_bar = policy_from_fields(data, dims, offset, 3, 2)
    np.testing.assert_array_equal(K_read, K)
    assert u_bar is None and gain_to_fields(K) == (list(K.reshape(-1)), dims, 0)


@pytest.mark.parametrize('data, dims, offset, words', [
    ([1.0, 2.0], [('rows', 1, 2)], 0, 'expected 2 dimensions'),
    ([1.0, 2.0], [('cols', 2, 2), ('rows', 1, 2)], 0, "expected labels ('rows', 'cols')"),
    ([1.0, 2.0], [('rows', 1, 2), ('cols', 2, 2)], 1, 'expected data_offset 0'),
    ([1.0, 2.0], [('rows', 1, 3), ('cols', 2, 2)], 0, 'strides disagree with sizes'),
    ([1.0, 2.0, 3.0], [('rows', 1, 2), ('cols', 2, 2)], 0, 'but data has 3'),
    ([1.0, 2.0, 3.0], [('rows', 1, 3), ('cols', 3, 3)], 0, 'expected (rows, cols) = (n_u, n_x)'),
    ([1.0], [('rows', 1)], 0, 'expected (label, size, stride) per dimension'),
])
def test_any_other_layout_is_refused_saying_which_check_failed(data, dims, offset, words):
    with pytest.raises(GainError) as raised:
        policy_from_fields(data, dims, offset, 2, 1)
    assert words in str(raised.value)


def test_a_gain_must_be_a_matrix():
    with pytest.raises(GainError, match='expected a 2-D'):
        gain_to_fields([1.0, 2.0])


def test_affine_policy_round_trip():
    K = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    data, dims, offset = gain_to_fields(K, [0.5, -0.5])
    assert dims == [('rows', 2, 8), ('cols_offset', 4, 4)]
    assert data == [1.0, 2.0, 3.0, 0.5, 4.0, 5.0, 6.0, -0.5]
    K_read, u_bar = policy_from_fields(data, dims, offset, 3, 2)
    np.testing.assert_array_equal(K_read, K)
    np.testing.assert_array_equal(u_bar, [0.5, -0.5])
    assert policy_from_fields(*gain_to_fields(K), 3, 2)[1] is None
    message = gain_message(K, [0.5, -0.5])  # the rclpy message carries the same fields
    assert message_fields(message) == (data, dims, offset)
    with pytest.raises(GainError, match=r'\(n_u, n_x \+ 1\) = \(2, 4\)'):
        policy_from_fields(data[:6], [('rows', 2, 6), ('cols_offset', 3, 3)], 0, 3, 2)
    with pytest.raises(GainError, match='offset: expected 2 values'):
        gain_to_fields(K, [1.0])


def test_the_format_and_the_contract_load_without_rclpy():
    # The pure parts (the bag export, the controller's gain logic) read them without ROS.
    code = ('import sys, dc_common.contract, dc_common.gain_wire; '
            "print(sorted({'rclpy', 'std_msgs'} & set(sys.modules)))")
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, check=True)
    assert done.stdout.split() == ['[]']
