"""
System tests of reliability (issue 6): bad input refused, faults survived, nothing lost.

Every test runs the real node processes over real DDS in a ROS domain of its own (see
``conftest.py``); a :class:`Probe` node in this process injects messages, calls the
parameter and redesign services and records every ``/dc/state``, ``/dc/input`` and
``/dc/gain`` message, so that each test can check that no node ever published a non-finite
value.

* ``TestBadMessages``: NaN, Inf, wrong sizes, absurd magnitudes and broken layouts on the
  three loop topics are refused and counted exactly (plant ``refused_inputs``, controller
  ``refused_states`` / ``refused_gains``, designer ``refused_messages``), the gain in force
  does not change, and bad parameter sets over ``/<node>/set_parameters`` are refused with
  the reason while the old values stay.
* ``TestBadStartupParameters``: each node exits with status 2 and a message naming the
  parameter and the expectation.
* ``TestDesignerKilled``: SIGKILL of the designer, idle and in the middle of a solve; the
  loop goes on under the gain in force, the restarted designer reloads its data set and
  answers redesigns.
* ``TestControllerKilled``: the lockstep plant holds the last input and counts late
  inputs; a restarted controller takes the latest (TRANSIENT_LOCAL) gain and resumes.
* ``TestDivergenceHalt`` / ``TestDivergenceReset``: an unstable plant under a zero gain
  diverges; reported once, ``diverged`` true, halted or restarted from ``x0``.
* ``TestNetworkConfinement``: every path that starts a process or rclpy confines DDS to
  this machine (static), and, with ``strace``, a short loop sends UDP to 127.0.0.1 only.
"""

import ast
import glob
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

from dc_designer.loop_runner import (descendants, executable_path, find_install_root,
                                     loop_environment, NodeProcess, params_file_text,
                                     stop_all)
from dc_plant.contract import GAIN_QOS, LOOP_QOS
from dc_plant.executor import BackgroundNode
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.duration import Duration
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NS_PER_S = 1_000_000_000
INJECTED = 'dc_reliability_injected'  # header.frame_id of every JointState the probe sends
STATUSES = ('optimal', 'infeasible', 'inaccurate', 'uncertified', 'bad_input', 'solver_error')
WAIT_S = 15.0

LINEAR = {'linear.A': [1.02, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.5]}
LINEAR_W = [0.02, 0.0, 0.0, 0.02]
K_START = [-0.4, -0.5]  # A + B K_START has spectral radius ~0.94
PAPER_K0 = [-0.1, -1.0]


class Probe(BackgroundNode):
    """
    A node in a private rclpy context: records the loop topics, injects, calls services.

    Every JointState it publishes carries ``header.frame_id = INJECTED``; the gain
    messages it publishes are remembered, so that the records tell its messages from the
    nodes'.

    Parameters
    ----------
    domain_id : int
        ROS domain of the loop.
    dt : float
        The plant's step length (stamps are ``k * dt``).

    """

    def __init__(self, domain_id, dt=0.1):
        self.dt_ns = int(round(dt * NS_PER_S))
        self._lock = threading.Lock()
        self.states = []  # (stamp_ns, position, effort, frame_id), in arrival order
        self.inputs = []
        self.gains = []  # (data, dims, data_offset)
        self.injected_gains = []
        super().__init__('dc_reliability_probe', domain_id)
        self._state_sub = self.node.create_subscription(JointState, '/dc/state',
                                                        self._on_state, LOOP_QOS)
        self.node.create_subscription(JointState, '/dc/input', self._on_input, LOOP_QOS)
        self.node.create_subscription(Float64MultiArray, '/dc/gain', self._on_gain, GAIN_QOS)
        self._publishers = {}
        self._clients = {}
        self.start_spinning()

    def ready(self):
        """
        Tell whether this probe's ``/dc/state`` reader matched the plant's writer.

        The plant's writer is announced to participants the plant has discovered, so the
        plant knows this probe's reader by then (or within moments).
        """
        return self._state_sub.get_publisher_count() >= 1

    # -- records -----------------------------------------------------------------------------

    @staticmethod
    def _stamp_ns(msg):
        return int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)

    def _on_state(self, msg):
        record = (self._stamp_ns(msg), tuple(msg.position), tuple(msg.effort),
                  msg.header.frame_id)
        with self._lock:
            self.states.append(record)

    def _on_input(self, msg):
        record = (self._stamp_ns(msg), tuple(msg.effort), tuple(msg.position),
                  msg.header.frame_id)
        with self._lock:
            self.inputs.append(record)

    def _on_gain(self, msg):
        with self._lock:
            self.gains.append(self.gain_record(msg))

    @staticmethod
    def gain_record(msg):
        """Return ``(data, dims, data_offset)`` of a gain message, compared by ``repr``."""
        return (tuple(msg.data), tuple((d.label, d.size, d.stride) for d in msg.layout.dim),
                msg.layout.data_offset)

    def node_states(self, first_step=0):
        """Return ``(steps, X, efforts)`` of the plant's states from ``first_step`` on."""
        with self._lock:
            rows = [r for r in self.states if r[3] != INJECTED
                    and r[0] // self.dt_ns >= first_step]
        return [r[0] // self.dt_ns for r in rows], [r[1] for r in rows], [r[2] for r in rows]

    def node_inputs(self):
        """Return ``{step: u}`` of the controller's inputs."""
        with self._lock:
            return {r[0] // self.dt_ns: r[1] for r in self.inputs if r[3] != INJECTED}

    def non_finite_from_nodes(self):
        """Return every message a node (not this probe) published with a non-finite value."""
        bad = []
        with self._lock:
            for topic, rows in (('/dc/state', self.states), ('/dc/input', self.inputs)):
                bad += [(topic, row) for row in rows if row[3] != INJECTED
                        and not np.all(np.isfinite(np.array(row[1] + row[2], dtype=float)))]
            bad += [('/dc/gain', row) for row in self._node_gains()
                    if not np.all(np.isfinite(np.array(row[0], dtype=float)))]
        return bad

    def injected_seen(self, topic):
        """Return how many of this probe's messages on ``topic`` came back to it."""
        with self._lock:
            if topic == '/dc/gain':
                return len(self.gains) - len(self._node_gains())
            rows = self.states if topic == '/dc/state' else self.inputs
            return sum(1 for row in rows if row[3] == INJECTED)

    def node_gains(self):
        """Return the gain messages published by a node (not injected)."""
        with self._lock:
            return self._node_gains()

    def _node_gains(self):
        # By repr, so that NaN entries compare equal; each injected message matches once.
        injected = [repr(row) for row in self.injected_gains]
        found = []
        for row in self.gains:
            if repr(row) in injected:
                injected.remove(repr(row))
            else:
                found.append(row)
        return found

    # -- injection ---------------------------------------------------------------------------

    def _publisher(self, topic):
        if topic not in self._publishers:
            msg_type = Float64MultiArray if topic == '/dc/gain' else JointState
            qos = GAIN_QOS if topic == '/dc/gain' else LOOP_QOS
            self._publishers[topic] = self.node.create_publisher(msg_type, topic, qos)
        return self._publishers[topic]

    def inject(self, topic, messages, readers, timeout_s=WAIT_S, acked=True):
        """
        Publish ``messages`` on ``topic`` once ``readers`` subscriptions match.

        JointStates get ``frame_id = INJECTED``. With ``acked``, every matched reliable
        reader acknowledged them all when this returns (a reader of a killed process stays
        matched until its lease expires: pass ``acked=False`` then).
        """
        publisher = self._publisher(topic)
        deadline = time.monotonic() + timeout_s
        while publisher.get_subscription_count() < readers:
            if time.monotonic() > deadline:
                pytest.fail('%s: %d of %d subscriptions matched after %g s'
                            % (topic, publisher.get_subscription_count(), readers, timeout_s))
            time.sleep(0.02)
        for msg in messages:
            if isinstance(msg, JointState):
                msg.header.frame_id = INJECTED
            else:
                with self._lock:
                    self.injected_gains.append(self.gain_record(msg))
            publisher.publish(msg)
        assert not acked or publisher.wait_for_all_acked(Duration(seconds=timeout_s)), \
            '%s: not every reader acknowledged the injected messages' % topic

    # -- services ----------------------------------------------------------------------------

    def call(self, srv_type, name, request, timeout_s=WAIT_S, attempts=1):
        """
        Call service ``name`` and return the response (``TimeoutError`` if none came).

        ``attempts > 1`` (for idempotent requests) sends the request again after
        ``timeout_s / attempts``: a server that appeared just now may have taken the first
        request before its reply writer matched this client's reader, losing the reply.
        """
        wait_s = timeout_s / attempts
        for _ in range(attempts):
            done, future = self.call_async(srv_type, name, request, timeout_s)
            if done.wait(wait_s):
                return future.result()
            self._clients[name].remove_pending_request(future)
        raise TimeoutError('%s did not answer within %g s (%d attempts)'
                           % (name, timeout_s, attempts))

    def call_async(self, srv_type, name, request, timeout_s=WAIT_S):
        """Send a request; return ``(threading.Event set on the answer, future)``."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        client = self._clients[name]
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError('%s not available after %g s' % (name, timeout_s))
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        return done, future

    def set_parameter(self, node_name, name, value):
        """Set one parameter over ``/<node>/set_parameters``; return ``(successful, reason)``."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        result = self.call(SetParameters, '/%s/set_parameters' % node_name, request,
                           attempts=3).results[0]
        return result.successful, result.reason

    def get_parameter(self, node_name, name):
        """Return the value of one parameter from ``/<node>/get_parameters``."""
        response = self.call(GetParameters, '/%s/get_parameters' % node_name,
                             GetParameters.Request(names=[name]), attempts=3)
        value = parameter_value_to_python(response.values[0])
        return list(value) if hasattr(value, '__len__') and not isinstance(value, str) \
            else value

    def redesign(self, timeout_s=120.0):
        """Call ``/dc_designer/redesign``; return ``(success, JSON body)``."""
        response = self.call(Trigger, '/dc_designer/redesign', Trigger.Request(), timeout_s)
        return response.success, json.loads(response.message)


# -- helpers --------------------------------------------------------------------------------

def joint_state(positions=(), efforts=(), stamp_ns=0):
    """Return a JointState with the given stamp, ``position`` and ``effort``."""
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), NS_PER_S)
    msg.position = [float(v) for v in positions]
    msg.effort = [float(v) for v in efforts]
    return msg


