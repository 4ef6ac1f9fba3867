"""
In-process tests of the plant node: a test node plays controller (and designer) over DDS.

Every test runs on a private rclpy context in this process's own ROS domain (conftest.py),
spins a SingleThreadedExecutor with a deadline on every wait, and checks what the plant
really published.
"""

import math
import os
import subprocess
import sys
import time

from dc_common.contract import INPUT_TOPIC, PLANT_DIAGNOSTICS, STATE_TOPIC
from dc_common.parameters import ParameterError
from dc_common.qos import LOOP_QOS, ROBOT_QOS
from dc_common.ros_env import isolated_ros_env
from dc_plant.config import plant_config
from dc_plant.model.models import make_model
from dc_plant.plant_node import PlantNode
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
import scipy.linalg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

DEADLINE_S = 15.0


class FakeController:
    """
    Plays the controller: records each state and answers it through ``policy``.

    ``policy(index, stamp, x)`` returns a list of ``(stamp, u)`` replies to publish (an
    empty list: no answer), so a test can answer late, twice or with a bad input.
    """

    def __init__(self, context, policy, name='fake_controller'):
        self.node = Node(name, context=context)
        self.policy = policy
        self.states = []  # (stamp_ns, x, receive time)
        self.efforts = []  # effort of each state: the input applied on the step to it
        self.publisher = self.node.create_publisher(JointState, INPUT_TOPIC, LOOP_QOS)
        self.node.create_subscription(JointState, STATE_TOPIC, self._on_state, LOOP_QOS)

    def _on_state(self, msg):
        stamp = msg.header.stamp
        x = np.array(msg.position)
        self.states.append((stamp.sec * 10 ** 9 + stamp.nanosec, x, time.monotonic()))
        self.efforts.append(list(msg.effort))
        for reply_stamp, u in self.policy(len(self.states) - 1, stamp, x):
            reply = JointState()
            reply.header.stamp = reply_stamp
            reply.name = ['u%d' % (i + 1) for i in range(len(u))]
            reply.effort = [float(v) for v in u]
            self.publisher.publish(reply)


def answer_with(gain):
    """Return a policy that answers every state with ``u = gain @ x`` on its own stamp."""
    return lambda index, stamp, x: [(stamp, np.atleast_1d(np.asarray(gain) @ x))]


class Loop:
    """A plant node and its test peers on one executor; every spin has a deadline."""

    def __init__(self, context):
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def plant(self, **parameters):
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        return self.add(PlantNode(context=self.context, parameter_overrides=overrides))

    def controller(self, policy, **kwargs):
        fake = FakeController(self.context, policy, **kwargs)
        self.add(fake.node)
        return fake

    def spin_until(self, condition, timeout=DEADLINE_S):
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def close(self):
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


@pytest.fixture
def loop(ros_context):
    """Yield a :class:`Loop` on the private context; destroy its nodes afterwards."""
    harness = Loop(ros_context)
    try:
        yield harness
    finally:
        harness.close()


def paper_plant(loop, **parameters):
    """Return a noise-free paper-example plant that does not wait for a designer."""
    options = {'W': [0.0] * 4, 'x0': [0.5, -0.3], 'wait_for_designer': False}
    options.update(parameters)
    return loop.plant(**options)


