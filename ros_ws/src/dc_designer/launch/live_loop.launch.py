"""
Launch the live loop: plant, controller and designer, all from one parameter file.

Usage (apt-installed ROS 2 Jazzy, workspace sourced)::

    ros2 launch dc_designer live_loop.launch.py [params_file:=/path/to/params.yaml]
    ros2 service call /dc_designer/redesign std_srvs/srv/Trigger

DDS discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
caller set the variable to something else before launching.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import EnvironmentVariable, LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Return the plant, controller and designer nodes with the shared parameter file."""
    default_params = os.path.join(get_package_share_directory('dc_designer'), 'config',
                                  'live_loop.params.yaml')
    params_file = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='YAML with dc_plant, dc_controller and dc_designer '
                                          'sections'),
        SetEnvironmentVariable(
            'ROS_AUTOMATIC_DISCOVERY_RANGE',
            EnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', default_value='LOCALHOST')),
        Node(package='dc_plant', executable='plant', name='dc_plant',
             parameters=[params_file], output='screen'),
        Node(package='dc_controller', executable='controller', name='dc_controller',
             parameters=[params_file], output='screen'),
        Node(package='dc_designer', executable='designer', name='dc_designer',
             parameters=[params_file], output='screen'),
    ])
