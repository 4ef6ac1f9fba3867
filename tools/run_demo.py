"""
Run the installed live demo (``make demo``): exec ``live_demo`` with this Python.

``make demo`` calls this after ``source .venv/bin/activate && source
ros_ws/install/setup.bash``; the arguments are passed on (``make demo DEMO_ARGS='--relax
none'``). DDS discovery is confined to this machine unless the caller chose a range; the demo
allocates its own ROS domain id (it must hold the id's lock itself, so that is not done here).
"""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LIVE_DEMO = os.path.join(ROOT, 'ros_ws', 'install', 'dc_designer', 'lib', 'dc_designer',
                         'live_demo')


def main():
    """Exec the live demo (does not return); exit 1 if it is not installed or not sourced."""
    if not os.path.isfile(LIVE_DEMO):
        sys.exit('run_demo: %s is not installed; run `make build` first' % LIVE_DEMO)
    if 'dc_designer' not in os.environ.get('AMENT_PREFIX_PATH', ''):
        sys.exit('run_demo: the workspace is not sourced; run `source ros_ws/install/'
                 'setup.bash` first (or use `make demo`)')
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('ROS_DOMAIN_ID', None)  # the demo takes a free one and holds it
    os.chdir(ROOT)  # the default outputs go to out/ of the project
    os.execve(sys.executable, [sys.executable, LIVE_DEMO] + sys.argv[1:], env)


if __name__ == '__main__':
    main()