def gain_msg(data, dims, data_offset=0):
    """Return a Float64MultiArray with ``dims`` as ``(label, size, stride)`` triples."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride)
                      for label, size, stride in dims]
    msg.layout.data_offset = data_offset
    msg.data = [float(v) for v in data]
    return msg


GOOD_DIMS = [('rows', 1, 2), ('cols', 2, 2)]


def wait_until(predicate, timeout_s, what):
    """Wait until ``predicate()`` holds; fail after ``timeout_s`` (no process checks)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail('timed out after %g s waiting for %s' % (timeout_s, what))
        time.sleep(0.02)


def counter(values, key):
    """Return an integer diagnostics value."""
    return int(values[key])


def wait_counts(loop, node, wanted, timeout_s=WAIT_S):
    """Wait until the diagnostics of ``node`` show at least ``wanted``; return them."""
    deadline = time.monotonic() + timeout_s
    while True:
        values = loop.diagnostics(node)
        if all(counter(values, key) >= count for key, count in wanted.items()):
            return values
        if time.monotonic() > deadline:
            return values
        loop.check_alive()


def controller_gain(values):
    """Return ``(version, K list)`` from the controller's diagnostics."""
    return int(values['gain_version']), json.loads(values['gain'])


def log_lines(process, pattern):
    """Return the lines of a node's log that match ``pattern`` (a regex)."""
    return [line for line in process.log_text().splitlines() if re.search(pattern, line)]


def wait_log(process, pattern, timeout_s):
    """Wait for a log line matching ``pattern``; return its match (fail after timeout)."""
    deadline = time.monotonic() + timeout_s
    while True:
        for line in process.log_text().splitlines():
            match = re.search(pattern, line)
            if match:
                return match
        if process.poll() is not None:
            pytest.fail('the %s process exited (%s) before logging %r'
                        % (process.role, process.poll(), pattern))
        if time.monotonic() > deadline:
            pytest.fail('no log line %r from %s within %g s'
                        % (pattern, process.role, timeout_s))
        time.sleep(0.05)


def alive(pid):
    """Tell whether process ``pid`` exists and is not a zombie."""
    try:
        with open('/proc/%d/stat' % pid) as handle:
            return handle.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def persisted_samples(output_dir):
    """Return ``counter_samples`` of ``output_dir/dataset.npz`` (pairs recorded in all)."""
    with np.load(os.path.join(output_dir, 'dataset.npz')) as data:
        return int(data['counter_samples']), int(data['X'].shape[0])


# -- bad messages and bad run-time parameters -------------------------------------------------

BAD_STATES = [  # to the controller (refused_states) and the designer (refused_messages)
    joint_state([math.nan, 0.0]),
    joint_state([0.0, math.inf]),
    joint_state([1.0, 2.0, 3.0]),                 # wrong size
    joint_state([]),                              # empty
    joint_state([1e9, 0.0]),                      # beyond state_bound 1e6
    joint_state([0.0, -1e300]),
]
BAD_INPUTS = [  # to the plant (refused_inputs) and the designer (refused_messages)
    joint_state(efforts=[math.nan]),
    joint_state(efforts=[math.inf]),
    joint_state(efforts=[-math.inf]),
    joint_state(efforts=[1.0, 2.0]),              # wrong size
    joint_state(efforts=[]),
    joint_state(efforts=[1e7]),                   # beyond input_bound 1e6
    joint_state(efforts=[-1e300]),
]
BAD_GAINS = [  # to the controller (refused_gains)
    gain_msg([math.nan, 0.0], GOOD_DIMS),
    gain_msg([0.0, math.inf], GOOD_DIMS),
    gain_msg([1.0, 2.0, 3.0], [('rows', 1, 3), ('cols', 3, 3)]),  # K of another n_x
    gain_msg([1.0, 2.0, 3.0], GOOD_DIMS),                        # layout 1x2, 3 values
    gain_msg([1.0], GOOD_DIMS),                                  # layout 1x2, 1 value
    gain_msg([-0.3, -0.6], [('cols', 2, 2), ('rows', 1, 2)]),    # labels swapped
    gain_msg([-0.3, -0.6], GOOD_DIMS, data_offset=1),
    gain_msg([-0.3, -0.6], []),                                  # no layout
    gain_msg([1e4, 0.0], GOOD_DIMS),                             # beyond gain_bound 1e3
]
NON_FINITE = {'/dc/state': 2, '/dc/input': 3, '/dc/gain': 2}

