"""
How every node of the loop runs: executors, CPU pinning, signals, start and stop.

:func:`run_node` is the ``main()`` of the plant, the controller and the designer:

- DDS discovery is confined to this machine unless the caller chose a range
  (:func:`dc_common.ros_env.confine_to_localhost`);
- SIGINT and SIGTERM only set a flag that the spin loop polls (every
  :data:`SPIN_POLL_S`). rclpy's own handler is not installed: it shuts the context down from
  inside the signal, while an executor may be waiting on it or taking a message (which can
  crash a node with SIGSEGV, or end it with a ``RuntimeError`` from a take in flight), and
  a second SIGINT during the shutdown (a terminal's Ctrl-C reaches every process of the
  foreground group, and ``ros2 launch`` forwards its own SIGINT on top) would raise
  ``KeyboardInterrupt`` in the middle of the clean-up. With the flag, any number of
  signals means one orderly stop, and the node exits 0;
- a bad parameter ends the process with status 2 after one log line naming it.

The common parameters of every node (:data:`COMMON_PARAMETERS`): ``executor`` (``'single'``,
the SingleThreadedExecutor, or ``'events'``, ``rclpy.experimental.EventsExecutor``, about
twice as fast per message in these wheels but looped with ``spin_once(timeout_sec=...)``,
since its ``spin()`` runs no callback here) and ``cpu_affinity`` (:mod:`dc_common.affinity`).

:class:`ActiveNode` is the plain variant of a node that also runs managed
(``rclpy.lifecycle``): the same logic, active from the start; :func:`declare_unchecked` and
:func:`check_declared` split the declaration so that the managed one checks in ``configure``.

:class:`BackgroundNode` is the node of the processes that watch or drive the loop from
outside (the live demo's observer, the benchmark, the system tests' probes).
"""

import contextlib
import faulthandler
import signal
import sys
import threading

from dc_common.affinity import PARAMETER as AFFINITY_PARAMETER, pin_process
from dc_common.node_parameters import declare, finish_declaration
from dc_common.parameters import COMMON_PARAMETERS, EXECUTOR_PARAMETER, ParameterError
from dc_common.ros_env import confine_to_localhost
from lifecycle_msgs.msg import State
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.lifecycle import LifecyclePublisher, LifecycleState
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

SPIN_POLL_S = 0.1
STARTUP_ERROR_EXIT = 2
# The state an ActiveNode's lifecycle publishers enter at their creation.
ACTIVE_STATE = LifecycleState(label='active', state_id=State.PRIMARY_STATE_ACTIVE)


def declare_common_parameters(node):
    """
    Declare ``executor`` and ``cpu_affinity`` on ``node``, pin the process, return the values.

    Returns
    -------
    executor : str
        One of :data:`dc_common.parameters.EXECUTORS`.
    cpus : set of int or None
        The CPUs every thread of the process was pinned to (``None``: not pinned).

    Raises
    ------
    ParameterError
        A bad value, or CPUs the system refuses.

    """
    values = declare(node, COMMON_PARAMETERS)
    checked = {spec.name: spec.validate(values[spec.name]) for spec in COMMON_PARAMETERS}
    cpus = checked[AFFINITY_PARAMETER]
    if cpus is not None:
        try:
            threads = pin_process(cpus)
        except ValueError as error:
            raise ParameterError.wrap(AFFINITY_PARAMETER, error) from None
        node.get_logger().info('pinned %d threads to CPUs %s' % (threads, sorted(cpus)))
    return checked[EXECUTOR_PARAMETER], cpus


def declare_parameters(node, schema, configure):
    """
    Declare a node's ``schema`` and :data:`COMMON_PARAMETERS`; validate; pin the process.

    Parameters
    ----------
    node : rclpy.node.Node
        The node being built.
    schema : tuple of ParameterSpec
        Its own parameters.
    configure : callable
        ``configure(values) -> config``: the node's check of the whole set (raising
        :class:`ParameterError`).

    Returns
    -------
    config : object
        What ``configure`` returned.
    executor : str
        The ``executor`` parameter.
    cpus : set of int or None
        The CPUs the process was pinned to.

    """
    executor, cpus = declare_unchecked(node, schema)
    return check_declared(node, schema, configure), executor, cpus