def test_lockstep_follows_the_model_with_consecutive_stamps(loop):
    gain = np.array([[-0.4, -0.9]])
    plant = paper_plant(loop, dt=0.05, max_steps=20, input_timeout_s=5.0)
    fake = loop.controller(answer_with(gain))
    assert loop.spin_until(lambda: len(fake.states) == 21)
    loop.spin_for(0.3)
    assert len(fake.states) == 21  # max_steps: no state after x_20
    stamps = [ns for ns, _, _ in fake.states]
    assert stamps == [k * 50_000_000 for k in range(21)]
    model = make_model('paper_example')
    xs = [x for _, x, _ in fake.states]
    np.testing.assert_array_equal(xs[0], [0.5, -0.3])
    for x, x_next in zip(xs, xs[1:]):
        np.testing.assert_allclose(x_next, model.step(x, gain @ x), rtol=1e-14, atol=1e-15)
    stepper = plant.stepper
    assert stepper.k == 20 and stepper.finished
    assert stepper.late_inputs == 0 and stepper.refused_inputs == 0
    status = plant.diagnostic_status()
    assert status.level == DiagnosticStatus.OK and status.name == 'dc_plant'
    values = {kv.key: kv.value for kv in status.values}
    assert values['step'] == '20' and values['late_inputs'] == '0'
    assert values['diverged'] == 'false' and values['mode'] == 'lockstep'
    assert float(values['max_abs_x']) == pytest.approx(np.max(np.abs(xs)), rel=1e-8)


def test_missing_answer_steps_with_held_input_after_timeout(loop):
    timeout = 0.4
    gain = np.array([-0.5, -1.0])

    def policy(index, stamp, x):
        if index == 2:
            policy.skipped = stamp
            return []  # no answer to x_2: the plant must hold u_1
        replies = [(stamp, [gain @ x])]
        if index == 3:
            replies.insert(0, (policy.skipped, [123.0]))  # the answer to x_2, too late
        return replies

    plant = paper_plant(loop, input_timeout_s=timeout, max_steps=5)
    fake = loop.controller(policy)
    assert loop.spin_until(lambda: len(fake.states) == 6)
    model = make_model('paper_example')
    xs = [x for _, x, _ in fake.states]
    times = [t for _, _, t in fake.states]
    held = np.array([gain @ xs[1]])
    np.testing.assert_allclose(xs[3], model.step(xs[2], held), rtol=1e-14)
    np.testing.assert_allclose(xs[4], model.step(xs[3], [gain @ xs[3]]), rtol=1e-14)
    assert times[3] - times[2] >= timeout - 0.02
    assert times[2] - times[1] < timeout  # answered steps do not wait for the timeout
    assert [ns for ns, _, _ in fake.states] == [k * 100_000_000 for k in range(6)]
    assert plant.stepper.late_inputs == 1
    assert plant.stepper.stale_inputs == 1 and plant.stepper.refused_inputs == 0
    # effort of x_{k+1} = the input applied on k -> k+1: the very doubles sent, or the held
    # input (u_1, not the late 123.0) on the timed-out step 2 -> 3; x_0 has none.
    sent = [[float(gain @ x)] for x in xs]
    assert fake.efforts == [[], sent[0], sent[1], sent[1], sent[3], sent[4]]


def test_bad_inputs_are_refused_counted_and_never_applied(loop):
    u0 = 0.3

    def policy(index, stamp, x):
        bad = {1: [math.nan], 2: [0.1, 0.2], 3: [1e9]}
        return [(stamp, bad.get(index, [u0]))]

    plant = paper_plant(loop, input_timeout_s=0.2, max_steps=5)
    fake = loop.controller(policy)
    assert loop.spin_until(lambda: len(fake.states) == 6)
    model = make_model('paper_example')
    xs = [x for _, x, _ in fake.states]
    for x, x_next in zip(xs, xs[1:]):  # every step applied u0 (fresh or held), never NaN
        np.testing.assert_allclose(x_next, model.step(x, [u0]), rtol=1e-14)
    assert plant.stepper.refused_inputs == 3
    assert plant.stepper.late_inputs == 3
    values = {kv.key: kv.value for kv in plant.diagnostic_status().values}
    assert values['refused_inputs'] == '3' and values['late_inputs'] == '3'


