"""
The ``design --json`` outputs of the committed data files stay what they were.

``tools/golden.py --check --only design`` runs the installed ``design`` CLI on the data of
``tests/golden/data`` (17 cases: every formulation and relaxation, both variants) and
compares each JSON with its recorded ``tests/golden/design_*.json``, timings and the solver's
path aside; keys may be added, never removed. Statuses, strings and counts must be equal, and
every real number within the tolerance of its quantity that ``tools/golden.py`` states (a
gain or covariance to the solve's accuracy, a margin relative to ``||Sigma||`` absolutely):
room for another CPU's rounding, not for a change of behaviour. The ``reproduce`` goldens take
minutes and are checked on demand (``python tools/golden.py --check``).
"""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_design_outputs_match_the_goldens():
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    done = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'golden.py'), '--check',
                           '--only', 'design'],
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert done.stdout.count('| design_') == 17, done.stdout


def test_the_comparison_holds_each_quantity_to_its_own_tolerance(golden_tool):
    golden = golden_tool
    old = {'status': 'optimal', 'n_vertices': 31, 'K': [[-0.35, -2.77]], 'objective': 97.5,
           'worst_lmi_margin': -2e-10, 'solver': {'iterations': 15, 'solver_status': 'Solved'}}

    def differences(**changes):
        new = dict(old, **changes)
        return golden.compare(golden.strip_timings(old), golden.strip_timings(new))[0]

    step = golden.SOLUTION_RTOL * 2.77
    assert differences(K=[[-0.35 + 0.5 * step, -2.77]]) == []
    assert differences(K=[[-0.35 + 2 * step, -2.77]])  # a small entry, on its matrix's scale
    assert differences(objective=97.5 * (1 + 0.5 * golden.OBJECTIVE_RTOL)) == []
    assert differences(objective=97.5 * (1 + 2 * golden.OBJECTIVE_RTOL))
    assert differences(worst_lmi_margin=-2e-10 + 0.5 * golden.MARGIN_ATOL) == []
    assert differences(worst_lmi_margin=-2e-10 + 2 * golden.MARGIN_ATOL)
    assert differences(status='inaccurate') and differences(n_vertices=32)
    # Clarabel's own path is provenance: a stall one iteration later is the same answer.
    assert differences(solver={'iterations': 16, 'solver_status': 'AlmostSolved'}) == []
