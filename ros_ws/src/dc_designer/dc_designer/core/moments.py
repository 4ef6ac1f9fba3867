r"""
Second-moment statistics of recorded state-input data (paper eq. "Gamma data def").

With ``z_k = [x_k; u_k]`` and ``N`` recorded pairs,

.. math::

    \Gamma_{data} = \frac{1}{N + 1} \sum_{k=1}^{N} z_k z_k^\top
    = \begin{bmatrix} \Sigma_{data} & H_{data} \\ H_{data}^\top & M_{data} \end{bmatrix},

uncentred, as the paper models the state-input distribution as zero mean. The authors'
code divides by ``N`` instead (``docs/numerics.md``, their departures): ``normalisation='n'``.
"""

from dataclasses import dataclass

from dc_common.validation import DimensionError
import numpy as np

NORMALISATIONS = ('n_plus_1', 'n')


@dataclass(frozen=True)
class DataStatistics:
    """
    The data's state-input second moments.

    Attributes
    ----------
    Gamma : ndarray, shape (n_x + n_u, n_x + n_u)
        ``Gamma_data``.
    Sigma, H, M : ndarray
        Its blocks ``Sigma_data`` (n_x, n_x), ``H_data`` (n_x, n_u), ``M_data`` (n_u, n_u).
    n_samples : int
        ``N``.
    normalisation : str
        ``'n_plus_1'`` (paper) or ``'n'`` (authors' code).

    """

    Gamma: np.ndarray
    Sigma: np.ndarray
    H: np.ndarray
    M: np.ndarray
    n_samples: int
    normalisation: str


def check_data(X, U, min_samples=1):
    """
    Return ``X, U`` as finite float arrays of shapes ``(N, n_x)`` and ``(N, n_u)``.

    Raises
    ------
    DimensionError
        Not 2-D, or row counts differ.
    ValueError
        Non-finite values, or fewer than ``min_samples`` rows.

    """
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    if X.ndim != 2:
        raise DimensionError('X', 'expected shape (N, n_x) but found %s' % (X.shape,))
    if U.ndim != 2:
        raise DimensionError('U', 'expected shape (N, n_u) but found %s' % (U.shape,))
    if X.shape[0] != U.shape[0]:
        raise DimensionError('X and U', 'expected the same number of rows but found %d and %d'
                             % (X.shape[0], U.shape[0]))
    for name, array in (('X', X), ('U', U)):
        bad = ~np.all(np.isfinite(array), axis=1)
        if np.any(bad):
            raise ValueError('%s: expected finite values but row %d (of %d non-finite rows) '
                             'has NaN or Inf' % (name, int(np.argmax(bad)), int(bad.sum())))
    if X.shape[0] < min_samples:
        raise ValueError('X, U: expected at least %d samples but found %d'
                         % (min_samples, X.shape[0]))
    return X, U


def data_statistics(X, U, normalisation='n_plus_1'):
    """
    Compute ``Gamma_data`` and its blocks from recorded ``X (N, n_x)``, ``U (N, n_u)``.

    Parameters
    ----------
    X, U : array_like
        Recorded states and inputs, one row per sample.
    normalisation : {'n_plus_1', 'n'}
        Divide the sum of outer products by ``N + 1`` (paper) or ``N`` (authors' code).

    Returns
    -------
    DataStatistics

    """
    if normalisation not in NORMALISATIONS:
        raise ValueError('normalisation: expected one of %s but found %r'
                         % (NORMALISATIONS, normalisation))
    X, U = check_data(X, U)
    n_samples, n_x = X.shape
    Z = np.hstack([X, U])
    divisor = n_samples + 1 if normalisation == 'n_plus_1' else n_samples
    Gamma = Z.T @ Z / divisor
    Gamma = 0.5 * (Gamma + Gamma.T)
    return DataStatistics(Gamma=Gamma, Sigma=Gamma[:n_x, :n_x].copy(),
                          H=Gamma[:n_x, n_x:].copy(), M=Gamma[n_x:, n_x:].copy(),
                          n_samples=n_samples, normalisation=normalisation)


def design_covariance(Sigma, K, V):
    r"""
    Return the design state-input covariance (paper eq. "design covariance").

    .. math::

        \Gamma_{des} = \begin{bmatrix} \Sigma & \Sigma K^\top \\
                                        K \Sigma & K \Sigma K^\top + V \end{bmatrix}
    """
    top = np.hstack([Sigma, Sigma @ K.T])
    bottom = np.hstack([K @ Sigma, K @ Sigma @ K.T + V])
    Gamma = np.vstack([top, bottom])
    return 0.5 * (Gamma + Gamma.T)


def jeffreys_divergence(Gamma_data, Gamma_des):
    r"""
    Jeffreys divergence between ``N(0, Gamma_data)`` and ``N(0, Gamma_des)``.

    .. math::

        J = \tfrac12 \left[ \mathrm{tr}(\Gamma_d^{-1} \Gamma) + \mathrm{tr}(\Gamma^{-1}
            \Gamma_d) \right] - (n_x + n_u),

    the symmetrised Kullback-Leibler divergence; the paper's regulariser ``F`` equals
    ``2 J + 2 (n_x + n_u)``. Returns ``inf`` if either matrix is singular.
    """
    n = Gamma_data.shape[0]
    try:
        first = np.trace(np.linalg.solve(Gamma_data, Gamma_des))
        second = np.trace(np.linalg.solve(Gamma_des, Gamma_data))
    except np.linalg.LinAlgError:
        return float('inf')
    value = 0.5 * (first + second) - n
    return float(value) if np.isfinite(value) else float('inf')


def mahalanobis_depth(X, U, Gamma):
    """Return the depth ``z' Gamma^+ z`` of each point ``z = [x; u]`` (pseudo-inverse)."""
    Z = np.hstack([X, U])
    return np.einsum('ij,jk,ik->i', Z, np.linalg.pinv(Gamma), Z)
