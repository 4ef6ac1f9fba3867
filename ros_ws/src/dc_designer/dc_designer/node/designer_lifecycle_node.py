"""
ROS 2 managed node ``dc_designer`` (``rclpy.lifecycle``): the designer under a lifecycle.

The same node as :mod:`dc_designer.node.designer_node`, brought up by transitions
(``/dc_designer/change_state``; ``ros2 lifecycle set /dc_designer configure``):

- **unconfigured**: the parameters are declared (any value, none read-only yet) and the
  helper node exists, nothing else;
- **configure**: the whole parameter set is checked (:func:`dc_designer.node.settings.
  designer_settings`); a bad one fails the transition naming the parameter in the log (the
  node stays unconfigured: fix it, configure again). On success the parameters get their
  ranges and read-only flags, the data set is opened, the recording starts, the solver
  process and the services come up;
- **activate**: the lifecycle publisher of ``/dc/gain`` is activated: a redesign publishes
  by the rule (or proposes, with ``publish: approve``), the auto-redesign timer runs,
  ``approve`` publishes;
- **deactivate**: the recording and the redesign service go on, but nothing is published:
  the reply's ``not_published`` says why, ``approve`` is refused, the timer pauses. The last
  gain on ``/dc/gain`` stays latched;
- **cleanup** is refused (the recording is kept; stop the process to end it); **shutdown**:
  inactive for good, the data set persisted at the process's exit as always.

The plain executable ``designer`` keeps starting active with no transitions.
"""

from dc_common.parameters import ParameterError
from dc_common.runtime import run_node
from dc_designer.node.designer_node import DesignerLogic
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn


class ManagedDesignerNode(DesignerLogic, LifecycleNode):
    """
    The designer as a managed node (the transitions in the module docstring).

    Each transition calls :class:`dc_designer.node.designer_node.DesignerLogic`, then
    ``LifecycleNode``'s own, which switches the lifecycle publisher of ``/dc/gain``.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.

    Raises
    ------
    dc_common.parameters.ParameterError
        rclpy refused a parameter's type at declaration, or bad common parameters (the
        designer's own values are checked by ``configure``).

    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.get_logger().info('managed designer unconfigured: waiting for configure')

    def on_configure(self, state):
        """Check every parameter; open the data set and start recording, or fail naming it."""
        try:
            self._configure()
        except ParameterError as error:
            self.get_logger().error('configure failed: invalid parameter %s' % error)
            return TransitionCallbackReturn.FAILURE
        return super().on_configure(state)

    def on_activate(self, state):
        """Publish by the rule from now on."""
        self.get_logger().info('active: redesigns publish by the rule')
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Keep recording and designing; publish nothing."""
        self.get_logger().info('inactive: recording, publishing nothing')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Refuse: the recording and the solver process stay until the process stops."""
        self.get_logger().warning('cleanup refused: the designer keeps its recording until '
                                  'the process stops (deactivate to stop publishing)')
        return TransitionCallbackReturn.FAILURE

    def on_shutdown(self, state):
        """Stop publishing for good."""
        # rclpy's shutdown leaves a lifecycle publisher as it was: deactivate it here.
        super().on_deactivate(state)
        return super().on_shutdown(state)

    def on_error(self, state):
        """Stop publishing after a failed transition callback (the node is finalized)."""
        super().on_deactivate(state)
        return TransitionCallbackReturn.FAILURE


def main(args=None):
    """Run the managed designer until SIGINT/SIGTERM, its service node beside it."""
    run_node(ManagedDesignerNode, args, background_nodes=lambda node: [node.service_node])


if __name__ == '__main__':
    main()
