"""
The ``/dc/gain`` message of rclpy: :mod:`dc_common.gain_wire`'s fields in a ``std_msgs`` type.

The layout is not decided here: :func:`gain_message` copies the fields of
:func:`~dc_common.gain_wire.gain_to_fields` into a ``Float64MultiArray`` and
:func:`message_fields` takes them out of a received one for
:func:`~dc_common.gain_wire.policy_from_fields`.
"""

from dc_common.gain_wire import gain_to_fields
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def gain_message(K, offset=None):
    """Return ``K (n_u, n_x)`` (and an affine policy's ``offset``) as the ``/dc/gain`` message."""
    data, dims, data_offset = gain_to_fields(K, offset)
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                          for label, size, stride in dims]
    message.layout.data_offset = data_offset
    message.data = data
    return message


def message_fields(message):
    """Return ``(data, dims, data_offset)`` of a received ``Float64MultiArray``."""
    dims = [(dim.label, dim.size, dim.stride) for dim in message.layout.dim]
    return list(message.data), dims, message.layout.data_offset
