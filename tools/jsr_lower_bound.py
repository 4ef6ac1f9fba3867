"""
A lower bound on the joint spectral radius of a gain's closed-loop Jacobians.

For the paper example: 4 closed loops of 500 steps from ``x0 = 0`` under ``--gain`` (seed 1,
the model's ``W`` and ``V``), the Jacobians ``A_i + B_i K`` at their 2000 points, the
vertices of their hull, and ``max rho(P)^(1/k)`` over every product ``P`` of ``k <= 3`` of
those vertices: a lower bound on the joint spectral radius of the inclusion. Above 1, no
Lyapunov function of any kind proves the inclusion stable under arbitrary switching. Also
over the half of the points with the smallest closed-loop spectral radius.

Usage: ``python tools/jsr_lower_bound.py [--gain -0.1026,-1.7815]``
"""

import argparse
import itertools

from dc_designer.core.certificate import spectral_radii
from dc_designer.core.design import hull_of_models
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np


def jsr_lower_bound(A, B, K, longest=3):
    """Return ``(bound, vertices)`` over the hull vertices of the models ``A, B``."""
    vertices = hull_of_models(A, B)
    closed = (A + B @ K)[vertices]
    best = 0.0
    for length in range(1, longest + 1):
        for combination in itertools.product(range(len(closed)), repeat=length):
            product = np.eye(A.shape[1])
            for index in combination:
                product = closed[index] @ product
            radius = np.max(np.abs(np.linalg.eigvals(product)))
            best = max(best, radius ** (1.0 / length))
    return float(best), len(vertices)


def main():
    """Print the bound over all the points and over the better half."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--gain', default='-0.1026,-1.7815')
    args = parser.parse_args()
    K = np.array([[float(text) for text in args.gain.split(',')]])
    model = make_model('paper_example')
    run = simulate_closed_loop(model, K, 500, np.random.default_rng(1), x0=np.zeros(2),
                               trials=4, bound=100.0)
    X, U = run.X[:, :-1].reshape(-1, 2), run.U.reshape(-1, 1)
    finite = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(U), axis=1)
    A, B = model.jacobians(X[finite], U[finite])
    better = np.argsort(spectral_radii(K, A, B), kind='stable')[:len(A) // 2]
    for label, (A_set, B_set) in (('all %d points' % len(A), (A, B)),
                                  ('better half', (A[better], B[better]))):
        bound, vertices = jsr_lower_bound(A_set, B_set, K)
        print('K = %s, %s: %d hull vertices, joint spectral radius >= %.3f'
              % (K.tolist(), label, vertices, bound))


if __name__ == '__main__':
    main()
