"""
The ``executor`` parameter of the loop's nodes: which rclpy executor spins them.

- ``'single'`` (default): the SingleThreadedExecutor (what ``rclpy.spin`` uses);
- ``'events'``: ``rclpy.experimental.EventsExecutor``, about twice as fast per message on
  these wheels (DESIGN.md section 7), looped with ``spin_once(timeout_sec=...)`` because its
  ``spin()`` runs no callback in these wheels.

Also the ``cpu_affinity`` parameter (:func:`declare_affinity_parameter`). Used by the
``main()`` of :mod:`dc_plant.plant_node` and :mod:`dc_controller.controller_node`.
:class:`BackgroundNode` is the spinning helper of the processes that watch the loop.
"""

import threading

from dc_plant.affinity import PARAMETER as AFFINITY_PARAMETER, parse_cpu_set, pin_process
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter

EXECUTORS = ('single', 'events')
EXECUTOR_PARAMETER = 'executor'
SPIN_ONCE_TIMEOUT_S = 0.1


def declare_executor_parameter(node):
    """
    Declare the read-only ``executor`` parameter on ``node`` and return its value.

    Raises
    ------
    SystemExit
        With status 2 after logging the parameter and what was expected, for a value that
        is not one of :data:`EXECUTORS`.

    """
    expected = 'one of %s' % ', '.join("'%s'" % name for name in EXECUTORS)
    descriptor = ParameterDescriptor(
        description="rclpy executor: 'single' (SingleThreadedExecutor, default) or "
                    "'events' (EventsExecutor, faster)", read_only=True)
    try:
        value = node.declare_parameter(EXECUTOR_PARAMETER, EXECUTORS[0], descriptor).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as error:
        node.get_logger().error('invalid parameter %s: expected %s (%s)'
                                % (EXECUTOR_PARAMETER, expected, error))
        raise SystemExit(2) from None
    if value not in EXECUTORS:
        node.get_logger().error('invalid parameter %s: expected %s but found %r'
                                % (EXECUTOR_PARAMETER, expected, value))
        raise SystemExit(2)
    return value


def declare_affinity_parameter(node):
    """
    Declare the read-only ``cpu_affinity`` parameter on ``node`` and apply it.

    An integer array of CPU indices (default empty: the affinity is left alone); when set,
    every thread of the process is pinned to those CPUs (:mod:`dc_plant.affinity`), and so
    are the threads and processes it starts later.

    Returns
    -------
    set of int or None
        The CPUs pinned to.

    Raises
    ------
    SystemExit
        With status 2 after logging the parameter and what was expected.

    """
    descriptor = ParameterDescriptor(
        type=ParameterType.PARAMETER_INTEGER_ARRAY, read_only=True,
        description='CPUs to pin every thread of this process to, e.g. [1]; empty: leave '
                    'the affinity alone')
    try:
        parameter = node.declare_parameter(AFFINITY_PARAMETER, Parameter.Type.INTEGER_ARRAY,
                                           descriptor)
    except (InvalidParameterTypeException, InvalidParameterValueException) as error:
        node.get_logger().error('invalid parameter %s: expected an integer array of CPU '
                                'indices (%s)' % (AFFINITY_PARAMETER, error))
        raise SystemExit(2) from None
    try:
        cpus = parse_cpu_set(None if parameter.value is None else list(parameter.value))
    except ValueError as error:
        node.get_logger().error('invalid parameter %s' % (error,))
        raise SystemExit(2) from None
    if cpus is not None:
        try:
            threads = pin_process(cpus)
        except ValueError as error:
            node.get_logger().error('invalid parameter %s' % (error,))
            raise SystemExit(2) from None
        node.get_logger().info('pinned %d threads to CPUs %s' % (threads, sorted(cpus)))
    return cpus


def spin(node, kind, poll_s=None, stop_event=None):
    """
    Spin ``node`` with the executor ``kind`` until its context shuts down.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; the executor is created on its context.
    kind : {'single', 'events'}
        See :data:`EXECUTORS`.
    poll_s : float, optional
        Spin the SingleThreadedExecutor with ``spin_once(timeout_sec=poll_s)`` in a loop
        instead of ``spin()``, so that a Python signal handler (KeyboardInterrupt) runs
        within ``poll_s`` (``spin()`` waits in C with no timeout).
    stop_event : threading.Event, optional
        With ``poll_s``: return once it is set (a signal handler sets it, so no exception is
        ever raised inside an rclpy call).

    """
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=node.context)
    else:
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        if kind == 'events' or poll_s is not None:
            timeout = SPIN_ONCE_TIMEOUT_S if poll_s is None else poll_s
            while node.context.ok() and not (stop_event is not None and stop_event.is_set()):
                executor.spin_once(timeout_sec=timeout)
        else:
            executor.spin()
    except ExternalShutdownException:
        pass  # the context was shut down (SIGINT, or rclpy.shutdown elsewhere)
    except RuntimeError:
        # SIGINT shuts the context down from the signal handler; a take in flight then fails
        # in rclpy's C layer ("Unable to convert call argument '0' to Python object"),
        # measured in 2 of 4 stops of a loop at full speed. That is the shutdown too; any
        # other RuntimeError (the context still up) is a real failure.
        if node.context.ok():
            raise
    finally:
        executor.shutdown()


class BackgroundNode:
    """
    A node of its own private context, spun by a SingleThreadedExecutor in a daemon thread.

    For the processes that watch or drive the loop from outside it (the live demo's
    observer, the system tests' probes, the soak monitor). Discovery is confined to this
    machine unless the caller chose a range; rclpy installs no signal handlers, so SIGINT
    stays the caller's KeyboardInterrupt. Create subscriptions, publishers and clients on
    :attr:`node`, then call :meth:`start_spinning`; :meth:`close` undoes everything.

    Parameters
    ----------
    node_name : str
        Name of the node.
    domain_id : int
        ROS domain of the loop to watch.

    """

    def __init__(self, node_name, domain_id):
        from dc_plant.ros_env import confine_to_localhost
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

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


def run_node(node_class, args=None):
    """
    Run a loop node the ROS way: confine discovery, init, spin, always shut down cleanly.

    ``node_class()`` builds the node (a bad parameter raises ``SystemExit`` with status 2
    from its constructor, which passes through); its ``executor`` parameter picks the
    executor. Ctrl-C and an external shutdown end the spin quietly.
    """
    from dc_plant.ros_env import confine_to_localhost
    import rclpy

    confine_to_localhost()  # DDS stays on this machine unless the caller chose a range
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        declare_affinity_parameter(node)
        spin(node, declare_executor_parameter(node))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