# (node, parameter, refused value, text the reason must contain)
BAD_RUNTIME_PARAMETERS = [
    ('dc_plant', 'rate_hz', -5.0, 'rate_hz: expected a rate in Hz'),
    ('dc_plant', 'rate_hz', 'fast', 'rate_hz: expected a rate in Hz'),
    ('dc_plant', 'input_timeout_s', 0.0, 'input_timeout_s: expected a positive number'),
    ('dc_plant', 'model', 'linear', 'model: fixed at start-up'),
    ('dc_plant', 'dt', 0.5, 'dt: fixed at start-up'),
    ('dc_controller', 'K', [math.nan, 0.0], 'expected finite entries'),
    ('dc_controller', 'K', [1.0, 2.0, 3.0], 'expected n_u*n_x = 1*2 = 2'),
    ('dc_controller', 'K', [2e3, 0.0], 'exceeds gain_bound'),
    ('dc_controller', 'V', [-1.0], 'V: expected a positive semidefinite matrix'),
    ('dc_controller', 'gain_bound', 0.0, 'gain_bound: expected a positive'),
    ('dc_controller', 'gain_bound', 0.45, 'the gain in force has max |K_ij| = 0.5'),
    ('dc_controller', 'state_bound', -1.0, 'state_bound: expected a positive'),
    ('dc_controller', 'n_x', 3, 'n_x'),
    ('dc_designer', 'gamma', -1.0, 'gamma'),
    ('dc_designer', 'Q', [1.0, 2.0, 0.0, 1.0], 'Q: expected a symmetric matrix'),
    ('dc_designer', 'R', [0.0], 'R: expected a positive definite matrix'),
    ('dc_designer', 'W', [-1.0, 0.0, 0.0, 1.0], 'W: expected a positive semidefinite'),
    ('dc_designer', 'V', [1.0, 0.0, 0.0, 1.0], 'V: expected shape (1, 1)'),
    ('dc_designer', 'window', -3, 'window: expected an integer >= 0'),
    ('dc_designer', 'state_bound', 0.0, 'state_bound: expected a positive finite number'),
    ('dc_designer', 'formulation', 'h_infinity', 'formulation'),
    ('dc_designer', 'model', 'linear', 'read-only parameter: model'),
]
REFUSED_K_SETS = sum(1 for node, name, _, _ in BAD_RUNTIME_PARAMETERS
                     if (node, name) == ('dc_controller', 'K'))
# Accepted sets (the check can say yes): node, parameter, new value.
GOOD_RUNTIME_PARAMETERS = [
    ('dc_plant', 'rate_hz', 150.0),
    ('dc_controller', 'gain_bound', 500.0),
    ('dc_designer', 'gamma', 5.0),
]


@pytest.fixture(scope='class')
def bad_input_run(start_loop):
    """Inject bad messages and parameter sets into a running linear loop; record it all."""
    loop = start_loop(
        'bad_input',
        # Realtime at 100 Hz: a steady loop that leaves the CPU to the test.
        plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='realtime', rate_hz=100.0, seed=11),
        controller={'K': K_START, 'V': [0.05], 'seed': 12},
        designer=dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0),
        probe=Probe)
    probe = loop.probe
    run = {'loop': loop}
    loop.wait_for(lambda: int((loop.observer.diagnostics('dc_plant') or {}).get('step', 0))
                  >= 20, 60.0, 'the first plant steps')
    run['before'] = {name: loop.diagnostics(name)
                     for name in ('dc_plant', 'dc_controller', 'dc_designer')}
    # Readers: /dc/state controller, designer, observer, probe; /dc/input plant, designer,
    # observer, probe; /dc/gain controller, probe.
    probe.inject('/dc/state', BAD_STATES, readers=4)
    probe.inject('/dc/input', BAD_INPUTS, readers=4)
    # /dc/gain keeps only the newest message (depth 1): one at a time, each once the
    # controller has logged the one before (the ack only says it was received).
    controller = loop.process('controller')
    for index, msg in enumerate(BAD_GAINS):
        probe.inject('/dc/gain', [msg], readers=2)
        loop.wait_for(lambda: len(log_lines(controller, 'refused gain from /dc/gain'))
                      > index, WAIT_S, 'the controller to refuse bad gain %d' % index)
    base = run['before']
    wanted = {
        'dc_plant': {'refused_inputs': counter(base['dc_plant'], 'refused_inputs')
                     + len(BAD_INPUTS)},
        'dc_controller': {
            'refused_states': counter(base['dc_controller'], 'refused_states')
            + len(BAD_STATES),
            'refused_gains': counter(base['dc_controller'], 'refused_gains') + len(BAD_GAINS)},
        'dc_designer': {'refused_messages': counter(base['dc_designer'], 'refused_messages')
                        + len(BAD_STATES) + len(BAD_INPUTS)},
    }
    run['wanted'] = wanted
    for name, counts in wanted.items():
        wait_counts(loop, name, counts)
    # One more report each: a late duplicate count would show here.
    run['after'] = {name: loop.diagnostics(name) for name in wanted}
    # Run-time parameter sets.
    run['old_values'] = {(node, name): probe.get_parameter(node, name)
                         for node, name, _, _ in BAD_RUNTIME_PARAMETERS}
    run['refusals'] = [(node, name, value, needle, probe.set_parameter(node, name, value))
                       for node, name, value, needle in BAD_RUNTIME_PARAMETERS]
    run['values_after'] = {(node, name): probe.get_parameter(node, name)
                           for node, name, _, _ in BAD_RUNTIME_PARAMETERS}
    run['accepted'] = [(node, name, value, probe.set_parameter(node, name, value),
                        probe.get_parameter(node, name))
                       for node, name, value in GOOD_RUNTIME_PARAMETERS]
    run['final'] = {name: loop.diagnostics(name) for name in wanted}
    return run


