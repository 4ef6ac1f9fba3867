"""
Golden outputs of the offline CLIs: write them once, then check a change against them.

Usage::

    python tools/golden.py --write [--only design|reproduce]   # record tests/golden/*.json
    python tools/golden.py --check [--only design|reproduce]   # compare, print a table
    python tools/golden.py --write --case design_grid_dc_scenario  # one case

The cases run the *installed* executables (``ros_ws/install/dc_designer/lib/dc_designer/``:
``design --json`` on the committed data files of ``tests/golden/data`` and ``reproduce
--trials 50 --seed 0`` in every mode), so the same command measures the code before and
after a restructuring. Timings are dropped before the comparison (every key ending in
``_s`` or ``_ms``, the ``timings`` objects, ``workers``), and so is the solver's path
(:data:`SOLVER_PATH_KEYS`: Clarabel's own status word and iteration count, which rounding
may move without changing the answer). Strings, booleans, integers and statuses must be
equal; a real number must agree within the tolerance of its quantity (:func:`tolerance`):

- a solved quantity (gains, covariances, costs, every number without a rule of its own) to
  :data:`SOLUTION_RTOL` of its scale: ``sqrt(REQUIRED_ACCURACY)``, since the gain sits on a
  flat optimum and its error is about the square root of the objective's (numerics.md §5);
  the scale of a matrix or list is its largest entry, so a small entry is not held to more
  digits than the solve gives its matrix;
- the objective to :data:`OBJECTIVE_RTOL`, ten times the accuracy the solve must reach;
- a margin already relative to ``||Sigma||`` (an LMI eigenvalue, a violation, a slack) to
  :data:`MARGIN_ATOL` absolutely, the required feasibility (at the optimum the binding
  margin is zero up to the solver's residual, so its relative digits are rounding), plus
  :data:`SOLUTION_RTOL` of its size.

The check reports per case whether the outputs are identical to the last digit, and
otherwise the largest difference as a fraction of its tolerance, and exits 1 when a case
differs in anything but numbers within their tolerances (``--exact``: in any number).
Keys that only the new output has are listed as extensions (outputs may grow; a key must
never disappear or change its meaning).

The data files are made by ``--make-data`` (deterministic; they are committed).
"""

import argparse
import json
import os
import subprocess
import sys
import time

from dc_designer.core.sdp.spec import REQUIRED_ACCURACY
from dc_designer.experiments.protocol import MODES
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOLDEN = os.path.join(ROOT, 'tests', 'golden')
DATA = os.path.join(GOLDEN, 'data')
BIN = os.path.join(ROOT, 'ros_ws', 'install', 'dc_designer', 'lib', 'dc_designer')
# The CLIs start no ROS node, but every process the project starts is confined all the same.
ENV = dict(os.environ)
ENV.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
LINEAR = ['--model', 'linear', '--A', '0.9,0.2,0,1.05', '--B', '0,0.5']

# name -> (data file, design options)
DESIGN_CASES = {
    'feasible_lqr': ('paper_feasible.npz', ['--formulation', 'lqr']),
    'feasible_robust': ('paper_feasible.npz', ['--formulation', 'robust']),
    'feasible_dc': ('paper_feasible.npz', ['--formulation', 'dc', '--gamma', '10']),
    'feasible_dc_published': ('paper_feasible.npz', ['--formulation', 'dc', '--variant',
                                                     'published']),
    'feasible_dc_soft': ('paper_feasible.npz', ['--relax', 'soft']),
    'grid_dc_strict': ('paper_grid.npz', ['--formulation', 'dc']),
    'grid_robust_strict': ('paper_grid.npz', ['--formulation', 'robust']),
    'grid_dc_soft': ('paper_grid.npz', ['--relax', 'soft']),
    'grid_robust_soft': ('paper_grid.npz', ['--formulation', 'robust', '--relax', 'soft']),
    'grid_dc_scenario': ('paper_grid.npz', ['--relax', 'scenario']),
    'grid_dc_trim': ('paper_grid.npz', ['--relax', 'trim']),
    'grid_dc_fixedpoint': ('paper_grid.npz', ['--relax', 'fixedpoint', '--seed', '0']),
    'grid_robust_fixedpoint': ('paper_grid.npz', ['--formulation', 'robust', '--relax',
                                                  'fixedpoint', '--seed', '3']),
    'closed_loop_dc_soft': ('paper_closed_loop.npz', ['--relax', 'soft']),
    'closed_loop_dc_strict': ('paper_closed_loop.npz', []),
    'linear_dc': ('linear.npz', LINEAR),
    'linear_robust_weights': ('linear.npz', LINEAR + ['--formulation', 'robust', '--Q',
                                                      '2,0,0,1', '--R', '0.5']),
}
# Every mode of reproduce: the strict and published modes and one per relaxation (registry).
REPRODUCE_MODES = MODES
REPRODUCE_ARGS = ['--trials', '50', '--seed', '0', '--workers', '2', '--no-progress']