def declare_unchecked(node, schema):
    """
    Declare ``schema`` and :data:`COMMON_PARAMETERS`; check and pin only the common ones.

    The values of ``schema`` are checked by :func:`check_declared`, which a managed node calls
    in ``configure``: until then any value is accepted (no range, not read-only), so a bad one
    fails that transition, not the start, and can be fixed before the next ``configure``.

    Returns
    -------
    executor : str
    cpus : set of int or None
        As :func:`declare_parameters`.

    """
    declare(node, schema)
    executor, cpus = declare_common_parameters(node)
    finish_declaration(node, COMMON_PARAMETERS)
    return executor, cpus


def check_declared(node, schema, configure):
    """
    Check the declared values of ``schema`` as a whole; give them their final descriptors.

    Returns
    -------
    object
        ``configure(values)`` (:func:`declare_parameters`).

    Raises
    ------
    ParameterError
        From ``configure``: the descriptors stay as they were.

    """
    config = configure(parameter_values(node, schema))
    finish_declaration(node, schema)
    return config


def parameter_values(node, schema):
    """Return ``{name: value}`` of the declared parameters of ``schema`` on ``node``."""
    return {spec.name: node.get_parameter(spec.name).value for spec in schema}


class ActiveNode(Node):
    """
    A plain node running the logic of a managed one: active from its start, no transitions.

    The node logic shared by a plain node and an ``rclpy.lifecycle.LifecycleNode`` creates the
    publishers of its output with ``create_lifecycle_publisher`` and asks their
    ``is_activated``, as ``ros2/demos``' ``lifecycle_py`` talker does. In the managed node
    the transitions switch them; here each is a lifecycle publisher activated at once.
    """

    def create_lifecycle_publisher(self, *args, **kwargs):
        """Return a lifecycle publisher, activated (the arguments of ``create_publisher``)."""
        publisher = self.create_publisher(*args, publisher_class=LifecyclePublisher, **kwargs)
        publisher.on_activate(ACTIVE_STATE)
        return publisher


