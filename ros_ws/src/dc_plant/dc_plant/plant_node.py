"""
The plant node ``dc_plant``: publishes ``/dc/state``, applies ``/dc/input`` (thin adapter).

All simulation logic is in :class:`dc_plant.stepper.PlantStepper`; this node declares the
parameters (docs/interfaces.md), the QoS and the message conversion, and drives the stepper:

- ``lockstep``: publish ``x_k``, step as soon as the ``u_k`` with the same stamp arrives
  (from within the input callback, for latency); after ``input_timeout_s`` without it, step
  with the held input (counted in ``late_inputs``).
- ``realtime``: step on a timer at ``rate_hz`` with the input of the current step if it
  arrived, else the held one (counted).

Each ``/dc/state`` message carries ``position = x_k`` (as the contract says) and, as a
documented extension of the contract, **/dc/state effort = applied input of the transition
that produced this state**: the state of step ``k + 1`` carries in ``effort`` the input the
plant applied on the step ``k -> k + 1`` -- the fresh ``u_k`` (the very doubles received), or
the held input when the lockstep timeout or the realtime timer struck first (counted in
``late_inputs``). The state of step 0 and the first state after a reset (``~/reset`` or a
divergence reset) carry an empty ``effort``: no transition led to them. The designer
uses it to pair ``x_k`` with ``u_k`` whatever order the two topics arrive in, without
guessing whether ``u_k`` was in time.

Before publishing ``x_0`` the node waits until the controller (a node publishing
``/dc/input`` that subscribes ``/dc/state``) is in the graph and, with
``wait_for_designer``, node ``dc_designer`` subscribes ``/dc/state`` and ``/dc/input``;
and, since the graph lists a reader before it is matched to our endpoints, until the
``/dc/state`` publisher has as many matched subscriptions as readers are expected (the
controller, plus the designer with ``wait_for_designer``) and the ``/dc/input``
subscription has a matched publisher. The matches between the other nodes it reads off
their diagnostics (:mod:`dc_plant.startup`): the designer's readers (with
``wait_for_designer``) and, when the controller is ``dc_controller``, its reader and its
writer must report every listed peer matched. So no step goes unrecorded and ``x_0`` is not
lost.

With ``interface: ros2_control`` (a MuJoCo model, realtime) the node plays a ros2_control
robot instead (:mod:`dc_plant.robot`): it publishes ``sensor_msgs/JointState`` on
``joint_state_topic`` and takes ``std_msgs/Float64MultiArray`` commands on
``/<command_controller>/commands``, for a ``dc_bridge`` to drive; it neither publishes
``/dc/state`` nor reads ``/dc/input``, and before its first step it waits only for its
driver's endpoints (a matched reader of its joint states, a matched writer of commands).

Parameters: :mod:`dc_plant.config` (and the common ``executor`` and ``cpu_affinity``,
:mod:`dc_common.runtime`); ``rate_hz``, ``input_timeout_s`` and ``max_steps`` may change at
run time.

``~/reset`` (std_srvs/Trigger) restarts from ``x0``; the step counter goes on and skips one
step number, so consecutive stamps always mean a real transition. A diverged state is never
published.
"""

import array
import time

from dc_common.contract import (CONTROLLER_NODE, DESIGNER_NODE, DIAGNOSTICS_DEPTH,
                                DIAGNOSTICS_PERIOD_S, DIAGNOSTICS_TOPIC, entry_names, INPUT_TOPIC,
                                PLANT_NODE, PLANT_RESET_SERVICE, STATE_NAME_PREFIX, STATE_TOPIC)
from dc_common.node_parameters import accepted, changes, refused
from dc_common.parameters import ParameterError
from dc_common.qos import LOOP_QOS, ROBOT_QOS
from dc_common.runtime import declare_parameters, run_node
from dc_plant.config import (check_runtime_parameter, plant_config, PLANT_PARAMETERS,
                             RUNTIME_PARAMETERS)
from dc_plant.robot import CommandError
from dc_plant.startup import unreported_matches
from dc_plant.stepper import PlantStepper, REFUSALS
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

PEER_CHECK_PERIOD_S = 0.05
REFUSAL_WARN_PERIOD_S = 5.0


def _flag(value):
    return 'true' if value else 'false'


def _volatile_readers(infos):
    """Count the listed readers a reliable, volatile writer matches (not transient local)."""
    return sum(1 for info in infos
               if info.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL)


def _reliable_writers(infos):
    """Count the listed writers a reliable reader matches."""
    return sum(1 for info in infos
               if info.qos_profile.reliability == ReliabilityPolicy.RELIABLE)


