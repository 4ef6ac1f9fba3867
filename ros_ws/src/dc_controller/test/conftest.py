"""
Confine DDS to this machine and give this test process a ROS domain of its own.

This runs before any test module imports rclpy, so every context the tests create is
localhost-only and cannot see (or disturb) nodes of other runs on the machine.
"""

import os

from dc_plant.ros_env import allocate_domain_id

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Our own domain id, held (lock file) for the life of this process.
os.environ['ROS_DOMAIN_ID'] = str(allocate_domain_id())
