"""
ROS 2 node ``dc_controller``: answers each ``/dc/state`` with ``u = K x + v`` on ``/dc/input``.

Interface (DESIGN.md section 3):

- subscribes ``/dc/state`` (``sensor_msgs/JointState``, reliable, volatile, keep-last 1000);
- publishes ``/dc/input`` (same type and QoS): ``name = ['u1', ..]``, ``effort = u``,
  ``header.stamp`` copied from the state it answers;
- subscribes ``/dc/gain`` (``std_msgs/Float64MultiArray``, reliable, transient local, depth 1);
- publishes ``/diagnostics`` at ~1 Hz (keys ``gain_version``, ``gain``, ``refused_gains``,
  ``refused_states``, ``gain_source``, ``last_refusal``, ``inputs_published``).

Parameters (matrices flat row-major):

- ``n_x`` (int, 2), ``n_u`` (int, 1): sizes every gain and state is checked against;
  read-only after start-up;
- ``K`` (double array, zeros of length ``n_u*n_x``): the gain in force; settable at run time
  (validated, refused with a reason, the old gain stays); a gain accepted from ``/dc/gain``
  is written back here so that reading ``K`` shows the gain in force;
- ``V`` (double array, ``[0.05]``): exploration covariance, ``n_u`` diagonal or ``n_u*n_u``
  values, PSD; settable;
- ``seed`` (int, 0): seed of the noise generator; read-only;
- ``gain_bound`` (double, 1e3): largest admissible ``|K_ij|``; settable (refused if the gain
  in force exceeds the new bound);
- ``state_bound`` (double, 1e6): largest credible ``|x_i|``; a state beyond it (or NaN/Inf,
  or of the wrong length) gets no input and is counted as ``refused_states``; settable;
- ``executor`` (string, ``'single'``): the rclpy executor, ``'single'`` or ``'events'``
  (:mod:`dc_plant.executor`); read-only.

All the logic is in :mod:`dc_controller.gain`; this file converts messages and parameters.
"""

import json
import sys
import threading

from dc_controller.gain import (check_bound, check_state, control_input, ExplorationNoise,
                                GainError, GainState, parse_covariance, StateError)
from dc_plant.contract import GAIN_QOS, LOOP_QOS
from dc_plant.executor import run_node
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NODE_NAME = 'dc_controller'
DIAGNOSTICS_PERIOD_S = 1.0
READ_ONLY = ('n_x', 'n_u', 'seed')


class StartupError(ValueError):
    """A parameter is refused at start-up; the message names it and what was expected."""


