"""
In-process tests of the controller node over real DDS (private context, own domain).

Every wait is a ``spin_once(timeout_sec=0.05)`` loop bounded by a deadline.
"""

import json
import math
import os
import subprocess
import sys
import time

from dc_common.contract import CONTROLLER_DIAGNOSTICS, GAIN_TOPIC, INPUT_TOPIC, STATE_TOPIC
from dc_common.gain_wire import gain_to_fields
from dc_common.parameters import ParameterError
from dc_common.qos import GAIN_QOS, LOOP_QOS
from dc_controller.controller_node import ControllerNode
from dc_controller.gain import ExplorationNoise
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

DEADLINE_S = 10.0


def array_param(name, values):
    """Return a DOUBLE_ARRAY parameter."""
    return Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in values])


def gain_message(data, dims, data_offset=0):
    """Return a Float64MultiArray with the given content."""
    msg = Float64MultiArray()
    msg.data = [float(v) for v in data]
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                      for label, size, stride in dims]
    msg.layout.data_offset = data_offset
    return msg


def state_message(x, sec, nanosec=0):
    """Return a /dc/state message."""
    msg = JointState()
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = nanosec
    msg.name = ['x%d' % (i + 1) for i in range(len(x))]
    msg.position = [float(v) for v in x]
    return msg


class Loop:
    """A controller node and a probe node (plant/designer stand-in) on one executor."""

    def __init__(self, context, overrides=(), controller=True):
        self.context = context
        self.probe = rclpy.create_node('dc_controller_probe', context=context)
        self.state_pub = self.probe.create_publisher(JointState, STATE_TOPIC, LOOP_QOS)
        self.gain_pub = self.probe.create_publisher(Float64MultiArray, GAIN_TOPIC, GAIN_QOS)
        self.inputs = []
        self.diagnostics = []
        self.probe.create_subscription(JointState, INPUT_TOPIC, self.inputs.append, LOOP_QOS)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics',
                                       self.diagnostics.append, 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.probe)
        self.node = None
        if controller:
            self.start_controller(overrides)

    def start_controller(self, overrides=()):
        """Create the controller node and wait until its topics are matched."""
        self.node = ControllerNode(context=self.context, parameter_overrides=list(overrides))
        self.executor.add_node(self.node)
        assert self.spin_until(lambda: self.state_pub.get_subscription_count() > 0 and
                               self.gain_pub.get_subscription_count() > 0 and
                               self.probe.count_publishers(INPUT_TOPIC) > 0 and
                               self.node._input_pub.get_subscription_count() > 0)

    def spin_until(self, predicate, timeout=DEADLINE_S):
        """Spin until ``predicate()`` holds or ``timeout`` passes; return its last value."""
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def spin_for(self, seconds):
        """Spin for ``seconds`` regardless of what arrives."""
        self.spin_until(lambda: False, timeout=seconds)

    def send_gain(self, data, dims, data_offset=0):
        """Publish a gain and wait until the controller has accepted or refused it."""
        state = self.node.gain_state
        before = (state.version, state.refused_count)
        self.gain_pub.publish(gain_message(data, dims, data_offset))
        assert self.spin_until(lambda: (state.version, state.refused_count) != before)

    def answer(self, x, sec):
        """Publish one state and return the input answering it."""
        count = len(self.inputs)
        self.state_pub.publish(state_message(x, sec))
        assert self.spin_until(lambda: len(self.inputs) > count)
        return self.inputs[-1]

    def close(self):
        """Destroy the nodes."""
        self.executor.shutdown(timeout_sec=1.0)
        if self.node is not None:
            self.node.destroy_node()
        self.probe.destroy_node()


@pytest.fixture
def make_loop(ros_context):
    """Return a factory of :class:`Loop` objects, closed after the test."""
    loops = []

    def factory(overrides=(), controller=True):
        loop = Loop(ros_context, overrides, controller)
        loops.append(loop)
        return loop

    yield factory
    for loop in loops:
        loop.close()


