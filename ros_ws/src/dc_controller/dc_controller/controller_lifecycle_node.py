"""
ROS 2 managed node ``dc_controller`` (``rclpy.lifecycle``): the controller under a lifecycle.

The same node as :mod:`dc_controller.controller_node`, brought up by transitions
(``lifecycle_msgs/srv/ChangeState`` on ``/dc_controller/change_state``; ``ros2 lifecycle set
/dc_controller configure`` with the CLI):

- **unconfigured**: the parameters are declared, nothing is checked or created;
- **configure**: the whole parameter set is checked (:func:`dc_controller.config.
  controller_config`); a bad one fails the transition with the parameter named in the log,
  and the node stays unconfigured (fix the parameter, configure again). On success the
  subscriptions, publishers and diagnostics are created;
- **activate**: states are answered on ``/dc/input``, gains are taken;
- **deactivate**: no input is published and the gain in force is held: a gain on
  ``/dc/gain`` or a ``K`` set is refused (counted, ``last_refusal`` says why) until the next
  activate;
- **cleanup**: the I/O is destroyed (back to unconfigured); **shutdown**: inactive for good.

The plain executable ``controller`` keeps starting active with no transitions.
"""

from dc_common.parameters import ParameterError
from dc_common.runtime import declare_unchecked, parameter_values, run_node
from dc_controller.config import controller_config, CONTROLLER_PARAMETERS
from dc_controller.controller_node import CONTROLLER_NODE, ControllerNode
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node


class ManagedControllerNode(LifecycleNodeMixin, ControllerNode):
    """
    The controller as a managed node (the transitions in the module docstring).

    Parameters
    ----------
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    dc_common.parameters.ParameterError
        rclpy refused a parameter's type at declaration (the values are checked by
        ``configure``).

    """

    NODE_NAME = CONTROLLER_NODE

    def __init__(self, **node_kwargs):
        Node.__init__(self, CONTROLLER_NODE, **node_kwargs)
        LifecycleNodeMixin.__init__(self)
        self.active = False
        self._io = []
        self._io_built = False
        try:
            self.executor_kind, self.cpus = declare_unchecked(self, CONTROLLER_PARAMETERS)
        except ParameterError:
            self.destroy_node()
            raise
        self.get_logger().info('managed controller unconfigured: waiting for configure')

    def on_configure(self, state):
        """Check every parameter; build the node's I/O, or fail naming the parameter."""
        try:
            config = controller_config(parameter_values(self, CONTROLLER_PARAMETERS))
        except ParameterError as error:
            self.get_logger().error('configure failed: invalid parameter %s' % error)
            return TransitionCallbackReturn.FAILURE
        self._setup(config)
        self._io_built = True
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Answer states and take gains from now on."""
        self.active = True
        self.get_logger().info('active: gain version %d in force' % self.gain_state.version)
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop publishing inputs; hold the gain in force."""
        self.active = False
        self.get_logger().info('inactive: holding gain version %d, K = %s'
                               % (self.gain_state.version, self.gain_state.gain.tolist()))
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Destroy the I/O built by ``configure``."""
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Stop for good."""
        self.active = False
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Tear down after a failed transition callback (back to unconfigured)."""
        self.active = False
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def _teardown(self):
        for entity in self._io:
            if hasattr(entity, 'cancel'):
                entity.cancel()
                self.destroy_timer(entity)
            elif hasattr(entity, 'publish'):
                self.destroy_publisher(entity)
            else:
                self.destroy_subscription(entity)
        if self._io_built:
            self.remove_on_set_parameters_callback(self._on_set_parameters)
            self._io_built = False
        self._io = []


def main(args=None):
    """Run the managed controller until SIGINT/SIGTERM (exit status 2 on a bad declaration)."""
    run_node(ManagedControllerNode, args)


if __name__ == '__main__':
    main()