class TestBadMessages:
    """Bad messages and parameter sets into a running loop: refused, counted, harmless."""

    def test_bad_messages_refused_and_counted_exactly(self, bad_input_run):
        # 6 bad states, 7 bad inputs, 9 bad gains: each refused once, nothing else counted.
        for name, counts in bad_input_run['wanted'].items():
            after = bad_input_run['after'][name]
            for key, count in counts.items():
                assert counter(after, key) == count, (name, key, after)
        assert counter(bad_input_run['after']['dc_designer'], 'refused_messages') == 13

    def test_gain_in_force_unchanged(self, bad_input_run):
        before = controller_gain(bad_input_run['before']['dc_controller'])
        after = controller_gain(bad_input_run['after']['dc_controller'])
        assert before == after == (0, [K_START])
        assert bad_input_run['after']['dc_controller']['gain_source'] == 'initial'

    def test_loop_kept_stepping(self, bad_input_run):
        before = counter(bad_input_run['before']['dc_plant'], 'step')
        final = counter(bad_input_run['final']['dc_plant'], 'step')
        assert final > before + 50
        assert bad_input_run['final']['dc_plant']['diverged'] == 'false'

    def test_no_node_published_a_non_finite_value(self, bad_input_run):
        probe = bad_input_run['loop'].probe
        assert probe.non_finite_from_nodes() == []
        steps, _, _ = probe.node_states()
        assert len(steps) > 50 and len(probe.node_inputs()) > 50
        # The probe saw the injected messages too, so the check above can fail.
        assert probe.injected_seen('/dc/state') == len(BAD_STATES)
        assert probe.injected_seen('/dc/input') == len(BAD_INPUTS)
        assert probe.injected_seen('/dc/gain') >= 1  # depth 1: at least the last one
        # No input carries the marker beyond the injected ones (the controller copies
        # frame_id): the controller never answered an injected state.

    def test_bad_runtime_parameters_refused_with_reason(self, bad_input_run):
        for node, name, value, needle, (successful, reason) in bad_input_run['refusals']:
            assert not successful, (node, name, value)
            assert needle in reason, (node, name, value, reason)

    def test_old_values_stay(self, bad_input_run):
        assert bad_input_run['values_after'] == bad_input_run['old_values']
        assert bad_input_run['old_values'][('dc_controller', 'K')] == K_START
        final = controller_gain(bad_input_run['final']['dc_controller'])
        assert final == (0, [K_START])
        # Each refused K set is a refused gain as well.
        assert counter(bad_input_run['final']['dc_controller'], 'refused_gains') == \
            bad_input_run['wanted']['dc_controller']['refused_gains'] + REFUSED_K_SETS

    def test_good_runtime_parameters_accepted(self, bad_input_run):
        for node, name, value, (successful, reason), now in bad_input_run['accepted']:
            assert successful, (node, name, reason)
            assert now == value


# -- bad parameters at start-up ----------------------------------------------------------------

# (role, parameters, text the log must contain: the parameter and what was expected)
BAD_STARTUP = [
    ('plant', {'model': 'pendulum'}, "model: expected one of 'paper_example', 'linear'"),
    ('plant', {'model': 'linear', 'linear.A': [1.0, 0.0, 0.0], 'linear.B': [0.0, 1.0]},
     'linear.A: expected n_x*n_x values'),
    ('plant', {'W': [1.0, 2.0, 0.0, 1.0]}, 'W: expected a symmetric matrix'),
    ('plant', {'W': [1.0, 0.0, 0.0, -1.0]}, 'W: expected a positive semidefinite matrix'),
    ('plant', {'dt': -0.1}, 'dt: expected a positive step length'),
    ('plant', {'rate_hz': 0.0}, 'rate_hz: expected a rate in Hz in (0, 100000]'),
    ('plant', {'mode': 'fast'}, "mode: expected one of 'lockstep', 'realtime'"),
    ('controller', {'K': [1.0, 2.0, 3.0]}, 'K: gain: expected n_u*n_x = 1*2 = 2'),
    ('controller', {'V': [-1.0]}, 'V: expected a positive semidefinite matrix'),
    ('controller', {'n_u': 2, 'K': [0.0] * 4, 'V': [1.0, 2.0, 0.0, 1.0]},
     'V: expected a symmetric matrix'),
    ('controller', {'gain_bound': -1.0}, 'gain_bound: expected a positive finite number'),
    ('designer', {'model': 'pendulum'}, 'parameter model: model: expected one of'),
    ('designer', {'Q': [1.0, 2.0, 0.0, 1.0]}, 'parameter Q: Q: expected a symmetric matrix'),
    ('designer', {'R': [-1.0]}, 'parameter R: R: expected a positive definite matrix'),
    ('designer', {'W': [1.0, 0.0, 0.0, -1.0]}, 'parameter W: W: expected a positive semi'),
    ('designer', {'V': [1.0, 0.0, 0.0, 1.0]}, 'parameter V: V: expected shape (1, 1)'),
    ('designer', {'auto_redesign_period_s': -1.0},
     'parameter auto_redesign_period_s: expected a finite number >= 0'),
    ('designer', {'state_bound': -1.0}, 'parameter state_bound: expected a positive finite'),
    ('designer', {'executor': 'fast'},
     "invalid parameter executor: expected one of 'single', 'events' but found 'fast'"),
    ('plant', {'cpu_affinity': [4096]},
     'invalid parameter cpu_affinity: expected CPUs among the'),
    ('controller', {'cpu_affinity': [0, 0]},
     'invalid parameter cpu_affinity: expected distinct CPU indices'),
    ('designer', {'cpu_affinity': [4096]},
     'invalid parameter cpu_affinity: expected CPUs among the'),
]
NODE_NAMES = {'plant': 'dc_plant', 'controller': 'dc_controller', 'designer': 'dc_designer'}


@pytest.fixture(scope='class')
def startup_runs(tmp_path_factory):
    """Start every node with each bad parameter set (in parallel); return the outcomes."""
    from concurrent.futures import ThreadPoolExecutor

    root = find_install_root()
    env = loop_environment(root)
    log_dir = tmp_path_factory.mktemp('bad_startup')

    def run(item):
        index, (role, params, _) = item
        params = dict(params)
        if role == 'designer':
            params['output_dir'] = str(log_dir / ('out%d' % index))
        path = log_dir / ('%s_%d.yaml' % (role, index))
        path.write_text(params_file_text(NODE_NAMES[role], params))
        try:
            done = subprocess.run([sys.executable, executable_path(role, root), '--ros-args',
                                   '--params-file', str(path)], env=env, capture_output=True,
                                  text=True, timeout=90)
        except subprocess.TimeoutExpired as error:
            return None, '%s' % error
        return done.returncode, done.stdout + done.stderr

    with ThreadPoolExecutor(max_workers=6) as pool:
        return list(pool.map(run, enumerate(BAD_STARTUP)))


class TestBadStartupParameters:
    """Each node refuses bad parameters at start-up: exit 2, the parameter named."""

    @pytest.mark.parametrize('index', range(len(BAD_STARTUP)),
                             ids=['%s-%s' % (role, '-'.join(params)) for role, params, _
                                  in BAD_STARTUP])
    def test_exits_2_naming_the_parameter(self, startup_runs, index):
        role, params, needle = BAD_STARTUP[index]
        code, output = startup_runs[index]
        assert code == 2, (role, params, code, output[-2000:])
        assert needle in output, (role, params, output[-2000:])
        assert 'Traceback' not in output, output[-2000:]


