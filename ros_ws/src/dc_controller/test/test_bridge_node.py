"""
The bridge node over real DDS: publishers and subscribers stand in for a ros2_control robot.

The robot side publishes ``/joint_states`` and listens on ``/<controller>/commands``; the
loop side listens on ``/dc/state`` and answers on ``/dc/input``, as the controller does.
"""

import time

from dc_common.contract import INPUT_TOPIC, stamp_ns, STATE_TOPIC
from dc_common.parameters import ParameterError
from dc_common.qos import LOOP_QOS, ROBOT_QOS
from dc_controller.bridge_node import BridgeNode
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

DEADLINE_S = 10.0
PARAMETERS = {'joints': ['elbow', 'shoulder'], 'command_joints': ['shoulder'],
              'command_controller': 'fcc', 'rate_hz': 50.0}


class Robot:
    """A bridge and a stand-in robot and loop on one executor, spun by :meth:`spin_until`."""

    def __init__(self, context, **overrides):
        values = dict(PARAMETERS, **overrides)
        self.bridge = BridgeNode(context=context, parameter_overrides=[
            Parameter(name, value=value) for name, value in values.items()])
        self.probe = Node('dc_test_robot', context=context)
        self.joint_pub = self.probe.create_publisher(JointState, '/joint_states', ROBOT_QOS)
        self.input_pub = self.probe.create_publisher(JointState, INPUT_TOPIC, LOOP_QOS)
        self.states, self.commands = [], []
        self.probe.create_subscription(JointState, STATE_TOPIC, self.states.append, LOOP_QOS)
        self.probe.create_subscription(Float64MultiArray, '/fcc/commands',
                                       self.commands.append, ROBOT_QOS)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.bridge)
        self.executor.add_node(self.probe)

    def spin_until(self, condition, what, timeout_s=DEADLINE_S):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return
            self.executor.spin_once(timeout_sec=0.02)
        raise AssertionError('timed out after %.1f s waiting for %s' % (timeout_s, what))

    def joint_state(self, names, position, velocity):
        message = JointState(name=names, position=position, velocity=velocity)
        self.joint_pub.publish(message)

    def answer(self, state, effort):
        message = JointState(name=['u1'], effort=effort)
        message.header = state.header
        self.input_pub.publish(message)

    def close(self):
        self.executor.shutdown()
        self.bridge.destroy_node()
        self.probe.destroy_node()


@pytest.fixture
def robot(ros_context):
    made = Robot(ros_context)
    yield made
    made.close()


def test_joint_states_become_stamped_loop_states_and_inputs_become_commands(robot):
    robot.spin_until(lambda: robot.bridge.count_publishers('/joint_states') >= 1
                     and robot.probe.count_subscribers('/joint_states') >= 1, 'discovery')
    robot.joint_state(['shoulder', 'wrist', 'elbow'], [1.0, 2.0, 3.0], [10.0, 20.0, 30.0])
    robot.spin_until(lambda: robot.states, 'a loop state')
    first = robot.states[-1]
    assert list(first.position) == [3.0, 1.0, 30.0, 10.0]
    assert list(first.name) == ['elbow.position', 'shoulder.position', 'elbow.velocity',
                                'shoulder.velocity']
    assert stamp_ns(first.header) % 20_000_000 == 0 and list(first.effort) == []
    # No new joint state: no new loop state (a gap in the stamps, not a repeated state).
    time.sleep(0.1)
    count = len(robot.states)
    robot.spin_until(lambda: int(robot.bridge.diagnostics_values()['missed_ticks']) >= 3,
                     'missed ticks')
    assert len(robot.states) == count

    robot.answer(first, [0.5])
    robot.spin_until(lambda: robot.commands, 'the command on /fcc/commands')
    assert list(robot.commands[-1].data) == [0.5]
    robot.answer(first, [0.7])  # a second answer to the same state is not sent
    robot.joint_state(['shoulder', 'elbow'], [1.5, 3.5], [11.0, 31.0])
    robot.spin_until(lambda: len(robot.states) > count, 'the next loop state')
    second = robot.states[-1]
    assert list(second.position) == [3.5, 1.5, 31.0, 11.0]
    assert list(second.effort) == [0.5]  # what the robot holds on that step
    assert stamp_ns(second.header) > stamp_ns(first.header)
    robot.answer(first, [0.9])  # answers an older state: stale
    robot.answer(second, [1.0, 2.0])  # wrong size: refused
    robot.spin_until(lambda: robot.bridge.diagnostics_values()['refused_inputs'] == '1',
                     'the refused input')
    values = robot.bridge.diagnostics_values()
    assert values['stale_inputs'] == '2' and values['commands_forwarded'] == '1'
    assert 'expected 1 values (command_joints shoulder) but found 2' in values['last_refusal']
    assert [list(c.data) for c in robot.commands] == [[0.5]]


def test_a_joint_state_without_a_chosen_joint_is_refused_naming_it(robot):
    robot.spin_until(lambda: robot.probe.count_subscribers('/joint_states') >= 1, 'discovery')
    robot.joint_state(['shoulder', 'wrist'], [1.0, 2.0], [0.0, 0.0])
    robot.spin_until(lambda: robot.bridge.diagnostics_values()['refused_joint_states'] == '1',
                     'the refusal')
    assert 'no joint elbow (joints: parameter' in \
        robot.bridge.diagnostics_values()['last_refusal']
    time.sleep(0.1)
    robot.executor.spin_once(timeout_sec=0.05)
    assert robot.states == []


@pytest.mark.parametrize('overrides, name', [
    ({'joints': []}, 'joints'), ({'fields': ['torque']}, 'fields'),
    ({'command_joints': ['a', 'a']}, 'command_joints'), ({'rate_hz': 0.0}, 'rate_hz'),
])
def test_bad_parameters_at_start_up_name_the_parameter(ros_context, overrides, name):
    values = dict(PARAMETERS, **overrides)
    with pytest.raises(ParameterError) as caught:
        BridgeNode(context=ros_context, parameter_overrides=[
            Parameter(key, value=value) for key, value in values.items()])
    assert caught.value.name == name
