"""
The managed controller over real DDS: transitions through its ``change_state`` service.

A probe calls ``lifecycle_msgs/srv/ChangeState`` as ``ros2 lifecycle set`` does; the states,
gains and inputs go over DDS in a private context.
"""

from dc_common.gain_wire import gain_to_fields
from dc_controller.controller_lifecycle_node import ManagedControllerNode
from dc_controller.controller_node import INACTIVE_REFUSAL
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from rclpy.parameter import Parameter
from test_controller_node import array_param, gain_message, Loop, state_message


class ManagedLoop(Loop):
    """:class:`Loop` with the managed controller and a lifecycle client."""

    def __init__(self, context, overrides=()):
        super().__init__(context, overrides, controller=False)
        self.node = ManagedControllerNode(context=context, parameter_overrides=list(overrides))
        self.executor.add_node(self.node)
        self.change = self.probe.create_client(ChangeState, '/dc_controller/change_state')
        self.get = self.probe.create_client(GetState, '/dc_controller/get_state')
        assert self.spin_until(lambda: self.change.service_is_ready()
                               and self.get.service_is_ready())

    def transition(self, transition_id):
        future = self.change.call_async(ChangeState.Request(
            transition=Transition(id=transition_id)))
        assert self.spin_until(future.done)
        return future.result().success

    def state(self):
        future = self.get.call_async(GetState.Request())
        assert self.spin_until(future.done)
        return future.result().current_state.id


@pytest.fixture
def managed(ros_context):
    loops = []

    def factory(overrides=()):
        loops.append(ManagedLoop(ros_context, overrides))
        return loops[-1]
    yield factory
    for loop in loops:
        loop.close()


def test_configure_activate_deactivate_holds_the_gain(managed):
    loop = managed([array_param('K', [0.5, -1.0]), array_param('V', [1e-12])])
    assert loop.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert loop.probe.count_publishers('/dc/input') == 0  # nothing exists before configure
    assert loop.transition(Transition.TRANSITION_CONFIGURE)
    assert loop.state() == State.PRIMARY_STATE_INACTIVE
    assert loop.spin_until(lambda: loop.state_pub.get_subscription_count() > 0)
    # Inactive: the input writer exists (the plant sees its peer), but a state gets no input.
    assert loop.spin_until(lambda: loop.probe.count_publishers('/dc/input') == 1)
    loop.state_pub.publish(state_message([1.0, 1.0], sec=1))
    loop.spin_for(0.5)
    assert loop.inputs == []
    assert loop.transition(Transition.TRANSITION_ACTIVATE)
    reply = loop.answer([1.0, 1.0], sec=2)
    assert reply.effort[0] == pytest.approx(-0.5, abs=1e-4)
    loop.send_gain(*gain_to_fields([[1.0, 0.0]]))
    assert loop.node.gain_state.gain.tolist() == [[1.0, 0.0]]
    # Deactivate: no input; the gain in force is held, a new one refused with the reason.
    assert loop.transition(Transition.TRANSITION_DEACTIVATE)
    count = len(loop.inputs)
    loop.state_pub.publish(state_message([1.0, 1.0], sec=3))
    loop.send_gain(*gain_to_fields([[9.0, 9.0]]))
    assert loop.node.gain_state.gain.tolist() == [[1.0, 0.0]]
    assert loop.node.gain_state.last_refusal == INACTIVE_REFUSAL
    result = loop.node.set_parameters([array_param('K', [2.0, 2.0])])[0]
    assert not result.successful and 'not active' in result.reason
    loop.spin_for(0.3)
    assert len(loop.inputs) == count
    # Reactivate: the held gain answers.
    assert loop.transition(Transition.TRANSITION_ACTIVATE)
    assert loop.answer([2.0, 5.0], sec=4).effort[0] == pytest.approx(2.0, abs=1e-4)


def test_configure_fails_on_a_bad_parameter_and_succeeds_once_fixed(managed):
    loop = managed([array_param('K', [1.0, 2.0, 3.0]), array_param('V', [1e-12])])
    assert not loop.transition(Transition.TRANSITION_CONFIGURE)
    assert loop.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert loop.node.set_parameters([array_param('K', [0.1, 0.2])])[0].successful
    assert loop.transition(Transition.TRANSITION_CONFIGURE)
    assert loop.node.gain_state.gain.tolist() == [[0.1, 0.2]]
    # Cleanup destroys the I/O; a second configure builds it again.
    assert loop.transition(Transition.TRANSITION_CLEANUP)
    assert loop.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert loop.spin_until(lambda: loop.state_pub.get_subscription_count() == 0)
    assert loop.transition(Transition.TRANSITION_CONFIGURE)
    assert loop.transition(Transition.TRANSITION_ACTIVATE)
    loop.gain_pub.publish(gain_message(*gain_to_fields([[0.0, 1.0]], [0.5])))
    assert loop.spin_until(lambda: loop.node.gain_state.offset.tolist() == [0.5])
    assert loop.answer([1.0, 2.0], sec=5).effort[0] == pytest.approx(2.5, abs=1e-4)


def test_a_value_out_of_range_fails_configure_not_the_start(managed):
    # n_x below its range, and read-only once configured: until configure any value is taken.
    loop = managed([array_param('K', [0.5, -1.0]), Parameter('n_x', value=0)])
    assert loop.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert not loop.transition(Transition.TRANSITION_CONFIGURE)
    assert loop.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert loop.node.set_parameters([Parameter('n_x', value=2)])[0].successful
    assert loop.transition(Transition.TRANSITION_CONFIGURE)
    # Configured: the final descriptors are in force (read-only, ranges).
    assert not loop.node.set_parameters([Parameter('n_x', value=3)])[0].successful
    assert not loop.node.set_parameters([Parameter('gain_bound', value=-1.0)])[0].successful
    assert loop.node.get_parameter('n_x').value == 2
