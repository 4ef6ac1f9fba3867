"""
ROS 2 managed node ``dc_controller`` (``rclpy.lifecycle``): the controller under a lifecycle.

The same node as :mod:`dc_controller.controller_node`, brought up by transitions
(``lifecycle_msgs/srv/ChangeState`` on ``/dc_controller/change_state``; ``ros2 lifecycle set
/dc_controller configure`` with the CLI):

- **unconfigured**: the parameters are declared (any value, none read-only yet), nothing is
  checked or created;
- **configure**: the whole parameter set is checked (:func:`dc_controller.config.
  controller_config`); a bad one fails the transition with the parameter named in the log,
  and the node stays unconfigured (fix the parameter, configure again). On success the
  parameters get their ranges and read-only flags, and the subscriptions, publishers and
  diagnostics are created;
- **activate**: the lifecycle publisher of ``/dc/input`` is activated: states are answered,
  gains are taken;
- **deactivate**: no input is published and the gain in force is held: a gain on
  ``/dc/gain`` or a ``K`` set is refused (counted, ``last_refusal`` says why) until the next
  activate;
- **cleanup**: the I/O is destroyed (back to unconfigured); **shutdown**: inactive for good.

The plain executable ``controller`` keeps starting active with no transitions.
"""

from dc_common.parameters import ParameterError
from dc_common.runtime import run_node
from dc_controller.controller_node import ControllerLogic
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn


class ManagedControllerNode(ControllerLogic, LifecycleNode):
    """
    The controller as a managed node (the transitions in the module docstring).

    Each transition calls :class:`dc_controller.controller_node.ControllerLogic`, then
    ``LifecycleNode``'s own, which switches the lifecycle publisher of ``/dc/input``.

    Parameters
    ----------
    **node_kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.

    Raises
    ------
    dc_common.parameters.ParameterError
        rclpy refused a parameter's type at declaration (the values are checked by
        ``configure``).

    """

    def __init__(self, **node_kwargs):
        super().__init__(**node_kwargs)
        self.get_logger().info('managed controller unconfigured: waiting for configure')

    def on_configure(self, state):
        """Check every parameter; build the node's I/O, or fail naming the parameter."""
        try:
            self._configure()
        except ParameterError as error:
            self.get_logger().error('configure failed: invalid parameter %s' % error)
            return TransitionCallbackReturn.FAILURE
        return super().on_configure(state)

    def on_activate(self, state):
        """Answer states and take gains from now on."""
        self.get_logger().info('active: gain version %d in force' % self.gain_state.version)
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop publishing inputs; hold the gain in force."""
        self.get_logger().info('inactive: holding gain version %d, K = %s'
                               % (self.gain_state.version, self.gain_state.gain.tolist()))
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Destroy the I/O built by ``configure``."""
        self._unconfigure()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        """Stop for good: the I/O is destroyed."""
        self._unconfigure()
        return super().on_shutdown(state)

    def on_error(self, state):
        """Tear down after a failed transition callback (back to unconfigured)."""
        self._unconfigure()
        return super().on_error(state)


def main(args=None):
    """Run the managed controller until SIGINT/SIGTERM (exit status 2 on a bad declaration)."""
    run_node(ManagedControllerNode, args)


if __name__ == '__main__':
    main()
