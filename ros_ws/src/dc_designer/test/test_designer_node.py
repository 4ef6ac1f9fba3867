"""
In-process tests of the designer node on a private rclpy context.

A driver node plays plant and controller: it publishes stamped states and inputs in
lockstep (each pair once the designer has recorded the previous one), calls the redesign
service and listens on ``/dc/gain`` and ``/diagnostics``. Every wait has a deadline.
"""

import json
import os
import subprocess
import sys
import threading
import time

from datasets import paper_protocol_data
from dc_common.contract import (DESIGNER_DIAGNOSTICS, GAIN_TOPIC, INPUT_TOPIC, REDESIGN_SERVICE,
                                STATE_TOPIC)
from dc_common.parameters import ParameterError
from dc_common.qos import GAIN_QOS, LOOP_QOS
from dc_common.runtime import ThreadSpinner
from dc_designer.core.config import DesignConfig
from dc_designer.harness.processes import children
from dc_designer.node.designer_lifecycle_node import ManagedDesignerNode
from dc_designer.node.designer_node import DesignerNode, INACTIVE_NOTE
from dc_designer.node.worker import redesign, RedesignRequest
from dc_designer.recording.datafiles import load_dataset
from dc_plant.model.models import make_model
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

STEP_NS = 10_000_000
A_LINEAR = [[0.9, 0.2], [0.0, 0.8]]
B_LINEAR = [[0.0], [1.0]]


