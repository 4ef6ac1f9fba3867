"""
Keep the tests' DDS traffic on this machine and in a ROS domain of their own.

The environment is set when pytest imports this file, before any test initialises rclpy.
"""

import os

from dc_plant.ros_env import allocate_domain_id
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# The lock on the id is held until this test process exits; subprocesses inherit the id.
os.environ['ROS_DOMAIN_ID'] = str(allocate_domain_id())


@pytest.fixture
def ros_context():
    """Yield a private, initialised rclpy context; shut it down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    try:
        yield context
    finally:
        context.try_shutdown()
