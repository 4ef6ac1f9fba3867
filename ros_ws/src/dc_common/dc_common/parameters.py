"""
A declarative parameter schema, one for every node of the loop (no rclpy).

A node's parameters are a tuple of :class:`ParameterSpec`: name, default, description,
whether it is fixed at start-up, the check that turns a raw value into a valid one (or says,
naming nothing but the expectation, why not) and, where ROS can express it, the range that
``ros2 param describe`` shows. :mod:`dc_common.node_parameters` builds the
``ParameterDescriptor`` of each entry and declares them; :func:`check_values` validates a
whole set of values the same way at start-up, at run time and in tests.

Every invalid value is one :class:`ParameterError`: ``str(error)`` is ``'NAME: expected ...
but found ...'``, and ``error.name`` (``error.parameter``) is the parameter. A check below
the schema (:mod:`dc_common.validation`, the design settings) raises a
:class:`~dc_common.validation.NamedValueError`, whose ``parameter`` becomes the
:class:`ParameterError`'s name (:meth:`ParameterError.of`): no name is read from a message.
"""

from dataclasses import dataclass
import math
import numbers
from typing import Callable, Optional

from dc_common.affinity import PARAMETER as AFFINITY_PARAMETER, parse_cpu_set
from dc_common.validation import input_limits, NamedValueError
import numpy as np

KINDS = ('bool', 'integer', 'double', 'string', 'double_array', 'integer_array',
         'string_array')
INT64_MAX = 2 ** 63 - 1
DOUBLE_MAX = float(np.finfo(float).max)


class ParameterError(NamedValueError):
    """A parameter value is invalid; ``name`` is the parameter, the message the expectation."""

    def __init__(self, name, message):
        super().__init__(name, message)
        self.name = name
        self.message = message

    @classmethod
    def of(cls, error, name=None):
        """
        Return the :class:`ParameterError` of a :class:`NamedValueError`.

        It names the parameter the error names, or ``name`` where the node's parameter is
        called otherwise (``linear.A`` for a model's ``A``).
        """
        return cls(error.parameter if name is None else name, error.expectation)

    @classmethod
    def wrap(cls, name, error):
        """Return the :class:`ParameterError` of ``error``, without a repeated ``name:``."""
        text = str(error)
        prefix = name + ': '
        return cls(name, text[len(prefix):] if text.startswith(prefix) else text)


@dataclass(frozen=True)
class ParameterSpec:
    """
    One parameter of a node.

    Attributes
    ----------
    name : str
        The ROS parameter name.
    default : object
        Its value when none is given (arrays as tuples, so the spec stays immutable).
    description : str
        What it is, for ``ros2 param describe`` and ``docs/interfaces.md``.
    kind : str
        One of :data:`KINDS`: the type ``ros2 param describe`` shows (a value of another
        type reaches :attr:`check`, which says what was expected).
    check : callable
        ``check(value) -> value``: the valid value, or ``ValueError`` with the expectation.
    read_only : bool
        Fixed at start-up (``ros2 param set`` is refused; restart the node to change it).
    ros_range : tuple of (low, high), optional
        Inclusive range for the descriptor's ``integer_range`` / ``floating_point_range``,
        where ROS can express the bound; :attr:`check` is the full rule (open ends too).

    """

    name: str
    default: object
    description: str
    kind: str
    check: Callable
    read_only: bool = False
    ros_range: Optional[tuple] = None

    def __post_init__(self):
        """Check the kind."""
        if self.kind not in KINDS:
            raise ValueError('kind: expected one of %s but found %r' % (KINDS, self.kind))

    def validate(self, value):
        """Return ``check(value)``, raising :class:`ParameterError` naming this parameter."""
        try:
            return self.check(value)
        except ParameterError:
            raise
        except (TypeError, ValueError) as error:
            raise ParameterError.wrap(self.name, error) from None


