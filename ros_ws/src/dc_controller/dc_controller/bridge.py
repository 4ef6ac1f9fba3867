"""
The ros2_control bridge's logic: joint states to loop states, inputs to commands (no rclpy).

A robot under ros2_control publishes ``sensor_msgs/JointState`` (``/joint_states`` from the
``joint_state_broadcaster``) and takes commands as ``std_msgs/Float64MultiArray`` on
``/<controller>/commands`` (a ``forward_command_controller``). The bridge node samples the
newest joint state at a fixed rate and publishes it as the loop's state
``x = [q_1, ..., q_m, qdot_1, ..., qdot_m]`` over the chosen ``joints`` in their order
(``fields`` say which of positions and velocities, in that order), stamped ``k * period``
like dc_plant's states; and it forwards the input ``u_k`` that answers the newest state as
the command, in the order of ``command_joints``.

Every mismatch is refused with a sentence naming what is wrong: a chosen joint missing from
the robot's message, a message whose arrays do not match its names, velocities asked for but
absent, a value that is not finite; an input of the wrong size or not finite, or answering a
state that is not the newest (stale, counted apart).
"""

from dataclasses import dataclass
import math

from dc_common.contract import command_topic
from dc_common.parameters import (check_absolute_topic, check_values, number, ParameterError,
                                  strings, text)
import numpy as np

STATE_FIELDS = ('position', 'velocity')

BRIDGE_PARAMETERS = (
    strings('joints', "the robot's joints whose state is the loop's state, in this order",
            read_only=True),
    strings('fields', "which joint values make the state, in this order: 'position', "
            "'velocity' or both", default=STATE_FIELDS, read_only=True),
    strings('command_joints', 'the joints of the forward_command_controller, in its order: '
            'one input each (n_u = their number)', read_only=True),
    text('command_controller', 'forward_command_controller', 'name of the '
         'forward_command_controller: commands go to /<name>/commands', read_only=True),
    text('joint_state_topic', '/joint_states', "topic of the robot's JointState",
         read_only=True),
    number('rate_hz', 100.0, 'rate of the loop states (one per period, stamped k * period)',
           'a positive finite number', read_only=True),
    number('state_bound', 1e6, 'largest credible |x_i|; a larger joint state is refused',
           'a positive finite number'),
    number('input_bound', 1e6, 'largest credible |u_i|; a larger input is refused, not sent',
           'a positive finite number'),
)


class BridgeError(ValueError):
    """A joint state or an input is refused; the message says what is wrong."""


@dataclass(frozen=True)
class BridgeConfig:
    """Validated parameters of the bridge (see :func:`bridge_config`)."""

    joints: tuple
    fields: tuple
    command_joints: tuple
    command_controller: str
    joint_state_topic: str
    rate_hz: float
    state_bound: float
    input_bound: float

    @property
    def n_x(self):
        """Return the state size: one value per chosen joint and field."""
        return len(self.joints) * len(self.fields)

    @property
    def n_u(self):
        """Return the input size: one per command joint."""
        return len(self.command_joints)

    @property
    def period_ns(self):
        """Return the stamp step, ``round(1e9 / rate_hz)`` ns."""
        return int(round(1e9 / self.rate_hz))

    @property
    def command_topic(self):
        """Return ``/<command_controller>/commands``."""
        return command_topic(self.command_controller)


def _names(name, values, allowed=None):
    if not values:
        raise ParameterError(name, 'expected at least one name but found none')
    if any(not value.strip() for value in values):
        raise ParameterError(name, 'expected non-empty names but found %r' % (values,))
    duplicates = sorted({value for value in values if values.count(value) > 1})
    if duplicates:
        raise ParameterError(name, 'expected distinct names but %s repeats' %
                             ', '.join(duplicates))
    if allowed is not None:
        unknown = [value for value in values if value not in allowed]
        if unknown:
            raise ParameterError(name, 'expected names out of %s but found %s'
                                 % (', '.join(allowed), ', '.join(unknown)))
    return tuple(values)


