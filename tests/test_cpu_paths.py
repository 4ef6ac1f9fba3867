"""
The core designs give the same answer on every CPU path this machine can switch to.

A design's status must not depend on the CPU it runs on, and its numbers only within the
goldens' tolerances (``tools/golden.py``). Another machine differs from this one in the
kernels its libraries dispatch to, so the designs of ``cpu_path_designs.py`` (every
formulation, both backends, the goldens' data sets) run in subprocesses under each path this
machine can select: numpy's SIMD dispatch switched off (``NPY_DISABLE_CPU_FEATURES``),
OpenBLAS's kernels for older CPUs (``OPENBLAS_CORETYPE``, which numpy, SciPy and, through
SciPy's LAPACK, Clarabel use), and Clarabel's two direct linear solvers (qdldl, faer). Each
run reports the path it took, so a switch that did not take effect fails the test too.
"""

import json
import os
import platform
import subprocess
import sys

from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SCRIPT = os.path.join(HERE, 'cpu_path_designs.py')
TIMEOUT_S = 300
X86 = platform.machine() in ('x86_64', 'AMD64')
DISPATCHED = [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]

# name -> (environment, script arguments, what the run's 'cpu' report must say)
# The baseline runs Clarabel's default linear solver choice ('auto'); both choices are paths.
PATHS = {
    'qdldl': ({}, ['--direct-solve-method', 'qdldl'], {'direct_solve_method': 'qdldl'}),
    'faer': ({}, ['--direct-solve-method', 'faer'], {'direct_solve_method': 'faer'}),
    'numpy_baseline_simd': ({'NPY_DISABLE_CPU_FEATURES': ' '.join(DISPATCHED)}, [],
                            {'numpy_simd_lacks': DISPATCHED}),
    'openblas_sandybridge': ({'OPENBLAS_CORETYPE': 'Sandybridge'}, [],
                             {'openblas': 'Sandybridge'}),
    'openblas_nehalem': ({'OPENBLAS_CORETYPE': 'Nehalem'}, [], {'openblas': 'Nehalem'}),
}
X86_ONLY = ('numpy_baseline_simd', 'openblas_sandybridge', 'openblas_nehalem')


def run_designs(environment, arguments):
    """Return the script's JSON object, run with ``environment`` over this one's."""
    env = dict(os.environ, **environment)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    done = subprocess.run([sys.executable, SCRIPT] + arguments, capture_output=True, text=True,
                          timeout=TIMEOUT_S, env=env, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


@pytest.fixture(scope='module')
def baseline():
    # Every path is compared with this machine's own choice of kernels.
    return run_designs({}, [])


def check_path_taken(cpu, expected):
    """Assert that the run's report shows the switch in effect."""
    if 'direct_solve_method' in expected:
        assert cpu['direct_solve_method'] == expected['direct_solve_method']
    if 'openblas' in expected:
        assert set(cpu['openblas'].values()) == {expected['openblas']}, cpu
    if 'numpy_simd_lacks' in expected:
        assert not set(expected['numpy_simd_lacks']) & set(cpu['numpy_simd']), cpu


@pytest.mark.parametrize('name', sorted(PATHS))
def test_designs_agree_on_every_cpu_path(name, baseline, golden_tool):
    if name in X86_ONLY and not X86:
        pytest.skip('%s switches x86 kernels; this machine is %s'
                    % (name, platform.machine()))
    if name == 'numpy_baseline_simd' and not DISPATCHED:
        pytest.skip('numpy dispatches to no SIMD group above its baseline here')
    environment, arguments, expected = PATHS[name]
    other = run_designs(environment, arguments)
    check_path_taken(other['cpu'], expected)
    assert sorted(other['designs']) == sorted(baseline['designs'])
    for case, design in baseline['designs'].items():
        problems, _, _ = golden_tool.compare(design, other['designs'][case], case)
        assert not problems, '%s on %s vs %s: %s' % (case, name, baseline['cpu'], problems)


def test_the_check_fails_on_a_tolerance_tightened_past_the_solve(baseline, golden_tool):
    # The two linear solvers round differently: tightened a million times, the tolerances
    # are below what either solve reaches, and the comparison must find the differences.
    faer = run_designs(*PATHS['faer'][:2])
    tightened = [problem for case, design in baseline['designs'].items()
                 for problem in golden_tool.compare(design, faer['designs'][case], case,
                                                    factor=1e-6)[0]]
    assert any('.K[' in problem for problem in tightened), tightened
    assert any('.objective' in problem for problem in tightened), tightened
