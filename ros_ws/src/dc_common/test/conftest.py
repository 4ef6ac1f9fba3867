"""
Test set-up: DDS stays on this machine and this test process has a ROS domain of its own.

Done at import, before any test initialises rclpy; node tests use a private context each.
"""

from dc_common.ros_env import isolate_this_process
from dc_common.runtime import private_context
import pytest

DOMAIN_ID = isolate_this_process()


@pytest.fixture
def domain_id():
    """Return the ROS domain id of this test process."""
    return DOMAIN_ID


@pytest.fixture
def ros_context():
    """Yield a private, initialised rclpy context on this process's domain."""
    with private_context(DOMAIN_ID) as context:
        yield context
