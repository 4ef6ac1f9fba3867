"""The ament style (flake8 and pep257) over the system tests and the tools, as in the packages."""

import os

from ament_flake8.main import main_with_errors
from ament_pep257.main import main as pep257_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHECKED = [os.path.join(ROOT, 'tests'), os.path.join(ROOT, 'tools')]


def test_flake8():
    rc, errors = main_with_errors(argv=CHECKED)
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)


def test_pep257():
    assert pep257_main(argv=CHECKED) == 0, 'Found docstring style errors (see the output)'
