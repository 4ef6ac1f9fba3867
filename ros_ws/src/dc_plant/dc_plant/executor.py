"""
The ``executor`` parameter of the loop's nodes: which rclpy executor spins them.

- ``'single'`` (default): the SingleThreadedExecutor (what ``rclpy.spin`` uses);
- ``'events'``: ``rclpy.experimental.EventsExecutor``, about twice as fast per message on
  these wheels (DESIGN.md section 7), looped with ``spin_once(timeout_sec=...)`` because its
  ``spin()`` runs no callback in these wheels.

Used by the ``main()`` of :mod:`dc_plant.plant_node` and :mod:`dc_controller.controller_node`.
"""

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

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


def spin(node, kind):
    """
    Spin ``node`` with the executor ``kind`` until its context shuts down.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; the executor is created on its context.
    kind : {'single', 'events'}
        See :data:`EXECUTORS`.

    """
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=node.context)
    else:
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        if kind == 'events':
            while node.context.ok():
                executor.spin_once(timeout_sec=SPIN_ONCE_TIMEOUT_S)
        else:
            executor.spin()
    except ExternalShutdownException:
        pass  # the context was shut down (SIGINT, or rclpy.shutdown elsewhere)
    finally:
        executor.shutdown()