def test_waits_for_controller_and_designer_before_the_first_step(loop):
    diagnostics = []
    listener = loop.add(Node('diagnostics_listener', context=loop.context))
    listener.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    plant = loop.plant(W=[0.0] * 4, max_steps=3)  # wait_for_designer defaults to true
    loop.spin_for(0.5)
    assert not plant.started
    fake = loop.controller(answer_with([[0.0, 0.0]]))
    loop.spin_for(1.0)
    assert not plant.started and fake.states == []
    assert any('dc_designer' in item for item in plant.missing_peers())
    designer_seen = []
    designer = loop.add(Node('dc_designer', context=loop.context))
    states = designer.create_subscription(JointState, '/dc/state', designer_seen.append,
                                          LOOP_QOS)
    loop.spin_for(1.0)
    assert not plant.started, 'the designer does not record /dc/input yet'
    assert any('/dc/input' in item for item in plant.missing_peers())
    inputs = designer.create_subscription(JointState, '/dc/input', lambda msg: None, LOOP_QOS)
    loop.spin_for(1.0)
    assert not plant.started, 'the designer has not reported its readers matched'
    waiting = [item for item in plant.missing_peers() if 'to report' in item]
    assert waiting and all('dc_designer' in item for item in waiting), waiting
    report = designer.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def publish_report(state_count, input_count):
        status = DiagnosticStatus(name='dc_designer', values=[
            KeyValue(key='matched_state_publishers', value=str(state_count)),
            KeyValue(key='matched_input_publishers', value=str(input_count))])
        report.publish(DiagnosticArray(status=[status]))

    publish_report(1, 0)  # the input reader not matched yet
    loop.spin_for(1.5)
    assert not plant.started
    assert any('matched_input_publishers >= 1' in item for item in plant.missing_peers())
    assert loop.spin_until(lambda: states.get_publisher_count() == 1
                           and inputs.get_publisher_count() == 1)
    publish_report(states.get_publisher_count(), inputs.get_publisher_count())
    assert loop.spin_until(lambda: len(fake.states) == 4 and len(designer_seen) == 4)
    assert fake.states[0][0] == 0  # the first state reached both peers
    assert designer_seen[0].header.stamp.sec == 0 and designer_seen[0].header.stamp.nanosec == 0
    waiting = [a.status[0] for a in diagnostics if a.status and a.status[0].name == 'dc_plant']
    assert waiting, 'no diagnostics from dc_plant within 1.5 s'
    keys = {kv.key for kv in waiting[0].values}
    assert {'step', 'max_abs_x', 'diverged', 'late_inputs', 'refused_inputs', 'mode',
            'halted'} <= keys
    assert {kv.key: kv.value for kv in waiting[0].values}['started'] == 'false'


def test_realtime_steps_on_the_timer_with_the_held_input(loop):
    plant = paper_plant(loop, mode='realtime', rate_hz=50.0, max_steps=10)
    fake = loop.controller(lambda index, stamp, x: [])  # never answers
    assert loop.spin_until(lambda: len(fake.states) == 11)
    times = [t for _, _, t in fake.states]
    assert times[-1] - times[0] >= 10 / 50.0 - 0.03
    model = make_model('paper_example')
    xs = [x for _, x, _ in fake.states]
    for x, x_next in zip(xs, xs[1:]):
        np.testing.assert_allclose(x_next, model.step(x, [0.0]), rtol=1e-14)
    assert [ns for ns, _, _ in fake.states] == [k * 100_000_000 for k in range(11)]
    assert plant.stepper.late_inputs == 10


def test_realtime_uses_fresh_inputs(loop):
    gain = np.array([[-0.4, -0.9]])
    plant = paper_plant(loop, mode='realtime', rate_hz=20.0, max_steps=10)
    fake = loop.controller(answer_with(gain))
    assert loop.spin_until(lambda: len(fake.states) == 11)
    model = make_model('paper_example')
    xs = [x for _, x, _ in fake.states]
    fresh = sum(np.allclose(b, model.step(a, gain @ a), rtol=1e-14) for a, b in zip(xs, xs[1:]))
    assert fresh == 10 - plant.stepper.late_inputs
    assert plant.stepper.late_inputs <= 5  # 50 ms per step is ample for a local reply