def check_values(schema, values):
    """
    Validate ``values`` against ``schema``; return every parameter's checked value.

    Parameters
    ----------
    schema : sequence of ParameterSpec
        The node's parameters.
    values : dict
        Name to raw value; missing names take the default.

    Raises
    ------
    ParameterError
        An unknown name, or the first invalid value in schema order.

    """
    known = {spec.name: spec for spec in schema}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError(unknown[0], 'unknown parameter (known: %s)'
                             % ', '.join(sorted(known)))
    return {spec.name: spec.validate(values.get(spec.name, spec.default)) for spec in schema}


def check_absolute_topic(name, topic):
    """
    Return the topic name ``topic``, the value of parameter ``name``, if it is absolute.

    Raises
    ------
    ParameterError
        It does not start with ``/`` or holds a space.

    """
    if not topic.startswith('/') or ' ' in topic:
        raise ParameterError(name, 'expected an absolute topic name but found %r' % topic)
    return topic


def limits_parameters(u_min, u_max, n_u):
    """
    Return the checked ``(low, high)`` of parameters ``u_min`` and ``u_max`` (any node).

    :func:`dc_common.validation.input_limits`, with its error as a :class:`ParameterError`
    naming the parameter the message is about.
    """
    try:
        return input_limits(u_min, u_max, n_u)
    except NamedValueError as error:
        raise ParameterError.of(error) from None


OPERATING_POINT_TEXT = ('operating point: the loop regulates x to x_eq with u = u_eq + K (x - '
                        'x_eq) + v')


def operating_point_parameters(read_only=True):
    """Return the specs of ``x_eq`` and ``u_eq`` (empty: zeros), the same on every node."""
    return (floats('x_eq', 'operating point state, n_x values (empty: zeros); ' +
                   OPERATING_POINT_TEXT, read_only=read_only),
            floats('u_eq', 'operating point input, n_u values (empty: zeros)',
                   read_only=read_only))


def operating_point(x_eq, u_eq, n_x, n_u):
    """
    Return the checked ``(x_eq (n_x,), u_eq (n_u,))`` of parameters ``x_eq`` and ``u_eq``.

    Empty values are zeros; any other size is refused naming the parameter.
    """
    point = []
    for name, values, size, dimension in (('x_eq', x_eq, n_x, 'n_x'),
                                          ('u_eq', u_eq, n_u, 'n_u')):
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.size == 0:
            values = np.zeros(size)
        if values.size != size:
            raise ParameterError(name, 'expected %s = %d values (or none: zeros) but found %d'
                                 % (dimension, size, values.size))
        if not np.all(np.isfinite(values)):
            raise ParameterError(name, 'expected finite values but found %s' % values.tolist())
        values.setflags(write=False)
        point.append(values)
    return tuple(point)


def defaults(schema):
    """Return ``{name: default}`` of ``schema``."""
    return {spec.name: spec.default for spec in schema}


# -- checks ---------------------------------------------------------------------------------