def wait_until(condition, timeout_s, what):
    """Poll ``condition`` until it holds; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.002)
    raise AssertionError('timed out after %.1f s waiting for %s' % (timeout_s, what))


def linear_data(steps, seed=0):
    """Closed-loop data of the stable linear model under ``u = K0 x + v`` (K0 = 0)."""
    rng = np.random.default_rng(seed)
    model = make_model('linear', A=A_LINEAR, B=B_LINEAR)
    X = np.zeros((steps, 2))
    U = np.zeros((steps, 1))
    x = np.zeros(2)
    for k in range(steps):
        X[k] = x
        U[k] = rng.normal(0.0, np.sqrt(0.05), 1)
        x = model.step(x, U[k], rng.multivariate_normal(np.zeros(2), 0.01 * np.eye(2)))
    return X, U


class Driver(Node):
    """Plays plant and controller towards the designer and records what comes back."""

    def __init__(self, context):
        super().__init__('dc_test_driver', context=context)
        self.state_pub = self.create_publisher(JointState, STATE_TOPIC, LOOP_QOS)
        self.input_pub = self.create_publisher(JointState, INPUT_TOPIC, LOOP_QOS)
        self.gains = []
        self.diagnostics = []
        self.create_subscription(Float64MultiArray, GAIN_TOPIC, self.gains.append, GAIN_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append, 10)
        self.client = self.create_client(Trigger, REDESIGN_SERVICE)
        self.k = 0

    @staticmethod
    def _message(stamp, names, values, field):
        message = JointState()
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 10 ** 9)
        message.name = names
        setattr(message, field, [float(v) for v in values])
        return message

    def publish_state(self, k, x, applied=()):
        """Publish ``x`` as the state of step ``k`` (``applied``: the effort, e_{k-1})."""
        message = self._message(k * STEP_NS, ['x%d' % (i + 1) for i in range(len(x))], x,
                                'position')
        message.effort = [float(v) for v in applied]
        self.state_pub.publish(message)

    def publish_input(self, k, u):
        """Publish ``u`` as the input answering step ``k``."""
        self.input_pub.publish(self._message(k * STEP_NS, ['u%d' % (i + 1) for i in
                                                           range(len(u))], u, 'effort'))

    def feed(self, designer, X, U, timeout_s=20.0, stop=None):
        """Publish the pairs in lockstep; return how many were recorded (``stop`` ends early)."""
        for x, u in zip(X, U):
            if stop is not None and stop():
                break
            before = designer.recorder.counters()['recorded']
            self.publish_state(self.k, x)
            self.publish_input(self.k, u)
            self.k += 1
            wait_until(lambda: designer.recorder.counters()['recorded'] > before, timeout_s,
                       'the designer to record pair %d' % (self.k - 1))
        return designer.recorder.counters()['recorded']

    def call_redesign(self, timeout_s=120.0):
        """Call the redesign service; return ``(response, parsed message)``."""
        assert self.client.wait_for_service(timeout_sec=10.0), 'no redesign service'
        future = self.client.call_async(Trigger.Request())
        wait_until(future.done, timeout_s, 'the redesign response')
        response = future.result()
        return response, json.loads(response.message)


@pytest.fixture
def make_designer(ros_context, tmp_path):
    """Return a factory of spinning designer nodes; tear everything down afterwards."""
    created = []

    def make(output_dir=None, node_class=DesignerNode, **overrides):
        overrides.setdefault('output_dir', str(output_dir or tmp_path / 'out'))
        parameters = [Parameter(name, value=value) for name, value in overrides.items()]
        node = node_class(context=ros_context, parameter_overrides=parameters)
        spinner = ThreadSpinner([node, node.service_node]).start()
        created.append((node, spinner))
        return node

    def stop(node):
        for entry in list(created):
            if entry[0] is node:
                entry[1].stop()
                node.destroy_node()
                created.remove(entry)

    make.stop = stop
    yield make
    for node, spinner in created:
        spinner.stop()
        node.destroy_node()


@pytest.fixture
def driver(ros_context):
    """Return a spinning driver node."""
    node = Driver(ros_context)
    spinner = ThreadSpinner([node]).start()
    yield node
    spinner.stop()
    node.destroy_node()


def linear_overrides(**extra):
    """Return the parameters of a designer for the linear test model."""
    values = {'model': 'linear', 'linear.A': list(np.ravel(A_LINEAR)),
              'linear.B': list(np.ravel(B_LINEAR)), 'W': [0.01, 0.0, 0.0, 0.01]}
    values.update(extra)
    return values


@pytest.mark.parametrize('overrides, name', [
    ({'gamma': -1.0}, 'gamma'),
    ({'gamma': 'large'}, 'gamma'),
    ({'formulation': 'h_infinity'}, 'formulation'),
    ({'variant': 'mine'}, 'variant'),
    ({'relax': 'everything'}, 'relax'),
    ({'model': 'pendulum'}, 'model'),
    ({'model': 'linear'}, 'linear.A'),
    ({'model': 'linear', 'linear.A': [1.0, 0.0, 0.0, 1.0], 'linear.B': [1.0, 0.0, 0.0]},
     'linear.B'),
    ({'Q': [1.0, 2.0, 3.0]}, 'Q'),
    ({'R': [-1.0]}, 'R'),
    ({'window': -1}, 'window'),
    ({'min_samples': 0}, 'min_samples'),
    ({'persist_every': -5}, 'persist_every'),
    ({'auto_redesign_period_s': float('nan')}, 'auto_redesign_period_s'),
    ({'state_bound': 0.0}, 'state_bound'),
    ({'input_bound': float('inf')}, 'input_bound'),
    ({'output_dir': '/proc/dc_designer_cannot_be_here'}, 'output_dir'),
    ({'accept': 'maybe'}, 'accept'),
    ({'state_effort': 'measured'}, 'state_effort'),
    ({'publish': 'sometimes'}, 'publish'),
    ({'u_min': [1.0], 'u_max': [0.0]}, 'u_max'),
    ({'u_min': [1.0, 2.0]}, 'u_min'),
    ({'export_bag_on_persist': 'yes'}, 'export_bag_on_persist'),
    ({'step_tolerance': 0.5}, 'step_tolerance'),
    ({'model': 'no_such_package.models:Arm'}, 'model'),
    ({'model_params': '{mass: 1}'}, 'model_params'),
    ({'accept': 'simulate', 'accept_rollouts': 0}, 'accept_rollouts'),
    ({'accept': 'simulate', 'accept_horizon': -1}, 'accept_horizon'),
])
def test_bad_parameters_at_start_up_name_the_parameter(
        ros_context, tmp_path, overrides, name):
    overrides.setdefault('output_dir', str(tmp_path))
    parameters = [Parameter(key, value=value) for key, value in overrides.items()]
    with pytest.raises(ParameterError) as caught:
        DesignerNode(context=ros_context, parameter_overrides=parameters)
    assert caught.value.name == name
    assert str(caught.value).startswith('%s: ' % name)


def test_main_exits_non_zero_naming_the_parameter(tmp_path):
    command = [sys.executable, '-m', 'dc_designer.node.designer_node', '--ros-args',
               '-p', 'gamma:=-2.0', '-p', 'output_dir:=%s' % tmp_path]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ))
    assert done.returncode == 2, done.stderr
    assert 'invalid parameter gamma: expected a finite number >= 0' in done.stderr
    assert 'Traceback' not in done.stderr


def test_managed_designer_checks_at_configure_and_publishes_only_while_active(
        make_designer, driver):
    designer = make_designer(node_class=ManagedDesignerNode,
                             **linear_overrides(step_tolerance=0.5))
    client = driver.create_client(ChangeState, '/dc_designer/change_state')
    assert client.wait_for_service(timeout_sec=10.0)

    def transition(transition_id):
        future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
        wait_until(future.done, 30.0, 'the transition %d' % transition_id)
        return future.result().success

    # Out of range, and read-only once configured: until configure any value is taken.
    assert not transition(Transition.TRANSITION_CONFIGURE)
    assert designer.set_parameters([Parameter('step_tolerance', value=0.1)])[0].successful
    assert transition(Transition.TRANSITION_CONFIGURE)
    assert not designer.set_parameters([Parameter('step_tolerance', value=0.2)])[0].successful
    X, U = linear_data(40)
    assert driver.feed(designer, X, U) == 40
    # Inactive: the design is made, nothing goes out on /dc/gain.
    response, body = driver.call_redesign()
    assert body['has_gain'] and not body['published'], body
    assert body['not_published'] == INACTIVE_NOTE
    assert transition(Transition.TRANSITION_ACTIVATE)
    response, body = driver.call_redesign()
    assert response.success and body['published'], body
    wait_until(lambda: len(driver.gains) == 1, 10.0, 'the published gain')
    np.testing.assert_allclose(driver.gains[0].data, np.ravel(body['K']), rtol=1e-12)
    assert transition(Transition.TRANSITION_DEACTIVATE)
    response, body = driver.call_redesign()
    assert body['has_gain'] and not body['published'], body
    assert designer.approve() == {'approved': False, 'reason': INACTIVE_NOTE}
    time.sleep(0.5)
    assert len(driver.gains) == 1
    assert designer.published_gains == 1


def test_records_pairs_and_reports_diagnostics(make_designer, driver):
    designer = make_designer()
    X, U = linear_data(40)
    assert driver.feed(designer, X, U) == 40
    # A late input: the state of the next step arrived first.
    driver.publish_state(driver.k, [0.0, 0.0])
    driver.publish_state(driver.k + 1, [0.0, 0.0])
    wait_until(lambda: designer.recorder.counters()['unpaired'] == 1, 10, 'the unpaired state')
    driver.publish_input(driver.k, [0.0])
    wait_until(lambda: designer.recorder.counters()['dropped_late'] == 1, 10, 'the late input')
    driver.publish_state(driver.k + 2, [float('nan'), 0.0])
    wait_until(lambda: designer.recorder.counters()['refused'] == 1, 10, 'the refusal')

    def reported():
        for array in list(driver.diagnostics):
            for status in array.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == 'dc_designer' and values.get('refused_messages') == '1':
                    return values
        return None

    wait_until(lambda: reported() is not None, 10, 'diagnostics of dc_designer')
    values = reported()
    assert values['samples'] == '40'
    assert values['unpaired'] == '1'
    assert values['dropped_late'] == '1'
    assert values['last_status'] == 'none'
    assert tuple(values) == DESIGNER_DIAGNOSTICS
    # The driver's one state writer and one input writer, as the node's readers count them.
    assert values['matched_state_publishers'] == values['matched_input_publishers'] == '1'
    np.testing.assert_allclose(designer.recorder.snapshot().X, X)


def test_applied_input_in_the_state_decides_the_pairs(make_designer, driver):
    """The plant's effort e_k in x_{k+1}: reordered u_k is paired, a held input is dropped."""
    designer = make_designer()
    counts = designer.recorder.counters
    driver.publish_state(0, [0.0, 1.0])
    driver.publish_input(0, [0.5])
    driver.publish_state(1, [1.0, 1.0], applied=[0.5])
    wait_until(lambda: counts()['samples'] == 1, 10, 'the first pair')
    driver.publish_state(2, [2.0, 1.0], applied=[0.25])  # x_2 overtook u_1 = 0.25
    wait_until(lambda: counts()['pending_states'] == 2, 10, 'x_2 to keep x_1 pending')
    driver.publish_input(1, [0.25])
    wait_until(lambda: counts()['samples'] == 2, 10, 'the reordered pair')
    driver.publish_input(2, [0.125])
    driver.publish_state(3, [3.0, 1.0], applied=[0.25])  # timeout: u_1 held, not u_2
    wait_until(lambda: counts()['dropped_late'] == 1, 10, 'the input that was not applied')
    assert counts()['samples'] == 2 and counts()['unpaired_states'] == 1
    snap = designer.recorder.snapshot()
    np.testing.assert_array_equal(snap.U[:, 0], [0.5, 0.25])
    np.testing.assert_array_equal(snap.X_next, [[1.0, 1.0], [2.0, 1.0]])


