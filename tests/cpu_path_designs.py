"""
The core designs of the goldens' data sets, as one JSON object: what ``test_cpu_paths`` compares.

Usage::

    python tests/cpu_path_designs.py [--direct-solve-method qdldl|faer]

Every formulation on the committed data of ``tests/golden/data`` (the paper example's feasible
cloud and its infeasible grid with the ``soft`` relaxation, a closed loop, a linear plant) and
on the design-core tests' small region, on
both SDP backends, with the project's solver settings (Clarabel's linear algebra as chosen).
Each design gives its status, whether it has a gain, and its ``K``, ``Sigma`` and objective.
The CPU path is whatever the environment selects: numpy's dispatch
(``NPY_DISABLE_CPU_FEATURES``), OpenBLAS's kernels (``OPENBLAS_CORETYPE``, used by numpy,
SciPy and through SciPy's LAPACK by Clarabel), reported under ``cpu``.
"""

import argparse
import ctypes
import glob
import json
import os
import sys

from dc_designer.core.config import DesignConfig
from dc_designer.core.full_design import design_from_data
from dc_plant.model.models import make_model
import numpy as np
import scipy

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, 'golden', 'data')
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'ros_ws', 'src', 'dc_designer', 'test'))
from datasets import small_region_data  # noqa: E402, I100 - from the path set above
BACKENDS = ('clarabel', 'cvxpy')
LINEAR = {'A': [0.9, 0.2, 0.0, 1.05], 'B': [0.0, 0.5]}
# name -> (data file, model, DesignConfig fields): the goldens' strict and soft cases, and
# the design-core tests' small region (None: small_region_data), where the reference
# backend's robust solve stalls between 1e-9 and 3e-9 (docs/numerics.md section 5).
CASES = {
    'small_region_robust': (None, 'paper_example', {'formulation': 'robust'}),
    'small_region_dc_gamma_zero': (None, 'paper_example', {'formulation': 'dc', 'gamma': 0.0}),
    'feasible_lqr': ('paper_feasible.npz', 'paper_example', {'formulation': 'lqr'}),
    'feasible_robust': ('paper_feasible.npz', 'paper_example', {'formulation': 'robust'}),
    'feasible_dc': ('paper_feasible.npz', 'paper_example', {'formulation': 'dc'}),
    'feasible_dc_published': ('paper_feasible.npz', 'paper_example',
                              {'formulation': 'dc', 'variant': 'published'}),
    'grid_robust_strict': ('paper_grid.npz', 'paper_example', {'formulation': 'robust'}),
    'grid_dc_soft': ('paper_grid.npz', 'paper_example', {'formulation': 'dc',
                                                         'relax': 'soft'}),
    'closed_loop_dc_strict': ('paper_closed_loop.npz', 'paper_example',
                              {'formulation': 'dc'}),
    'linear_dc': ('linear.npz', 'linear', {'formulation': 'dc'}),
    'linear_robust': ('linear.npz', 'linear', {'formulation': 'robust'}),
}


def openblas_cores():
    """Return the OpenBLAS kernel set of numpy's and of SciPy's bundled libraries."""
    cores = {}
    for package, pattern in ((np, 'numpy.libs/libscipy_openblas64_*.so'),
                             (scipy, 'scipy.libs/libscipy_openblas-*.so')):
        site = os.path.dirname(os.path.dirname(package.__file__))
        for path in glob.glob(os.path.join(site, pattern)):
            library = ctypes.CDLL(path)
            for symbol in ('scipy_openblas_get_corename64_', 'scipy_openblas_get_corename',
                           'openblas_get_corename'):
                if hasattr(library, symbol):
                    function = getattr(library, symbol)
                    function.restype = ctypes.c_char_p
                    cores[package.__name__] = function().decode()
                    break
    return cores


def numpy_simd():
    """Return the SIMD groups numpy dispatches to at run time."""
    from numpy._core._multiarray_umath import __cpu_features__
    return sorted(name for name, found in __cpu_features__.items() if found)


def run_case(name, backend, solver_options):
    """Return the JSON summary of one design."""
    data_file, model_name, fields = CASES[name]
    if data_file is None:
        X, U = small_region_data()
    else:
        data = np.load(os.path.join(DATA, data_file))
        X, U = data['X'], data['U']
    model = make_model(model_name, **(LINEAR if model_name == 'linear' else {}))
    config = DesignConfig(backend=backend, solver_options=dict(solver_options), **fields)
    result = design_from_data(X, U, model, config)
    return {'status': result.status, 'has_gain': bool(result.has_gain),
            'K': None if result.K is None else np.asarray(result.K).tolist(),
            'Sigma': None if result.Sigma is None else np.asarray(result.Sigma).tolist(),
            'objective': result.objective}


def main(argv=None):
    """Print the designs as one JSON object; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--direct-solve-method', choices=('qdldl', 'faer'))
    args = parser.parse_args(argv)
    options = {} if args.direct_solve_method is None else {
        'direct_solve_method': args.direct_solve_method}
    designs = {'%s/%s' % (name, backend): run_case(name, backend, options)
               for name in CASES for backend in BACKENDS}
    json.dump({'cpu': {'openblas': openblas_cores(), 'numpy_simd': numpy_simd(),
                       'direct_solve_method': args.direct_solve_method or 'default'},
               'designs': designs}, sys.stdout)
    return 0


if __name__ == '__main__':
    sys.exit(main())