class StopRequest:
    """
    SIGINT and SIGTERM set a flag; nothing else happens in the signal handler.

    Install it in the main thread before ``rclpy.init``; any number of signals is one stop.
    The handler takes no lock (a ``threading.Event`` would): Python runs a handler between
    two bytecodes of the main thread, so a signal that lands while the previous one's handler
    holds a lock runs the next handler inside it, and that one then waits forever on the lock.
    Assigning an attribute is atomic, and :meth:`is_set` is all the spin loop polls.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self._requested = False
        for signum in self.SIGNALS:
            signal.signal(signum, self._handle)

    def _handle(self, signum, frame):
        self._requested = True

    def ignore_further(self):
        """
        Ignore SIGINT and SIGTERM from now on: the process is stopping.

        A terminal's Ctrl-C and ``ros2 launch`` each send a SIGINT. Once the interpreter
        finalises, it restores the default action for every signal that has a Python
        handler, so a second signal then would kill the process (exit -2) in the middle of
        its clean stop; an ignored signal stays ignored. SIGKILL still ends a stop that hangs.
        """
        for signum in self.SIGNALS:
            signal.signal(signum, signal.SIG_IGN)

    def is_set(self):
        """Tell whether a stop was requested."""
        return self._requested


def make_executor(node, kind):
    """Return an executor of ``kind`` (``'single'``, ``'events'``) with ``node`` added to it."""
    if kind == 'events':
        executor = EventsExecutor(context=node.context)
    else:
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor


def spin(node, kind, stop_event=None, poll_s=SPIN_POLL_S):
    """
    Spin ``node`` with the executor ``kind`` until ``stop_event`` is set or the context ends.

    ``stop_event`` is anything with ``is_set()``: a ``threading.Event`` or a
    :class:`StopRequest`.

    ``spin_once(timeout_sec=poll_s)`` in a loop (for both executors), so a stop request is
    seen within ``poll_s``.
    """
    executor = make_executor(node, kind)
    try:
        while node.context.ok() and not (stop_event is not None and stop_event.is_set()):
            executor.spin_once(timeout_sec=poll_s)
    except ExternalShutdownException:
        pass  # the context was shut down elsewhere (rclpy.shutdown)
    except RuntimeError:
        # A take in flight fails in rclpy's C layer when the context goes down under it
        # ("Unable to convert call argument"): that is the shutdown too. Any other
        # RuntimeError, with the context still up, is a real failure.
        if node.context.ok():
            raise
    finally:
        executor.shutdown()


class ThreadSpinner:
    """Spin each node with its own SingleThreadedExecutor in its own daemon thread."""

    def __init__(self, nodes):
        self._executors = []
        self._threads = []
        for node in nodes:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            thread = threading.Thread(target=self._spin, args=(executor,), daemon=True,
                                      name='spin_%s' % node.get_name())
            self._executors.append(executor)
            self._threads.append(thread)

    @staticmethod
    def _spin(executor):
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    def start(self):
        """Start the threads; return ``self``."""
        for thread in self._threads:
            thread.start()
        return self

    def stop(self, timeout_s=5.0):
        """Shut the executors down and join the threads (each bounded by ``timeout_s``)."""
        for executor in self._executors:
            # Only a live context's executors are shut down from here: with the context
            # already down each executor returns by itself, and shutting one down then
            # triggers its guard condition while its thread may still wait on it.
            if executor.context.ok():
                executor.shutdown(timeout_sec=timeout_s)
        for thread in self._threads:
            thread.join(timeout=timeout_s)


def run_node(node_class, args=None, background_nodes=None):
    """
    Run one node of the loop until SIGINT or SIGTERM; always stop cleanly, exit 0.

    The first signal ends the spin; further ones during the stop are ignored
    (:meth:`StopRequest.ignore_further`).

    Parameters
    ----------
    node_class : callable
        Builds the node (no arguments); it declares :data:`COMMON_PARAMETERS` and keeps
        the executor kind as ``executor_kind``. A :class:`ParameterError` from it ends the
        process with status 2.
    args : list of str, optional
        Command-line arguments for ``rclpy.init``.
    background_nodes : callable, optional
        ``background_nodes(node)`` returns helper nodes to spin in threads beside it
        (:class:`ThreadSpinner`), stopped before the node is destroyed.

    """
    faulthandler.enable()  # a crash in native code prints every thread's Python stack
    confine_to_localhost()
    stop = StopRequest()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = spinner = None
    code = 0
    try:
        node = node_class()
        spinner = ThreadSpinner(background_nodes(node) if background_nodes else ()).start()
        spin(node, node.executor_kind, stop)
    except ParameterError as error:
        rclpy.logging.get_logger(getattr(node_class, 'NODE_NAME', 'dc_node')).fatal(
            'invalid parameter %s' % error)
        code = STARTUP_ERROR_EXIT
    finally:
        stop.ignore_further()
        if spinner is not None:
            spinner.stop(timeout_s=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


@contextlib.contextmanager
def private_context(domain_id):
    """Yield an initialised rclpy context of its own on ``domain_id``; shut it down after."""
    confine_to_localhost()
    context = Context()
    rclpy.init(context=context, domain_id=int(domain_id),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        context.try_shutdown()


class BackgroundNode:
    """
    A node of its own private context, spun by a SingleThreadedExecutor in a daemon thread.

    For the processes that watch or drive the loop from outside it. Discovery is confined to
    this machine unless the caller chose a range; rclpy installs no signal handlers, so
    SIGINT stays the caller's. Create subscriptions, publishers and clients on :attr:`node`,
    then call :meth:`start_spinning`; :meth:`close` undoes everything.

    Parameters
    ----------
    node_name : str
        Name of the node.
    domain_id : int
        ROS domain of the loop to watch.

    """

    def __init__(self, node_name, domain_id):
        confine_to_localhost()
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(node_name, context=self.context)
        self._spin_executor = SingleThreadedExecutor(context=self.context)
        self._spin_executor.add_node(self.node)
        self._stopping = threading.Event()
        self._spin_thread = threading.Thread(target=self._spin, name=node_name + '_spin',
                                             daemon=True)

    def start_spinning(self):
        """Start the spinning thread."""
        self._spin_thread.start()

    def _spin(self):
        while not self._stopping.is_set() and self.context.ok():
            try:
                self._spin_executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: B902 -- a context shut down under the spin ends it
                if self._stopping.is_set() or not self.context.ok():
                    return
                raise

    def close(self):
        """Stop spinning, destroy the node and shut the context down."""
        self._stopping.set()
        if self._spin_thread.is_alive():
            self._spin_thread.join(timeout=5.0)
        self._spin_executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
