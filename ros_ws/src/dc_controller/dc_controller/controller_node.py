"""
ROS 2 node ``dc_controller``: answers each ``/dc/state`` with ``u = K x + v`` on ``/dc/input``.

Interface (docs/interfaces.md):

- subscribes ``/dc/state`` (``sensor_msgs/JointState``, reliable, volatile, keep-last 1000);
- publishes ``/dc/input`` (same type and QoS): ``name = ['u1', ..]``, ``effort = u``,
  ``header.stamp`` copied from the state it answers;
- subscribes ``/dc/gain`` (``std_msgs/Float64MultiArray``, reliable, transient local, depth 1);
- publishes ``/diagnostics`` at ~1 Hz and whenever its ``/dc/state`` reader or ``/dc/input``
  writer matches a peer (keys :data:`dc_common.contract.CONTROLLER_DIAGNOSTICS`; the plant's
  first step waits for the matched counts);
- with ``supervise: true``, watches each new gain on probation and reverts a misbehaving one
  to the last gain that held (:mod:`dc_controller.supervisor`), publishing each event
  (``revert``, ``held``) as JSON on the latched ``/dc_controller/supervisor``
  (``std_msgs/String``).

Parameters: :mod:`dc_controller.config` (and the common ``executor`` and ``cpu_affinity``,
:mod:`dc_common.runtime`). ``K`` (the gain in force), ``V``, ``gain_bound`` and
``state_bound`` may change at run time; a set is validated as a whole and applied only if all
of it passes (the old values stay). A gain accepted from ``/dc/gain`` is written back to
``K``, so reading ``K`` shows the gain in force.

All the logic is in :mod:`dc_controller.gain`; this file converts messages and parameters
(:class:`ControllerLogic`). The managed variant (:mod:`dc_controller.controller_lifecycle_node`)
runs the same logic: ``configure`` builds it, and it answers states only while active.
"""

import json
import threading

from dc_common.contract import (CONTROLLER_NODE, DIAGNOSTICS_DEPTH, DIAGNOSTICS_PERIOD_S,
                                DIAGNOSTICS_TOPIC, entry_names, GAIN_TOPIC, INPUT_NAME_PREFIX,
                                INPUT_TOPIC, stamp_ns, STATE_TOPIC, SUPERVISOR_TOPIC_SUFFIX)
from dc_common.gain_message import message_fields
from dc_common.node_parameters import accepted, changes as parameter_changes, refused
from dc_common.parameters import ParameterError
from dc_common.qos import GAIN_QOS, LOOP_QOS
from dc_common.runtime import ActiveNode, check_declared, declare_unchecked, run_node
from dc_common.validation import has_limits
from dc_controller.config import (check_runtime, controller_config, CONTROLLER_PARAMETERS,
                                  RUNTIME_PARAMETERS)
from dc_controller.gain import (check_state, control_input, ExplorationNoise, GainState,
                                StateError)
from dc_controller.supervisor import event_json, Supervisor
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

# Why a managed controller that is not active refuses a gain (it holds the one in force).
INACTIVE_REFUSAL = 'the controller is not active: the gain in force is held'


