"""
What the system tests share: the probe node in the loop's domain, waits, and the plants.

:class:`Probe` is a :class:`~dc_designer.harness.observer.LoopObserver` that also records
``/dc/gain``, injects messages marked ``header.frame_id = INJECTED`` and sets and gets
parameters over the nodes' services, so a test can check what every node published.
"""

import json
import os
import re
import time

from dc_common.contract import GAIN_TOPIC, INPUT_TOPIC, STATE_TOPIC
from dc_common.qos import GAIN_QOS, LOOP_QOS
from dc_designer.harness.observer import LoopObserver
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.duration import Duration
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

NS_PER_S = 1_000_000_000
INJECTED = 'dc_probe_injected'  # header.frame_id of every JointState the probe sends
WAIT_S = 15.0

# A linear plant (open loop unstable, eigenvalue 1.02) and a gain that stabilises it.
LINEAR = {'linear.A': [1.02, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.5]}
LINEAR_W = [0.02, 0.0, 0.0, 0.02]
K_START = [-0.4, -0.5]  # A + B K_START has spectral radius ~0.94
PAPER_K0 = [-0.1, -1.0]
PROGRESS_STEPS = 500
PROGRESS_TIMEOUT_S = 30.0


class Probe(LoopObserver):
    """
    A loop observer that also records ``/dc/gain``, injects messages and sets parameters.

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
        self.gains = []  # (data, dims, data_offset)
        self.injected_gains = []
        self._publishers = {}
        super().__init__(domain_id, dt, node_name='dc_system_test_probe')
        self.states, self.inputs = self.records['state'], self.records['input']

    def _add_subscriptions(self):
        self.node.create_subscription(Float64MultiArray, GAIN_TOPIC, self._on_gain, GAIN_QOS)

    def ready(self):
        """
        Tell whether this probe's ``/dc/state`` reader matched the plant's writer.

        The plant's writer is announced to participants the plant has discovered, so the
        plant knows this probe's reader by then (or within moments).
        """
        return self.state_subscription.get_publisher_count() >= 1

    # -- records -----------------------------------------------------------------------------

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
            return {r[0] // self.dt_ns: r[2] for r in self.inputs if r[3] != INJECTED}

    def non_finite_from_nodes(self):
        """Return every message a node (not this probe) published with a non-finite value."""
        bad = []
        with self._lock:
            for topic, rows in ((STATE_TOPIC, self.states), (INPUT_TOPIC, self.inputs)):
                bad += [(topic, row) for row in rows if row[3] != INJECTED
                        and not np.all(np.isfinite(np.array(row[1] + row[2], dtype=float)))]
            bad += [(GAIN_TOPIC, row) for row in self._node_gains()
                    if not np.all(np.isfinite(np.array(row[0], dtype=float)))]
        return bad

    def injected_seen(self, topic):
        """Return how many of this probe's messages on ``topic`` came back to it."""
        with self._lock:
            if topic == GAIN_TOPIC:
                return len(self.gains) - len(self._node_gains())
            rows = self.states if topic == STATE_TOPIC else self.inputs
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
            msg_type = Float64MultiArray if topic == GAIN_TOPIC else JointState
            qos = GAIN_QOS if topic == GAIN_TOPIC else LOOP_QOS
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

    def set_parameter(self, node_name, name, value):
        """Set one parameter over ``/<node>/set_parameters``; return ``(successful, reason)``."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()])
        result = self.call(SetParameters, '/%s/set_parameters' % node_name, request, WAIT_S,
                           attempts=3).results[0]
        return result.successful, result.reason

    def get_parameter(self, node_name, name):
        """Return the value of one parameter from ``/<node>/get_parameters``."""
        response = self.call(GetParameters, '/%s/get_parameters' % node_name,
                             GetParameters.Request(names=[name]), WAIT_S, attempts=3)
        value = parameter_value_to_python(response.values[0])
        return list(value) if hasattr(value, '__len__') and not isinstance(value, str) \
            else value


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


def designer_samples(observer):
    """Return the designer's recorded pairs from its newest diagnostics (0 before any)."""
    return int((observer.diagnostics('dc_designer') or {}).get('samples', 0))


def redesign_and_await_gain(loop, run, timeout_s, gain_timeout_s=10.0):
    """
    Call the redesign; if it succeeded, wait for the controller to report the new gain.

    Fills ``run`` with ``controller_before``, ``success``, ``body`` and, after a published
    gain, ``controller_after``. ``gain_timeout_s`` bounds the wait for the controller.
    """
    observer = loop.observer
    run['controller_before'] = loop.diagnostics('dc_controller')
    run['success'], run['body'] = observer.redesign(timeout_s=timeout_s)
    version_before = controller_gain(run['controller_before'])[0]
    if run['success']:
        loop.wait_for(lambda: controller_gain(observer.diagnostics('dc_controller'))[0]
                      > version_before, gain_timeout_s, 'the controller to report the new gain')
        run['controller_after'] = observer.diagnostics('dc_controller')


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


def plant_steps_on(loop, seconds=1.0):
    """Return the plant's step before and after ``seconds`` (fresh diagnostics)."""
    first = counter(loop.diagnostics('dc_plant'), 'step')
    time.sleep(seconds)
    return first, counter(loop.diagnostics('dc_plant'), 'step')


def plant_progress(loop, steps=PROGRESS_STEPS, timeout_s=PROGRESS_TIMEOUT_S):
    """
    Return the plant's step now and once it has gone ``steps`` further (or at the timeout).

    The loop going on is asserted as progress, not as a rate: on a loaded 2-core machine a
    lockstep loop can stall for a second (right after a SIGKILL of the designer, say), and a
    rate over a one-second window then fails a loop that did go on.
    """
    first = counter(loop.diagnostics('dc_plant'), 'step')
    deadline = time.monotonic() + timeout_s
    last = first
    while last < first + steps and time.monotonic() < deadline:
        last = counter(loop.diagnostics('dc_plant'), 'step')
    return first, last