def test_state_effort_ignore_reads_no_applied_input_from_the_state(make_designer, driver):
    """A robot's effort (measured torques) is not the input: the arrival rule pairs."""
    designer = make_designer(state_effort='ignore')
    counts = designer.recorder.counters
    driver.publish_state(0, [0.0, 1.0])
    driver.publish_input(0, [0.5])
    wait_until(lambda: counts()['samples'] == 1, 10, 'the first pair')
    # A torque of 7 in effort would be "not applied" under state_effort: applied.
    driver.publish_state(1, [1.0, 1.0], applied=[7.0])
    driver.publish_input(1, [0.25])
    wait_until(lambda: counts()['samples'] == 2, 10, 'the second pair')
    assert counts()['dropped_late'] == 0
    snap = designer.recorder.snapshot()
    np.testing.assert_array_equal(snap.U[:, 0], [0.5, 0.25])
    np.testing.assert_array_equal(snap.X_next[0], [1.0, 1.0])


def test_learned_vertices_design_from_the_transitions_with_no_model(make_designer, driver):
    """A model class that cannot be imported: learned vertices never load it."""
    designer = make_designer(vertices='learned', model='no_such_package.models:Arm',
                             Q=[1.0, 1.0], R=[1.0], V=[0.05], formulation='dc', gamma=10.0)
    assert (designer.recorder.n_x, designer.recorder.n_u) == (None, None)
    X, U = linear_data(400, seed=5)
    assert driver.feed(designer, X, U) == 400
    assert (designer.recorder.n_x, designer.recorder.n_u) == (2, 1)
    response, body = driver.call_redesign()
    assert body['vertices'] == 'learned', body['reason']
    fit = body['learned_model']
    assert fit['n_transitions'] == 399 and fit['degree'] in (1, 2, 3)
    assert response.success is True and body['published'] is True, body['reason']
    assert body['publish_basis'] == 'certificate'
    assert body['certified_scope'].endswith('quadratic stability of the learned inclusion: the '
                                            'Jacobians of the fit and of its 20 bootstrap '
                                            'refits at the recorded points')
    K = np.array(body['K'])
    closed = np.array(A_LINEAR) + np.array(B_LINEAR) @ K
    assert max(abs(np.linalg.eigvals(closed))) < 1


