"""
Test set-up: DDS stays on this machine and this test process has a ROS domain of its own.

The environment is set at import, before any test initialises rclpy; node tests use a
private :class:`rclpy.context.Context` per test (fixture ``ros_context``).
"""

import os

from dc_plant.ros_env import allocate_domain_id
import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# Always a freshly locked id: an inherited ROS_DOMAIN_ID may be shared with a parallel run.
DOMAIN_ID = allocate_domain_id()
os.environ['ROS_DOMAIN_ID'] = str(DOMAIN_ID)


@pytest.fixture
def domain_id():
    """Return the ROS domain id of this test process."""
    return DOMAIN_ID


@pytest.fixture
def ros_context():
    """Yield a private, initialised rclpy context on this process's domain; shut down after."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