class ControllerLogic:
    """
    The controller's topics, run-time parameters and diagnostics, mixed into an rclpy node.

    Shared by the plain :class:`ControllerNode` (:class:`dc_common.runtime.ActiveNode`) and
    the managed :class:`dc_controller.controller_lifecycle_node.ManagedControllerNode`
    (``rclpy.lifecycle.LifecycleNode``): construction declares the parameters,
    :meth:`_configure` checks them and builds the I/O, :meth:`_unconfigure` destroys it.
    ``/dc/input`` is a lifecycle publisher: while it is not activated the controller answers
    no state and takes no gain (:attr:`active`).

    Constructed with the keyword arguments of :class:`rclpy.node.Node`; it raises
    :class:`dc_common.parameters.ParameterError` (the node destroyed first) when rclpy
    refuses a value at declaration, or on a bad ``executor`` or ``cpu_affinity``.
    """

    NODE_NAME = CONTROLLER_NODE

    def __init__(self, **node_kwargs):
        super().__init__(CONTROLLER_NODE, **node_kwargs)
        self._io = ()
        try:
            self.executor_kind, self.cpus = declare_unchecked(self, CONTROLLER_PARAMETERS)
        except ParameterError:
            self.destroy_node()
            raise

    @property
    def active(self):
        """Tell whether states are answered and gains taken (``/dc/input`` is activated)."""
        return self._input_pub.is_activated

    def _configure(self):
        """
        Check the parameters as a whole; build the gain state, the supervisor and the I/O.

        Raises
        ------
        dc_common.parameters.ParameterError
            A parameter is invalid (nothing is built).

        """
        config = check_declared(self, CONTROLLER_PARAMETERS, controller_config)
        self.n_x, self.n_u = config.n_x, config.n_u
        self.gain_state = GainState(config.K, self.n_x, self.n_u, config.gain_bound)
        self.noise = ExplorationNoise(config.V, self.n_u, config.seed)
        self.state_bound = config.state_bound
        # Reading K shows the gain in force, the zero gain of an empty K too.
        self.set_parameters([Parameter('K', Parameter.Type.DOUBLE_ARRAY,
                                       self.gain_state.gain.reshape(-1).tolist())])
        # Serialises gain changes (topic + write-back to K, or a parameter set); re-entrant
        # because writing K back runs this node's own parameter callback.
        self._apply_lock = threading.RLock()
        self._syncing_parameter = False
        self._refused_states = 0
        self._inputs_published = 0
        self._reported_refusals = (0, 0, 0)
        self._input_names = entry_names(INPUT_NAME_PREFIX, self.n_u)
        # The operating point: the gain acts on x - x_eq and adds to u_eq.
        self.x_eq, self.u_eq = config.x_eq, config.u_eq
        # Actuator limits: the input published (and recorded) is the one the plant applies.
        self._limits = config.limits
        self._limited = has_limits(config.limits)
        # The supervisor judges deviations: its prediction clips u - u_eq to the limits
        # shifted by u_eq, as the input published is clipped.
        self.supervisor = Supervisor(
            config.supervisor, self.gain_state.gain,
            input_limits=(config.limits[0] - self.u_eq, config.limits[1] - self.u_eq)
            if self._limited else None)
        self._clipped_steps = 0
        self._supervisor_pub = self.create_publisher(String, '~' + SUPERVISOR_TOPIC_SUFFIX,
                                                     GAIN_QOS)

        self.add_on_set_parameters_callback(self._on_set_parameters)
        # A match is reported at once (diagnostics): the plant's first step waits for it.
        self._input_pub = self.create_lifecycle_publisher(
            JointState, INPUT_TOPIC, LOOP_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                      DIAGNOSTICS_DEPTH)
        self._state_sub = self.create_subscription(
            JointState, STATE_TOPIC, self._on_state, LOOP_QOS,
            event_callbacks=SubscriptionEventCallbacks(matched=self._on_matched))
        self._io = (self._supervisor_pub, self._input_pub, self._diagnostics_pub,
                    self._state_sub,
                    self.create_subscription(Float64MultiArray, GAIN_TOPIC, self._on_gain,
                                             GAIN_QOS),
                    self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics))
        self.get_logger().info(
            'controller ready: n_x=%d n_u=%d K=%s V=%s seed=%d gain_bound=%g state_bound=%g'
            % (self.n_x, self.n_u, self.gain_state.gain.tolist(),
               self.noise.covariance.tolist(), self.noise.seed, self.gain_state.gain_bound,
               self.state_bound))

    def _unconfigure(self):
        """Destroy the I/O :meth:`_configure` built, if any (a managed node's cleanup)."""
        if not self._io:
            return
        self.remove_on_set_parameters_callback(self._on_set_parameters)
        for entity in self._io:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            else:
                # Also drops a lifecycle publisher from the transitions.
                self.destroy_lifecycle_publisher(entity)
        self._io = ()

    # -- parameters ---------------------------------------------------------------------

    def _on_set_parameters(self, parameters):
        """Validate a run-time parameter set as a whole; apply it only if all of it passes."""
        changes = {name: value for name, value in parameter_changes(parameters).items()
                   if name in RUNTIME_PARAMETERS}
        with self._apply_lock:
            if self._syncing_parameter and set(changes) == {'K'} and np.array_equal(
                    np.reshape(changes['K'], -1), self.gain_state.gain.reshape(-1)):
                # Our own write-back of a gain accepted from /dc/gain: already in force.
                return accepted()
            try:
                checked = {name: check_runtime(name, value, self.n_u)
                           for name, value in changes.items()}
                gain_bound = checked.get('gain_bound')
                if 'K' in checked and not self.active:
                    self.gain_state.refuse(INACTIVE_REFUSAL)
                    return self._refuse_parameters(ParameterError('K', INACTIVE_REFUSAL),
                                                   count_gain=False)
                if 'K' in checked:
                    taken, reason = self.gain_state.offer(checked['K'], 'parameter', gain_bound)
                    if not taken:
                        # offer() has counted this refusal already.
                        return self._refuse_parameters(ParameterError('K', reason),
                                                       count_gain=False)
                    self._log_accepted()
                    self._start_probation()
                elif gain_bound is not None:
                    try:
                        self.gain_state.set_gain_bound(gain_bound)
                    except ValueError as error:
                        raise ParameterError.wrap('gain_bound', error) from None
            except ParameterError as error:
                return self._refuse_parameters(error, count_gain='K' in changes)
            if 'V' in checked:
                self.noise.set_covariance(checked['V'])
            if 'state_bound' in checked:
                self.state_bound = checked['state_bound']
        return accepted()

    def _refuse_parameters(self, reason, count_gain):
        """
        Log a refused parameter set; with ``count_gain``, count it as a refused gain.

        ``count_gain`` is for a set that carried ``K`` but failed on another parameter, so
        the gain offered was refused with it.
        """
        if count_gain:
            self.gain_state.refuse('K not applied: %s' % reason)
        self.get_logger().warn('refused parameter set: %s' % reason)
        return refused(reason)

    def _log_accepted(self):
        """Log the gain now in force."""
        record = self.gain_state.current
        self.get_logger().info('accepted gain version %d from %s: K = %s%s'
                               % (record.version, record.source, record.gain.tolist(),
                                  ', u_bar = %s' % record.offset.tolist()
                                  if np.any(record.offset) else ''))

    # -- topics -------------------------------------------------------------------------

    def _on_gain(self, msg):
        """Offer a gain from ``/dc/gain``; if accepted, write it back to parameter ``K``."""
        data, dims, data_offset = message_fields(msg)
        with self._apply_lock:
            if not self.active:
                self.gain_state.refuse(INACTIVE_REFUSAL)
                self.get_logger().warn('refused gain from /dc/gain: %s' % INACTIVE_REFUSAL)
                return
            taken, reason = self.gain_state.offer_multiarray(data, dims, data_offset, 'topic')
            if not taken:
                self.get_logger().warn('refused gain from /dc/gain: %s' % reason)
                return
            self._log_accepted()
            self._start_probation()
            self._write_back_gain()

    def _start_probation(self):
        """Put the gain now in force on probation (its policy is what the prediction steps)."""
        record = self.gain_state.current
        self.supervisor.on_switch(record.version, record.gain, record.offset)

    def _write_back_gain(self):
        """Show the gain in force in parameter ``K`` (under ``_apply_lock``)."""
        self._syncing_parameter = True
        try:
            result = self.set_parameters([Parameter(
                'K', Parameter.Type.DOUBLE_ARRAY,
                self.gain_state.gain.reshape(-1).tolist())])[0]
        finally:
            self._syncing_parameter = False
        if not result.successful:
            self.get_logger().error('could not write the gain in force back to K: %s'
                                    % result.reason)

    def _revert(self, event):
        """Restore the gain that held (the supervisor's verdict ``event``); publish why."""
        with self._apply_lock:
            taken, reason = self.gain_state.offer(event.restored_gain, 'supervisor',
                                                  offset=event.restored_offset)
            if not taken:
                self.get_logger().error('supervisor: cannot restore %s: %s'
                                        % (event.restored_gain, reason))
                return
            event = self.supervisor.reverted(event, self.gain_state.version)
            self._write_back_gain()
        self.get_logger().warn('supervisor: reverted gain version %d after %d steps to K = %s '
                               '(now version %d): %s'
                               % (event.from_version, event.steps, event.restored_gain,
                                  event.restored_version, event.reason))
        self._publish_event(event)

    def _publish_event(self, event):
        self._supervisor_pub.publish(String(data=json.dumps(event_json(event),
                                                            allow_nan=False)))

    def _on_state(self, msg):
        """Answer a state with ``u = u_eq + K (x - x_eq) + u_bar + v``, or count a refusal."""
        if not self.active:
            return  # a managed controller, not active: no input (nor noise drawn)
        try:
            state = check_state(msg.position, self.n_x, self.state_bound)
        except StateError as error:
            self._refused_states += 1
            self.get_logger().warn('no input for the state stamped %d.%09d: %s'
                                   % (msg.header.stamp.sec, msg.header.stamp.nanosec, error),
                                   throttle_duration_sec=1.0)
            return
        deviation = state - self.x_eq
        if self.supervisor.config.enabled:
            event = self.supervisor.check(deviation, stamp_ns(msg.header))
            if event is not None:
                self._revert(event)  # u_k already comes from the restored gain
        record = self.gain_state.current
        u = self.u_eq + control_input(record.gain, deviation, self.noise.sample(), record.offset)
        if self._limited:
            clipped = np.clip(u, self._limits[0], self._limits[1])
            if not np.array_equal(clipped, u):
                self._clipped_steps += 1
                u = clipped
        reply = JointState()
        reply.header.stamp = msg.header.stamp
        reply.header.frame_id = msg.header.frame_id
        reply.name = self._input_names
        reply.effort = u.tolist()
        self._input_pub.publish(reply)
        self._inputs_published += 1
        if self.supervisor.config.enabled:
            held = self.supervisor.record(deviation, u - self.u_eq, record.gain,
                                          record.version, stamp_ns(msg.header), record.offset)
            if held is not None:
                self.get_logger().info('supervisor: %s' % held.reason)
                self._publish_event(held)

    def _on_matched(self, status):
        self._publish_diagnostics()

    def _publish_diagnostics(self):
        """Publish one ``DiagnosticStatus``; WARN if anything was refused since the last."""
        record = self.gain_state.current
        refusals = (self.gain_state.refused_count, self._refused_states,
                    self.supervisor.reverts)
        new_gains = refusals[0] - self._reported_refusals[0]
        new_states = refusals[1] - self._reported_refusals[1]
        new_reverts = refusals[2] - self._reported_refusals[2]
        self._reported_refusals = refusals
        status = DiagnosticStatus(name=self.get_name(), hardware_id=CONTROLLER_NODE)
        status.message = 'gain version %d from %s%s' % (
            record.version, record.source, '' if self.active else ' (inactive: held)')
        status.level = DiagnosticStatus.OK
        if new_gains or new_states:
            status.level = DiagnosticStatus.WARN
            status.message += '; refused since last report: %d gain(s), %d state(s)' % (
                new_gains, new_states)
        if new_reverts:
            status.level = DiagnosticStatus.WARN
            status.message += '; supervisor reverted %d gain(s)' % new_reverts
        fields = [
            ('gain_version', record.version),
            ('gain', json.dumps(record.gain.tolist())),
            ('refused_gains', refusals[0]),
            ('refused_states', refusals[1]),
            ('gain_source', record.source),
            ('last_refusal', self.gain_state.last_refusal),
            ('inputs_published', self._inputs_published),
            ('supervisor', self.supervisor.state),
            ('reverts', self.supervisor.reverts),
            ('last_supervisor_event', '' if self.supervisor.last_event is None else
             '%s: %s' % (self.supervisor.last_event.kind, self.supervisor.last_event.reason)),
            ('clipped_steps', self._clipped_steps),
            ('offset', json.dumps(record.offset.tolist())),
            ('matched_state_publishers', self._state_sub.get_publisher_count()),
            ('matched_input_subscriptions', self._input_pub.get_subscription_count()),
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


class ControllerNode(ControllerLogic, ActiveNode):
    """
    State-feedback controller applying the validated gain in force, active from its start.

    Parameters
    ----------
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    dc_common.parameters.ParameterError
        A parameter is invalid at start-up (the node is destroyed first).

    """

    def __init__(self, **node_kwargs):
        super().__init__(**node_kwargs)
        try:
            self._configure()
        except ParameterError:
            self.destroy_node()
            raise


def main(args=None):
    """Run the controller node until SIGINT/SIGTERM (exit status 2 on a bad parameter)."""
    run_node(ControllerNode, args)


if __name__ == '__main__':
    main()