def test_learned_vertices_need_the_weights(ros_context, tmp_path):
    parameters = [Parameter('vertices', value='learned'),
                  Parameter('output_dir', value=str(tmp_path))]
    with pytest.raises(ParameterError) as caught:
        DesignerNode(context=ros_context, parameter_overrides=parameters)
    assert caught.value.name == 'Q'
    assert 'learned vertices take the weights from the settings' in str(caught.value)
    assert 'Q, R, V are unset' in str(caught.value)


def test_redesign_with_too_few_samples_publishes_nothing(make_designer, driver, tmp_path):
    designer = make_designer(min_samples=20)
    X, U = linear_data(5)
    driver.feed(designer, X, U)
    response, body = driver.call_redesign()
    assert response.success is False
    assert body['status'] == 'bad_input'
    assert 'min_samples is 20' in body['reason']
    assert body['published'] is False and body['samples'] == 5 and body['iteration'] == 1
    assert body['K'] is None
    time.sleep(0.5)
    assert driver.gains == [], 'no gain may be published for bad input'
    saved = json.loads((tmp_path / 'out' / 'design_0001.json').read_text())
    assert saved == body
    assert len(load_dataset(tmp_path / 'out' / 'dataset.npz')['X']) == 5


def test_redesign_publishes_a_certified_gain_while_recording_goes_on(
        make_designer, driver, tmp_path):
    designer = make_designer(**linear_overrides(formulation='dc', gamma=10.0))
    X, U = linear_data(700, seed=3)
    first, during = X[:300], X[300:]
    assert driver.feed(designer, first, U[:300]) == 300
    assert driver.client.wait_for_service(timeout_sec=10.0)
    future = driver.client.call_async(Trigger.Request())
    recorded_in_flight = driver.feed(designer, during, U[300:], stop=future.done) - 300
    fed = driver.k
    wait_until(future.done, 120, 'the redesign response')
    body = json.loads(future.result().message)
    # Keep recording after the solve so every published pair is checked.
    driver.feed(designer, X[fed:], U[fed:])
    counts = designer.recorder.counters()
    assert counts['recorded'] == driver.k, 'a pair was lost'
    assert counts['unpaired'] == counts['dropped_late'] == counts['refused'] == 0
    assert recorded_in_flight > 0, 'the solve finished before any pair could be sent'

    assert future.result().success is True, body
    assert body['status'] == 'optimal' and body['certified'] is True
    assert body['published'] is True and body['iteration'] == 1
    assert 300 <= body['n_samples'] <= 300 + recorded_in_flight
    K = np.array(body['K'])
    assert K.shape == (1, 2)
    closed = np.array(A_LINEAR) + np.array(B_LINEAR) @ K
    assert max(abs(np.linalg.eigvals(closed))) < 1

    wait_until(lambda: len(driver.gains) == 1, 10, 'the gain on /dc/gain')
    gain = driver.gains[0]
    assert [(d.label, d.size, d.stride) for d in gain.layout.dim] == \
        [('rows', 1, 2), ('cols', 2, 2)]
    assert gain.layout.data_offset == 0
    np.testing.assert_allclose(np.array(gain.data).reshape(1, 2), K, rtol=1e-12)

    out = tmp_path / 'out'
    assert json.loads((out / 'design_0001.json').read_text()) == body
    assert json.loads((out / 'latest.json').read_text()) == body
    assert len(load_dataset(out / 'dataset.npz')['X']) >= body['n_samples']
    assert designer.published_gains == 1


