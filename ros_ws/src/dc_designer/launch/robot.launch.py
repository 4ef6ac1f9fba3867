"""
Launch the stack on a ros2_control robot: bridge, controller and designer, one parameter file.

The robot runs its own ``ros2_control_node`` with a ``joint_state_broadcaster`` (publishing
``/joint_states``) and a ``forward_command_controller`` (taking ``/<name>/commands``); this
launch adds ``dc_bridge`` (joint states to ``/dc/state`` at a fixed rate, ``/dc/input`` to the
commands), ``dc_controller`` and ``dc_designer``. Usage (apt-installed ROS 2 Jazzy)::

    ros2 launch dc_designer robot.launch.py params_file:=/path/to/my_robot.params.yaml
    ros2 service call /dc_designer/redesign std_srvs/srv/Trigger
    ros2 service call /dc_designer/approve std_srvs/srv/Trigger    # with publish: approve

The shipped ``config/robot.params.yaml`` is the template: name your joints and your command
controller there, size the controller (``n_x`` = joints x fields, ``n_u`` = command joints)
and the weights. DDS discovery stays on this machine unless the caller set
``ROS_AUTOMATIC_DISCOVERY_RANGE`` (a robot on another host needs ``SUBNET``).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Return the bridge, controller and designer nodes with the shared parameter file."""
    default_params = os.path.join(get_package_share_directory('dc_designer'), 'config',
                                  'robot.params.yaml')
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML with dc_bridge, dc_controller and dc_designer '
                                          'sections'),
        SetEnvironmentVariable(
            'ROS_AUTOMATIC_DISCOVERY_RANGE',
            EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST')),
        Node(package='dc_controller', executable='bridge', name='dc_bridge',
             parameters=[params_file], output='screen'),
        Node(package='dc_controller', executable='controller', name='dc_controller',
             parameters=[params_file], output='screen'),
        Node(package='dc_designer', executable='designer', name='dc_designer',
             parameters=[params_file], output='screen'),
    ])
