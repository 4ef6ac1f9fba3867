"""
ROS 2 node ``dc_bridge``: a ros2_control robot as the loop's plant.

- subscribes the robot's ``sensor_msgs/JointState`` (``joint_state_topic``, default
  ``/joint_states``, reliable, keep last 10);
- publishes ``/dc/state`` at ``rate_hz``: the newest joint state of the chosen ``joints``
  (:func:`dc_controller.bridge.state_from_joints`), stamped ``k * round(1e9 / rate_hz)``
  ns, ``name`` = ``<joint>.<field>``, ``effort`` = the last command it forwarded (what the
  robot holds on the step that ends with this state; empty before the first). A period in
  which no joint state arrived publishes nothing (``missed_ticks``): the stamp gap tells the
  designer that no transition spans it;
- subscribes ``/dc/input`` and forwards the input answering the newest state as
  ``std_msgs/Float64MultiArray`` to ``/<command_controller>/commands`` (a
  ``forward_command_controller``, one value per ``command_joints`` entry); an input for an
  older state is stale and dropped, a second one for the same state too;
- publishes ``/diagnostics`` at ~1 Hz (:data:`dc_common.contract.BRIDGE_DIAGNOSTICS`).

Parameters: :data:`dc_controller.bridge.BRIDGE_PARAMETERS`; every mismatch is refused with
a sentence naming the parameter or the joint (:mod:`dc_controller.bridge`).
"""

import threading

from dc_common.contract import (BRIDGE_DIAGNOSTICS, BRIDGE_NODE, DIAGNOSTICS_DEPTH,
                                DIAGNOSTICS_PERIOD_S, DIAGNOSTICS_TOPIC, INPUT_TOPIC, stamp_ns,
                                STATE_TOPIC)
from dc_common.parameters import ParameterError
from dc_common.qos import LOOP_QOS, ROBOT_QOS
from dc_common.runtime import declare_parameters, run_node
from dc_controller.bridge import (bridge_config, BRIDGE_PARAMETERS, BridgeError,
                                  command_from_input, state_from_joints, state_names)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray


class BridgeNode(Node):
    """
    Sample a robot's joint states into ``/dc/state``; forward ``/dc/input`` as commands.

    Parameters
    ----------
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    dc_common.parameters.ParameterError
        A parameter is invalid at start-up (the node is destroyed first).

    """

    NODE_NAME = BRIDGE_NODE

    def __init__(self, **node_kwargs):
        super().__init__(BRIDGE_NODE, **node_kwargs)
        try:
            self.config, self.executor_kind, self.cpus = declare_parameters(
                self, BRIDGE_PARAMETERS, bridge_config)
        except ParameterError:
            self.destroy_node()
            raise
        config = self.config
        self._lock = threading.Lock()
        self._names = state_names(config)
        self._latest = None  # newest accepted joint state, not yet published
        self._step = 0
        self._newest_stamp = None  # stamp of the newest published state
        self._answered = False  # the newest state's input was forwarded
        self._last_command = None
        self.counts = dict.fromkeys(BRIDGE_DIAGNOSTICS[:-1], 0)
        self.last_refusal = ''
        self.create_subscription(JointState, config.joint_state_topic, self._on_joint_state,
                                 ROBOT_QOS)
        self.create_subscription(JointState, INPUT_TOPIC, self._on_input, LOOP_QOS)
        self._state_pub = self.create_publisher(JointState, STATE_TOPIC, LOOP_QOS)
        self._command_pub = self.create_publisher(Float64MultiArray, config.command_topic,
                                                  ROBOT_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                      DIAGNOSTICS_DEPTH)
        self.create_timer(1.0 / config.rate_hz, self._on_tick)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(
            'bridge: %s (%s of %s) -> %s at %g Hz; %s -> %s (%s)'
            % (config.joint_state_topic, '+'.join(config.fields), ', '.join(config.joints),
               STATE_TOPIC, config.rate_hz, INPUT_TOPIC, config.command_topic,
               ', '.join(config.command_joints)))

    def _refuse(self, kind, error):
        self.counts[kind] += 1
        self.last_refusal = str(error)
        self.get_logger().warning('refused: %s' % error, throttle_duration_sec=5.0)

    def _on_joint_state(self, message):
        try:
            x = state_from_joints(self.config, message.name, message.position,
                                  message.velocity)
        except BridgeError as error:
            with self._lock:
                self._refuse('refused_joint_states', error)
            return
        with self._lock:
            self.counts['joint_states'] += 1
            self._latest = x

    def _on_tick(self):
        with self._lock:
            stamp = self._step * self.config.period_ns
            self._step += 1
            x, self._latest = self._latest, None
            if x is None:
                self.counts['missed_ticks'] += 1
                return
            self._newest_stamp, self._answered = stamp, False
            effort = [] if self._last_command is None else self._last_command
            self.counts['states_published'] += 1
        message = JointState()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10 ** 9)
        message.name = self._names
        message.position = x.tolist()
        message.effort = list(effort)
        self._state_pub.publish(message)

    def _on_input(self, message):
        stamp = stamp_ns(message.header)
        with self._lock:
            if stamp != self._newest_stamp or self._answered:
                if self._newest_stamp is not None and stamp <= self._newest_stamp:
                    self.counts['stale_inputs'] += 1
                else:
                    self._refuse('refused_inputs', BridgeError(
                        'input at stamp %d: answers no state published here' % stamp))
                return
            try:
                command = command_from_input(self.config, message.effort)
            except BridgeError as error:
                self._refuse('refused_inputs', BridgeError('%s at stamp %d' % (error, stamp)))
                return
            self._answered = True
            self._last_command = command
            self.counts['commands_forwarded'] += 1
        self._command_pub.publish(Float64MultiArray(data=command))

    def diagnostics_values(self):
        """Return the diagnostics key-value pairs (:data:`BRIDGE_DIAGNOSTICS`) as strings."""
        with self._lock:
            values = dict(self.counts, last_refusal=self.last_refusal)
        return {key: str(values[key]) for key in BRIDGE_DIAGNOSTICS}

    def _publish_diagnostics(self):
        values = self.diagnostics_values()
        status = DiagnosticStatus(name=self.get_name(), hardware_id=BRIDGE_NODE)
        status.level = DiagnosticStatus.OK
        status.message = 'forwarding' if values['commands_forwarded'] != '0' else \
            ('waiting for %s' % self.config.joint_state_topic
             if values['joint_states'] == '0' else 'waiting for /dc/input')
        if values['refused_joint_states'] != '0' or values['refused_inputs'] != '0':
            status.level = DiagnosticStatus.WARN
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


def main(args=None):
    """Run the bridge node until SIGINT/SIGTERM (exit status 2 on a bad parameter)."""
    run_node(BridgeNode, args)


if __name__ == '__main__':
    main()