class ControllerNode(Node):
    """
    State-feedback controller applying the validated gain in force.

    Parameters
    ----------
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    SystemExit
        With code 2 after logging which parameter is bad and what was expected.

    """

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        try:
            self._declare_parameters()
        except StartupError as error:
            self.get_logger().error('bad parameter at start-up: %s' % error)
            self.destroy_node()
            raise SystemExit(2) from None
        # Serialises gain changes (topic + write-back to K, or a parameter set); re-entrant
        # because writing K back runs this node's own parameter callback.
        self._apply_lock = threading.RLock()
        self._syncing_parameter = False
        self._refused_states = 0
        self._inputs_published = 0
        self._reported_refusals = (0, 0)
        self._input_names = ['u%d' % (i + 1) for i in range(self.n_u)]

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._input_pub = self.create_publisher(JointState, '/dc/input', LOOP_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, '/dc/state', self._on_state, LOOP_QOS)
        self.create_subscription(Float64MultiArray, '/dc/gain', self._on_gain, GAIN_QOS)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(
            'controller ready: n_x=%d n_u=%d K=%s V=%s seed=%d gain_bound=%g state_bound=%g'
            % (self.n_x, self.n_u, self.gain_state.gain.tolist(),
               self.noise.covariance.tolist(), self.noise.seed, self.gain_state.gain_bound,
               self.state_bound))

    # -- parameters ---------------------------------------------------------------------

    def _declare(self, name, default, kind, description, read_only=False):
        """Declare one typed parameter and return its value (StartupError on wrong type)."""
        descriptor = ParameterDescriptor(description=description, read_only=read_only)
        try:
            return self.declare_parameter(name, default, descriptor).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise StartupError('%s: expected %s (%s)' % (name, kind, error)) from None

    def _declare_parameters(self):
        """Declare and validate every parameter; build the gain state and the noise."""
        self.n_x = self._declare('n_x', 2, 'an integer >= 1',
                                 'state dimension the gain and states are checked against',
                                 read_only=True)
        self.n_u = self._declare('n_u', 1, 'an integer >= 1',
                                 'input dimension the gain is checked against', read_only=True)
        for name, size in (('n_x', self.n_x), ('n_u', self.n_u)):
            if size < 1:
                raise StartupError('%s: expected an integer >= 1 but found %d' % (name, size))
        gain = self._declare('K', [0.0] * (self.n_u * self.n_x),
                             'a double array of n_u*n_x = %d values' % (self.n_u * self.n_x),
                             'gain in force, flat row-major (n_u, n_x)')
        covariance = self._declare('V', [0.05], 'a double array of n_u or n_u*n_u values',
                                   'exploration covariance: n_u diagonal or n_u*n_u values')
        seed = self._declare('seed', 0, 'an integer', 'seed of the exploration noise',
                             read_only=True)
        gain_bound = self._declare('gain_bound', 1e3, 'a positive double',
                                   'largest admissible |K_ij|')
        state_bound = self._declare('state_bound', 1e6, 'a positive double',
                                    'largest credible |x_i|; larger states get no input')
        # Check every value and report all that are bad, not just the first.
        problems = []
        try:
            self.gain_state = GainState(gain, self.n_x, self.n_u, gain_bound)
        except GainError as error:
            problems.append('K: %s' % error)
        except ValueError as error:
            problems.append(str(error))
        try:
            self.noise = ExplorationNoise(covariance, self.n_u, seed)
        except ValueError as error:
            problems.append(str(error))
        try:
            self.state_bound = check_bound('state_bound', state_bound)
        except ValueError as error:
            problems.append(str(error))
        if problems:
            raise StartupError('; '.join(problems))

    def _on_set_parameters(self, parameters):
        """Validate a run-time parameter set as a whole; apply it only if all of it passes."""
        changes = {parameter.name: parameter.value for parameter in parameters}
        with self._apply_lock:
            if self._syncing_parameter and set(changes) == {'K'} and np.array_equal(
                    np.reshape(changes['K'], -1), self.gain_state.gain.reshape(-1)):
                # Our own write-back of a gain accepted from /dc/gain: already in force.
                return SetParametersResult(successful=True)
            frozen = sorted(set(changes) & set(READ_ONLY))
            try:
                if frozen:
                    raise ValueError('%s: read-only after start-up' % ', '.join(frozen))
                gain_bound = (check_bound('gain_bound', changes['gain_bound'])
                              if 'gain_bound' in changes else None)
                state_bound = (check_bound('state_bound', changes['state_bound'])
                               if 'state_bound' in changes else None)
                covariance = (parse_covariance(changes['V'], self.n_u)
                              if 'V' in changes else None)
                if 'K' in changes:
                    accepted, reason = self.gain_state.offer(changes['K'], 'parameter',
                                                             gain_bound)
                    if not accepted:
                        # offer() has counted this refusal already.
                        return self._refuse_parameters('K: %s' % reason, count_gain=False)
                    self._log_accepted()
                elif gain_bound is not None:
                    self.gain_state.set_gain_bound(gain_bound)
            except ValueError as error:
                return self._refuse_parameters(str(error), count_gain='K' in changes)
            if covariance is not None:
                self.noise.set_covariance(covariance)
            if state_bound is not None:
                self.state_bound = state_bound
        return SetParametersResult(successful=True)

    def _refuse_parameters(self, reason, count_gain):
        """
        Log a refused parameter set; with ``count_gain``, count it as a refused gain.

        ``count_gain`` is for a set that carried ``K`` but failed on another parameter, so
        the gain offered was refused with it.
        """
        if count_gain:
            self.gain_state.refuse('K not applied: %s' % reason)
        self.get_logger().warn('refused parameter set: %s' % reason)
        return SetParametersResult(successful=False, reason=reason)

    def _log_accepted(self):
        """Log the gain now in force."""
        record = self.gain_state.current
        self.get_logger().info('accepted gain version %d from %s: K = %s'
                               % (record.version, record.source, record.gain.tolist()))

    # -- topics -------------------------------------------------------------------------

    def _on_gain(self, msg):
        """Offer a gain from ``/dc/gain``; if accepted, write it back to parameter ``K``."""
        dims = [(dim.label, dim.size, dim.stride) for dim in msg.layout.dim]
        with self._apply_lock:
            accepted, reason = self.gain_state.offer_multiarray(
                list(msg.data), dims, msg.layout.data_offset, 'topic')
            if not accepted:
                self.get_logger().warn('refused gain from /dc/gain: %s' % reason)
                return
            self._log_accepted()
            self._syncing_parameter = True
            try:
                result = self.set_parameters([Parameter(
                    'K', Parameter.Type.DOUBLE_ARRAY,
                    self.gain_state.gain.reshape(-1).tolist())])[0]
            finally:
                self._syncing_parameter = False
        if not result.successful:
            self.get_logger().error('could not write the accepted gain back to K: %s'
                                    % result.reason)

    def _on_state(self, msg):
        """Answer a state with ``u = K x + v``, or count and warn if the state is refused."""
        try:
            state = check_state(msg.position, self.n_x, self.state_bound)
        except StateError as error:
            self._refused_states += 1
            self.get_logger().warn('no input for the state stamped %d.%09d: %s'
                                   % (msg.header.stamp.sec, msg.header.stamp.nanosec, error),
                                   throttle_duration_sec=1.0)
            return
        gain = self.gain_state.gain
        u = control_input(gain, state, self.noise.sample())
        reply = JointState()
        reply.header.stamp = msg.header.stamp
        reply.header.frame_id = msg.header.frame_id
        reply.name = self._input_names
        reply.effort = u.tolist()
        self._input_pub.publish(reply)
        self._inputs_published += 1

    def _publish_diagnostics(self):
        """Publish one ``DiagnosticStatus``; WARN if anything was refused since the last."""
        record = self.gain_state.current
        refusals = (self.gain_state.refused_count, self._refused_states)
        new_gains = refusals[0] - self._reported_refusals[0]
        new_states = refusals[1] - self._reported_refusals[1]
        self._reported_refusals = refusals
        status = DiagnosticStatus(name=self.get_name(), hardware_id=self.get_name())
        status.message = 'gain version %d from %s' % (record.version, record.source)
        status.level = DiagnosticStatus.OK
        if new_gains or new_states:
            status.level = DiagnosticStatus.WARN
            status.message += '; refused since last report: %d gain(s), %d state(s)' % (
                new_gains, new_states)
        fields = [
            ('gain_version', record.version),
            ('gain', json.dumps(record.gain.tolist())),
            ('refused_gains', refusals[0]),
            ('refused_states', refusals[1]),
            ('gain_source', record.source),
            ('last_refusal', self.gain_state.last_refusal),
            ('inputs_published', self._inputs_published),
        ]
        status.values = [KeyValue(key=key, value=str(value)) for key, value in fields]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    @property
    def refused_states(self):
        """Return how many states got no input."""
        return self._refused_states

    @property
    def inputs_published(self):
        """Return how many inputs were published on ``/dc/input``."""
        return self._inputs_published


def main(args=None):
    """Run the controller node until shutdown; exit code 2 on a bad parameter."""
    run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
