"""
Watching the loop from outside: a node of its own that records it and calls the redesign.

:class:`LoopObserver` is the live demo's, the soak's and the system tests' window on the
loop (DDS only: it reads topics and diagnostics and calls the service, never a node's
internals). :func:`observe_quiet_domain` finds a ROS domain no other node uses.
"""

import json
import threading
import time

from dc_common.contract import (CONTROLLER_NODE, DESIGNER_NODE, DIAGNOSTICS_DEPTH,
                                DIAGNOSTICS_TOPIC, GAIN_TOPIC, INPUT_TOPIC, PROPOSAL_TOPIC,
                                REDESIGN_SERVICE, stamp_ns, STATE_TOPIC, SUPERVISOR_TOPIC)
from dc_common.gain_message import gain_message
from dc_common.qos import GAIN_QOS, LOOP_QOS
from dc_common.runtime import BackgroundNode
from dc_designer.harness.processes import loop_environment
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger


class LoopError(RuntimeError):
    """The loop itself broke: a node process died, or the plant stopped stepping."""


class LoopObserver(BackgroundNode):
    """
    A node in a private rclpy context that records the loop and calls the redesign service.

    It subscribes ``/diagnostics`` and, with ``record_loop``, ``/dc/state`` and ``/dc/input``
    (the loop's QoS), and is spun by a SingleThreadedExecutor (``spin_once`` in a loop) in a
    daemon thread; the accessors copy under a lock, so they may be called from any thread.
    Without ``record_loop`` it puts no load on the loop (the soak's memory monitor).

    Parameters
    ----------
    domain_id : int
        ROS domain of the loop.
    dt : float
        The plant's step length (stamps are ``k * dt``).
    node_name : str
        Name of the observer node.
    record_loop : bool
        Subscribe the loop's topics too.

    Attributes
    ----------
    records : dict
        ``'state'`` and ``'input'``: every message received, in arrival order, as
        ``(stamp_ns, position, effort, frame_id)`` (tuples), with ``record_loop``.

    """

    def __init__(self, domain_id, dt=0.1, node_name='dc_live_demo', record_loop=True):
        self.dt_ns = int(round(dt * 1e9))
        self._lock = threading.Lock()
        self._states = {}
        self._inputs = {}
        self._state_order = []
        self._gaps = []
        self._diagnostics = {}
        self._diagnostics_count = {}
        self.records = {'state': [], 'input': []}
        self._clients = {}
        self._proposal = None
        self._supervisor_events = []
        self._gain_publisher = None
        super().__init__(node_name, domain_id)
        self.state_subscription = None
        if record_loop:
            self.state_subscription = self.node.create_subscription(
                JointState, STATE_TOPIC, self._on_state, LOOP_QOS)
            self.node.create_subscription(JointState, INPUT_TOPIC, self._on_input, LOOP_QOS)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                      self._on_diagnostics, DIAGNOSTICS_DEPTH)
        self.node.create_subscription(String, PROPOSAL_TOPIC, self._on_proposal, GAIN_QOS)
        self.node.create_subscription(String, SUPERVISOR_TOPIC, self._on_supervisor, GAIN_QOS)
        self._add_subscriptions()
        self.start_spinning()

    def _add_subscriptions(self):
        """Create more subscriptions before the spinning starts (for subclasses)."""

    @staticmethod
    def _record(msg):
        return (stamp_ns(msg.header), tuple(msg.position), tuple(msg.effort),
                msg.header.frame_id)

    # -- callbacks -------------------------------------------------------------------------

    def _step_of(self, header):
        return stamp_ns(header) // self.dt_ns

    def _on_state(self, msg):
        k = self._step_of(msg.header)
        x = np.array(msg.position, dtype=float)
        record = self._record(msg)
        with self._lock:
            self.records['state'].append(record)
            if self._state_order and k > self._state_order[-1] + 1:
                self._gaps.append((self._state_order[-1], k, x))
            self._states[k] = x
            self._state_order.append(k)

    def _on_input(self, msg):
        k = self._step_of(msg.header)
        u = np.array(msg.effort, dtype=float)
        record = self._record(msg)
        with self._lock:
            self.records['input'].append(record)
            self._inputs[k] = u

    def _on_diagnostics(self, msg):
        now = time.monotonic()
        with self._lock:
            for status in msg.status:
                values = {item.key: item.value for item in status.values}
                values['_message'] = status.message
                values['_received'] = now
                self._diagnostics[status.name] = values
                self._diagnostics_count[status.name] = (
                    self._diagnostics_count.get(status.name, 0) + 1)

    # -- accessors -------------------------------------------------------------------------

    def latest_step(self):
        """Return the step number of the newest state received (``-1`` before any)."""
        with self._lock:
            return self._state_order[-1] if self._state_order else -1

    def state_count(self):
        """Return how many states were received."""
        with self._lock:
            return len(self._state_order)

    def gaps(self):
        """Return the jumps ``(k_before, k_after, x_after)`` in the step numbers."""
        with self._lock:
            return list(self._gaps)

    def other_nodes(self):
        """Return the ``namespace/name`` of every other node this observer discovered."""
        own = (self.node.get_namespace(), self.node.get_name())
        return sorted('%s/%s' % (namespace.rstrip('/'), name) for name, namespace
                      in self.node.get_node_names_and_namespaces() if (namespace, name) != own)

    def endpoints(self, topic):
        """Return ``(publishers, subscribers)``: node names on ``topic`` in the graph."""
        publishers = {info.node_name for info in self.node.get_publishers_info_by_topic(topic)}
        subscribers = {info.node_name
                       for info in self.node.get_subscriptions_info_by_topic(topic)}
        return publishers, subscribers

    def peers_ready(self):
        """
        Return whether designer and controller spin and show their loop endpoints.

        Both have published diagnostics, and the graph shows ``dc_controller`` publishing
        ``/dc/input`` and subscribing ``/dc/state``, and ``dc_designer`` subscribing both.
        The plant sees the designer's ``/dc/input`` subscription in the graph but not
        whether it has matched the controller's writer, so a plant started earlier could
        step before the designer receives ``/dc/input``.
        """
        if not all(self.diagnostics_count(name) for name in (DESIGNER_NODE, CONTROLLER_NODE)):
            return False
        input_publishers, input_subscribers = self.endpoints(INPUT_TOPIC)
        _, state_subscribers = self.endpoints(STATE_TOPIC)
        return (CONTROLLER_NODE in input_publishers and DESIGNER_NODE in input_subscribers
                and {CONTROLLER_NODE, DESIGNER_NODE} <= state_subscribers)

    def diagnostics(self, name):
        """Return the newest diagnostics values of node ``name`` (a dict, or ``None``)."""
        with self._lock:
            values = self._diagnostics.get(name)
            return None if values is None else dict(values)

    def diagnostics_count(self, name):
        """Return how many diagnostics messages of node ``name`` arrived."""
        with self._lock:
            return self._diagnostics_count.get(name, 0)

    def trajectory(self, first=0, stop=None):
        """Return ``(steps, X)`` of the states with ``first <= k < stop``, in step order."""
        with self._lock:
            steps = [k for k in self._state_order if k >= first and (stop is None or k < stop)]
            X = [self._states[k] for k in steps]
        return np.array(steps, dtype=int), _stack(X)

    def pairs(self, first=0, stop=None):
        """Return ``(steps, X, U)``: the states with ``first <= k < stop`` and their inputs."""
        with self._lock:
            steps = [k for k in self._state_order if k >= first and (stop is None or k < stop)
                     and k in self._inputs]
            X = [self._states[k] for k in steps]
            U = [self._inputs[k] for k in steps]
        return np.array(steps, dtype=int), _stack(X), _stack(U)

    # -- waiting and the service -----------------------------------------------------------

    def wait_for(self, predicate, timeout_s, poll_s=0.02):
        """Return ``True`` once ``predicate()`` holds, ``False`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def fresh_diagnostics(self, name, timeout_s):
        """Wait for the next diagnostics message of node ``name``; return it or ``None``."""
        count = self.diagnostics_count(name)
        if self.wait_for(lambda: self.diagnostics_count(name) > count, timeout_s):
            return self.diagnostics(name)
        return None

    def call_async(self, srv_type, name, request, timeout_s):
        """
        Send a request to service ``name``; return ``(threading.Event, future)``.

        The event is set on the answer.

        Raises
        ------
        TimeoutError
            The service was not available within ``timeout_s``.

        """
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        client = self._clients[name]
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError('%s not available after %g s' % (name, timeout_s))
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _: done.set())
        return done, future

    def call(self, srv_type, name, request, timeout_s, attempts=1):
        """
        Call service ``name`` and return the response.

        ``attempts > 1`` (for idempotent requests) sends the request again after
        ``timeout_s / attempts``: a server that appeared just now may have taken the first
        request before its reply writer matched this client's reader, losing the reply.

        Raises
        ------
        TimeoutError
            No answer within ``timeout_s``.

        """
        for _ in range(attempts):
            done, future = self.call_async(srv_type, name, request, timeout_s)
            if done.wait(timeout_s / attempts):
                return future.result()
            self._clients[name].remove_pending_request(future)
        raise TimeoutError('%s did not answer within %g s (%d attempt(s))'
                           % (name, timeout_s, attempts))

    def _on_proposal(self, message):
        try:
            record = json.loads(message.data)
        except ValueError:
            record = {'unparsed': message.data}
        with self._lock:
            self._proposal = record

    def _on_supervisor(self, message):
        with self._lock:
            self._supervisor_events.append(json.loads(message.data))

    def supervisor_events(self):
        """Return the records seen on ``/dc_controller/supervisor``, oldest first."""
        with self._lock:
            return list(self._supervisor_events)

    def publish_gain(self, K, readers=1, timeout_s=10.0, offset=None):
        """Publish ``K`` (and ``u_bar``) on ``/dc/gain`` once ``readers`` matched (a test push)."""
        if self._gain_publisher is None:
            self._gain_publisher = self.node.create_publisher(Float64MultiArray, GAIN_TOPIC,
                                                              GAIN_QOS)
        deadline = time.monotonic() + timeout_s
        while self._gain_publisher.get_subscription_count() < readers:
            if time.monotonic() > deadline:
                raise TimeoutError('%s: %d of %d readers matched after %g s' % (
                    GAIN_TOPIC, self._gain_publisher.get_subscription_count(), readers,
                    timeout_s))
            time.sleep(0.01)
        self._gain_publisher.publish(gain_message(K, offset))

    def proposal(self):
        """Return the newest record seen on ``/dc_designer/proposal`` (``None``: none yet)."""
        with self._lock:
            return self._proposal

    def trigger(self, name, timeout_s):
        """Call the ``std_srvs/Trigger`` service ``name``; return ``(success, JSON body)``."""
        response = self.call(Trigger, name, Trigger.Request(), timeout_s)
        try:
            body = json.loads(response.message)
        except ValueError:
            body = {'unparsed': response.message}
        return bool(response.success), body

    def redesign(self, timeout_s):
        """
        Call ``/dc_designer/redesign`` and return ``(success, body)``.

        ``body`` is the response's JSON object (``{'unparsed': text}`` if it is not JSON).

        Raises
        ------
        TimeoutError
            The service was not available, or did not answer, within ``timeout_s``.

        """
        return self.trigger(REDESIGN_SERVICE, timeout_s)


def observe_quiet_domain(install_root, node_name='dc_live_demo', dt=0.1, listen_s=1.5,
                         attempts=5):
    """
    Return ``(env, observer)`` for a ROS domain in which no other node is found.

    The domain lock of :func:`dc_common.ros_env.allocate_domain_id` only excludes live
    allocating processes; node processes that outlived theirs still use the domain. So an
    observer listens for ``listen_s`` first, and a domain with nodes in it is left (kept
    locked) for the next free one.

    Raises
    ------
    LoopError
        Every domain tried had other nodes in it.

    """
    busy = []
    for _ in range(attempts):
        env = loop_environment(install_root)
        observer = LoopObserver(int(env['ROS_DOMAIN_ID']), dt=dt, node_name=node_name)
        time.sleep(listen_s)
        others = observer.other_nodes()
        if not others:
            return env, observer
        observer.close()
        busy.append('%s (%s)' % (env['ROS_DOMAIN_ID'], ', '.join(others[:4])))
    raise LoopError('no quiet ROS domain found; nodes found in domains %s' % '; '.join(busy))


def _stack(rows):
    return np.array(rows, dtype=float) if rows else np.zeros((0, 0))