def test_input_answers_state_with_same_stamp_and_seeded_noise(make_loop):
    """u_k - K x_k is exactly the seeded N(0, V) sequence, in order, stamps copied."""
    gain = [0.5, -1.5]
    loop = make_loop([array_param('K', gain), array_param('V', [0.04]),
                      Parameter('seed', Parameter.Type.INTEGER, 11)])
    states = [np.array([0.1 * k, -0.05 * k + 0.3]) for k in range(60)]
    for k, x in enumerate(states):
        loop.state_pub.publish(state_message(x, sec=k, nanosec=7))
    assert loop.spin_until(lambda: len(loop.inputs) == len(states))
    noise = ExplorationNoise([0.04], 1, seed=11)
    for k, (x, reply) in enumerate(zip(states, loop.inputs)):
        assert (reply.header.stamp.sec, reply.header.stamp.nanosec) == (k, 7)
        assert list(reply.name) == ['u1']
        expected = np.array(gain) @ x + noise.sample()
        np.testing.assert_allclose(reply.effort, expected, rtol=0, atol=1e-12)
    # The noise is really there (std 0.2), not a zero sequence.
    residuals = [r.effort[0] - np.dot(gain, x) for x, r in zip(states, loop.inputs)]
    assert 0.1 < np.std(residuals) < 0.3
    assert loop.node.inputs_published == len(states)


def test_tiny_V_gives_u_equal_K_x(make_loop):
    loop = make_loop([array_param('K', [2.0, -0.5]), array_param('V', [1e-12])])
    reply = loop.answer([1.5, 4.0], sec=3)
    assert reply.header.stamp.sec == 3
    np.testing.assert_allclose(reply.effort, [1.0], atol=1e-4)


def test_gain_from_topic_is_applied_once_and_shown_in_K(make_loop):
    loop = make_loop([array_param('V', [0.0])])
    node = loop.node
    assert (node.gain_state.version, node.gain_state.source) == (0, 'initial')
    np.testing.assert_array_equal(loop.answer([1.0, 3.0], sec=1).effort, [0.0])
    data, dims, offset = gain_to_fields([[2.0, -1.0]])
    loop.send_gain(data, dims, offset)
    loop.spin_for(0.2)
    # One version per gain, even though accepting it also writes parameter K.
    assert (node.gain_state.version, node.gain_state.source) == (1, 'topic')
    assert list(node.get_parameter('K').value) == [2.0, -1.0]
    np.testing.assert_array_equal(loop.answer([1.0, 3.0], sec=2).effort, [-1.0])
    data, dims, offset = gain_to_fields([[0.25, 0.5]])
    loop.send_gain(data, dims, offset)
    assert node.gain_state.version == 2
    np.testing.assert_array_equal(loop.answer([4.0, 2.0], sec=3).effort, [2.0])
    assert node.gain_state.refused_count == 0


def test_latched_gain_reaches_a_controller_started_later(make_loop):
    loop = make_loop(controller=False)
    data, dims, offset = gain_to_fields([[1.0, 1.0]])
    loop.gain_pub.publish(gain_message(data, dims, offset))
    loop.start_controller([array_param('V', [0.0])])
    assert loop.spin_until(lambda: loop.node.gain_state.version == 1)
    np.testing.assert_array_equal(loop.answer([2.0, 3.0], sec=1).effort, [5.0])


@pytest.mark.parametrize('data, dims, offset, message', [
    ([math.nan, 1.0], [('rows', 1, 2), ('cols', 2, 2)], 0, 'NaN/Inf'),
    ([1.0, 2.0], [], 0, 'expected 2 dimensions'),
    ([1.0, 2.0], [('cols', 2, 2), ('rows', 1, 2)], 0, 'expected labels'),
    ([0.0, 1.0, 2.0], [('rows', 1, 2), ('cols', 2, 2)], 1, 'expected data_offset 0'),
    ([1.0, 2.0, 3.0], [('rows', 1, 2), ('cols', 2, 2)], 0, 'data has 3'),
    ([1.0, 2.0, 3.0, 4.0], [('rows', 2, 4), ('cols', 2, 2)], 0, 'gain size'),
    ([1.0, 2e3], [('rows', 1, 2), ('cols', 2, 2)], 0, 'exceeds gain_bound 1000'),
])
def test_bad_gain_on_topic_is_refused_and_counted(make_loop, data, dims, offset, message):
    loop = make_loop([array_param('K', [1.0, 0.0]), array_param('V', [0.0])])
    node = loop.node
    loop.send_gain(data, dims, offset)
    assert node.gain_state.refused_count == 1
    assert message in node.gain_state.last_refusal
    assert (node.gain_state.version, node.gain_state.source) == (0, 'initial')
    assert list(node.get_parameter('K').value) == [1.0, 0.0]
    np.testing.assert_array_equal(loop.answer([3.0, 5.0], sec=1).effort, [3.0])


