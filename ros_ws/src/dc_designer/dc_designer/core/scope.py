"""
A Lyapunov matrix for a fixed gain on as much of the data as it can cover.

For a fixed gain ``K`` the quadratic-stability condition is an LMI in ``Sigma`` alone
(:class:`~dc_designer.core.sdp.spec.FixedGainProblem`). :func:`certify_gain_scope` ranks the
points by the spectral radius of ``A_i + B_i K`` and finds by bisection
(:func:`largest_feasible_prefix`) the longest prefix whose hull admits one ``Sigma``, from
the shortest prefix worth reporting (``config.coverage_min`` of the points): any single
point with a Schur closed loop admits a Lyapunov matrix, so a search from one point would
succeed for almost any gain (``K = [0, 3]`` on the paper example, which diverges in every
closed loop, has one on its closed-loop Jacobians: ``test/test_claims.py``). The ``Sigma``
found is what the gain is then judged with at every point
(:func:`dc_designer.core.design.judged_on_points`): a certificate only if that is all of
them. The soft and fixedpoint relaxations use it; trim
and scenario use the same bisection over their own orderings.
"""

from dataclasses import dataclass

from dc_designer.core.certificate import (Certificate, certify, DEFAULT_DECREASE_MARGIN,
                                          spectral_radii)
from dc_designer.core.design import (GENERATION_MAX_ROUNDS, hull_selection_of_models,
                                     worst_failing)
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
        Those of them whose models are the vertices of the prefix's hull (where the
        selection is not complete, ``hull.select_hull``: the models the last solve
        constrained, :func:`lyapunov_on_hull`).
    Sigma : ndarray
        The Lyapunov matrix.
    certificate : Certificate
        The independent certificate of ``(K, Sigma)`` on those vertices (on every point of
        the prefix when the hull was not enumerated).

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


def fixed_gain_lyapunov(K, A, B, weights, cert_tol, backend='clarabel',
                        margin=DEFAULT_DECREASE_MARGIN):
    """
    Find the covariance bound of a fixed gain on vertices ``A, B``, if one exists.

    Minimise ``tr((Q + K'RK) Sigma)`` s.t. ``Sigma >= A_cl Sigma A_cl' + B V B' + W`` at
    every vertex (an LMI in ``Sigma`` alone, solved with ``backend``). Returns ``(Sigma,
    certificate)`` when the solve is optimal and the independent certificate (tolerance
    ``cert_tol``, decrease ``margin``) holds, else ``None``.
    """
    Q, R, V, W = weights
    solution = solve_fixed_gain(FixedGainProblem(K=K, A=A, B=B, V=V, W=W, Q=Q, R=R),
                                backend=backend)
    if solution.status != 'optimal':
        return None
    certificate = certify(K, solution.Sigma, A, B, V, W, rel_tol=cert_tol, margin=margin)
    return (solution.Sigma, certificate) if certificate.certified else None


def lyapunov_on_hull(K, A, B, weights, config):
    """
    Find a Lyapunov matrix of ``K`` on the hull of the models ``A, B``; or ``None``.

    On the hull's vertices when they are enumerated; otherwise by constraint generation as
    in :func:`dc_designer.core.design.design_on_models`, from the support points: the models
    at which ``(K, Sigma)`` fails worst are added until it passes at every model.

    Returns
    -------
    (vertices, found) : (ndarray of int, tuple or None)
        The models the last solve constrained, and ``(Sigma, certificate)`` or ``None``.

    """
    vertices, exact = hull_selection_of_models(A, B)
    for _ in range(GENERATION_MAX_ROUNDS):
        found = fixed_gain_lyapunov(K, A[vertices], B[vertices], weights, config.cert_tol,
                                    backend=config.backend, margin=config.cert_margin)
        if found is None or exact:
            return vertices, found
        certificate = certify(K, found[0], A, B, weights[2], weights[3],
                              rel_tol=config.cert_tol, margin=config.cert_margin)
        if certificate.certified:
            return vertices, (found[0], certificate)
        failing, worst = worst_failing(certificate, vertices)
        if not failing.size:
            return vertices, None
        vertices = np.union1d(vertices, worst)
    return vertices, None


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


def shortest_reported_prefix(n_points, coverage_min):
    """Return the fewest points a reported coverage has: ``ceil(coverage_min * N)``, >= 1."""
    return max(1, int(np.ceil(coverage_min * n_points - 1e-9)))


def certify_gain_scope(K, A_all, B_all, weights, config):
    """
    Find a Lyapunov matrix of a fixed gain over the largest prefix of points it stabilises best.

    Rank the points by the spectral radius of ``A_i + B_i K`` (ascending; only those below
    1 are eligible) and find by bisection the longest prefix, of at least
    :func:`shortest_reported_prefix` points, whose hull's vertices admit a common Lyapunov
    matrix (nested prefixes: monotone).

    Returns
    -------
    GainScope or None
        ``None`` when no prefix that long admits one.

    """
    radii = spectral_radii(K, A_all, B_all)
    order = np.argsort(radii, kind='stable')
    eligible = int(np.sum(radii < 1.0))
    shortest = shortest_reported_prefix(len(radii), config.coverage_min)
    if eligible < shortest:
        return None

    def attempt(count):
        points = order[:count]
        local, found = lyapunov_on_hull(K, A_all[points], B_all[points], weights, config)
        vertices = points[local]
        if found is None:
            return _Attempt(False, None)
        return _Attempt(True, GainScope(points=points, vertices=vertices, Sigma=found[0],
                                        certificate=found[1]))

    count, best = largest_feasible_prefix(attempt, shortest, eligible)
    return None if count is None else best.scope
