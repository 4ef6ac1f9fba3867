"""The data sets the design-core tests share (deterministic)."""

import numpy as np


def small_region_data(seed=9, scale=0.096, n=500):
    """Return data near the origin where the strict SDPs of the paper example are feasible."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * scale, rng.normal(size=(n, 1)) * scale


def paper_protocol_data(seed=0, n=500):
    """Return the paper's grid, for which the strict SDPs are infeasible."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 2)) * np.sqrt(0.5), rng.normal(size=(n, 1)) * np.sqrt(0.5)


def concentrated_data(seed=14, scale=0.096, n=500):
    """
    Return data drawn jointly as ``[x, u] ~ N(0, scale^2 I)``: the benchmark's data set.

    A strictly feasible DC problem with about 40 hull vertices whose DC weights
    ``gamma Gamma_data^-1`` are about 1e3 (what ``bench`` times).
    """
    Z = np.random.default_rng(seed).normal(0.0, scale, size=(n, 3))
    return Z[:, :2].copy(), Z[:, 2:].copy()