def make_data():
    """Write the committed data files (deterministic)."""
    os.makedirs(DATA, exist_ok=True)
    rng = np.random.default_rng(14)
    np.savez(os.path.join(DATA, 'paper_feasible.npz'),
             X=rng.normal(size=(500, 2)) * 0.096, U=rng.normal(size=(500, 1)) * 0.096)
    rng = np.random.default_rng(0)
    np.savez(os.path.join(DATA, 'paper_grid.npz'),
             X=rng.normal(size=(500, 2)) * np.sqrt(0.5),
             U=rng.normal(size=(500, 1)) * np.sqrt(0.5))
    # A closed loop of the paper example under K = [0, -1] (2000 steps), with X_next.
    rng = np.random.default_rng(5)
    A = np.array([[0.98, 0.1], [0.0, 0.95]])
    x, X, U, X_next = np.zeros(2), [], [], []
    for _ in range(2000):
        u = np.array([-x[1]]) + np.sqrt(0.05) * rng.standard_normal(1)
        nxt = A @ x + np.array([0.25 * x[1] ** 2, (0.1 + 0.25 * np.tanh(x[0])) * u[0]])
        nxt = nxt + rng.standard_normal(2) * np.sqrt([0.2, 0.1])
        X.append(x), U.append(u), X_next.append(nxt)
        x = nxt
    np.savez(os.path.join(DATA, 'paper_closed_loop.npz'), X=np.array(X), U=np.array(U),
             X_next=np.array(X_next))
    rng = np.random.default_rng(3)
    np.savez(os.path.join(DATA, 'linear.npz'), X=rng.normal(size=(300, 2)),
             U=rng.normal(size=(300, 1)))


# Clarabel's status word and iteration count: the answer's provenance, not the answer (a solve
# that ends Solved on one CPU may stall, AlmostSolved, one iteration later on another; both
# met the required accuracy, and the design's own status must still be equal).
SOLVER_PATH_KEYS = ('solver_status', 'iterations')
SOLUTION_RTOL = float(np.sqrt(REQUIRED_ACCURACY))
OBJECTIVE_RTOL = 10 * REQUIRED_ACCURACY
MARGIN_ATOL = REQUIRED_ACCURACY
OBJECTIVE_KEYS = ('objective',)
MARGIN_KEYS = ('worst_lmi_margin', 'max_violation', 'vertex_violation', 'slack_rel')


def strip_timings(value, parent=None):
    """
    Return ``value`` without timing keys (``*_s``, ``*_ms``, ``timings``, ``workers``).

    The solver's path (:data:`SOLVER_PATH_KEYS`) goes too, inside a ``solver`` object.
    """
    if isinstance(value, dict):
        timing = ('timings', 'workers')
        return {key: strip_timings(item, key) for key, item in value.items()
                if not (key.endswith('_s') or key.endswith('_ms') or key in timing
                        or (parent == 'solver' and key in SOLVER_PATH_KEYS))}
    if isinstance(value, list):
        return [strip_timings(item, parent) for item in value]
    return value


def tolerance(key, scale, factor=1.0):
    """Return the largest difference that passes for a real number of ``key`` (x ``factor``)."""
    if key in OBJECTIVE_KEYS:
        return factor * OBJECTIVE_RTOL * scale
    if key in MARGIN_KEYS:
        return factor * (MARGIN_ATOL + SOLUTION_RTOL * scale)
    return factor * SOLUTION_RTOL * scale


