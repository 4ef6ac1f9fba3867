"""
How far the SDP solves stop from the accuracy they must reach: the margin behind `optimal`.

Usage::

    python tools/solver_margin.py [--random 40] [--json out/solver_margin.json]

Runs after ``make build`` (it imports the installed packages). For each problem of a fixed,
seeded set (the paper example's designs on the data sets the tests and goldens use, and the
random family of ``test_sdp_backends``) and each solver path (the cvxpy reference, the
direct backend's ``reduced`` and ``literal`` statements, each with Clarabel's ``qdldl`` and
``faer`` linear algebra), it solves once at the project's settings
(``spec.DEFAULT_SOLVER_OPTIONS``) and records Clarabel's own final residuals: the
*achieved accuracy* is the largest of the primal residual, the dual residual and the
relative duality gap. It prints, per path, how many solves ended ``Solved`` (the target,
``tol_*``), how many stalled short of it (``AlmostSolved``: the requirement,
``reduced_tol_*``, met) and any other ending, the worst achieved accuracy and the worst
margin ``requirement / achieved``. A path whose worst margin falls toward 1 has solves
whose status a change of CPU can flip (``docs/numerics.md`` §5).
"""

import argparse
import json
import os
import platform
import sys
import time

import clarabel
from dc_designer.core.design import hull_of_models, model_vertices
from dc_designer.core.moments import data_statistics
from dc_designer.core.sdp import solve_spec
from dc_designer.core.sdp.spec import DEFAULT_SOLVER_OPTIONS, REQUIRED_ACCURACY, SdpSpec
from dc_plant.model.models import make_model
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'ros_ws', 'src', 'dc_designer', 'test'))
from datasets import concentrated_data, small_region_data  # noqa: E402, I100
from test_sdp_backends import _cases, random_spec  # noqa: E402

PATHS = (('cvxpy', 'cvxpy', None), ('reduced', 'clarabel', 'reduced'),
         ('literal', 'clarabel', 'literal'))
LINEAR_ALGEBRA = ('qdldl', 'faer')


class RecordingSolver:
    """``clarabel.DefaultSolver`` that keeps its last result (both backends construct one)."""

    results = []
    _solver_class = clarabel.DefaultSolver

    def __init__(self, *args):
        self._solver = self._solver_class(*args)

    def solve(self):
        """Solve and record the result."""
        result = self._solver.solve()
        RecordingSolver.results.append(result)
        return result


def cpu_model():
    """Return this machine's CPU model name (Linux), else its architecture."""
    try:
        with open('/proc/cpuinfo') as handle:
            for line in handle:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def achieved_accuracy(result):
    """Return the largest of Clarabel's final residuals and relative gap."""
    primal, dual = float(result.obj_val), float(result.obj_val_dual)
    gap = abs(primal - dual) / max(1.0, min(abs(primal), abs(dual)))
    return max(float(result.r_prim), float(result.r_dual), gap)


def paper_spec(X, U, formulation, gamma=0.0, z1_block='paper'):
    """Return the paper example's strict spec on the hull of the data's Jacobians."""
    model = make_model('paper_example')
    A, B = model_vertices(model, X, U, formulation)
    indices = hull_of_models(A, B)
    return SdpSpec(formulation=formulation, A=A[indices], B=B[indices], Q=model.Q,
                   R=model.R, V=model.V, W=model.W, gamma=gamma,
                   stats=data_statistics(X, U), z1_block=z1_block)


def problems(n_random):
    """Yield ``(name, spec)``: the paper's feasible designs, then the random family."""
    golden = np.load(os.path.join(ROOT, 'tests', 'golden', 'data', 'paper_feasible.npz'))
    data_sets = (('small_region', small_region_data()), ('concentrated', concentrated_data()),
                 ('golden_feasible', (golden['X'], golden['U'])))
    for data_name, (X, U) in data_sets:
        for formulation, gamma, z1_block in (('robust', 0.0, 'paper'), ('dc', 10.0, 'paper'),
                                             ('dc', 10.0, 'published')):
            yield ('%s %s gamma=%g %s' % (data_name, formulation, gamma, z1_block),
                   paper_spec(X, U, formulation, gamma, z1_block))
    cases = [case for case in _cases() if case['assembly'] == 'reduced']
    for case in cases[:n_random]:
        case = {key: value for key, value in case.items() if key != 'assembly'}
        yield 'random %(formulation)s seed %(seed)d' % case, random_spec(**case)


def main(argv=None):
    """Print the margin table; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--random', type=int, default=40,
                        help='how many problems of the random family (at most %d)'
                        % len([c for c in _cases() if c['assembly'] == 'reduced']))
    parser.add_argument('--json', help='write every solve to this file')
    args = parser.parse_args(argv)
    clarabel.DefaultSolver = RecordingSolver
    rows = []
    for name, spec in problems(args.random):
        for path, backend, assembly in PATHS:
            for method in LINEAR_ALGEBRA:
                RecordingSolver.results.clear()
                problem = spec if assembly is None else spec.__class__(
                    **{**spec.__dict__, 'assembly': assembly, 'scale_cost': assembly == 'reduced'})
                solution = solve_spec(problem, backend, {'direct_solve_method': method})
                first = RecordingSolver.results[0]
                rows.append({'problem': name, 'path': path, 'linear_algebra': method,
                             'status': solution.status, 'solver_status': str(first.status),
                             'iterations': int(first.iterations),
                             'achieved': achieved_accuracy(first)})
    summary = []
    for path, _, _ in PATHS:
        for method in LINEAR_ALGEBRA:
            mine = [row for row in rows if row['path'] == path and row['linear_algebra'] == method]
            met = [row for row in mine if row['solver_status'] in ('Solved', 'AlmostSolved')]
            worst = max(row['achieved'] for row in met) if met else float('nan')
            summary.append({'path': path, 'linear_algebra': method, 'solves': len(mine),
                            'solved': sum(r['solver_status'] == 'Solved' for r in mine),
                            'almost_solved': sum(r['solver_status'] == 'AlmostSolved'
                                                 for r in mine),
                            'other': len(mine) - len(met), 'worst_achieved': worst,
                            'worst_margin': REQUIRED_ACCURACY / worst})
    print('target %.0e, requirement %.0e (spec.DEFAULT_SOLVER_OPTIONS), %d problems'
          % (DEFAULT_SOLVER_OPTIONS['tol_feas'], REQUIRED_ACCURACY,
             len({row['problem'] for row in rows})))
    print('| path | linear algebra | solves | Solved | AlmostSolved | other | worst achieved '
          '| worst margin |')
    print('|---|---|---|---|---|---|---|---|')
    for item in summary:
        print('| %(path)s | %(linear_algebra)s | %(solves)d | %(solved)d | %(almost_solved)d '
              '| %(other)d | %(worst_achieved).2e | %(worst_margin).1f |' % item)
    for row in rows:
        if row['solver_status'] not in ('Solved', 'AlmostSolved'):
            print('not met: %(problem)s on %(path)s/%(linear_algebra)s: %(solver_status)s '
                  '(achieved %(achieved).2e)' % row)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'target': DEFAULT_SOLVER_OPTIONS['tol_feas'],
                       'requirement': REQUIRED_ACCURACY,
                       'problems': len({row['problem'] for row in rows}),
                       'machine': cpu_model(),
                       'date': time.strftime('%Y-%m-%d'), 'paths': summary, 'solves': rows},
                      handle, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