def test_divergence_halts_reports_and_reset_service_restarts(loop):
    diagnostics = []
    listener = loop.add(Node('diagnostics_listener', context=loop.context))
    listener.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    plant = loop.plant(model='linear', **{'linear.A': [2.0], 'linear.B': [1.0]}, W=[0.0],
                       x0=[1.0], divergence_bound=10.0, wait_for_designer=False)
    fake = loop.controller(answer_with([[0.0]]))
    assert loop.spin_until(lambda: plant.stepper.halted)
    loop.spin_for(0.3)
    assert [x[0] for _, x, _ in fake.states] == [1.0, 2.0, 4.0, 8.0]  # 16 is not published
    assert fake.efforts == [[], [0.0], [0.0], [0.0]]

    def plant_errors():
        return [s for a in diagnostics for s in a.status
                if s.name == 'dc_plant' and s.level == DiagnosticStatus.ERROR]
    assert loop.spin_until(lambda: plant_errors(), 3.0)
    values = {kv.key: kv.value for kv in plant_errors()[0].values}
    assert values['diverged'] == 'true' and values['halted'] == 'true'
    assert values['step'] == '4' and float(values['max_abs_x']) == 16.0

    client = listener.create_client(Trigger, '/dc_plant/reset')
    assert loop.spin_until(lambda: client.service_is_ready(), 5.0)
    future = client.call_async(Trigger.Request())
    assert loop.spin_until(future.done, 5.0)
    response = future.result()
    assert response.success and 'step 6' in response.message
    assert loop.spin_until(lambda: len(fake.states) == 8)
    assert [x[0] for _, x, _ in fake.states[4:]] == [1.0, 2.0, 4.0, 8.0]
    assert fake.efforts[4] == [], 'no transition led to the state after the reset'
    assert fake.efforts[5:] == [[0.0]] * 3
    # Step 4 (the diverged state) is never published, step 5 is skipped by the reset.
    assert [ns for ns, _, _ in fake.states] == [k * 100_000_000 for k in (0, 1, 2, 3, 6, 7, 8,
                                                                          9)]
    assert loop.spin_until(lambda: plant.stepper.halted)
    assert plant.stepper.divergences == 2 and plant.stepper.k == 10


def test_runtime_parameter_changes(loop):
    plant = paper_plant(loop, mode='realtime')
    result = plant.set_parameters([Parameter('dt', value=0.2)])[0]
    assert not result.successful and result.reason == ('Trying to set a read-only parameter: '
                                                       'dt.')
    result = plant.set_parameters([Parameter('rate_hz', value='fast')])[0]
    assert not result.successful
    assert result.reason.startswith('invalid parameter rate_hz: expected a rate in Hz')
    result = plant.set_parameters([Parameter('rate_hz', value=-5.0)])[0]
    assert not result.successful and 'rate_hz out of range' in result.reason
    assert plant.config.rate_hz == 100.0
    assert plant.set_parameters([Parameter('input_timeout_s', value=0.25)])[0].successful
    assert plant.config.input_timeout_s == 0.25
    fake = loop.controller(lambda index, stamp, x: [])
    assert loop.spin_until(lambda: len(fake.states) >= 2)
    assert plant.set_parameters([Parameter('rate_hz', value=40)])[0].successful
    assert plant.config.rate_hz == 40.0
    assert plant._step_timer.timer_period_ns == 25_000_000
    assert plant.get_parameter('dt').value == 0.1


