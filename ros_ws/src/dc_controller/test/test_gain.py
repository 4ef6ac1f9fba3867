"""Tests of the pure gain logic (no rclpy, no spinning)."""

import math
import threading

from dc_common.gain_wire import gain_to_fields
from dc_controller.gain import (check_state, control_input, ExplorationNoise, GainError,
                                GainState, parse_covariance, policy_from_multiarray,
                                StateError, validate_gain)
import numpy as np
import pytest

N_X, N_U = 2, 1
GOOD_DIMS = [('rows', 1, 2), ('cols', 2, 2)]


# -- validate_gain ------------------------------------------------------------------------

def test_validate_gain_accepts_flat_row_major_and_2d():
    flat = validate_gain([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, 2, 10.0)
    np.testing.assert_array_equal(flat, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(validate_gain(flat, 3, 2, 10.0), flat)


def test_validate_gain_returns_read_only_copy():
    source = np.array([[1.0, 2.0]])
    gain = validate_gain(source, N_X, N_U, 10.0)
    source[0, 0] = 99.0
    assert gain[0, 0] == 1.0
    with pytest.raises(ValueError):
        gain[0, 0] = 5.0


@pytest.mark.parametrize('gain, bound, message', [
    ([1.0, 2.0, 3.0], 10.0, 'expected n_u*n_x = 1*2 = 2 row-major values but found 3'),
    ([[1.0], [2.0]], 10.0, 'expected shape (n_u, n_x) = (1, 2) but found (2, 1)'),
    ([math.nan, 0.0], 10.0, 'expected finite entries but found NaN/Inf at (row, col) [(0, 0)]'),
    ([0.0, math.inf], 10.0, 'expected finite entries but found NaN/Inf at (row, col) [(0, 1)]'),
    ([0.0, -11.0], 10.0, '|K[0, 1]| = 11 exceeds gain_bound 10'),
    (['a', 'b'], 10.0, 'gain: expected numbers'),
])
def test_validate_gain_refusals(gain, bound, message):
    with pytest.raises(GainError) as info:
        validate_gain(gain, N_X, N_U, bound)
    assert message in str(info.value)


def test_gain_at_bound_is_accepted():
    assert validate_gain([10.0, -10.0], N_X, N_U, 10.0)[0, 1] == -10.0


# -- Float64MultiArray layout ----------------------------------------------------------------

def test_multiarray_round_trip_and_layout():
    gain = np.array([[1.0, -2.0, 3.0], [0.5, 0.25, -0.125]])
    data, dims, offset = gain_to_fields(gain)
    assert dims == [('rows', 2, 6), ('cols', 3, 3)]
    assert offset == 0
    assert data == [1.0, -2.0, 3.0, 0.5, 0.25, -0.125]
    K, u_bar = policy_from_multiarray(data, dims, offset, 3, 2)
    np.testing.assert_array_equal(K, gain)
    np.testing.assert_array_equal(u_bar, np.zeros(2))


@pytest.mark.parametrize('data, dims, offset, message', [
    ([1.0, 2.0], [], 0,
     "gain layout: expected 2 dimensions [('rows', n_u, n_u*n_x), ('cols', n_x, n_x)] = "
     "[('rows', 1, 2), ('cols', 2, 2)] but found 0"),
    ([1.0, 2.0], [('rows', 1, 2)], 0, 'expected 2 dimensions'),
    ([1.0, 2.0], [('cols', 2, 2), ('rows', 1, 2)], 0,
     "expected labels ('rows', 'cols') or ('rows', 'cols_offset') but found ('cols', 'rows')"),
    ([1.0, 2.0], [('rows', 1, 2, 9), ('cols', 2, 2)], 0,
     'expected (label, size, stride) per dimension'),
    ([0.0, 1.0, 2.0], GOOD_DIMS, 1, 'gain layout: expected data_offset 0 but found 1'),
    ([1.0, 2.0], [('rows', 1, 3), ('cols', 2, 2)], 0,
     'strides disagree with sizes: expected (rows stride, cols stride) = (rows*cols, cols) '
     '= (2, 2) but found (3, 2)'),
    ([1.0, 2.0], [('rows', 1, 2), ('cols', 2, 1)], 0, 'strides disagree with sizes'),
    ([1.0, 2.0, 3.0], GOOD_DIMS, 0, 'layout describes 1 x 2 = 2 values but data has 3'),
    ([1.0], GOOD_DIMS, 0, 'layout describes 1 x 2 = 2 values but data has 1'),
    ([1.0, 2.0, 3.0, 4.0], [('rows', 2, 4), ('cols', 2, 2)], 0,
     'gain size: expected (rows, cols) = (n_u, n_x) = (1, 2) but found (2, 2)'),
    ([1.0, 2.0, 3.0], [('rows', 1, 3), ('cols', 3, 3)], 0,
     'gain size: expected (rows, cols) = (n_u, n_x) = (1, 2) but found (1, 3)'),
    ([math.nan, 1.0], GOOD_DIMS, 0, 'expected finite entries but found NaN/Inf'),
    ([1.0, 1e4], GOOD_DIMS, 0, '|K[0, 1]| = 10000 exceeds gain_bound 1000'),
])
def test_multiarray_refusals(data, dims, offset, message):
    with pytest.raises(GainError) as info:
        policy_from_multiarray(data, dims, offset, N_X, N_U, 1e3)
    assert message in str(info.value)


# -- GainState ------------------------------------------------------------------------------

def test_gain_state_versions_sources_and_refusals():
    state = GainState([0.0, 0.0], N_X, N_U, 10.0)
    assert (state.version, state.source, state.refused_count, state.last_refusal) == \
        (0, 'initial', 0, '')
    assert state.offer([1.0, 2.0], 'parameter') == (True, '')
    assert (state.version, state.source) == (1, 'parameter')
    accepted, reason = state.offer([1.0, 20.0], 'topic')
    assert not accepted and 'exceeds gain_bound 10' in reason
    assert state.last_refusal == reason
    assert (state.version, state.refused_count) == (1, 1)
    np.testing.assert_array_equal(state.gain, [[1.0, 2.0]])
    data, dims, offset = gain_to_fields([[3.0, 4.0]])
    assert state.offer_multiarray(data, dims, offset) == (True, '')
    assert (state.version, state.source) == (2, 'topic')
    accepted, reason = state.offer_multiarray(data, [], offset)
    assert not accepted and 'expected 2 dimensions' in reason
    assert (state.version, state.refused_count) == (2, 2)
    np.testing.assert_array_equal(state.gain, [[3.0, 4.0]])


def test_gain_state_bound_changes():
    state = GainState([5.0, 0.0], N_X, N_U, 10.0)
    with pytest.raises(ValueError, match='gain in force has max'):
        state.set_gain_bound(4.0)
    assert state.gain_bound == 10.0
    # K and a tighter bound offered together: checked against the new bound, both applied.
    assert state.offer([1.0, 1.0], 'parameter', gain_bound=2.0) == (True, '')
    assert state.gain_bound == 2.0
    accepted, reason = state.offer([3.0, 0.0], 'parameter')
    assert not accepted and 'exceeds gain_bound 2' in reason
    accepted, reason = state.offer([1.0, 0.0], 'parameter', gain_bound=-1.0)
    assert not accepted and 'gain_bound: expected a positive finite number' in reason
    assert (state.version, state.gain_bound, state.refused_count) == (1, 2.0, 2)


def test_gain_state_refuses_bad_initial_gain_and_source():
    with pytest.raises(GainError, match='found 3'):
        GainState([0.0, 0.0, 0.0], N_X, N_U, 10.0)
    with pytest.raises(ValueError, match='source'):
        GainState([0.0, 0.0], N_X, N_U, 10.0).offer([1.0, 1.0], 'elsewhere')


def test_gain_state_concurrent_offers_count_every_version_once():
    """Writers race; every accepted gain gets one version and readers never see a tear."""
    state = GainState([0.0, 0.0], N_X, N_U, 1e6)
    writers, offers_each = 4, 300
    stop = threading.Event()
    torn = []

    def write(writer):
        for i in range(offers_each):
            value = float(writer * offers_each + i)
            # Every gain has equal entries, so a reader mixing two gains would notice.
            state.offer([value, value], 'topic')
            state.offer([value, math.nan], 'topic')  # refused

    def read():
        last_version = -1
        while not stop.is_set():
            record = state.current
            if record.gain[0, 0] != record.gain[0, 1] or record.version < last_version:
                torn.append(record)
            last_version = record.version

    reader = threading.Thread(target=read)
    reader.start()
    threads = [threading.Thread(target=write, args=(w,)) for w in range(writers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30.0)
    stop.set()
    reader.join(timeout=10.0)
    assert not torn
    assert state.version == writers * offers_each
    assert state.refused_count == writers * offers_each


# -- states, inputs, noise --------------------------------------------------------------------

def test_control_input_value():
    gain = np.array([[1.0, -2.0], [0.5, 3.0]])
    x = np.array([2.0, 0.25])
    np.testing.assert_allclose(control_input(gain, x), [1.5, 1.75])
    np.testing.assert_allclose(control_input(gain, x, np.array([0.1, -0.2])), [1.6, 1.55])


def test_check_state_accepts_and_refuses():
    np.testing.assert_array_equal(check_state([1.0, -2.0], 2, 10.0), [1.0, -2.0])
    for x, message in [([1.0], 'expected n_x = 2 values but found 1'),
                       ([1.0, 2.0, 3.0], 'expected n_x = 2 values but found 3'),
                       ([math.nan, 0.0], 'found NaN/Inf at index [0]'),
                       ([0.0, -math.inf], 'found NaN/Inf at index [1]'),
                       ([0.0, 11.0], 'max |x_i| = 11 exceeds state_bound 10')]:
        with pytest.raises(StateError) as info:
            check_state(x, 2, 10.0)
        assert message in str(info.value)


def test_parse_covariance_forms_and_refusals():
    np.testing.assert_array_equal(parse_covariance([0.5, 0.25], 2), np.diag([0.5, 0.25]))
    np.testing.assert_array_equal(parse_covariance([0.5, 0.1, 0.1, 0.25], 2),
                                  [[0.5, 0.1], [0.1, 0.25]])
    for bad, message in [([0.1, 0.2, 0.3], 'V: expected n_u = 2 diagonal values or '
                          'n_u*n_u = 4 row-major values but found 3'),
                         ([-1.0, 1.0], 'positive semidefinite'),
                         ([1.0, 0.5, 0.0, 1.0], 'symmetric'),
                         ([math.nan, 1.0], 'finite')]:
        with pytest.raises(ValueError) as info:
            parse_covariance(bad, 2)
        assert message in str(info.value)


def test_noise_covariance_matches_V():
    """Empirical covariance of 200000 draws is within 0.01 of V (about 10 standard errors)."""
    covariance = np.array([[0.5, 0.2], [0.2, 0.3]])
    samples = ExplorationNoise(covariance.reshape(-1), 2, seed=3).sample(200000)
    assert samples.shape == (200000, 2)
    np.testing.assert_allclose(samples.mean(axis=0), 0.0, atol=0.01)
    np.testing.assert_allclose(np.cov(samples.T), covariance, atol=0.01)


def test_noise_is_seeded_and_handles_singular_V():
    first = ExplorationNoise([0.05], 1, seed=7)
    second = ExplorationNoise([0.05], 1, seed=7)
    draws = [first.sample() for _ in range(5)]
    np.testing.assert_array_equal(draws, [second.sample() for _ in range(5)])
    assert not np.array_equal(draws, [ExplorationNoise([0.05], 1, 8).sample()
                                      for _ in range(5)])
    np.testing.assert_array_equal(ExplorationNoise([0.0, 0.0], 2, 0).sample(10), 0.0)
    # Rank one: all the variance lies along (1, 1).
    samples = ExplorationNoise([1.0, 1.0, 1.0, 1.0], 2, 0).sample(1000)
    np.testing.assert_allclose(samples[:, 0], samples[:, 1], atol=1e-12)
    assert samples[:, 0].std() > 0.5


def test_affine_policy_from_the_topic_carries_its_offset():
    from dc_controller.gain import GainState
    state = GainState([0.0, 0.0], 2, 1, 10.0)
    taken, reason = state.offer_multiarray(*gain_to_fields([[1.0, -2.0]], [0.5]))
    assert taken, reason
    assert state.offset.tolist() == [0.5] and state.current.offset.tolist() == [0.5]
    u = control_input(state.gain, np.array([1.0, 1.0]), np.array([0.1]), state.offset)
    assert u.tolist() == pytest.approx([1.0 - 2.0 + 0.5 + 0.1])
    # A linear gain (topic or parameter) makes the policy linear again.
    assert state.offer([1.0, 1.0], 'parameter')[0]
    assert state.offset.tolist() == [0.0]
    # A bad offset is refused and counted; the policy in force stays.
    taken, reason = state.offer_multiarray(*gain_to_fields([[1.0, 1.0]], [float('nan')]))
    assert not taken and 'offset: expected finite' in reason
    taken, reason = state.offer_multiarray(*gain_to_fields([[1.0, 1.0]], [50.0]))
    assert not taken and 'exceeds gain_bound' in reason
    assert state.refused_count == 2 and state.gain.tolist() == [[1.0, 1.0]]
    with pytest.raises(ValueError, match='gain in force'):
        state.offer([0.0, 0.0], 'parameter', offset=[5.0]) and state.set_gain_bound(1.0)
