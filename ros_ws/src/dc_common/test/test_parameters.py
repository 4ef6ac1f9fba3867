"""The parameter schema (:mod:`dc_common.parameters`) and its declaration on a node."""

import math

from dc_common.node_parameters import declare, finish_declaration
from dc_common.parameters import (check_values, choice, flag, floats, integer, integers,
                                  number, ParameterError, text)
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.parameter import Parameter

SCHEMA = (
    integer('count', 3, 'a count', minimum=1),
    number('rate', 10.0, 'a rate', 'a rate in Hz in (0, 100]', high=100.0),
    number('gain', 0.0, 'a gain', 'a finite number >= 0', open_low=False),
    choice('mode', 'a', 'a mode', ('a', 'b')),
    flag('wait', True, 'a flag', read_only=True),
    text('where', '', 'a path', read_only=True),
    floats('weights', 'weights'),
    integers('cpus', 'cpus'),
)


def test_defaults_pass_their_own_checks():
    values = check_values(SCHEMA, {})
    assert values['count'] == 3 and values['rate'] == 10.0 and values['mode'] == 'a'
    assert values['weights'].shape == (0,) and values['cpus'] == []


@pytest.mark.parametrize('name, value, words', [
    ('count', 0, 'count: expected an integer >= 1 but found 0'),
    ('count', 2.0, 'count: expected an integer >= 1 but found 2.0'),
    ('count', True, 'count: expected an integer >= 1 but found True'),
    ('rate', 0.0, 'rate: expected a rate in Hz in (0, 100] but found 0.0'),
    ('rate', 101, 'rate: expected a rate in Hz in (0, 100] but found 101'),
    ('rate', math.nan, 'rate: expected a rate in Hz in (0, 100] but found nan'),
    ('rate', 'fast', "rate: expected a rate in Hz in (0, 100] but found 'fast'"),
    ('gain', -1.0, 'gain: expected a finite number >= 0 but found -1.0'),
    ('mode', 'c', "mode: expected one of 'a', 'b' but found 'c'"),
    ('wait', 1, 'wait: expected true or false but found 1'),
    ('where', 3, 'where: expected a string but found 3'),
    ('weights', [1.0, 'x'], "weights: expected an array of numbers but found [1.0, 'x']"),
    ('weights', [1.0, math.inf], 'weights: expected finite values'),
    ('cpus', [0.5], 'cpus: expected an array of integers but found [0.5]'),
    ('nonsense', 1, 'nonsense: unknown parameter (known: count, cpus, gain, mode, rate,'),
])
def test_every_refusal_names_the_parameter_and_the_expectation(name, value, words):
    with pytest.raises(ParameterError) as raised:
        check_values(SCHEMA, {name: value})
    assert raised.value.name == name
    assert str(raised.value).startswith(words), str(raised.value)


def test_integers_and_integer_arrays_are_accepted_where_doubles_are_expected():
    values = check_values(SCHEMA, {'rate': 50, 'gain': 0, 'weights': [1, 2]})
    assert values['rate'] == 50.0 and isinstance(values['rate'], float)
    np.testing.assert_array_equal(values['weights'], [1.0, 2.0])


def test_declaration_gives_descriptors_ranges_and_types(ros_context):
    node = rclpy.create_node('schema_declared', context=ros_context, parameter_overrides=[
        Parameter('weights', value=[1, 2])])  # an integer array reaches the checks
    try:
        values = declare(node, SCHEMA)
        check_values(SCHEMA, values)
        finish_declaration(node, SCHEMA)
        rate = node.describe_parameter('rate')
        assert rate.floating_point_range[0].from_value == 0.0
        assert rate.floating_point_range[0].to_value == 100.0
        count = node.describe_parameter('count')
        assert count.integer_range[0].from_value == 1
        assert node.describe_parameter('wait').read_only
        assert not node.describe_parameter('rate').read_only
        assert node.describe_parameter('cpus').type == ParameterType.PARAMETER_INTEGER_ARRAY
        assert node.get_parameter('cpus').type_ == Parameter.Type.INTEGER_ARRAY
        # rclpy enforces the range and the read-only flag from now on, naming the parameter
        out_of_range = node.set_parameters([Parameter('rate', value=500.0)])[0]
        assert not out_of_range.successful and 'rate' in out_of_range.reason
        frozen = node.set_parameters([Parameter('wait', value=False)])[0]
        assert not frozen.successful and 'wait' in frozen.reason
        assert node.set_parameters([Parameter('rate', value=20.0)])[0].successful
    finally:
        node.destroy_node()