def test_parameter_sets_through_the_service(make_loop):
    """Like ``ros2 param set``: refused sets give a reason and keep the old gain."""
    loop = make_loop([array_param('K', [1.0, 0.0]), array_param('V', [0.0])])
    node = loop.node
    client = loop.probe.create_client(SetParameters, '/dc_controller/set_parameters')
    assert loop.spin_until(client.service_is_ready)

    def set_remote(*parameters):
        request = SetParameters.Request(
            parameters=[parameter.to_parameter_msg() for parameter in parameters])
        future = client.call_async(request)
        assert loop.spin_until(future.done)
        return future.result().results

    for values, reason in [([math.nan, 0.0], 'expected finite entries'),
                           ([1.0, 2.0, 3.0], 'expected n_u*n_x = 1*2 = 2'),
                           ([1.0, -5e3], 'exceeds gain_bound 1000')]:
        (result,) = set_remote(array_param('K', values))
        assert not result.successful
        assert result.reason.startswith('invalid parameter K: gain: ') and reason in result.reason
    assert (node.gain_state.version, node.gain_state.refused_count) == (0, 3)
    assert list(node.get_parameter('K').value) == [1.0, 0.0]
    np.testing.assert_array_equal(loop.answer([3.0, 5.0], sec=1).effort, [3.0])

    (result,) = set_remote(array_param('K', [0.0, 2.0]))
    assert result.successful
    assert (node.gain_state.version, node.gain_state.source) == (1, 'parameter')
    assert list(node.get_parameter('K').value) == [0.0, 2.0]
    np.testing.assert_array_equal(loop.answer([3.0, 5.0], sec=2).effort, [10.0])

    (result,) = set_remote(Parameter('n_x', Parameter.Type.INTEGER, 3))
    assert not result.successful and 'read-only' in result.reason
    (result,) = set_remote(array_param('V', [-1.0]))
    assert not result.successful and 'positive semidefinite' in result.reason
    (result,) = set_remote(Parameter('gain_bound', Parameter.Type.DOUBLE, 1.0))
    assert not result.successful and 'gain in force has max |K_ij| = 2' in result.reason
    (result,) = set_remote(Parameter('gain_bound', Parameter.Type.DOUBLE, -1.0))
    assert not result.successful and 'gain_bound out of range' in result.reason
    (result,) = set_remote(Parameter('gain_bound', Parameter.Type.DOUBLE, 0.0))
    assert not result.successful and 'gain_bound: expected a positive finite' in result.reason
    assert node.gain_state.gain_bound == 1e3
    (result,) = set_remote(array_param('V', [0.5]))
    assert result.successful
    np.testing.assert_array_equal(node.noise.covariance, [[0.5]])
    assert (node.gain_state.version, node.gain_state.refused_count) == (1, 3)


def test_atomic_parameter_set_with_a_bad_member_applies_nothing(make_loop):
    loop = make_loop([array_param('K', [1.0, 0.0])])
    node = loop.node
    result = node.set_parameters_atomically([array_param('K', [0.0, 2.0]),
                                             array_param('V', [math.nan])])
    assert not result.successful and 'V: expected finite values' in result.reason
    assert node.gain_state.version == 0 and node.gain_state.refused_count == 1
    assert 'K not applied' in node.gain_state.last_refusal
    assert list(node.get_parameter('K').value) == [1.0, 0.0]
    # K and a bound it needs, together: both applied.
    result = node.set_parameters_atomically([array_param('K', [0.0, 2e3]),
                                             Parameter('gain_bound', Parameter.Type.DOUBLE,
                                                       5e3)])
    assert result.successful
    assert (node.gain_state.version, node.gain_state.gain_bound) == (1, 5e3)


def test_bad_states_get_no_input_and_are_counted(make_loop):
    loop = make_loop([array_param('K', [1.0, 1.0]), array_param('V', [0.0])])
    for k, x in enumerate([[math.nan, 0.0], [1.0, 2.0, 3.0], [1.0], [0.0, 1e7],
                           [math.inf, 1.0]]):
        loop.state_pub.publish(state_message(x, sec=k))
    loop.state_pub.publish(state_message([1.0, 2.0], sec=99))
    assert loop.spin_until(lambda: len(loop.inputs) >= 1)
    loop.spin_for(0.3)
    # Delivery is in order, so had any bad state been answered it would come first.
    assert [reply.header.stamp.sec for reply in loop.inputs] == [99]
    assert list(loop.inputs[0].effort) == [3.0]
    assert loop.node.refused_states == 5
    assert loop.node.gain_state.refused_count == 0


