"""
The certificate of a fixed gain on part of the data, and the prefix search it rests on.

For a fixed gain ``K`` the quadratic-stability condition is an LMI in ``Sigma`` alone
(:class:`~dc_designer.core.sdp.spec.FixedGainProblem`). :func:`certify_gain_scope` ranks the
recorded points by the spectral radius of ``A_i + B_i K`` and finds by bisection
(:func:`largest_feasible_prefix`) the longest prefix whose hull admits one ``Sigma``; the
gain is then certified, with its own Lyapunov matrix, on the hull of that prefix. The soft
and fixedpoint relaxations and the acceptance test's steps state their scopes this way; trim
and scenario use the same bisection over their own orderings.
"""

from dataclasses import dataclass

from dc_designer.core.certificate import Certificate, certify, spectral_radii
from dc_designer.core.design import hull_of_models
from dc_designer.core.sdp import solve_fixed_gain
from dc_designer.core.sdp.spec import FixedGainProblem
import numpy as np


@dataclass(frozen=True)
class GainScope:
    """
    A fixed gain certified on the hull of a prefix of the recorded points.

    Attributes
    ----------
    points : ndarray of int
        The points of the prefix (indices into the recorded points).
    vertices : ndarray of int
        Those of them whose models are the vertices of the prefix's hull.
    Sigma : ndarray
        The Lyapunov matrix.
    certificate : Certificate
        The independent certificate of ``(K, Sigma)`` on those vertices.

    """

    points: np.ndarray
    vertices: np.ndarray
    Sigma: np.ndarray
    certificate: Certificate


@dataclass(frozen=True)
class _Attempt:
    """One prefix tried by :func:`certify_gain_scope`."""

    has_gain: bool
    scope: object


def fixed_gain_lyapunov(K, A, B, weights, cert_tol, backend='clarabel'):
    """
    Find the covariance bound of a fixed gain on vertices ``A, B``, if one exists.

    Minimise ``tr((Q + K'RK) Sigma)`` s.t. ``Sigma >= A_cl Sigma A_cl' + B V B' + W`` at
    every vertex (an LMI in ``Sigma`` alone, solved with ``backend``). Returns ``(Sigma,
    certificate)`` when the solve is optimal and the independent certificate holds, else
    ``None``.
    """
    Q, R, V, W = weights
    solution = solve_fixed_gain(FixedGainProblem(K=K, A=A, B=B, V=V, W=W, Q=Q, R=R),
                                backend=backend)
    if solution.status != 'optimal':
        return None
    certificate = certify(K, solution.Sigma, A, B, V, W, rel_tol=cert_tol)
    return (solution.Sigma, certificate) if certificate.certified else None


def largest_feasible_prefix(attempt, low, high):
    """
    Bisect for the largest ``m`` in ``[low, high]`` with ``attempt(m).has_gain``.

    ``attempt`` must be monotone (nested sets: a prefix of a feasible prefix is feasible).
    Returns ``(m, result)`` or ``(None, result of attempt(low))``.
    """
    first = attempt(low)
    if not first.has_gain:
        return None, first
    best = (low, first)
    while low < high:
        middle = (low + high + 1) // 2
        candidate = attempt(middle)
        if candidate.has_gain:
            best, low = (middle, candidate), middle
        else:
            high = middle - 1
    return best


def certify_gain_scope(K, A_all, B_all, weights, config):
    """
    Certify a fixed gain over the largest prefix of points it stabilises best.

    Rank the recorded points by the spectral radius of ``A_i + B_i K`` (ascending; only
    those below 1 are eligible) and find by bisection the longest prefix whose hull's
    vertices admit a common Lyapunov matrix (nested prefixes: monotone).

    Returns
    -------
    GainScope or None
        ``None`` when no prefix (not even one point) can be certified.

    """
    radii = spectral_radii(K, A_all, B_all)
    order = np.argsort(radii, kind='stable')
    eligible = int(np.sum(radii < 1.0))
    if eligible == 0:
        return None

    def attempt(count):
        points = order[:count]
        vertices = points[hull_of_models(A_all[points], B_all[points])]
        found = fixed_gain_lyapunov(K, A_all[vertices], B_all[vertices], weights,
                                    config.cert_tol, backend=config.backend)
        if found is None:
            return _Attempt(False, None)
        return _Attempt(True, GainScope(points=points, vertices=vertices, Sigma=found[0],
                                        certificate=found[1]))

    count, best = largest_feasible_prefix(attempt, 1, eligible)
    return None if count is None else best.scope