# -- the designer killed ------------------------------------------------------------------------

PERSIST_EVERY = 500
PAIRS_BEFORE_FIRST_KILL = 1000
PAIRS_BEFORE_SOLVE = 2500  # scenario relaxation on the paper example: a solve of seconds
IN_FLIGHT_S = 0.4
PROGRESS_STEPS = 500
PROGRESS_TIMEOUT_S = 30.0


def plant_steps_on(loop, seconds=1.0):
    """Return the plant's step before and after ``seconds`` (fresh diagnostics)."""
    first = counter(loop.diagnostics('dc_plant'), 'step')
    time.sleep(seconds)
    return first, counter(loop.diagnostics('dc_plant'), 'step')


def plant_progress(loop, steps=PROGRESS_STEPS, timeout_s=PROGRESS_TIMEOUT_S):
    """
    Return the plant's step now and once it has gone ``steps`` further (or at the timeout).

    The loop going on is asserted as progress, not as a rate: on a loaded 2-core machine a
    lockstep loop can stall for a second (seen once in CI right after a SIGKILL of the
    designer: 59 steps in one second, at 425 Hz before), and a rate over a one-second window
    then fails a loop that did go on.
    """
    first = counter(loop.diagnostics('dc_plant'), 'step')
    deadline = time.monotonic() + timeout_s
    last = first
    while last < first + steps and time.monotonic() < deadline:
        last = counter(loop.diagnostics('dc_plant'), 'step')
    return first, last


def restart_designer(loop, tag):
    """Restart the designer; return ``(restored, recorded in all)`` from its log line."""
    process = loop.restart('designer', tag)
    match = wait_log(process, r'restored (\d+) pairs \((\d+) recorded in all\)', 60.0)
    count = loop.observer.diagnostics_count('dc_designer')
    loop.wait_for(lambda: loop.observer.diagnostics_count('dc_designer') > count, 30.0,
                  'the restarted designer to report')
    return int(match.group(1)), int(match.group(2))


@pytest.fixture(scope='class')
def designer_kill_run(start_loop):
    """Kill the designer idle and mid-solve, restart it each time; record what happened."""
    loop = start_loop(
        'designer_kill',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 21,
               'on_divergence': 'reset', 'input_timeout_s': 10.0},
        controller={'K': PAPER_K0, 'seed': 22},
        designer={'model': 'paper_example', 'formulation': 'dc', 'gamma': 10.0,
                  'relax': 'scenario', 'min_samples': 50, 'persist_every': PERSIST_EVERY},
        probe=Probe)
    output_dir = loop.params['designer']['output_dir']
    run = {'loop': loop}

    def samples():
        return int((loop.observer.diagnostics('dc_designer') or {}).get('samples', 0))

    # 1. Killed while recording.
    loop.wait_for(lambda: samples() >= PAIRS_BEFORE_FIRST_KILL, 90.0,
                  '%d pairs recorded' % PAIRS_BEFORE_FIRST_KILL)
    run['samples_before_kill1'] = counter(loop.diagnostics('dc_designer'), 'samples')
    run['controller_before'] = loop.diagnostics('dc_controller')
    run['kill1_code'] = loop.kill('designer')
    run['persisted1'] = persisted_samples(output_dir)
    run['steps_without1'] = plant_progress(loop)
    run['controller_without1'] = loop.diagnostics('dc_controller')
    run['restored1'] = restart_designer(loop, 'restart1')
    # 2. Killed in the middle of a solve.
    target = run['restored1'][1] + PAIRS_BEFORE_SOLVE
    loop.wait_for(lambda: samples() >= target, 90.0, '%d pairs recorded' % target)
    designer = loop.process('designer')
    run['samples_before_call'] = counter(loop.diagnostics('dc_designer'), 'samples')
    done, _ = loop.probe.call_async(Trigger, '/dc_designer/redesign', Trigger.Request())
    time.sleep(IN_FLIGHT_S)
    run['answered_before_kill'] = done.is_set()
    run['children'] = descendants(designer.pid)
    run['kill2_code'] = loop.kill('designer')
    run['log_killed_in_solve'] = designer.log_text()
    run['persisted2'] = persisted_samples(output_dir)
    deadline = time.monotonic() + 10.0
    while any(alive(pid) for pid in run['children']) and time.monotonic() < deadline:
        time.sleep(0.1)
    run['children_left'] = [pid for pid in run['children'] if alive(pid)]
    run['steps_without2'] = plant_progress(loop)
    run['controller_without2'] = loop.diagnostics('dc_controller')
    run['restored2'] = restart_designer(loop, 'restart2')
    run['answered_after_kill'] = done.is_set()
    # 3. The restarted designer serves redesigns; the trim relaxation (set at run time)
    # solves in a fraction of the scenario's time.
    run['set_trim'] = loop.probe.set_parameter('dc_designer', 'relax', 'trim')
    version = controller_gain(loop.diagnostics('dc_controller'))[0]
    run['success'], run['body'] = loop.probe.redesign(timeout_s=120.0)
    if run['success']:
        loop.wait_for(lambda: controller_gain(loop.diagnostics('dc_controller'))[0]
                      > version, 15.0, 'the controller to take the new gain')
    run['designer_final'] = loop.diagnostics('dc_designer')
    run['final_steps'] = plant_steps_on(loop, 1.0)
    return run


class TestDesignerKilled:
    """SIGKILL of the designer: the loop goes on, the data survive, redesigns resume."""

    def test_killed_by_sigkill(self, designer_kill_run):
        assert designer_kill_run['kill1_code'] == -signal.SIGKILL
        assert designer_kill_run['kill2_code'] == -signal.SIGKILL

    def test_loop_goes_on_with_the_gain_in_force(self, designer_kill_run):
        before = controller_gain(designer_kill_run['controller_before'])
        assert before == (0, [PAPER_K0])
        for key in ('steps_without1', 'steps_without2'):
            first, second = designer_kill_run[key]
            assert second >= first + PROGRESS_STEPS, (key, first, second)
        for key in ('controller_without1', 'controller_without2'):
            assert controller_gain(designer_kill_run[key]) == before, key

    def test_restart_restores_the_last_persisted_data(self, designer_kill_run):
        for restored, persisted in (('restored1', 'persisted1'), ('restored2', 'persisted2')):
            kept, in_all = designer_kill_run[restored]
            assert in_all == designer_kill_run[persisted][0], (restored, persisted)
            assert kept == designer_kill_run[persisted][1]
        # Persisted every persist_every pairs: at most that many (one more batch if the kill
        # fell in a write) before the kill.
        assert designer_kill_run['restored1'][1] >= \
            designer_kill_run['samples_before_kill1'] - 2 * PERSIST_EVERY
        assert designer_kill_run['restored2'][1] >= \
            designer_kill_run['samples_before_call'] - 2 * PERSIST_EVERY
        assert designer_kill_run['restored2'][1] > designer_kill_run['restored1'][1]

    def test_killed_in_the_middle_of_a_solve(self, designer_kill_run):
        assert not designer_kill_run['answered_before_kill']
        assert not designer_kill_run['answered_after_kill']
        assert not re.search(r'redesign \d+ \(service\)', designer_kill_run['log_killed_in_solve'])
        assert designer_kill_run['children'], 'no solver process was running'
        assert designer_kill_run['children_left'] == [], 'the solver process outlived the node'

    def test_restarted_designer_serves_redesigns(self, designer_kill_run):
        assert designer_kill_run['set_trim'] == (True, '')
        body = designer_kill_run['body']
        assert body['status'] in STATUSES, body
        assert designer_kill_run['success'] == body['published'], body
        assert body['samples'] >= designer_kill_run['restored2'][1], body  # in all
        assert counter(designer_kill_run['designer_final'], 'samples') > \
            designer_kill_run['restored2'][1]
        first, second = designer_kill_run['final_steps']
        assert second > first

    def test_no_node_published_a_non_finite_value(self, designer_kill_run):
        probe = designer_kill_run['loop'].probe
        assert probe.non_finite_from_nodes() == []
        assert len(probe.node_gains()) == int(designer_kill_run['success'])