def _is_real(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _magnitude(value):
    """Return the largest absolute number in ``value`` (a number or nested lists)."""
    if isinstance(value, list):
        return max([_magnitude(item) for item in value] or [0.0])
    return abs(value) if _is_real(value) and np.isfinite(value) else 0.0


def compare(old, new, path='', out=None, added=None, key=None, scale=None, factor=1.0):
    """
    Return ``(differences, worst difference as a fraction of its tolerance, keys added)``.

    A key only in ``new`` is an extension (the outputs may grow, never lose or rename a
    key): it is listed in ``added``, not counted as a difference. Integers, strings and
    booleans must be equal; a real number within :func:`tolerance` of its key, on the scale
    of the largest entry of the list it stands in (``scale``), or its own; ``factor``
    multiplies every tolerance (a test tightens them to show the check can fail).
    """
    out = [] if out is None else out
    added = [] if added is None else added
    worst = 0.0
    if isinstance(old, dict) and isinstance(new, dict):
        for name in sorted(set(old) | set(new)):
            if name not in new:
                out.append('%s.%s: missing' % (path, name))
                continue
            if name not in old:
                added.append('%s.%s' % (path, name))
                continue
            worst = max(worst, compare(old[name], new[name], '%s.%s' % (path, name), out,
                                       added, name, factor=factor)[1])
    elif isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            out.append('%s: length %d != %d' % (path, len(old), len(new)))
        else:
            scale = _magnitude(old) if scale is None else scale
            for index, (a, b) in enumerate(zip(old, new)):
                worst = max(worst, compare(a, b, '%s[%d]' % (path, index), out, added, key,
                                           scale, factor)[1])
    elif _is_real(old) and _is_real(new) and (isinstance(old, float) or
                                              isinstance(new, float)):
        if old != new:
            allowed = tolerance(key, abs(old) if scale is None else scale, factor)
            if not (np.isfinite(old) and np.isfinite(new)):
                out.append('%s: %r != %r' % (path, old, new))
            elif allowed == 0 or abs(old - new) > allowed:
                out.append('%s: %r != %r (tolerance %.2g)' % (path, old, new, allowed))
            else:
                worst = abs(old - new) / allowed
    elif old != new:
        out.append('%s: %r != %r' % (path, old, new))
    return out, worst, added


def run_design(name):
    """Return the ``design --json`` object of case ``name`` (and the exit status)."""
    data, options = DESIGN_CASES[name]
    completed = subprocess.run([sys.executable, os.path.join(BIN, 'design'),
                                os.path.join(DATA, data), '--json'] + options,
                               capture_output=True, text=True, check=False, env=ENV)
    return {'exit_status': completed.returncode, 'result': json.loads(completed.stdout)}


def run_reproduce(mode, tmp):
    """Return the ``reproduce --json`` object of ``mode`` (50 trials, seed 0)."""
    path = os.path.join(tmp, 'reproduce_%s.json' % mode)
    subprocess.run([sys.executable, os.path.join(BIN, 'reproduce'), '--mode', mode, '--json',
                    path] + REPRODUCE_ARGS, check=True, capture_output=True, env=ENV)
    with open(path) as handle:
        return json.load(handle)


def cases(only, names=None):
    """
    Yield ``(file name, function returning the output)`` of the selected cases.

    ``names``: the file names (without ``.json``) to keep; ``None``: all of ``only``.
    """
    for file_name, produce in _all_cases(only):
        if names is None or file_name[:-len('.json')] in names:
            yield file_name, produce


def _all_cases(only):
    """Yield every case of ``only`` (``None``: design and reproduce)."""
    tmp = os.path.join(ROOT, 'out', 'golden_tmp')
    os.makedirs(tmp, exist_ok=True)
    if only in (None, 'design'):
        for name in DESIGN_CASES:
            yield 'design_%s.json' % name, lambda name=name: run_design(name)
    if only in (None, 'reproduce'):
        for mode in REPRODUCE_MODES:
            yield 'reproduce_%s.json' % mode, lambda mode=mode: run_reproduce(mode, tmp)


def main(argv=None):
    """Write or check the golden outputs; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument('--write', action='store_true')
    action.add_argument('--check', action='store_true')
    action.add_argument('--make-data', action='store_true')
    parser.add_argument('--only', choices=('design', 'reproduce'))
    parser.add_argument('--case', action='append', dest='names', metavar='NAME',
                        help='only this case (a golden file name without .json); repeatable')
    parser.add_argument('--exact', action='store_true',
                        help='fail on any difference of the answer (timings and the '
                        'solver path aside), even within the tolerances')
    args = parser.parse_args(argv)
    if args.make_data:
        make_data()
        return 0
    selected = list(cases(args.only, args.names))
    if args.names and len(selected) != len(set(args.names)):
        parser.error('--case: expected golden names such as design_grid_dc_scenario but '
                     'found %s' % ', '.join(args.names))
    failed = 0
    print('| case | outcome | worst difference / tolerance | seconds |')
    print('|---|---|---|---|')
    for file_name, produce in selected:
        started = time.perf_counter()
        output = produce()
        seconds = time.perf_counter() - started
        path = os.path.join(GOLDEN, file_name)
        if args.write:
            with open(path, 'w') as handle:
                json.dump(output, handle, indent=1, sort_keys=True)
                handle.write('\n')
            print('| %s | written | - | %.1f |' % (file_name, seconds), flush=True)
            continue
        with open(path) as handle:
            golden = json.load(handle)
        problems, worst, added = compare(strip_timings(golden), strip_timings(output))
        identical = not problems and strip_timings(golden) == strip_timings(output)
        if problems or (args.exact and not identical):
            failed += 1
        outcome = ('identical' if identical else
                   'within tolerances' if not problems else
                   'DIFFERS: ' + '; '.join(problems[:3]))
        if added:
            outcome += ' (new keys: %s)' % ', '.join(sorted({key.split('.')[-1].split('[')[0]
                                                            for key in added}))
        print('| %s | %s | %.3g | %.1f |' % (file_name, outcome, worst, seconds), flush=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