class PlantNode(Node):
    """
    ROS 2 adapter around :class:`dc_plant.stepper.PlantStepper` (node name ``dc_plant``).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    dc_common.parameters.ParameterError
        A parameter is invalid (the node is destroyed first).

    """

    NODE_NAME = PLANT_NODE

    def __init__(self, **kwargs):
        super().__init__(PLANT_NODE, **kwargs)
        try:
            self.config, self.executor_kind, self.cpus = declare_parameters(
                self, PLANT_PARAMETERS, plant_config)
            self.stepper = PlantStepper.from_config(self.config)
        except ParameterError:
            self.destroy_node()
            raise
        self.lockstep = self.config.mode == 'lockstep'
        self.started = False
        self._reported_divergence = False

        self.robot = self.config.robot  # None: the loop's own interface
        self._state_msg = JointState()
        if self.robot is None:
            self._state_msg.name = entry_names(STATE_NAME_PREFIX, self.stepper.n_x)
            self._state_pub = self.create_publisher(JointState, STATE_TOPIC, LOOP_QOS)
            self._input_sub = self.create_subscription(JointState, INPUT_TOPIC,
                                                       self._on_input, LOOP_QOS)
        else:
            self._state_msg.name = list(self.robot.joint_names)
            self._state_pub = self.create_publisher(JointState, self.config.joint_state_topic,
                                                    ROBOT_QOS)
            self._input_sub = self.create_subscription(
                Float64MultiArray, self.config.command_topic, self._on_command, ROBOT_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                      DIAGNOSTICS_DEPTH)
        self._reset_srv = self.create_service(Trigger, PLANT_RESET_SERVICE, self._on_reset)
        self._diagnostics_timer = self.create_timer(DIAGNOSTICS_PERIOD_S,
                                                    self.publish_diagnostics)
        self._step_timer = None
        self._logged_wait = False
        self._ready_since = None  # when every peer was last found there and matched
        # The peers' reports of their own matches (dc_plant.startup), until the first step.
        self._reports = {}
        self._reports_sub = self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                                     self._on_report, DIAGNOSTICS_DEPTH)
        self._peer_timer = self.create_timer(PEER_CHECK_PERIOD_S, self._check_peers)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            'plant %s, n_x=%d, n_u=%d, mode %s, dt %g s, seed %d'
            % (self.config.model, self.stepper.n_x, self.stepper.n_u, self.config.mode,
               self.config.dt, self.config.seed))

    # -- start ------------------------------------------------------------------------------

    def missing_peers(self):
        """Return what the first step still waits for (empty when it can start)."""
        if self.robot is not None:
            return self._missing_robot_peers()
        input_writers = self.get_publishers_info_by_topic(INPUT_TOPIC)
        publishers = {(info.node_namespace, info.node_name) for info in input_writers}
        readers = self.get_subscriptions_info_by_topic(STATE_TOPIC)
        subscribers = {(info.node_namespace, info.node_name) for info in readers}
        controllers = publishers & subscribers
        missing = []
        if not controllers:
            missing.append('the controller (a node publishing %s that subscribes %s)'
                           % (INPUT_TOPIC, STATE_TOPIC))
        input_readers = self.get_subscriptions_info_by_topic(INPUT_TOPIC)
        wanted_subscriptions = 1
        if self.config.wait_for_designer:
            wanted_subscriptions = 2
            if not any(name == DESIGNER_NODE for _, name in subscribers):
                missing.append('node %s subscribing %s (wait_for_designer)'
                               % (DESIGNER_NODE, STATE_TOPIC))
            if not any(info.node_name == DESIGNER_NODE for info in input_readers):
                missing.append('node %s subscribing %s (wait_for_designer)'
                               % (DESIGNER_NODE, INPUT_TOPIC))
        # The graph shows a peer before the endpoints are matched; a message published
        # before the match would be lost, so wait for the matched counts too. A matched
        # count does not say whose reader matched, so with other readers around (a monitor)
        # wait for every listed reader that can match our volatile writer.
        wanted_subscriptions = max(wanted_subscriptions, _volatile_readers(readers))
        if self._input_sub.get_publisher_count() < 1:
            missing.append('a matched %s publisher' % INPUT_TOPIC)
        if self._state_pub.get_subscription_count() < wanted_subscriptions:
            missing.append('%d matched %s subscription(s)' % (wanted_subscriptions, STATE_TOPIC))
        # The other halves of the loop's matches, which only the peers see: the designer's
        # (wait_for_designer) and, if the controller is ours, the controller's.
        peers = []
        if self.config.wait_for_designer:
            peers.append((DESIGNER_NODE, 'designer', self._reports.get(DESIGNER_NODE)))
        if any(name == CONTROLLER_NODE for _, name in controllers):
            peers.append((CONTROLLER_NODE, 'controller', self._reports.get(CONTROLLER_NODE)))
        missing += unreported_matches(
            peers, _reliable_writers(self.get_publishers_info_by_topic(STATE_TOPIC)),
            _reliable_writers(input_writers), _volatile_readers(input_readers))
        return missing

    def _missing_robot_peers(self):
        """Return what the robot still waits for: its driver's (a ``dc_bridge``) matches."""
        missing = []
        if self._state_pub.get_subscription_count() < 1:
            missing.append('a matched %s subscription' % self.config.joint_state_topic)
        if self._input_sub.get_publisher_count() < 1:
            missing.append('a matched %s publisher' % self.config.command_topic)
        return missing

    def _on_report(self, msg):
        for status in msg.status:
            if status.name in (DESIGNER_NODE, CONTROLLER_NODE):
                self._reports[status.name] = {kv.key: kv.value for kv in status.values}

    def _check_peers(self):
        missing = self.missing_peers()
        if missing:
            self._ready_since = None
            if not self._logged_wait:
                self._logged_wait = True
                self.get_logger().info('waiting before the first step for: %s'
                                       % '; '.join(missing))
            return
        # A reader the plant cannot see matched and no peer reports (a monitor of
        # /dc/input, a controller of another name) gets start_settle_s.
        now = time.monotonic()
        if self._ready_since is None:
            self._ready_since = now
        if now - self._ready_since < self.config.start_settle_s:
            return
        self._peer_timer.cancel()
        self.destroy_timer(self._peer_timer)
        self._peer_timer = None
        self.destroy_subscription(self._reports_sub)
        self._reports_sub = None
        self._start()

    def _start(self):
        self.started = True
        self.get_logger().info('peers matched; publishing step %d' % self.stepper.k)
        self._publish_state()
        if self.lockstep:
            self._step_timer = self.create_timer(self.config.input_timeout_s, self._advance)
        else:
            self._step_timer = self.create_timer(1.0 / self.config.rate_hz, self._advance)

    # -- loop (hot path: no logging, no allocation beyond the stepper's) ----------------------

    def _publish_state(self):
        msg = self._state_msg
        if self.robot is not None:
            # A robot's joint_state_broadcaster stamps with its clock, positions and
            # velocities of its joints, no efforts.
            msg.header.stamp = self.get_clock().now().to_msg()
            position, velocity = self.robot.joint_state(self.stepper.published_state)
            msg.position = array.array('d', position)
            msg.velocity = array.array('d', velocity)
            self._state_pub.publish(msg)
            return
        msg.header.stamp.sec, msg.header.stamp.nanosec = self.stepper.stamp()
        msg.position = array.array('d', self.stepper.published_state.tolist())
        applied = self.stepper.applied_input
        msg.effort = array.array('d', () if applied is None else applied.tolist())
        self._state_pub.publish(msg)

    def _on_command(self, msg):
        if not self.started:
            return
        try:
            u = self.robot.command_input(msg.data)
        except CommandError as error:
            self.stepper.refused_inputs += 1
            self.get_logger().warning('refused %s: %s; %d refused so far'
                                      % (self.config.command_topic, error,
                                         self.stepper.refused_inputs),
                                      throttle_duration_sec=REFUSAL_WARN_PERIOD_S)
            return
        taken, reason = self.stepper.take_command(u)
        if not taken and reason in REFUSALS:
            self.get_logger().warning('refused command (%s); %d refused so far'
                                      % (reason, self.stepper.refused_inputs),
                                      throttle_duration_sec=REFUSAL_WARN_PERIOD_S)

    def _on_input(self, msg):
        if not self.started:
            return
        stepper = self.stepper
        stamp = msg.header.stamp
        stamp_k = stepper.stamp_to_k(stamp.sec, stamp.nanosec)
        taken, reason = stepper.offer_input(msg.effort, stamp_k)
        if taken:
            if self.lockstep:
                self._advance()
        elif reason in REFUSALS:
            self.get_logger().warning(
                'refused input (%s) stamped %d.%09d at step %d; %d refused so far'
                % (reason, stamp.sec, stamp.nanosec, stepper.k, stepper.refused_inputs),
                throttle_duration_sec=REFUSAL_WARN_PERIOD_S)

    def _advance(self):
        """Step once (timer: with the held input unless a fresh one came) and publish."""
        stepper = self.stepper
        stepped = stepper.step()
        if stepper.diverged and not self._reported_divergence:
            self._report_divergence()
        if stepped:
            self._publish_state()
            if self.lockstep:
                self._step_timer.reset()  # the timeout counts from the latest state
        else:
            self._step_timer.cancel()
            if stepper.finished:
                self.get_logger().info('max_steps=%d reached; stopped stepping at step %d'
                                       % (stepper.max_steps, stepper.k))
            self.publish_diagnostics()

    def _report_divergence(self):
        stepper = self.stepper
        self._reported_divergence = True
        self.get_logger().error(
            'state diverged at step %d (%s; failure set %s): %s'
            % (stepper.diverged_at_step, stepper.failure_reason, stepper.failure.describe(),
               'halted (call ~/reset to restart)' if stepper.halted
               else 'restarting from x0 (on_divergence=reset)'))
        self.publish_diagnostics()

    # -- service, parameters, diagnostics -----------------------------------------------------

    def _on_reset(self, request, response):
        stepper = self.stepper
        if not self.started:
            response.success = False
            response.message = ('not started (waiting for: %s); the state is x0 at step %d'
                                % ('; '.join(self.missing_peers()) or 'the next check',
                                   stepper.k))
            return response
        if stepper.finished:
            response.success = False
            response.message = 'max_steps=%d reached at step %d; not stepping any more' % (
                stepper.max_steps, stepper.k)
            return response
        stepper.reset()
        self._reported_divergence = False
        self._publish_state()
        self._step_timer.reset()  # re-enables it after a halt
        sec, nanosec = stepper.stamp()
        response.success = True
        response.message = 'state reset to x0 at step %d (stamp %d.%09d)' % (stepper.k, sec,
                                                                             nanosec)
        self.get_logger().info(response.message)
        return response

    def _on_set_parameters(self, parameters):
        for name, value in changes(parameters).items():
            if name not in RUNTIME_PARAMETERS:
                continue  # not ours (use_sim_time), or read-only (refused by rclpy)
            try:
                value = check_runtime_parameter(name, value)
            except ParameterError as error:
                return refused(error)
            if name == 'max_steps':
                reason = self.stepper.check_max_steps(value)
                if reason is not None:
                    return refused(ParameterError(name, reason))
        return accepted()

    def _after_set_parameters(self, parameters):
        for parameter in parameters:
            if parameter.name not in RUNTIME_PARAMETERS:
                continue
            self.config = self.config.with_runtime(parameter.name, parameter.value)
            value = getattr(self.config, parameter.name)
            if parameter.name == 'max_steps':
                self.stepper.set_max_steps(value)
                self.get_logger().info('max_steps set to %d at step %d'
                                       % (value, self.stepper.k))
                continue
            if self._step_timer is None:
                continue
            if parameter.name == 'rate_hz' and not self.lockstep:
                self._step_timer.timer_period_ns = int(round(1e9 / value))
            elif parameter.name == 'input_timeout_s' and self.lockstep:
                self._step_timer.timer_period_ns = int(round(1e9 * value))
            self.get_logger().info('%s set to %g' % (parameter.name, value))

    def diagnostic_status(self):
        """Return the plant's DiagnosticStatus (ERROR while diverged)."""
        stepper = self.stepper
        status = DiagnosticStatus(name=self.get_name(), hardware_id=PLANT_NODE)
        if stepper.diverged:
            status.level = DiagnosticStatus.ERROR
            status.message = 'diverged at step %d%s' % (
                stepper.diverged_at_step, ', halted' if stepper.halted else ', restarted')
        else:
            status.level = DiagnosticStatus.OK
            status.message = ('finished' if stepper.finished else
                              'stepping' if self.started else 'waiting for peers')
        values = {
            'step': str(stepper.k),
            'max_abs_x': '%.9g' % stepper.max_abs_x,
            'diverged': _flag(stepper.diverged),
            'late_inputs': str(stepper.late_inputs),
            'refused_inputs': str(stepper.refused_inputs),
            'mode': self.config.mode,
            'halted': _flag(stepper.halted),
            'finished': _flag(stepper.finished),
            'started': _flag(self.started),
            'stale_inputs': str(stepper.stale_inputs),
            'divergences': str(stepper.divergences),
            'saturated_steps': str(stepper.saturated_steps),
            'last_failure': stepper.failure_reason or '',
        }
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        return status

    def publish_diagnostics(self):
        """Publish one DiagnosticArray with :meth:`diagnostic_status` on ``/diagnostics``."""
        message = DiagnosticArray(status=[self.diagnostic_status()])
        message.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(message)


def main(args=None):
    """Run the plant node until SIGINT/SIGTERM (exit status 2 on an invalid parameter)."""
    run_node(PlantNode, args)


if __name__ == '__main__':
    main()
