r"""
Relaxations for data that admit no quadratically stabilising gain.

Every mode first tries the strict problem on the full hull and returns its gain unchanged
when it exists, so a relaxation never changes a design that did not need one. Otherwise:

``soft``
    One slack ``s_i >= 0`` per hull vertex, added as ``s_i I`` to the ``Sigma - W`` block of
    its LMI, with the exact-penalty term ``rho * sum(s_i)`` in the objective. The slack has
    the units of a covariance (those of ``W``); ``rho = SOFT_PENALTY * (tr Q + tr R)`` makes
    one unit of slack cost about ``SOFT_PENALTY`` times the LQR objective's scale, so the
    l1 penalty leaves most slacks at exactly zero (it is sparse) and spends slack only where a
    vertex cannot be met. The gain is certified over the vertices that pass both certificate
    checks, and its scope says how many of the hull's vertices that is.
``scenario``
    Sampling and discarding: the recorded points are the scenarios. Repeatedly solve the
    soft problem and discard the points whose LMI the soft solution violates most (at most
    ``SCENARIO_BATCH`` of ``N`` per round), re-hulling what remains, until the strict
    problem on the remaining hull is feasible. With ``k`` discarded points that the final
    gain violates, ``d`` decision variables and confidence ``1 - beta``, the probability
    that a new point drawn from the same distribution violates the gain's LMI is at most
    ``epsilon`` (Campi and Garatti, "A sampling-and-discarding approach to
    chance-constrained optimization: feasibility and optimality", J. Optim. Theory Appl.
    148(2), 2011, Theorem 2.1):
    ``binom(k + d - 1, k) * sum_{i < k + d} binom(N, i) eps^i (1 - eps)^(N - i) <= beta``.
    The bound presumes independent samples; closed-loop data are not, so it is reported
    as what it is, a bound under that assumption.
``trim``
    Trimming by data depth: keep the ``m`` points of smallest Mahalanobis depth
    ``z' Gamma_data^-1 z`` (``z = [x; u]``) and find by bisection the largest ``m`` for which
    the strict problem on their hull is feasible (nested sets: feasibility is monotone).
    The gain is strictly certified on the hull of the kept points.

In ``scenario`` the DC regulariser uses the moments of the kept points; in ``trim`` those of
all the data, so the design conforms to the distribution the current gain produced while it
is certified on the data's core.
"""

import math
import time

from dc_designer.certificate import lyapunov_margins, spectral_radii
from dc_designer.moments import data_statistics
import numpy as np
from scipy.special import gammaln
from scipy.stats import binom

SOFT_PENALTY = 1e3
SCENARIO_BATCH = 0.02
SCENARIO_BETA = 1e-6
SCENARIO_MAX_ROUNDS = 200


def decision_variable_count(formulation, n_x, n_u):
    """Return the number of scalar decision variables of the strict SDP."""
    count = n_x * (n_x + 1) // 2 + n_u * n_x + n_u * (n_u + 1) // 2
    if formulation == 'dc':
        n_z = n_x + n_u
        count += n_z * (n_z + 1) // 2 + n_u * (n_u + 1) // 2 + n_x * (n_x + 1) // 2
    return count


def campi_garatti_epsilon(n_samples, n_discarded, n_decision, beta=SCENARIO_BETA):
    """
    Return the violation-probability bound of sampling and discarding.

    The smallest ``eps`` with ``binom(k+d-1, k) * BinomCDF(k+d-1; N, eps) <= beta``
    (Campi and Garatti 2011, Theorem 2.1), found by bisection; 1 when no ``eps < 1`` works.
    """
    k, d, n = int(n_discarded), int(n_decision), int(n_samples)
    if k + d > n:
        return 1.0
    log_comb = gammaln(k + d) - gammaln(k + 1) - gammaln(d)

    def excess(eps):
        return log_comb + binom.logcdf(k + d - 1, n, eps) - math.log(beta)

    low, high = 0.0, 1.0
    if excess(1.0 - 1e-12) > 0:
        return 1.0
    for _ in range(100):
        middle = 0.5 * (low + high)
        if excess(middle) > 0:
            low = middle
        else:
            high = middle
    return high


def point_margins(K, Sigma, A, B, V, W):
    """Return per-model relative Lyapunov margins of ``(K, Sigma)`` (negative: violated)."""
    return lyapunov_margins(K, Sigma, A, B, V, W)


def _scope_text(n_scope, n_total, mode, detail):
    if n_scope == n_total:
        return 'full hull (%d of %d vertices)' % (n_scope, n_total)
    return 'hull of %d of %d vertices (%s: %s)' % (n_scope, n_total, mode, detail)


