"""
The ``design --json`` outputs of the committed data files stay what they were.

``tools/golden.py --check --only design`` runs the installed ``design`` CLI on the data of
``tests/golden/data`` (17 cases: every formulation and relaxation, both variants) and
compares each JSON with its recorded ``tests/golden/design_*.json``, timings aside; keys may
be added, never removed. A relative tolerance of 1e-6 leaves room for the last digits of
another BLAS, not for a change of behaviour. The ``reproduce`` goldens take minutes and are
checked on demand (``python tools/golden.py --check``).
"""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_design_outputs_match_the_goldens():
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    done = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'golden.py'), '--check',
                           '--only', 'design', '--rtol', '1e-6'],
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert done.stdout.count('| design_') == 17, done.stdout
