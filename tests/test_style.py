"""The ament style (flake8 and pep257) over the system tests and the tools, as in the packages."""

import os
import subprocess
import sys

from ament_flake8 import main as ament_flake8
from ament_pep257.main import main as pep257_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHECKED = [os.path.join(ROOT, 'tests'), os.path.join(ROOT, 'tools')]


def test_flake8():
    # In a fresh interpreter: flake8 forks its workers, and forked from this process (whose
    # earlier tests ran rclpy) a worker can crash on the DDS objects it inherited (3.12).
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # every process start confines
    result = subprocess.run([sys.executable, '-m', ament_flake8.__name__] + CHECKED, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, 'style errors:\n' + result.stdout + result.stderr


def test_pep257():
    assert pep257_main(argv=CHECKED) == 0, 'Found docstring style errors (see the output)'
