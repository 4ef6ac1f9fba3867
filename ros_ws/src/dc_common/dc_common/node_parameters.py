"""
Declare a node's :mod:`dc_common.parameters` schema on an rclpy node.

Declaration happens in two steps so that a bad value at start-up gets the schema's own
message, naming the parameter and what was expected:

1. every parameter is declared with dynamic typing and no range (so any value the user gave,
   an integer array where doubles are expected, a negative rate, reaches the checks);
2. once the node has validated the whole set, :func:`finish_declaration` gives each
   parameter its final descriptor: ``read_only`` for the ones fixed at start-up and the
   ``integer_range`` / ``floating_point_range`` that ``ros2 param describe`` shows (from
   then on rclpy enforces the range too). An empty array takes the schema's array type.
"""

import math

from dc_common.parameters import ParameterError
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.parameter import Parameter

_ARRAY_TYPES = {'double_array': Parameter.Type.DOUBLE_ARRAY,
                'integer_array': Parameter.Type.INTEGER_ARRAY,
                'string_array': Parameter.Type.STRING_ARRAY}


def descriptor(spec, final=True):
    """
    Return the ``ParameterDescriptor`` of ``spec``.

    ``final=False`` gives the declaration-time descriptor (dynamic typing, description only).
    """
    text = spec.description + (' (read-only: fixed at start-up)' if spec.read_only and final
                               else '')
    result = ParameterDescriptor(description=text, dynamic_typing=True)
    if not final:
        return result
    result.read_only = spec.read_only
    if spec.ros_range is not None:
        low, high = spec.ros_range
        if spec.kind == 'integer':
            result.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                 step=0)]
        elif spec.kind == 'double' and math.isfinite(low) and math.isfinite(high):
            result.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
    return result


def declare(node, schema):
    """
    Declare every parameter of ``schema`` on ``node`` (step 1); return ``{name: value}``.

    Raises
    ------
    ParameterError
        rclpy refused a value (it names the parameter).

    """
    values = {}
    for spec in schema:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        try:
            parameter = node.declare_parameter(spec.name, default, descriptor(spec, final=False))
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ParameterError(spec.name, 'refused by rclpy (%s)' % error) from None
        values[spec.name] = parameter.value
    return values


def finish_declaration(node, schema):
    """
    Give every parameter of ``schema`` its final descriptor (step 2).

    A read-only parameter has its final descriptor already (rclpy refuses a new one): a
    managed node configured again after a cleanup finishes its declaration again.
    """
    for spec in schema:
        if node.describe_parameter(spec.name).read_only:
            continue
        parameter = node.get_parameter(spec.name)
        if spec.kind in _ARRAY_TYPES and not len(parameter.value or ()):
            # An empty list declares as a byte array; say which array it is.
            node.set_parameters([Parameter(spec.name, _ARRAY_TYPES[spec.kind], [])])
        node.set_descriptor(spec.name, descriptor(spec))


def changes(parameters):
    """Return ``{name: value}`` of a run-time parameter set."""
    return {parameter.name: parameter.value for parameter in parameters}


def refused(error):
    """Return the ``SetParametersResult`` refusing a set, with ``error`` as the reason."""
    return SetParametersResult(successful=False, reason='invalid parameter %s' % (error,))


def accepted():
    """Return the ``SetParametersResult`` of an accepted set."""
    return SetParametersResult(successful=True)
