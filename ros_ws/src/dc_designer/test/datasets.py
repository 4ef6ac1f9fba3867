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


# The singular values of 500 finite-difference Jacobians of a MuJoCo inverted pendulum
# (4 states, 1 input: [A B] has 20 entries): five of signal, three of noise.
PENDULUM_SIGNAL = (6.9e-2, 8.4e-3, 1.1e-3, 1.0e-3, 6.0e-5)
PENDULUM_NOISE = (2.4e-7, 1.7e-7, 6.2e-8)


def noisy_jacobian_cloud(n_points, seed=11, nominal=None):
    """
    Return ``n_points`` models ``[A B]`` (4 states, 1 input) with the pendulum's spectrum.

    Around ``nominal`` (20 entries; default entries of order 1, as a discretised plant's),
    Gaussian coordinates along 8 orthonormal directions of the 20-dimensional space, scaled
    so that 500 points have singular values near :data:`PENDULUM_SIGNAL` (5 directions)
    and :data:`PENDULUM_NOISE` (3), rows flattened as ``[vec(A) vec(B)]``.
    """
    rng = np.random.default_rng(seed)
    default = np.concatenate([(np.eye(4) + 0.01 * rng.normal(size=(4, 4))).ravel(),
                              0.1 * rng.normal(size=4)])
    nominal = default if nominal is None else np.asarray(nominal, dtype=float)
    frame = np.linalg.qr(rng.normal(size=(20, 8)))[0]
    spread = np.array(PENDULUM_SIGNAL + PENDULUM_NOISE) / np.sqrt(500)
    return nominal + (rng.normal(size=(n_points, 8)) * spread) @ frame.T