def design_relaxed(A_all, B_all, X, U, stats, weights, config, started):
    """
    Design with the relaxation ``config.relax`` from the candidate models of all points.

    Parameters
    ----------
    A_all, B_all : ndarray
        Jacobians at every recorded point, shapes ``(N, n_x, n_x)``, ``(N, n_x, n_u)``.
    X, U : ndarray
        The recorded points (for the data depth of ``trim`` and the kept moments).
    stats : DataStatistics
        Moments of all the data.
    weights : tuple
        ``(Q, R, V, W)`` of the design.
    config : DesignConfig
        With ``relax`` one of ``'soft'``, ``'scenario'``, ``'trim'``.
    started : float
        ``time.perf_counter()`` at the start of the design.

    Returns
    -------
    DesignResult

    """
    from dc_designer.design import design_from_vertices, hull_of_models

    indices = hull_of_models(A_all, B_all)
    strict = design_from_vertices(A_all[indices], B_all[indices], stats, weights, config,
                                  started=started)
    strict.vertex_indices = indices
    strict.extras['strict_status'] = strict.status
    if strict.has_gain or strict.status not in ('infeasible', 'inaccurate', 'uncertified'):
        return strict
    mode = {'soft': _soft, 'scenario': _scenario, 'trim': _trim}[config.relax]
    result = mode(A_all, B_all, X, U, stats, weights, config, started, indices)
    result.extras['strict_status'] = strict.status
    result.extras['strict_reason'] = strict.reason
    result.extras['stable_point_fraction'] = (
        float(np.mean(spectral_radii(result.K, A_all, B_all) < 1.0))
        if result.K is not None else None)
    result.timings['total_s'] = time.perf_counter() - started
    return result


def _soft_solve(A, B, stats, weights, config, started):
    """Solve the soft problem on vertices ``A, B``; return (result, slacks)."""
    from dc_designer.design import design_from_vertices

    Q, R = weights[0], weights[1]
    penalty = SOFT_PENALTY * float(np.trace(Q) + np.trace(R))
    return design_from_vertices(A, B, stats, weights, config, started=started,
                                slack_penalty=penalty)


def _soft(A_all, B_all, X, U, stats, weights, config, started, indices):
    """Soft LMIs on the full hull; certify over the vertices that pass."""
    A, B = A_all[indices], B_all[indices]
    result = _soft_solve(A, B, stats, weights, config, started)
    result.vertex_indices = indices
    if result.status != 'optimal' or result.Sigma is None or result.extras.get('K_raw') is None:
        return result
    K = result.extras.pop('K_raw')
    V, W = weights[2], weights[3]
    margins = lyapunov_margins(K, result.Sigma, A, B, V, W)
    radii = spectral_radii(K, A, B)
    passing = (margins >= -config.cert_tol) & (radii < 1.0)
    slacks = result.extras.get('slacks_rel', np.zeros(len(indices)))
    n_violated = int(np.sum(~passing))
    result.max_violation = float(max(0.0, -np.min(margins))) \
        if np.min(margins) < -config.cert_tol else 0.0
    result.extras['violated_vertices'] = n_violated
    result.extras['vertex_violation'] = [float(max(0.0, -m)) for m in margins]
    result.extras['slack_rel'] = [float(value) for value in slacks]
    result.extras['scope_point_indices'] = [int(i) for i in indices[passing]]
    if not np.any(passing):
        result.status = 'uncertified'
        result.reason = 'soft: no hull vertex passes the certificate'
        return _without_gain(result)
    result.K = K
    result.certified = True
    result.full_hull_certified = bool(np.all(passing))
    result.certified_scope = _scope_text(int(passing.sum()), len(indices), 'soft',
                                         '%d violated, max violation %.3g'
                                         % (n_violated, result.max_violation))
    result.max_spectral_radius = float(np.max(radii[passing]))
    result.worst_lmi_margin = float(np.min(margins[passing]))
    result.reason = None
    return result


def _without_gain(result):
    result.K = None
    result.certified = False
    result.full_hull_certified = False
    result.certified_scope = 'none'
    return result


def _kept_design(A_all, B_all, X, U, keep, weights, config, started, stats=None):
    """
    Strict design on the hull of the kept points.

    The DC regulariser uses ``stats`` when given, else the kept points' moments.
    """
    from dc_designer.design import design_from_vertices, hull_of_models

    kept = np.flatnonzero(keep)
    local = hull_of_models(A_all[kept], B_all[kept])
    if stats is None:
        stats = data_statistics(X[kept], U[kept], config.resolved_normalisation)
    result = design_from_vertices(A_all[kept[local]], B_all[kept[local]], stats, weights,
                                  config, started=started)
    result.vertex_indices = kept[local]
    return result, kept[local], stats