# -- the controller killed ----------------------------------------------------------------------

HOLD_TIMEOUT_S = 0.5
K_NEW = [-0.3, -0.6]  # A + B K_NEW has spectral radius ~0.97


@pytest.fixture(scope='class')
def controller_kill_run(start_loop):
    """Kill the controller of a lockstep loop, publish a new gain, restart it; record."""
    loop = start_loop(
        'controller_kill',
        plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=31,
                   input_timeout_s=HOLD_TIMEOUT_S, on_divergence='halt'),
        # No exploration noise: every input is exactly K x.
        controller={'K': K_START, 'V': [0.0], 'seed': 32},
        designer=dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0),
        probe=Probe)
    probe = loop.probe
    run = {'loop': loop}
    loop.wait_for(lambda: int((loop.observer.diagnostics('dc_plant') or {}).get('step', 0))
                  >= 300, 60.0, '300 plant steps')
    run['plant_before'] = loop.diagnostics('dc_plant')
    run['kill_code'] = loop.kill('controller')
    time.sleep(2 * HOLD_TIMEOUT_S)
    run['plant_dead1'] = loop.diagnostics('dc_plant')
    time.sleep(4 * HOLD_TIMEOUT_S)
    run['plant_dead2'] = loop.diagnostics('dc_plant')
    # While the controller is dead (its reader is still matched until its lease expires,
    # so no wait for acks): the probe's TRANSIENT_LOCAL writer keeps it for late joiners.
    probe.inject('/dc/gain', [gain_msg(K_NEW, GOOD_DIMS)], readers=1, acked=False)
    wait_until(lambda: probe.injected_seen('/dc/gain') == 1, WAIT_S,
               'the probe to receive its own gain')
    process = loop.restart('controller', 'restart')
    # The killed controller's last report said version 0; the new one starts at 0 too.
    loop.wait_for(lambda: controller_gain(loop.observer.diagnostics('dc_controller'))[0] >= 1,
                  60.0, 'the restarted controller to take the TRANSIENT_LOCAL gain')
    run['controller_after'] = loop.diagnostics('dc_controller')
    run['restart_log'] = process.log_text()
    first = counter(run['plant_dead2'], 'step')
    loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') > first + 500, 30.0,
                  'the plant to step on fresh inputs')
    run['plant_resumed1'] = loop.diagnostics('dc_plant')
    first = counter(run['plant_resumed1'], 'step')
    loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') >= first
                  + PROGRESS_STEPS, PROGRESS_TIMEOUT_S, 'the resumed loop to go on')
    run['plant_resumed2'] = loop.diagnostics('dc_plant')
    return run


class TestControllerKilled:
    """Lockstep without a controller: held inputs, counted; a restart resumes the loop."""

    def test_plant_holds_the_last_input_and_counts_late_inputs(self, controller_kill_run):
        assert controller_kill_run['kill_code'] == -signal.SIGKILL
        before, dead1, dead2 = (controller_kill_run[key] for key in
                                ('plant_before', 'plant_dead1', 'plant_dead2'))
        assert counter(before, 'late_inputs') == 0
        steps = counter(dead2, 'step') - counter(dead1, 'step')
        late = counter(dead2, 'late_inputs') - counter(dead1, 'late_inputs')
        # Every step without the controller is a timeout step: one per input_timeout_s.
        assert late == steps and 2 <= steps <= 8, (steps, late)
        assert dead2['diverged'] == 'false'
        # The states of those steps carry the input applied: the same held value each time.
        _, _, efforts = controller_kill_run['loop'].probe.node_states(
            counter(dead1, 'step') + 1)
        held = efforts[:steps]
        assert len(held) == steps and len(set(held)) == 1, held

    def test_restarted_controller_takes_the_latest_gain(self, controller_kill_run):
        values = controller_kill_run['controller_after']
        assert controller_gain(values) == (1, [K_NEW])
        assert values['gain_source'] == 'topic'
        assert 'accepted gain version 1 from topic' in controller_kill_run['restart_log']

    def test_loop_resumes_with_fresh_inputs(self, controller_kill_run):
        first, second = (controller_kill_run[key]
                         for key in ('plant_resumed1', 'plant_resumed2'))
        assert counter(second, 'late_inputs') == counter(first, 'late_inputs')
        assert counter(second, 'step') >= counter(first, 'step') + PROGRESS_STEPS
        # The inputs of the restarted controller are K_NEW x exactly (no exploration).
        probe = controller_kill_run['loop'].probe
        steps, X, _ = probe.node_states(counter(first, 'step'))
        inputs = probe.node_inputs()
        pairs = [(x, inputs[k]) for k, x in zip(steps, X) if k in inputs]
        assert len(pairs) > 200
        X, U = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
        np.testing.assert_allclose(U[:, 0], X @ np.array(K_NEW), rtol=1e-12, atol=1e-12)

    def test_no_node_published_a_non_finite_value(self, controller_kill_run):
        assert controller_kill_run['loop'].probe.non_finite_from_nodes() == []


# -- divergence ---------------------------------------------------------------------------------

UNSTABLE = {'linear.A': [1.2, 0.1, 0.0, 1.1], 'linear.B': [0.0, 0.5]}
X0 = [1.0, 1.0]
BOUND = 100.0
RESET_MAX_STEPS = 2000
DIVERGED_LOG = r'state diverged at step \d+'


def divergence_loop(start_loop, policy, **plant):
    """Start the unstable plant under a zero gain with ``on_divergence=policy``."""
    return start_loop(
        'diverge_' + policy,
        plant=dict(UNSTABLE, model='linear', W=[1e-4, 0.0, 0.0, 1e-4], x0=X0, seed=41,
                   mode='lockstep', input_timeout_s=10.0, divergence_bound=BOUND,
                   on_divergence=policy, **plant),
        controller={'K': [0.0, 0.0], 'V': [0.0], 'seed': 42},
        designer=dict(UNSTABLE, model='linear', persist_every=0),
        probe=Probe, designer_last=True)