def _is_number(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def integer(name, default, description, minimum=0, maximum=INT64_MAX, read_only=False):
    """Return the spec of an integer parameter in ``[minimum, maximum]``."""
    expectation = ('an integer >= %d' % minimum if maximum == INT64_MAX else
                   'an integer in [%d, %d]' % (minimum, maximum))

    def check(value):
        if (isinstance(value, bool) or not isinstance(value, numbers.Integral)
                or not minimum <= value <= maximum):
            raise ValueError('expected %s but found %r' % (expectation, value))
        return int(value)
    return ParameterSpec(name, default, description, 'integer', check, read_only,
                         (minimum, maximum))


def number(name, default, description, expectation, low=0.0, high=math.inf, open_low=True,
           read_only=False):
    """
    Return the spec of a finite double in ``(low, high]`` (``[low, high]`` if not ``open_low``).

    Integers are accepted (a YAML ``100`` for ``100.0``). ``expectation`` is the phrase of
    the message, e.g. ``'a positive number of seconds'``.
    """
    def check(value):
        if not _is_number(value) or not math.isfinite(value) or value < low or \
                (open_low and value == low) or value > high:
            raise ValueError('expected %s but found %r' % (expectation, value))
        return float(value)
    return ParameterSpec(name, default, description, 'double', check, read_only,
                         (low, high if math.isfinite(high) else DOUBLE_MAX))


def choice(name, default, description, options, read_only=False):
    """Return the spec of a string parameter that is one of ``options``."""
    options = tuple(options)

    def check(value):
        if not isinstance(value, str) or value not in options:
            raise ValueError('expected one of %s but found %r'
                             % (', '.join(repr(option) for option in options), value))
        return value
    return ParameterSpec(name, default, description, 'string', check, read_only)


def flag(name, default, description, read_only=False):
    """Return the spec of a boolean parameter."""
    def check(value):
        if not isinstance(value, bool):
            raise ValueError('expected true or false but found %r' % (value,))
        return value
    return ParameterSpec(name, default, description, 'bool', check, read_only)


def text(name, default, description, read_only=False):
    """Return the spec of a free string parameter."""
    def check(value):
        if not isinstance(value, str):
            raise ValueError('expected a string but found %r' % (value,))
        return value
    return ParameterSpec(name, default, description, 'string', check, read_only)


def floats(name, description, default=(), read_only=False, finite=True):
    """
    Return the spec of a double array, returned as a flat float ndarray.

    Integers are accepted; the empty array is valid (it means "the default" to the nodes).
    ``finite=False`` leaves NaN and Inf to a later check that says more (a gain's entries).
    """
    def check(value):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            raise ValueError('expected an array of numbers but found %r' % (value,))
        values = list(value)
        if not all(_is_number(item) for item in values):
            raise ValueError('expected an array of numbers but found %r' % (values,))
        array = np.asarray(values, dtype=float).reshape(-1)
        if finite and not np.all(np.isfinite(array)):
            raise ValueError('expected finite values but found NaN or Inf')
        return array
    return ParameterSpec(name, tuple(default), description, 'double_array', check, read_only)


def strings(name, description, default=(), check_list=None, read_only=False):
    """
    Return the spec of a string array (a list of str), checked by ``check_list``.

    ``check_list(list of str)`` returns the value to keep (default: the list).
    """
    def check(value):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            raise ValueError('expected an array of strings but found %r' % (value,))
        values = list(value)
        if not all(isinstance(item, str) for item in values):
            raise ValueError('expected an array of strings but found %r' % (values,))
        return values if check_list is None else check_list(values)
    return ParameterSpec(name, tuple(default), description, 'string_array', check, read_only)


def integers(name, description, check_list=None, read_only=False):
    """
    Return the spec of an integer array (default empty), checked by ``check_list``.

    ``check_list(list of int)`` returns the value to keep (default: the list).
    """
    def check(value):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
            raise ValueError('expected an array of integers but found %r' % (value,))
        values = list(value)
        if any(isinstance(item, bool) or not isinstance(item, numbers.Integral)
               for item in values):
            raise ValueError('expected an array of integers but found %r' % (values,))
        values = [int(item) for item in values]
        return values if check_list is None else check_list(values)
    return ParameterSpec(name, (), description, 'integer_array', check, read_only)


# -- the parameters every node of the loop has -------------------------------------------

EXECUTORS = ('single', 'events')
EXECUTOR_PARAMETER = 'executor'
COMMON_PARAMETERS = (
    choice(EXECUTOR_PARAMETER, EXECUTORS[0],
           "rclpy executor: 'single' (SingleThreadedExecutor) or 'events' (EventsExecutor, "
           'cheaper per message)', EXECUTORS, read_only=True),
    integers(AFFINITY_PARAMETER,
             'CPUs to pin every thread of this process (and the processes it starts) to, '
             'e.g. [1]; empty: leave the affinity alone', check_list=parse_cpu_set,
             read_only=True),
)