LINEAR_CONFIG = DesignConfig(formulation='dc', gamma=10.0, min_samples=20,
                             W=np.diag([0.01, 0.01]))
ACCEPT = (16, 300)  # rollouts, horizon


def worker_redesign(X, U, accept=ACCEPT, pairs_under_gain=None, seed=1):
    """Run the solver process's redesign in this process; return its typed reply."""
    model = make_model('linear', A=A_LINEAR, B=B_LINEAR)
    return redesign(RedesignRequest(X=X, U=U, X_next=None, model=model, config=LINEAR_CONFIG,
                                    accept=accept, pairs_under_gain=pairs_under_gain,
                                    seed=seed))


def test_worker_acceptance_fits_the_gain_in_force_and_gates_the_gain():
    # On this stable plant the data's own gain, K = 0, is nearly optimal: the DC design
    # improves on it in the rollouts of one seed and not in those of another.
    X, U = linear_data(600, seed=5)
    refused, taken = worker_redesign(X, U, seed=1), worker_redesign(X, U, seed=2)
    for reply in (refused, taken):
        body = reply.to_json_dict()
        accept = body['accept']
        assert body['status'] == 'optimal' and reply.outcome.design.has_gain
        # The data were recorded under K = 0: the gain in force the test compares with.
        np.testing.assert_allclose(accept['K_incumbent'], [[0.0, 0.0]], atol=0.05)
        assert accept['fitted_pairs'] == 500  # the newest AcceptanceConfig.starts pairs
        np.testing.assert_allclose(accept['fit_residual_std'], [np.sqrt(0.05)], rtol=0.15)
        assert reply.outcome.has_gain == accept['accepted']
    body = refused.to_json_dict()
    assert not body['accept']['accepted'] and refused.outcome.K is None and refused.K is None
    assert body['K_published'] is None
    assert body['reason'].startswith('refused by the acceptance test: no step')
    body = taken.to_json_dict()
    assert body['accept']['accepted'] and body['accept']['alpha'] == 1.0
    np.testing.assert_allclose(taken.K, body['K_published'])
    np.testing.assert_allclose(taken.K, body['accept']['K'])
    # Too few pairs since the last published gain: no estimate, so nothing is published.
    few = worker_redesign(X, U, pairs_under_gain=40)
    assert not few.outcome.has_gain and few.K is None
    assert 'only 20 pairs under the gain in force' in few.to_json_dict()['accept']['reason']
    # Without an acceptance test the design's gain is returned as it is.
    plain = worker_redesign(X, U, accept=None)
    assert plain.outcome.has_gain and 'accept' not in plain.to_json_dict()
    np.testing.assert_array_equal(plain.K, plain.outcome.design.K)


def test_redesign_through_the_acceptance_test_publishes_what_it_accepted(
        make_designer, driver):
    designer = make_designer(**linear_overrides(formulation='dc', gamma=10.0,
                                                accept='simulate', accept_rollouts=16,
                                                accept_horizon=300))
    X, U = linear_data(600, seed=3)
    assert driver.feed(designer, X, U) == 600
    assert driver.client.wait_for_service(timeout_sec=10.0)
    future = driver.client.call_async(Trigger.Request())
    wait_until(future.done, 120, 'the redesign response')
    body = json.loads(future.result().message)
    accept = body['accept']
    assert body['status'] == 'optimal', body
    # The redesign's seed is its count (1): the test takes the whole step on these data
    # (the same outcome as the solver process's redesign run here on the same pairs).
    offline = worker_redesign(X, U, seed=1).to_json_dict()['accept']
    assert accept['accepted'] and accept['alpha'] == offline['alpha'] == 1.0, accept
    assert future.result().success is True and body['published'] is True
    wait_until(lambda: len(driver.gains) == 1, 10, 'the gain on /dc/gain')
    np.testing.assert_allclose(np.array(driver.gains[0].data).reshape(1, 2),
                               body['K_published'], rtol=1e-12)
    assert designer.published_gains == 1