def bridge_config(values):
    """
    Check the bridge's parameters and return them as a :class:`BridgeConfig`.

    Raises
    ------
    ParameterError
        The first invalid parameter, with what was expected and what was found.

    """
    p = check_values(BRIDGE_PARAMETERS, values)
    controller = p['command_controller'].strip('/')
    if not controller or '/' in controller or ' ' in controller:
        raise ParameterError('command_controller', 'expected a controller name (no /, no '
                             'spaces) but found %r' % p['command_controller'])
    topic = check_absolute_topic('joint_state_topic', p['joint_state_topic'])
    if not math.isfinite(p['rate_hz']):
        raise ParameterError('rate_hz', 'expected a positive finite number but found %r'
                             % p['rate_hz'])
    return BridgeConfig(joints=_names('joints', p['joints']),
                        fields=_names('fields', p['fields'], STATE_FIELDS),
                        command_joints=_names('command_joints', p['command_joints']),
                        command_controller=controller, joint_state_topic=topic,
                        rate_hz=float(p['rate_hz']), state_bound=p['state_bound'],
                        input_bound=p['input_bound'])


def state_from_joints(config, names, position, velocity):
    """
    Return the loop state of one ``JointState`` (``x`` as in the module docstring).

    Parameters
    ----------
    config : BridgeConfig
        The bridge's parameters.
    names : sequence of str
        The message's ``name``.
    position, velocity : sequence of float
        The message's ``position`` and ``velocity`` (ros2_control fills both for every
        joint; a message may leave ``velocity`` empty).

    Raises
    ------
    BridgeError
        A chosen joint is missing, an array does not match ``name``, or a value is not
        finite or beyond ``state_bound``.

    """
    names = list(names)
    index = {name: i for i, name in enumerate(names)}
    missing = [joint for joint in config.joints if joint not in index]
    if missing:
        raise BridgeError('joint state: no joint %s (joints: parameter; the message has %s)'
                          % (', '.join(missing), ', '.join(names) or 'no names'))
    arrays = {'position': position, 'velocity': velocity}
    values = []
    for field in config.fields:
        array = arrays[field]
        if len(array) != len(names):
            raise BridgeError('joint state: %d %s values for %d names (fields: parameter '
                              'asks for %s)' % (len(array), field, len(names), field))
        values.extend(array[index[joint]] for joint in config.joints)
    x = np.asarray(values, dtype=float)
    largest = np.max(np.abs(x))
    if not largest <= config.state_bound:
        if not np.all(np.isfinite(x)):
            raise BridgeError('joint state: NaN or Inf in %s' % ', '.join(
                '%s of %s' % (config.fields[i // len(config.joints)],
                              config.joints[i % len(config.joints)])
                for i in np.flatnonzero(~np.isfinite(x))))
        raise BridgeError('joint state: max |value| = %.6g exceeds state_bound %.6g'
                          % (largest, config.state_bound))
    return x


def command_from_input(config, u):
    """
    Return the command data of one input ``u`` (``u_i`` for ``command_joints[i]``).

    Raises
    ------
    BridgeError
        Not ``n_u`` values, or a value not finite or beyond ``input_bound``.

    """
    u = np.asarray(u, dtype=float).reshape(-1)
    if u.size != config.n_u:
        raise BridgeError('input: expected %d values (command_joints %s) but found %d'
                          % (config.n_u, ', '.join(config.command_joints), u.size))
    largest = np.max(np.abs(u))
    if not largest <= config.input_bound:
        if not np.all(np.isfinite(u)):
            raise BridgeError('input: NaN or Inf')
        raise BridgeError('input: max |u| = %.6g exceeds input_bound %.6g'
                          % (largest, config.input_bound))
    return [float(value) for value in u]


def state_names(config):
    """Return the loop state's entry names: ``<joint>.<field>`` in the order of ``x``."""
    return ['%s.%s' % (joint, field) for field in config.fields for joint in config.joints]