def test_diagnostics_report_the_gain_in_force(make_loop):
    loop = make_loop([array_param('K', [0.5, -0.25]), array_param('V', [0.0])])
    loop.state_pub.publish(state_message([math.nan, 0.0], sec=1))
    loop.send_gain([1.0], [('rows', 1, 1), ('cols', 1, 1)])
    loop.answer([1.0, 1.0], sec=2)

    def controller_status():
        for array in reversed(loop.diagnostics):
            for status in array.status:
                if status.name == 'dc_controller':
                    return {value.key: value.value for value in status.values}
        return None

    # A report comes at once on each match, so wait for one made after the answer.
    assert loop.spin_until(lambda: (controller_status() or {}).get('inputs_published') == '1',
                           timeout=5.0)
    values = controller_status()
    assert json.loads(values['gain']) == [[0.5, -0.25]]
    assert values['gain_version'] == '0'
    assert values['gain_source'] == 'initial'
    assert values['refused_gains'] == '1'
    assert values['refused_states'] == '1'
    assert values['inputs_published'] == '1'
    assert 'gain size' in values['last_refusal']
    assert tuple(values) == CONTROLLER_DIAGNOSTICS
    # The test's one state writer and one input reader, as the node's endpoints count them.
    assert values['matched_state_publishers'] == '1'
    assert values['matched_input_subscriptions'] == '1'


@pytest.mark.parametrize('overrides, message', [
    ([array_param('K', [1.0, 2.0, 3.0])], 'K: gain: expected n_u*n_x = 1*2 = 2'),
    ([array_param('K', [math.nan, 0.0])], 'K: gain: expected finite entries'),
    ([array_param('V', [-0.1])], 'V: expected a positive semidefinite'),
    ([array_param('V', [0.1, 0.2])], 'V: expected n_u = 1 diagonal values'),
    ([Parameter('gain_bound', Parameter.Type.DOUBLE, 0.0)], 'gain_bound: expected a positive'),
    ([Parameter('state_bound', Parameter.Type.DOUBLE, math.inf)], 'state_bound: expected'),
    ([Parameter('n_x', Parameter.Type.INTEGER, 0)], 'n_x: expected an integer >= 1'),
    ([Parameter('n_x', Parameter.Type.DOUBLE, 2.0)], 'n_x: expected an integer >= 1'),
    ([Parameter('K', Parameter.Type.STRING, 'zero')], 'K: expected an array of numbers'),
])
def test_bad_start_up_parameter_is_refused_naming_it(ros_context, overrides, message):
    with pytest.raises(ParameterError) as info:
        ControllerNode(context=ros_context, parameter_overrides=overrides)
    assert info.value.name == overrides[0].name
    assert message in str(info.value)


def test_an_integer_gain_is_accepted_and_an_empty_one_is_zero(ros_context):
    node = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter('K', Parameter.Type.INTEGER_ARRAY, [1, 2])])
    zero = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter('K', Parameter.Type.DOUBLE_ARRAY, [])])
    try:
        np.testing.assert_array_equal(node.gain_state.gain, [[1.0, 2.0]])
        assert list(zero.get_parameter('K').value) == [0.0, 0.0]
        assert zero.describe_parameter('n_x').read_only
        assert zero.describe_parameter('gain_bound').floating_point_range[0].from_value == 0.0
    finally:
        node.destroy_node()
        zero.destroy_node()


def test_executable_exits_2_naming_the_parameter():
    """The real process: a clear log line and exit code 2, no traceback."""
    run = subprocess.run(
        [sys.executable, '-m', 'dc_controller.controller_node', '--ros-args',
         '-p', 'n_u:=2', '-p', 'K:=[1.0, 2.0, 3.0]'],
        capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert run.returncode == 2
    output = run.stdout + run.stderr
    assert ('invalid parameter K: gain: expected n_u*n_x = 2*2 = 4 row-major values but '
            'found 3') in output
    assert 'Traceback' not in output