def test_max_steps_set_at_run_time_stops_there_and_refuses_the_past(loop):
    gain = np.array([[-0.4, -0.9]])
    plant = paper_plant(loop, input_timeout_s=5.0)  # max_steps 0: never stops by itself
    fake = loop.controller(answer_with(gain))
    assert loop.spin_until(lambda: plant.stepper.k >= 30)
    k_now = plant.stepper.k
    result = plant.set_parameters([Parameter('max_steps', value=5)])[0]
    assert not result.successful, 'a max_steps in the past was taken'
    assert result.reason.startswith('invalid parameter max_steps: expected 0 or a step not '
                                    'yet passed'), result.reason
    assert plant.stepper.max_steps == 0
    target = plant.stepper.k + 40
    assert plant.set_parameters([Parameter('max_steps', value=target)])[0].successful
    assert loop.spin_until(lambda: plant.stepper.finished)
    loop.spin_for(0.3)
    assert plant.stepper.k == target > k_now
    # x_0 ... x_target were published, each once, and nothing after.
    assert [ns for ns, _, _ in fake.states] == [k * 100_000_000 for k in range(target + 1)]
    result = plant.set_parameters([Parameter('max_steps', value=target + 10)])[0]
    assert not result.successful and 'finished at step %d' % target in result.reason
    assert plant.stepper.max_steps == target


@pytest.mark.parametrize('parameter, value, words', [
    ('dt', -0.1, 'positive'),
    ('model', 'pendulum', "or a class 'package.module:ClassName'"),
    ('x0', [1.0, 2.0, 3.0], '2 values'),
    ('x0', 'origin', 'array of numbers'),
    ('W', [1.0, 0.0, 0.0, -1.0], 'positive semidefinite'),
    ('mode', 'batch', 'lockstep'),
    ('on_divergence', 'ignore', 'halt'),
    ('wait_for_designer', 'no', 'true or false'),
])
def test_bad_startup_parameter_fails_construction_naming_it(ros_context, parameter, value, words):
    with pytest.raises(ParameterError) as caught:
        PlantNode(context=ros_context, parameter_overrides=[Parameter(parameter, value=value)])
    assert caught.value.name == parameter
    assert str(caught.value).startswith(parameter + ':') and words in str(caught.value)


def test_integer_arrays_are_accepted(ros_context):
    node = PlantNode(context=ros_context, parameter_overrides=[
        Parameter('x0', value=[1, 0]), Parameter('dt', value=1)])
    try:
        np.testing.assert_array_equal(node.stepper.x0, [1.0, 0.0])
        assert node.stepper.dt_ns == 10 ** 9
    finally:
        node.destroy_node()