@pytest.mark.parametrize('unproven', [False, True])
def test_an_unproven_gain_is_published_only_when_asked_for(make_designer, driver, unproven):
    # The paper grid admits no strict gain; soft returns one with no certificate, and with
    # no acceptance test nothing validates it: the publish rule holds it back unless
    # publish_unproven says otherwise, and the diagnostics say on what basis it went out.
    designer = make_designer(model='paper_example', formulation='robust', relax='soft',
                             publish_unproven=unproven)
    X, U = paper_protocol_data(n=200)
    assert driver.feed(designer, X, U) == 200
    response, body = driver.call_redesign()
    assert body['has_gain'] and body['basis'] == 'none' and not body['certified']
    assert body['publish_basis'] == ('user_override' if unproven else 'none')
    assert response.success is unproven and body['published'] is unproven
    if not unproven:
        assert 'publish_unproven is false' in body['not_published']
    values = designer.diagnostics_values()
    assert values['last_publish_basis'] == body['publish_basis']
    assert values['published_gains'] == ('1' if unproven else '0')


def test_data_survive_a_restart(make_designer, driver, tmp_path):
    designer = make_designer(persist_every=10)
    X, U = linear_data(25)
    driver.feed(designer, X, U)
    path = tmp_path / 'out' / 'dataset.npz'
    # Persisted every 10 pairs while running (before any shutdown); the persist thread
    # takes its snapshot a moment after the 20th pair, so it may hold a few more.
    wait_until(lambda: path.exists() and len(load_dataset(path)['X']) >= 20, 10,
               'the periodic persist')
    make_designer.stop(designer)
    assert len(load_dataset(path)['X']) == 25, 'a clean shutdown persists the rest'
    restarted = make_designer(persist_every=10)
    assert restarted.recorder.samples == 25
    np.testing.assert_allclose(restarted.recorder.snapshot().X, X)
    driver.feed(restarted, X[:3] + 1.0, U[:3])
    assert restarted.recorder.samples == 28


def test_restart_with_another_model_sets_the_old_data_aside(make_designer, driver, tmp_path,
                                                            ros_context):
    designer = make_designer()
    X, U = linear_data(3)
    driver.feed(designer, X, U)
    make_designer.stop(designer)
    overrides = linear_overrides(**{'linear.A': [0.5], 'linear.B': [1.0],
                                    'output_dir': str(tmp_path / 'out'), 'W': [0.01]})
    # resume: always takes any data set, but these pairs do not fit a 1-state model.
    always = dict(overrides, resume='always')
    with pytest.raises(ParameterError, match='output_dir: .* does not fit model linear'):
        DesignerNode(context=ros_context,
                     parameter_overrides=[Parameter(k, value=v) for k, v in always.items()])
    # resume: auto (the default) sees another experiment: the old data set is moved aside.
    restarted = make_designer(**overrides)
    assert restarted.recorder.samples == 0
    kept = list((tmp_path / 'out').glob('dataset.set-aside-*.npz'))
    assert len(kept) == 1 and len(load_dataset(kept[0])['X']) == 3
    assert restarted.provenance.runs[-1]['run'] == 1


def test_run_time_parameters_are_validated(make_designer):
    designer = make_designer()
    result = designer.set_parameters([Parameter('gamma', value=-3.0)])[0]
    assert not result.successful and 'gamma out of range' in result.reason
    result = designer.set_parameters([Parameter('gamma', value='big')])[0]
    assert not result.successful
    assert result.reason == ('invalid parameter gamma: expected a finite number >= 0 but '
                             "found 'big'")
    assert designer.get_parameter('gamma').value == 10.0
    assert designer.settings.config.gamma == 10.0
    result = designer.set_parameters([Parameter('Q', value=[1.0, 0.0, 0.0])])[0]
    assert not result.successful and result.reason.startswith('invalid parameter Q: ')
    assert designer.set_parameters([Parameter('gamma', value=2.5)])[0].successful
    assert designer.settings.config.gamma == 2.5
    assert designer.set_parameters([Parameter('window', value=7)])[0].successful
    assert designer.recorder.window == 7
    result = designer.set_parameters([Parameter('model', value='linear')])[0]
    assert not result.successful and 'read-only parameter: model' in result.reason
    result = designer.set_parameters([Parameter('state_bound', value=0.0)])[0]
    assert not result.successful
    assert result.reason.startswith('invalid parameter state_bound: expected a positive')
    assert designer.recorder.state_bound == 1e6
    assert designer.set_parameters([Parameter('input_bound', value=5.0)])[0].successful
    assert designer.recorder.input_bound == 5.0
    assert designer.recorder.add_input(0, [6.0]).kind == 'refused'


def test_auto_redesign_runs_periodically(make_designer, driver):
    designer = make_designer(auto_redesign_period_s=0.3, min_samples=50)
    X, U = linear_data(3)
    driver.feed(designer, X, U)
    wait_until(lambda: designer.redesigns >= 2, 10, 'two automatic redesigns')
    assert designer.last_result['status'] == 'bad_input'
    assert designer.last_result['trigger'] == 'timer'
    assert driver.gains == []


