"""
ament_flake8 over the package (ament style: single quotes, 99 columns).

flake8 checks the files in forked worker processes. Forked from this test process, after
earlier tests ran rclpy nodes, a worker can crash collecting the DDS objects it inherited
(Python 3.12: a segfault per worker, and a pool that refills forever), so flake8 runs in a
fresh interpreter.
"""

import subprocess
import sys

from ament_flake8 import main as ament_flake8
import pytest


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    result = subprocess.run([sys.executable, '-m', ament_flake8.__name__], capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, 'style errors:\n' + result.stdout + result.stderr