@pytest.fixture(scope='class')
def halt_run(start_loop):
    """Let the unstable plant diverge with ``on_divergence=halt``; record what was seen."""
    loop = divergence_loop(start_loop, 'halt')
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('halted')
                  == 'true', 60.0, 'the plant to halt')
    run = {'loop': loop, 'first': loop.diagnostics('dc_plant')}
    time.sleep(1.0)
    run['second'] = loop.diagnostics('dc_plant')
    run['log'] = loop.process('plant').log_text()
    return run


class TestDivergenceHalt:
    """A diverging plant with on_divergence=halt: reported once, flagged, stopped."""

    def test_detected_and_halted(self, halt_run):
        first, second = halt_run['first'], halt_run['second']
        assert first['diverged'] == second['diverged'] == 'true'
        assert first['halted'] == 'true' and first['divergences'] == '1'
        assert first['step'] == second['step'], 'the plant stepped after halting'
        assert float(first['max_abs_x']) >= BOUND

    def test_reported_once(self, halt_run):
        assert len([line for line in halt_run['log'].splitlines()
                    if re.search(DIVERGED_LOG, line)]) == 1
        assert 'halted' in [line for line in halt_run['log'].splitlines()
                            if re.search(DIVERGED_LOG, line)][0]

    def test_no_diverged_state_published(self, halt_run):
        steps, X, _ = halt_run['loop'].probe.node_states()
        halted_at = counter(halt_run['first'], 'step')
        # States 0 .. halted_at - 1 were published, the diverged one (halted_at) was not.
        assert steps == list(range(halted_at)), (steps[:5], steps[-5:], halted_at)
        assert np.all(np.isfinite(X)) and np.max(np.abs(X)) < BOUND
        assert halt_run['loop'].probe.non_finite_from_nodes() == []


@pytest.fixture(scope='class')
def reset_run(start_loop):
    """Let the unstable plant diverge again and again with ``on_divergence=reset``."""
    loop = divergence_loop(start_loop, 'reset', max_steps=RESET_MAX_STEPS)
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('finished')
                  == 'true', 90.0, 'the plant to reach max_steps')
    run = {'loop': loop, 'final': loop.diagnostics('dc_plant')}
    run['log'] = loop.process('plant').log_text()
    return run


class TestDivergenceReset:
    """A diverging plant with on_divergence=reset: reported once, restarted from x0."""

    def test_detected_and_restarted(self, reset_run):
        final = reset_run['final']
        assert final['diverged'] == 'true' and final['halted'] == 'false'
        # A divergence reset skips a step number, so the last step may be one beyond.
        assert int(final['step']) in (RESET_MAX_STEPS, RESET_MAX_STEPS + 1), final
        assert int(final['divergences']) >= 10, final

    def test_reported_once(self, reset_run):
        assert len([line for line in reset_run['log'].splitlines()
                    if re.search(DIVERGED_LOG, line)]) == 1

    def test_state_back_to_x0_after_each_divergence(self, reset_run):
        steps, X, efforts = reset_run['loop'].probe.node_states()
        gaps = [i for i in range(1, len(steps)) if steps[i] != steps[i - 1] + 1]
        assert len(gaps) == int(reset_run['final']['divergences'])
        for i in gaps:
            assert steps[i] == steps[i - 1] + 2, 'one step number skipped per reset'
            assert list(X[i]) == X0 and efforts[i] == (), (steps[i], X[i], efforts[i])
        assert np.all(np.isfinite(X)) and np.max(np.abs(X)) < BOUND
        assert reset_run['loop'].probe.non_finite_from_nodes() == []


# -- network confinement -----------------------------------------------------------------------

CONFINING_CALLS = ('confine_to_localhost', 'isolated_ros_env', 'loop_environment')
SPAWNING_CALLS = ('Popen', 'run', 'execve', 'execv', 'call', 'check_call', 'check_output')


def _python_files():
    """Return the project's Python files that start processes or rclpy."""
    patterns = ['ros_ws/src/*/dc_*/*.py', 'ros_ws/src/*/launch/*.py', 'tools/*.py',
                'tests/*.py']
    return sorted(path for pattern in patterns for path in glob.glob(os.path.join(ROOT,
                                                                                  pattern)))


def _call_name(node):
    func = node.func
    return func.attr if isinstance(func, ast.Attribute) else getattr(func, 'id', '')


def _confines(node):
    """Tell whether an AST node confines discovery to LOCALHOST."""
    if isinstance(node, ast.Call):
        if _call_name(node) in CONFINING_CALLS:
            return True
        if _call_name(node) in ('setdefault', 'SetEnvironmentVariable') and len(node.args) >= 2:
            name, value = node.args[0], node.args[1]
            return (isinstance(name, ast.Constant) and name.value ==
                    'ROS_AUTOMATIC_DISCOVERY_RANGE' and 'LOCALHOST' in ast.dump(value))
    if isinstance(node, ast.Assign):
        return any(isinstance(target, ast.Subscript) and isinstance(target.slice, ast.Constant)
                   and target.slice.value == 'ROS_AUTOMATIC_DISCOVERY_RANGE'
                   for target in node.targets) and 'LOCALHOST' in ast.dump(node.value)
    return False


def _scope_lines(tree):
    """
    Return ``{scope: lines of its confining statements}``.

    The scopes are the module (its top-level statements outside functions and classes,
    run at import) and every function.
    """
    scopes = {tree: [n.lineno for stmt in tree.body
                     if not isinstance(stmt, (ast.FunctionDef, ast.ClassDef))
                     for n in ast.walk(stmt) if _confines(n)]}
    for function in ast.walk(tree):
        if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
            scopes[function] = [n.lineno for n in ast.walk(function) if _confines(n)]
    return scopes


def _enclosing_functions(tree, node):
    found = []
    for scope in ast.walk(tree):
        if isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef)) and \
                scope.lineno <= node.lineno <= scope.end_lineno:
            found.append(scope)
    return found