def test_redesign_is_thread_safe_against_concurrent_callers(make_designer, driver):
    designer = make_designer(min_samples=1000)
    results = []
    threads = [threading.Thread(target=lambda: results.append(designer.redesign()))
               for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert sorted(body['iteration'] for body in results) == [1, 2, 3]


def _alive(pid):
    try:
        with open('/proc/%d/stat' % pid) as handle:
            return handle.read().split(')')[-1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def test_killed_designer_keeps_its_data_and_leaves_no_solver_behind(driver, tmp_path):
    out = tmp_path / 'out'
    command = [sys.executable, '-m', 'dc_designer.node.designer_node', '--ros-args',
               '-p', 'output_dir:=%s' % out, '-p', 'persist_every:=10']
    log = open(tmp_path / 'first.log', 'w')
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                               env=dict(os.environ))
    try:
        # Matched on the writer side (the graph can show a reader before it is matched).
        wait_until(lambda: driver.input_pub.get_subscription_count() > 0, 30,
                   'the designer matching /dc/input')
        wait_until(lambda: driver.state_pub.get_subscription_count() > 0, 30,
                   'the designer matching /dc/state')
        wait_until(lambda: len(children(process.pid)) > 0, 30, 'the solver process')
        workers = children(process.pid)
        # The reader side may match a moment later; what is sent before can arrive late,
        # by retransmission, and be dropped as late. Give it time, and send more than needed.
        time.sleep(1.0)
        X, U = linear_data(40)
        for k in range(40):
            driver.publish_state(k, X[k])
            driver.publish_input(k, U[k])
            time.sleep(0.01)
        path = out / 'dataset.npz'
        wait_until(lambda: path.exists() and len(load_dataset(path)['X']) >= 20, 20,
                   'the periodic persist')
        process.kill()
        process.wait(timeout=10)
        saved = load_dataset(path)
        assert 20 <= len(saved['X']) <= 40
        # The solver process watches its parent once its imports are done, which on a loaded
        # machine took longer than 10 s (the node was killed 2 s after the start).
        wait_until(lambda: not any(_alive(pid) for pid in workers), 60,
                   'the solver process to end with its node')
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
        log.close()
    log = open(tmp_path / 'second.log', 'w')
    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                               env=dict(os.environ))
    try:
        wait_until(lambda: 'restored %d pairs' % len(saved['X'])
                   in (tmp_path / 'second.log').read_text(), 30, 'the restore')
        process.send_signal(2)  # SIGINT: a clean shutdown
        assert process.wait(timeout=20) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=10)
        log.close()


