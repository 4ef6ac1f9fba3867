"""
ROS 2 managed node ``dc_designer`` (``rclpy.lifecycle``): the designer under a lifecycle.

The same node as :mod:`dc_designer.node.designer_node`, brought up by transitions
(``/dc_designer/change_state``; ``ros2 lifecycle set /dc_designer configure``):

- **unconfigured**: the parameters are declared and the helper node exists, nothing else;
- **configure**: the whole parameter set is checked (:func:`dc_designer.node.settings.
  designer_settings`); a bad one fails the transition naming the parameter in the log (the
  node stays unconfigured: fix it, configure again). On success the data set is opened, the
  recording starts, the solver process and the services come up;
- **activate**: a redesign publishes by the rule (or proposes, with ``publish: approve``),
  the auto-redesign timer runs, ``approve`` publishes;
- **deactivate**: the recording and the redesign service go on, but nothing is published:
  the reply's ``not_published`` says why, ``approve`` is refused, the timer pauses. The last
  gain on ``/dc/gain`` stays latched;
- **cleanup** is refused (the recording is kept; stop the process to end it); **shutdown**:
  inactive for good, the data set persisted at the process's exit as always.

The plain executable ``designer`` keeps starting active with no transitions.
"""

from dc_common.contract import DESIGNER_NODE, DESIGNER_SERVICE_NODE
from dc_common.parameters import ParameterError
from dc_common.runtime import declare_unchecked, parameter_values, run_node
from dc_designer.node.designer_node import DesignerNode
from dc_designer.node.settings import DESIGNER_PARAMETERS, designer_settings
from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn
from rclpy.node import Node


class ManagedDesignerNode(LifecycleNodeMixin, DesignerNode):
    """
    The designer as a managed node (the transitions in the module docstring).

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    dc_common.parameters.ParameterError
        rclpy refused a parameter's type at declaration, or bad common parameters (the
        designer's own values are checked by ``configure``).

    """

    NODE_NAME = DESIGNER_NODE

    def __init__(self, **kwargs):
        Node.__init__(self, DESIGNER_NODE, **kwargs)
        LifecycleNodeMixin.__init__(self)
        self._closing = False
        self._pool = None
        self._persister = None
        self.active = False
        try:
            self.executor_kind, self.cpus = declare_unchecked(self, DESIGNER_PARAMETERS)
        except ParameterError:
            Node.destroy_node(self)
            raise
        # The helper node exists from the start, so the process spins it from the start;
        # configure adds its services.
        self.service_node = Node(DESIGNER_SERVICE_NODE, namespace=self.get_namespace(),
                                 context=self.context, use_global_arguments=False,
                                 start_parameter_services=False)
        self.get_logger().info('managed designer unconfigured: waiting for configure')

    def on_configure(self, state):
        """Check every parameter; open the data set and start recording, or fail naming it."""
        values = parameter_values(self, DESIGNER_PARAMETERS)
        try:
            self._settings = designer_settings(values)
            self._values = values
            for warning in self._settings.warnings:
                self.get_logger().warning(warning)
            self._setup()
        except ParameterError as error:
            self.get_logger().error('configure failed: invalid parameter %s' % error)
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Publish by the rule from now on."""
        self.active = True
        self.get_logger().info('active: redesigns publish by the rule')
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Keep recording and designing; publish nothing."""
        self.active = False
        self.get_logger().info('inactive: recording, publishing nothing')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Refuse: the recording and the solver process stay until the process stops."""
        self.get_logger().warning('cleanup refused: the designer keeps its recording until '
                                  'the process stops (deactivate to stop publishing)')
        return TransitionCallbackReturn.FAILURE

    def on_shutdown(self, state):
        """Stop publishing for good."""
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state):
        """Stop publishing after a failed transition callback."""
        self.active = False
        return TransitionCallbackReturn.FAILURE


def main(args=None):
    """Run the managed designer until SIGINT/SIGTERM, its service node beside it."""
    run_node(ManagedDesignerNode, args, background_nodes=lambda node: [node.service_node])


if __name__ == '__main__':
    main()