def _scenario(A_all, B_all, X, U, stats, weights, config, started, indices):
    """Discard sampled points until the strict problem on the rest is feasible."""
    from dc_designer.design import hull_of_models

    n_points = A_all.shape[0]
    V, W = weights[2], weights[3]
    keep = np.ones(n_points, dtype=bool)
    batch = max(1, int(math.ceil(SCENARIO_BATCH * n_points)))
    rounds = 0
    result = None
    while rounds < SCENARIO_MAX_ROUNDS and keep.sum() > 0:
        rounds += 1
        result, vertex_points, kept_stats = _kept_design(A_all, B_all, X, U, keep, weights,
                                                         config, started)
        if result.has_gain:
            break
        kept = np.flatnonzero(keep)
        local = hull_of_models(A_all[kept], B_all[kept])
        soft = _soft_solve(A_all[kept[local]], B_all[kept[local]], kept_stats, weights,
                           config, started)
        K_soft = soft.extras.get('K_raw')
        if soft.status != 'optimal' or K_soft is None:
            result.reason = 'scenario: soft problem failed in round %d: %s' % (
                rounds, soft.reason)
            return result
        margins = lyapunov_margins(K_soft, soft.Sigma, A_all[kept], B_all[kept], V, W)
        order = np.argsort(margins)
        worst = [i for i in order[:batch] if margins[i] < -config.cert_tol]
        if not worst:
            # The soft solution meets every kept point within tolerance, yet the strict
            # problem failed: discard the vertex with the largest slack instead.
            slacks = soft.extras.get('slacks_rel', np.zeros(len(local)))
            worst = [int(local[int(np.argmax(slacks))])]
        keep[kept[worst]] = False
    if result is None or not result.has_gain:
        result = result or _kept_design(A_all, B_all, X, U, keep, weights, config,
                                        started)[0]
        result.reason = 'scenario: no feasible subset after %d rounds (%s)' % (
            rounds, result.reason)
        return _without_gain(result)
    discarded = np.flatnonzero(~keep)
    margins_discarded = lyapunov_margins(result.K, result.Sigma, A_all[discarded],
                                         B_all[discarded], V, W)
    violated = int(np.sum(margins_discarded < -config.cert_tol))
    n_decision = decision_variable_count(config.formulation, X.shape[1], U.shape[1])
    epsilon = campi_garatti_epsilon(n_points, violated, n_decision)
    result.discarded = int(discarded.size)
    result.max_violation = float(max(0.0, -np.min(margins_discarded))) if discarded.size \
        else 0.0
    result.full_hull_certified = discarded.size == 0
    result.certified_scope = (
        'hull of %d of %d recorded points (scenario: %d discarded in %d rounds; violation '
        'probability <= %.3g at confidence 1-%.0e)'
        % (n_points - discarded.size, n_points, discarded.size, rounds, epsilon,
           SCENARIO_BETA))
    result.extras.update({
        'rounds': rounds, 'discarded_violated': violated,
        'violation_bound': {'epsilon': epsilon, 'beta': SCENARIO_BETA, 'k': violated,
                            'd': n_decision, 'N': n_points,
                            'theorem': 'Campi and Garatti 2011, JOTA 148(2), Thm 2.1'},
        'discarded_point_indices': [int(i) for i in discarded]})
    return result


def _trim(A_all, B_all, X, U, stats, weights, config, started, indices):
    """Keep the shallowest points (Mahalanobis depth) that admit a strict gain."""
    Z = np.hstack([X, U])
    depth = np.einsum('ij,jk,ik->i', Z, np.linalg.pinv(stats.Gamma), Z)
    order = np.argsort(depth, kind='stable')
    n_points = len(order)
    minimum = min(n_points, max(3, X.shape[1] + U.shape[1] + 1))
    best = None

    def attempt(m):
        keep = np.zeros(n_points, dtype=bool)
        keep[order[:m]] = True
        return _kept_design(A_all, B_all, X, U, keep, weights, config, started, stats)[0]

    low, high = minimum, n_points - 1
    candidate = attempt(low)
    if candidate.has_gain:
        best = (low, candidate)
        while low < high:
            middle = (low + high + 1) // 2
            candidate = attempt(middle)
            if candidate.has_gain:
                best, low = (middle, candidate), middle
            else:
                high = middle - 1
    if best is None:
        candidate.reason = 'trim: even the %d shallowest points admit no strict gain (%s)' \
            % (minimum, candidate.reason)
        return _without_gain(candidate)
    kept, result = best
    radius = float(np.sqrt(depth[order[kept - 1]]))
    result.discarded = n_points - kept
    result.full_hull_certified = False
    result.certified_scope = ('hull of the %d of %d points within Mahalanobis depth %.3g '
                              '(trim: %d discarded)' % (kept, n_points, radius,
                                                        n_points - kept))
    result.extras.update({'depth_radius': radius, 'kept_points': kept})
    return result
