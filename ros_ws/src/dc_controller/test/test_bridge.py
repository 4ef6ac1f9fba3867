"""The ros2_control bridge's logic: parameters, joint states to x, inputs to commands."""

from dc_common.parameters import ParameterError
from dc_controller.bridge import (bridge_config, BridgeError, command_from_input,
                                  state_from_joints, state_names)
import numpy as np
import pytest

VALID = {'joints': ['elbow', 'shoulder'], 'command_joints': ['shoulder'],
         'command_controller': 'effort_controller', 'rate_hz': 50.0}


def test_config_sizes_topic_and_period():
    config = bridge_config(VALID)
    assert (config.n_x, config.n_u) == (4, 1)
    assert config.command_topic == '/effort_controller/commands'
    assert config.period_ns == 20_000_000
    assert state_names(config) == ['elbow.position', 'shoulder.position', 'elbow.velocity',
                                   'shoulder.velocity']
    assert bridge_config(dict(VALID, fields=['velocity'])).n_x == 2


@pytest.mark.parametrize('change, name, words', [
    ({'joints': []}, 'joints', 'at least one'),
    ({'joints': ['a', 'a']}, 'joints', 'a repeats'),
    ({'joints': ['a', '']}, 'joints', 'non-empty'),
    ({'joints': 'elbow'}, 'joints', 'array of strings'),
    ({'fields': ['torque']}, 'fields', 'out of position, velocity'),
    ({'command_joints': []}, 'command_joints', 'at least one'),
    ({'command_controller': 'a/b'}, 'command_controller', 'no /'),
    ({'joint_state_topic': 'joint_states'}, 'joint_state_topic', 'absolute'),
    ({'rate_hz': 0.0}, 'rate_hz', 'positive'),
    ({'rate_hz': float('inf')}, 'rate_hz', 'finite'),
    ({'state_bound': -1.0}, 'state_bound', 'positive'),
    ({'wheels': ['x']}, 'wheels', 'unknown parameter'),
])
def test_bad_parameters_are_refused_naming_the_parameter(change, name, words):
    with pytest.raises(ParameterError) as caught:
        bridge_config(dict(VALID, **change))
    assert caught.value.name == name and words in str(caught.value)


def test_state_takes_the_chosen_joints_in_order_positions_then_velocities():
    config = bridge_config(VALID)
    x = state_from_joints(config, ['shoulder', 'wrist', 'elbow'], [1.0, 2.0, 3.0],
                          [10.0, 20.0, 30.0])
    np.testing.assert_array_equal(x, [3.0, 1.0, 30.0, 10.0])


@pytest.mark.parametrize('names, position, velocity, words', [
    (['shoulder', 'wrist'], [1.0, 2.0], [1.0, 2.0], 'no joint elbow (joints: parameter'),
    (['shoulder', 'elbow'], [1.0], [1.0, 2.0], '1 position values for 2 names'),
    (['shoulder', 'elbow'], [1.0, 2.0], [], '0 velocity values for 2 names'),
    (['shoulder', 'elbow'], [1.0, float('nan')], [1.0, 2.0], 'NaN or Inf in position of '
     'elbow'),
    (['shoulder', 'elbow'], [1.0, 2e7], [1.0, 2.0], 'exceeds state_bound'),
])
def test_mismatched_joint_states_are_refused_saying_what(names, position, velocity, words):
    with pytest.raises(BridgeError, match=words.replace('(', r'\(')):
        state_from_joints(bridge_config(VALID), names, position, velocity)


def test_commands_are_checked():
    config = bridge_config(dict(VALID, command_joints=['shoulder', 'elbow']))
    assert command_from_input(config, [0.5, -1.0]) == [0.5, -1.0]
    with pytest.raises(BridgeError, match='expected 2 values .*shoulder, elbow.* found 1'):
        command_from_input(config, [0.5])
    with pytest.raises(BridgeError, match='NaN or Inf'):
        command_from_input(config, [0.5, float('inf')])