class TestNetworkConfinement:
    """DDS never leaves this machine: every entry point confines discovery to LOCALHOST."""

    def test_makefile_exports_localhost(self):
        text = open(os.path.join(ROOT, 'Makefile')).read()
        assert re.search(r'^export ROS_AUTOMATIC_DISCOVERY_RANGE \?= LOCALHOST$', text, re.M)

    def test_every_rclpy_init_is_confined(self):
        conftest = ast.parse(open(os.path.join(ROOT, 'tests', 'conftest.py')).read())
        conftest_confines = bool(_scope_lines(conftest)[conftest])
        assert conftest_confines, 'tests/conftest.py must confine at import'
        checked = []
        for path in _python_files():
            tree = ast.parse(open(path).read(), path)
            scopes = _scope_lines(tree)
            in_tests = os.path.dirname(path) == os.path.join(ROOT, 'tests')
            for node in ast.walk(tree):
                if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr == 'init'
                        and getattr(node.func.value, 'id', '') == 'rclpy'):
                    continue
                confined = in_tests or any(line < node.lineno for line in scopes[tree]) or any(
                    any(line < node.lineno for line in scopes[function])
                    for function in _enclosing_functions(tree, node))
                assert confined, '%s:%d: rclpy.init without confining discovery first' % (
                    os.path.relpath(path, ROOT), node.lineno)
                checked.append(os.path.relpath(path, ROOT))
        # The plant and the controller start rclpy through dc_plant.executor.run_node.
        for node_file in ('ros_ws/src/dc_plant/dc_plant/plant_node.py',
                          'ros_ws/src/dc_controller/dc_controller/controller_node.py'):
            assert 'run_node(' in open(os.path.join(ROOT, node_file)).read(), node_file
        for expected in ('ros_ws/src/dc_designer/dc_designer/designer_node.py',
                         # the live demo, the probes and the soak monitor start rclpy
                         # through dc_plant.executor.BackgroundNode
                         'ros_ws/src/dc_plant/dc_plant/executor.py',
                         'ros_ws/src/dc_designer/dc_designer/bench.py'):
            assert expected in checked, expected

    def test_every_process_start_passes_a_confined_environment(self):
        spawners = []
        for path in _python_files():
            tree = ast.parse(open(path).read(), path)
            scopes = _scope_lines(tree)
            for node in ast.walk(tree):
                if not (isinstance(node, ast.Call) and _call_name(node) in SPAWNING_CALLS
                        and isinstance(node.func, ast.Attribute)
                        and getattr(node.func.value, 'id', '') in ('subprocess', 'os')):
                    continue
                where = '%s:%d' % (os.path.relpath(path, ROOT), node.lineno)
                spawners.append(where)
                env = [kw.value for kw in node.keywords if kw.arg == 'env']
                if _call_name(node) == 'execve':
                    env = node.args[2:3]
                assert env, '%s starts a process without an explicit environment' % where
                # The environment is confined in the enclosing function, at import, or it
                # is a loop environment (loop_runner.NodeProcess gets it from
                # loop_environment, which confines).
                confined = bool(scopes[tree]) or any(
                    scopes[function] for function in _enclosing_functions(tree, node)) or \
                    ast.unparse(env[0]) == 'self.env'
                assert confined, '%s: the environment is not confined to LOCALHOST' % where
        assert any('loop_runner.py' in where for where in spawners)
        assert any('run_demo.py' in where for where in spawners)

    def test_loop_environment_and_launch_file_confine(self):
        source = open(os.path.join(ROOT, 'ros_ws/src/dc_designer/dc_designer/loop_runner.py'))
        tree = ast.parse(source.read())
        function = next(n for n in ast.walk(tree)
                        if isinstance(n, ast.FunctionDef) and n.name == 'loop_environment')
        assert any(_confines(n) for n in ast.walk(function))
        env = loop_environment(find_install_root(), base={})
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        launch = ast.parse(open(os.path.join(
            ROOT, 'ros_ws/src/dc_designer/launch/live_loop.launch.py')).read())
        assert any(_confines(n) for n in ast.walk(launch))

    @pytest.mark.skipif(shutil.which('strace') is None, reason='strace is not installed')
    def test_loop_sends_udp_to_localhost_only(self, tmp_path):
        strace = shutil.which('strace')
        root = find_install_root()
        env = loop_environment(root)
        probe = subprocess.run([strace, '-f', '-e', 'trace=sendto', 'true'], env=env,
                               capture_output=True, timeout=30)
        if probe.returncode != 0:
            pytest.skip('strace cannot trace here: %s' % probe.stderr[-300:])
        params = {
            'designer': dict(LINEAR, model='linear', persist_every=0,
                             output_dir=str(tmp_path / 'designer')),
            'controller': {'K': K_START},
            'plant': dict(LINEAR, model='linear', mode='lockstep', max_steps=200),
        }
        processes = []
        try:
            for role in ('designer', 'controller', 'plant'):
                path = tmp_path / ('%s.yaml' % role)
                path.write_text(params_file_text(NODE_NAMES[role], params[role]))
                argv = [strace, '-f', '-qq', '-e', 'trace=sendto,sendmsg,connect',
                        '-e', 'signal=none', '-o', str(tmp_path / ('%s.strace' % role)),
                        sys.executable, executable_path(role, root), '--ros-args',
                        '--params-file', str(path)]
                processes.append(NodeProcess(role, argv, env,
                                             str(tmp_path / ('%s.log' % role))).start())
            plant = processes[-1]
            wait_log(plant, r'max_steps=200 reached', 120.0)
        finally:
            for process in processes:  # strace and its tracee share the process group
                if process.poll() is None:
                    os.killpg(process.pid, signal.SIGINT)
            stop_all(processes, timeout_s=10.0)
        destinations = []
        for role in NODE_NAMES:
            text = (tmp_path / ('%s.strace' % role)).read_text()
            ipv4 = re.findall(r'sin_addr=inet_addr\("([^"]+)"\)', text)
            ipv6 = re.findall(r'inet_pton\(AF_INET6, "([^"]+)"', text)
            # Every IP address in the trace was parsed, and each node sent some (DDS
            # discovery is UDP), so the check below can fail.
            assert len(ipv4) == text.count('sa_family=AF_INET,'), role
            assert len(ipv6) == text.count('sa_family=AF_INET6,'), role
            assert ipv4 or ipv6, 'no IP traffic traced from the %s' % role
            destinations += ipv4 + ipv6
        assert set(destinations) <= {'127.0.0.1', '::1'}, sorted(set(destinations))


# -- SIGINT stops every node cleanly -----------------------------------------------------------

SIGINT_STOPS = 3


@pytest.fixture(scope='class')
def sigint_stops(start_loop):
    """Stop a loop running at full speed with SIGINT, several times; keep reports and logs."""
    runs = []
    for index in range(SIGINT_STOPS):
        loop = start_loop(
            'sigint%d' % index,
            plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=60 + index),
            controller={'K': K_START, 'seed': 70 + index},
            designer=dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0))
        first = counter(loop.diagnostics('dc_plant'), 'step')
        loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') > first + 500, 30.0,
                      'the loop to run')
        reports = loop.stop()
        runs.append((reports, {process.role: process.log_text()
                               for process in loop.processes}))
    return runs


class TestSigintStop:
    """SIGINT in the middle of a lockstep loop: every node exits 0, without a traceback."""

    def test_every_node_exits_0_after_sigint(self, sigint_stops):
        # Before the fix in dc_plant.executor.spin, 2 of 4 such stops ended a node with a
        # RuntimeError from a take in flight when the signal shut the context down.
        for reports, _ in sigint_stops:
            assert [(r.role, r.returncode, r.how) for r in reports] == [
                (role, 0, 'SIGINT') for role in ('designer', 'controller', 'plant')], \
                [str(r) for r in reports]

    def test_no_traceback_in_any_log(self, sigint_stops):
        for _, logs in sigint_stops:
            for role, text in logs.items():
                assert 'Traceback' not in text, (role, text[-3000:])
