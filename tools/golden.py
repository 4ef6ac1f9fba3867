"""
Golden outputs of the offline CLIs: write them once, then check a change against them.

Usage::

    python tools/golden.py --write [--only design|reproduce]   # record tests/golden/*.json
    python tools/golden.py --check [--only design|reproduce]   # compare, print a table

The cases run the *installed* executables (``ros_ws/install/dc_designer/lib/dc_designer/``:
``design --json`` on the committed data files of ``tests/golden/data`` and ``reproduce
--trials 50 --seed 0`` in every mode), so the same command measures the code before and
after a restructuring. Timings are dropped before the comparison (every key ending in
``_s`` or ``_ms``, the ``timings`` objects, ``workers``); everything else must be equal. The
check reports per case whether the outputs are identical to the last digit and otherwise
the largest relative difference of a number, and exits 1 when a case differs in anything
but numbers within ``--rtol`` (default 0: identical). Keys that only the new output has are
listed as extensions (outputs may grow; a key must never disappear or change its meaning).

The data files are made by ``--make-data`` (deterministic; they are committed).
"""

import argparse
import json
import os
import subprocess
import sys
import time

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


def strip_timings(value):
    """Return ``value`` without timing keys (``*_s``, ``*_ms``, ``timings``, ``workers``)."""
    if isinstance(value, dict):
        timing = ('timings', 'workers')
        return {key: strip_timings(item) for key, item in value.items()
                if not (key.endswith('_s') or key.endswith('_ms') or key in timing)}
    if isinstance(value, list):
        return [strip_timings(item) for item in value]
    return value


def compare(old, new, path='', out=None, added=None):
    """
    Return ``(differences, largest relative difference of a number, keys added)``.

    A key only in ``new`` is an extension (the outputs may grow, never lose or rename a
    key): it is listed in ``added``, not counted as a difference.
    """
    out = [] if out is None else out
    added = [] if added is None else added
    worst = 0.0
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            if key not in new:
                out.append('%s.%s: missing' % (path, key))
                continue
            if key not in old:
                added.append('%s.%s' % (path, key))
                continue
            worst = max(worst, compare(old[key], new[key], '%s.%s' % (path, key), out,
                                       added)[1])
    elif isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            out.append('%s: length %d != %d' % (path, len(old), len(new)))
        else:
            for index, (a, b) in enumerate(zip(old, new)):
                worst = max(worst, compare(a, b, '%s[%d]' % (path, index), out, added)[1])
    elif (isinstance(old, (int, float)) and isinstance(new, (int, float))
          and not isinstance(old, bool) and not isinstance(new, bool)):
        if old != new:
            worst = abs(old - new) / max(abs(old), abs(new), 1e-300)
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


def cases(only):
    """Yield ``(file name, function returning the output)`` of the selected cases."""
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
    parser.add_argument('--rtol', type=float, default=0.0,
                        help='largest relative difference of a number that passes')
    args = parser.parse_args(argv)
    if args.make_data:
        make_data()
        return 0
    failed = 0
    print('| case | outcome | largest relative difference | seconds |')
    print('|---|---|---|---|')
    for file_name, produce in cases(args.only):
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
        if problems or worst > args.rtol:
            failed += 1
        outcome = ('identical' if not problems and worst == 0 else
                   'numbers differ' if not problems else
                   'DIFFERS: ' + '; '.join(problems[:3]))
        if added:
            outcome += ' (new keys: %s)' % ', '.join(sorted({key.split('.')[-1].split('[')[0]
                                                            for key in added}))
        print('| %s | %s | %.3g | %.1f |' % (file_name, outcome, worst, seconds), flush=True)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