def test_export_bag_writes_the_kept_pairs_and_the_published_gain(make_designer, driver,
                                                                 tmp_path):
    from dc_common.contract import EXPORT_BAG_SERVICE
    from dc_designer.recording.bags import dataset_from_bag
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    designer = make_designer(**linear_overrides(formulation='dc', gamma=10.0,
                                                export_bag_on_persist=True,
                                                persist_every=100))
    export = driver.create_client(Trigger, EXPORT_BAG_SERVICE)
    assert export.wait_for_service(timeout_sec=10.0), 'no export_bag service'
    future = export.call_async(Trigger.Request())
    wait_until(future.done, 30, 'the export_bag response')
    assert future.result().success is False  # nothing recorded yet: said, nothing written
    assert 'no recorded pair' in json.loads(future.result().message)['reason']

    X, U = linear_data(300, seed=5)
    driver.feed(designer, X, U)
    response, body = driver.call_redesign()
    assert response.success and body['published'], body
    future = export.call_async(Trigger.Request())
    wait_until(future.done, 60, 'the export_bag response')
    reply = json.loads(future.result().message)
    assert future.result().success is True and reply['exported'] is True, reply
    path = reply['path']
    assert os.path.dirname(path) == str(tmp_path / 'out') and reply['gains'] == 1
    snapshot = designer.recorder.snapshot()
    data, report = dataset_from_bag(path)
    for key, array in zip(('X', 'U', 'X_next', 'stamps'), snapshot):
        np.testing.assert_array_equal(data[key], array)
    # The published gain, at the stamp of the newest pair recorded when it went out.
    with open(os.path.join(path, os.path.basename(path) + '.mcap'), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        gains = [(message.log_time, list(decoded.data)) for _, channel, message, decoded
                 in reader.iter_decoded_messages() if channel.topic == GAIN_TOPIC]
    assert gains == [(designer.provenance.gains[0]['stamp'], list(np.ravel(body['K'])))]
    assert 0 < gains[0][0] <= snapshot.stamps[-1]
    # export_bag_on_persist: the redesign persisted, so dataset_bag holds the pairs too.
    persisted, _ = dataset_from_bag(tmp_path / 'out' / 'dataset_bag')
    assert len(persisted['X']) >= 300


def test_an_affine_policy_is_recorded_and_exported_with_its_u_bar(make_designer, driver):
    from dc_common.gain_wire import policy_from_fields
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    # The paper's grid: fixedpoint's validated gain, and stage two keeps an offset on it.
    designer = make_designer(model='paper_example', formulation='dc', relax='fixedpoint',
                             offset='two_stage', persist_every=0)
    X, U = paper_protocol_data()
    driver.feed(designer, X, U)
    response, body = driver.call_redesign()
    assert response.success and body['published'], body
    assert body['offset']['status'] == 'applied', body['offset']
    u_bar = body['offset']['u_bar']
    # The provenance records the policy published: K with its u_bar.
    assert designer.provenance.gains[-1]['u_bar'] == u_bar and np.any(u_bar)
    assert designer.provenance.gains[-1]['K'] == body['K']
    summary = designer.export_bag()
    with open(os.path.join(summary['path'], os.path.basename(summary['path']) + '.mcap'),
              'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        gains = [decoded for _, channel, _, decoded in reader.iter_decoded_messages()
                 if channel.topic == GAIN_TOPIC]
    assert len(gains) == 1
    dims = [(dim.label, dim.size, dim.stride) for dim in gains[0].layout.dim]
    K, offset = policy_from_fields(list(gains[0].data), dims, gains[0].layout.data_offset, 2, 1)
    np.testing.assert_array_equal(K, body['K'])
    np.testing.assert_array_equal(offset, u_bar)


def _call(driver, name, timeout_s=30.0):
    client = driver.create_client(Trigger, name)
    assert client.wait_for_service(timeout_sec=10.0), 'no service %s' % name
    future = client.call_async(Trigger.Request())
    wait_until(future.done, timeout_s, 'the response of %s' % name)
    return future.result().success, json.loads(future.result().message)


def test_publish_approve_proposes_and_only_approve_publishes(make_designer, driver):
    from dc_common.contract import APPROVE_SERVICE, PROPOSAL_TOPIC, REJECT_SERVICE
    from std_msgs.msg import String
    designer = make_designer(**linear_overrides(formulation='dc', gamma=10.0,
                                                publish='approve'))
    X, U = linear_data(300, seed=7)
    driver.feed(designer, X, U)
    response, body = driver.call_redesign()
    assert response.success is False and body['published'] is False
    assert body['proposed'] is True and body['proposal'] == 1 and body['certified'] is True
    # Latched: a subscriber that joins after the proposal still gets it.
    proposals = []
    driver.create_subscription(String, PROPOSAL_TOPIC, lambda m: proposals.append(
        json.loads(m.data)), GAIN_QOS)
    wait_until(lambda: proposals, 10, 'the latched proposal')
    assert proposals[-1]['status'] == 'pending' and proposals[-1]['proposal'] == 1
    assert proposals[-1]['K'] == body['K'] and proposals[-1]['publish_basis'] == 'certificate'
    assert 'certified_scope' in proposals[-1] and 'lyapunov_scope' in proposals[-1]
    assert designer.diagnostics_values()['pending_proposal'] == '1'
    time.sleep(1.0)
    assert driver.gains == [] and designer.published_gains == 0  # nothing without the call

    # A second redesign replaces the proposal; reject drops it, approve then has none.
    driver.feed(designer, *linear_data(50, seed=8))
    response, body = driver.call_redesign()
    assert body['proposal'] == 2
    assert _call(driver, REJECT_SERVICE) == (True, {'rejected': True, 'proposal': 2})
    wait_until(lambda: proposals[-1]['status'] == 'rejected', 10, 'the rejection shown')
    ok, reply = _call(driver, APPROVE_SERVICE)
    assert ok is False and reply['reason'] == 'no pending proposal'
    assert driver.gains == [] and designer.diagnostics_values()['pending_proposal'] == 'none'

    response, body = driver.call_redesign()
    assert body['proposal'] == 3
    ok, reply = _call(driver, APPROVE_SERVICE)
    assert ok is True and reply['proposal'] == 3 and reply['K'] == body['K']
    wait_until(lambda: len(driver.gains) == 1, 10, 'the approved gain on /dc/gain')
    np.testing.assert_allclose(np.array(driver.gains[0].data).reshape(1, 2), body['K'],
                               rtol=1e-12)
    wait_until(lambda: proposals[-1]['status'] == 'approved', 10, 'the approval shown')
    assert designer.published_gains == 1 and len(designer.provenance.gains) == 1
    assert _call(driver, APPROVE_SERVICE)[0] is False  # approved once, not twice
    assert len(driver.gains) == 1
