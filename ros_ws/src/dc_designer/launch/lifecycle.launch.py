"""
Launch the live loop with a managed controller and designer, brought up in order.

Usage (apt-installed ROS 2 Jazzy, workspace sourced)::

    ros2 launch dc_designer lifecycle.launch.py [params_file:=/path/to/params.yaml]
    ros2 lifecycle get /dc_controller            # active once the sequence ran
    ros2 lifecycle set /dc_controller deactivate # stop the inputs, hold the gain in force

The plant starts as a plain node; then: configure the controller, once it is inactive
configure the designer, once that is inactive activate the controller, once it is active
activate the designer. A configure that fails (a bad parameter, named in the node's log)
stops the sequence there: nothing after it is activated. Pip users drive the same
transitions through ``/dc_controller/change_state`` and ``/dc_designer/change_state``
(``lifecycle_msgs/srv/ChangeState``), as ``tests/test_lifecycle.py`` does.

DDS discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
caller set the variable to something else before launching.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.actions import SetEnvironmentVariable
from launch.events import matches_action
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition


def _change(node, transition_id):
    return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                       transition_id=transition_id))


def _when_transitioned(node, start_state, goal_state, action):
    """Return the handler that starts ``action`` once ``node`` goes from start to goal."""
    return RegisterEventHandler(OnStateTransition(target_lifecycle_node=node,
                                                  start_state=start_state,
                                                  goal_state=goal_state, entities=[action]))


def generate_launch_description():
    """Return the plant and the managed nodes, and the transitions that bring them up."""
    default_params = os.path.join(get_package_share_directory('dc_designer'), 'config',
                                  'live_loop.params.yaml')
    params_file = LaunchConfiguration('params_file')
    controller = LifecycleNode(package='dc_controller', executable='controller_lifecycle',
                               name='dc_controller', namespace='', parameters=[params_file],
                               output='screen')
    designer = LifecycleNode(package='dc_designer', executable='designer_lifecycle',
                             name='dc_designer', namespace='', parameters=[params_file],
                             output='screen')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML with dc_plant, dc_controller and dc_designer '
                                          'sections'),
        SetEnvironmentVariable(
            'ROS_AUTOMATIC_DISCOVERY_RANGE',
            EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST')),
        Node(package='dc_plant', executable='plant', name='dc_plant',
             parameters=[params_file], output='screen'),
        controller,
        designer,
        # Only the start-up's transitions chain: a later deactivate starts nothing.
        _when_transitioned(controller, 'configuring', 'inactive',
                           _change(designer, Transition.TRANSITION_CONFIGURE)),
        _when_transitioned(designer, 'configuring', 'inactive',
                           _change(controller, Transition.TRANSITION_ACTIVATE)),
        _when_transitioned(controller, 'activating', 'active',
                           _change(designer, Transition.TRANSITION_ACTIVATE)),
        _change(controller, Transition.TRANSITION_CONFIGURE),
    ])
