"""
Keep DDS traffic on this machine, and give each run a ROS domain of its own.

Pure Python (no rclpy): call :func:`confine_to_localhost` before ``rclpy.init`` in any
process the project starts (tests, demo, benchmarks). A wider discovery range is the
user's explicit choice: set ``ROS_AUTOMATIC_DISCOVERY_RANGE`` yourself before starting.
"""

import fcntl
import os
import tempfile

# Domain ids handed out by :func:`allocate_domain_id`; 0 (the default) is left to users.
DOMAIN_RANGE = range(30, 100)
_held_locks = []


def confine_to_localhost(env=None):
    """
    Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the caller chose a range.

    Parameters
    ----------
    env : dict, optional
        Environment to edit (default ``os.environ``); returned for chaining.

    """
    env = os.environ if env is None else env
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def allocate_domain_id():
    """
    Return a ROS domain id no other live process of this machine holds.

    Each id in :data:`DOMAIN_RANGE` has a lock file in the temp directory; the first one
    that can be locked is kept locked until this process exits, so parallel test runs,
    demos and benchmarks never share a domain.

    Raises
    ------
    RuntimeError
        Every id of the range is held.

    """
    for domain_id in DOMAIN_RANGE:
        path = os.path.join(tempfile.gettempdir(), 'dc_control_domain_%d.lock' % domain_id)
        handle = open(path, 'a')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held_locks.append(handle)
        return domain_id
    raise RuntimeError('no free ROS domain id in %d..%d' % (DOMAIN_RANGE[0], DOMAIN_RANGE[-1]))


def isolated_ros_env(env=None):
    """
    Return a copy of ``env`` (default ``os.environ``) confined to localhost with a domain.

    The domain id is freshly allocated unless ``ROS_DOMAIN_ID`` is already set in ``env``.
    """
    env = dict(os.environ if env is None else env)
    confine_to_localhost(env)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(allocate_domain_id())
    return env


def isolate_this_process():
    """
    Confine this process (and its children) to localhost in a domain of its own.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a freshly allocated
    ``ROS_DOMAIN_ID`` (an inherited one may be shared with a parallel run) in
    ``os.environ``; for test processes, before any rclpy context exists. Returns the id.
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    domain_id = allocate_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    return domain_id