def test_executable_exits_with_status_2_naming_the_parameter(domain_id):
    env = isolated_ros_env(dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    completed = subprocess.run(
        [sys.executable, '-m', 'dc_plant.plant_node', '--ros-args',
         '-p', 'divergence_bound:=-1.0'],
        env=env, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2, completed.stderr
    output = completed.stdout + completed.stderr
    assert 'invalid parameter divergence_bound: expected a positive finite bound' in output
    assert 'Traceback' not in output


def test_parameters_describe_their_ranges_and_read_only_flags(ros_context):
    node = PlantNode(context=ros_context)
    try:
        rate = node.describe_parameter('rate_hz')
        assert not rate.read_only and rate.floating_point_range[0].to_value == 100000.0
        assert node.describe_parameter('model').read_only
        assert node.describe_parameter('seed').integer_range[0].from_value == 0
        assert node.describe_parameter('x0').type == Parameter.Type.DOUBLE_ARRAY.value
    finally:
        node.destroy_node()


def test_diagnostics_carry_the_contract_keys(loop):
    plant = paper_plant(loop)
    keys = [value.key for value in plant.diagnostic_status().values]
    assert tuple(keys) == PLANT_DIAGNOSTICS


def cartpole_lqr_gain(model):
    """Return the LQR gain ``u = K x`` of the MuJoCo cart-pole's Jacobians at its keyframe."""
    A, B = model.jacobians(np.zeros((1, 4)), np.zeros((1, 1)))
    A, B = A[0], B[0]
    P = scipy.linalg.solve_discrete_are(A, B, model.Q, model.R)
    return -np.linalg.solve(model.R + B.T @ P @ B, B.T @ P @ A)


def test_the_mujoco_cartpole_runs_in_the_node_lockstep(loop):
    model = make_model('mujoco_cartpole')
    gain = cartpole_lqr_gain(model)
    x0 = [0.05, 0.1, 0.0, 0.0]
    plant = loop.plant(model='mujoco_cartpole', W=[0.0] * 4, x0=x0, dt=model.dt,
                       max_steps=50, wait_for_designer=False, input_timeout_s=5.0)
    fake = loop.controller(answer_with(gain))
    assert loop.spin_until(lambda: len(fake.states) == 51)
    xs = [x for _, x, _ in fake.states]
    np.testing.assert_array_equal(xs[0], x0)
    for x, x_next in zip(xs, xs[1:]):
        # The node steps the engine as the model's drift does: the same doubles.
        np.testing.assert_array_equal(x_next, model.step(x, gain @ x))
    assert abs(xs[-1][1]) < 0.5 * abs(x0[1])  # the LQR gain catches the pole
    assert plant.stepper.late_inputs == 0 and not plant.stepper.diverged


def test_a_fallen_pole_halts_the_node_and_says_which_limit(loop):
    plant = loop.plant(model='mujoco_cartpole', W=[0.0] * 4, x0=[0.0, 0.05, 0.0, 0.0],
                       wait_for_designer=False, input_timeout_s=5.0)
    fake = loop.controller(answer_with(np.zeros((1, 4))))
    assert loop.spin_until(lambda: plant.stepper.halted)
    angles = [abs(x[1]) for _, x, _ in fake.states]
    assert max(angles) <= 0.5 < abs(plant.stepper.x[1])  # the failed state is not published
    values = {kv.key: kv.value for kv in plant.diagnostic_status().values}
    assert values['diverged'] == 'true' and values['halted'] == 'true'
    assert values['last_failure'].startswith('|x_2| = ') and 'limit 0.5' in \
        values['last_failure']
    assert float(values['max_abs_x']) < 100.0


def test_the_mujoco_plant_plays_a_ros2_control_robot(loop):
    plant = loop.plant(model='mujoco_cartpole', interface='ros2_control', mode='realtime',
                       rate_hz=50.0, dt=0.04, W=[0.0] * 4, x0=[0.0, 0.02, 0.0, 0.0],
                       command_controller='cart_effort', start_settle_s=0.0)
    bridge = loop.add(Node('fake_bridge', context=loop.context))
    joint_states = []
    bridge.create_subscription(JointState, '/joint_states', joint_states.append, ROBOT_QOS)
    commands = bridge.create_publisher(Float64MultiArray, '/cart_effort/commands', ROBOT_QOS)
    assert loop.spin_until(lambda: len(joint_states) >= 3)
    first = joint_states[0]
    assert list(first.name) == ['cart', 'pole'] and len(first.effort) == 0
    np.testing.assert_array_equal(first.position, [0.0, 0.02])  # the keyframe is all zero
    np.testing.assert_array_equal(first.velocity, [0.0, 0.0])
    commands.publish(Float64MultiArray(data=[3.0]))
    assert loop.spin_until(lambda: plant.stepper.held_input.tolist() == [3.0])
    commands.publish(Float64MultiArray(data=[1.0, 2.0]))  # two values for one actuator
    assert loop.spin_until(lambda: plant.stepper.refused_inputs == 1)
    assert plant.stepper.held_input.tolist() == [3.0]
    assert plant.count_publishers('/dc/state') == 0 and plant.count_subscribers('/dc/input') == 0


@pytest.mark.parametrize('parameters, name, words', [
    ({'model': 'paper_example', 'interface': 'ros2_control', 'mode': 'realtime'}, 'interface',
     'named joints and actuators'),
    ({'model': 'mujoco_cartpole', 'interface': 'ros2_control'}, 'mode', "expected 'realtime'"),
    ({'model': 'mujoco_cartpole', 'interface': 'ros2_control', 'mode': 'realtime',
      'command_controller': 'a/b'}, 'command_controller', 'no /'),
])
def test_a_robot_interface_without_its_conditions_is_refused(parameters, name, words):
    with pytest.raises(ParameterError, match=r'^%s: .*%s' % (name, words)):
        plant_config(parameters)
