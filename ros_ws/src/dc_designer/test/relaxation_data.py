"""Data sets of the relaxation tests (``test_relax``, ``test_fixedpoint``)."""

import numpy as np


def small_region_data(seed=9, scale=0.096, n=500):
    """Return data near the origin where the strict SDPs of the paper example are feasible."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * scale, rng.normal(size=(n, 1)) * scale


def paper_protocol_data(seed=0, n=500):
    """Return the paper's grid, for which the strict SDPs are infeasible."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * np.sqrt(0.5), rng.normal(size=(n, 1)) * np.sqrt(0.5)
