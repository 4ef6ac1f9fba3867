r"""
Relaxations for data that admit no quadratically stabilising gain.

Every mode first tries the strict problem on the full hull and returns its gain unchanged
when it exists, so a relaxation never changes a design that did not need one. Otherwise:

``soft``
    One slack ``s_i >= 0`` per hull vertex, added as ``s_i I`` to the ``Sigma - W`` block of
    its LMI (with ``Sigma >= W``, which every strictly feasible ``Sigma`` meets), and the
    exact-penalty term ``rho * sum(s_i)`` in the objective, ``rho = SOFT_PENALTY * (tr Q +
    tr R)``: the slack has the units of a covariance, and one unit of it costs 100 times
    the scale of the LQR objective. (Measured on ten draws of the paper's grid, 200 closed
    loops each: penalty 1 gave robust gains stable in 73 % of the loops, 100 gave 89 %;
    1000 made Clarabel stop at reduced accuracy.) The soft solution's own ``Sigma`` then
    violates every vertex there, so the gain is certified afresh: for the fixed gain the
    Lyapunov condition is an LMI in ``Sigma`` alone, and :func:`certify_gain_scope` finds
    the longest prefix of the recorded points, ranked by closed-loop spectral radius, whose
    hull admits one ``Sigma``. The scope is the hull of those points.
``scenario``
    Sampling and discarding: the recorded points are the scenarios. Starting from the
    ``trim`` core, grow the set of kept points greedily (rank the others by their Lyapunov
    margin under the current solution, add the longest feasible prefix by bisection,
    repeat) until no point can be added; the rest are discarded. With ``k`` discarded points
    that the final gain violates, ``d`` decision variables and confidence ``1 - beta``, the
    probability that a new point drawn from the same distribution violates the gain's LMI
    is at most ``epsilon`` (Campi and Garatti, "A sampling-and-discarding approach to
    chance-constrained optimization: feasibility and optimality", J. Optim. Theory Appl.
    148(2), 2011, Theorem 2.1):
    ``binom(k + d - 1, k) * sum_{i < k + d} binom(N, i) eps^i (1 - eps)^(N - i) <= beta``.
    Discarded points that the final gain happens to satisfy do not count in ``k`` (adding
    a satisfied constraint back does not change the optimum). The bound presumes
    independent samples; closed-loop data are not, so it is reported as a bound under that
    assumption.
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
from types import SimpleNamespace

from dc_designer.certificate import certify, lyapunov_margins, spectral_radii
from dc_designer.moments import data_statistics
import numpy as np
from scipy.special import gammaln
from scipy.stats import binom

SOFT_PENALTY = 100.0
SCENARIO_BETA = 1e-6
SCENARIO_MAX_ROUNDS = 20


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
    scale = SOFT_PENALTY if config.soft_penalty is None else float(config.soft_penalty)
    penalty = scale * float(np.trace(Q) + np.trace(R))
    return design_from_vertices(A, B, stats, weights, config, started=started,
                                slack_penalty=penalty)


def fixed_gain_lyapunov(K, A, B, V, W, Q, R, cert_tol, backend='clarabel'):
    """
    Find the covariance bound of a fixed gain on vertices ``A, B``, if one exists.

    For fixed ``K`` the quadratic-stability condition is an LMI in ``Sigma`` alone,
    ``Sigma >= A_cl Sigma A_cl' + B V B' + W`` at every vertex; minimise the LQR cost bound
    ``tr((Q + K'RK) Sigma)`` over it. Returns ``Sigma`` when the solve is optimal and the
    independent certificate holds, else ``None``. ``backend``: ``'clarabel'`` assembles
    the problem directly (:func:`dc_designer.sdp_clarabel.solve_fixed_gain_lyapunov`, a
    few milliseconds), ``'cvxpy'`` states it in cvxpy (the reference; tests hold them to
    the same verdicts).
    """
    if backend == 'clarabel':
        from dc_designer.sdp_clarabel import solve_fixed_gain_lyapunov

        status, value = solve_fixed_gain_lyapunov(K, A, B, V, W, Q, R)
        if status != 'optimal':
            return None
        return value if certify(K, value, A, B, V, W, rel_tol=cert_tol).certified else None
    import cvxpy as cp

    n_x = A.shape[1]
    Sigma = cp.Variable((n_x, n_x), symmetric=True)
    constraints = [Sigma >> 0]
    for A_i, B_i in zip(A, B):
        A_cl = A_i + B_i @ K
        residual = Sigma - A_cl @ Sigma @ A_cl.T - B_i @ V @ B_i.T - W
        constraints.append(0.5 * (residual + residual.T) >> 0)
    problem = cp.Problem(cp.Minimize(cp.trace((Q + K.T @ R @ K) @ Sigma)), constraints)
    try:
        problem.solve(solver=cp.CLARABEL)
    except (cp.error.SolverError, ValueError, ArithmeticError):
        return None
    if problem.status != cp.OPTIMAL or Sigma.value is None:
        return None
    value = 0.5 * (Sigma.value + Sigma.value.T)
    return value if certify(K, value, A, B, V, W, rel_tol=cert_tol).certified else None


def certify_gain_scope(K, A_all, B_all, weights, config):
    """
    Certify a fixed gain over the largest prefix of points it stabilises best.

    Rank the recorded points by the spectral radius of ``A_i + B_i K`` (ascending; only
    those below 1 are eligible) and find by bisection the longest prefix whose hull's
    vertices admit a common Lyapunov matrix (:func:`fixed_gain_lyapunov`; nested prefixes:
    monotone). Returns ``(point_indices, vertex_indices, Sigma)`` or ``None``.
    """
    from dc_designer.design import hull_of_models

    Q, R, V, W = weights
    radii = spectral_radii(K, A_all, B_all)
    order = np.argsort(radii, kind='stable')
    eligible = int(np.sum(radii < 1.0))
    if eligible == 0:
        return None

    def attempt(count):
        points = order[:count]
        vertices = points[hull_of_models(A_all[points], B_all[points])]
        Sigma = fixed_gain_lyapunov(K, A_all[vertices], B_all[vertices], V, W, Q, R,
                                    config.cert_tol, backend=config.backend)
        return SimpleNamespace(has_gain=Sigma is not None, scope=(points, vertices, Sigma))

    count, best = _largest_feasible_prefix(attempt, 1, eligible)
    return None if count is None else best.scope


def _soft(A_all, B_all, X, U, stats, weights, config, started, indices):
    """
    Soft LMIs on the full hull for the gain; certify it on the points it can be.

    The soft solution's own ``Sigma`` satisfies no vertex when the hull is far from
    quadratically stabilisable (measured on the paper's grid: the slack is spread over
    every vertex), so the gain is certified afresh with :func:`certify_gain_scope`.
    """
    A, B = A_all[indices], B_all[indices]
    result = _soft_solve(A, B, stats, weights, config, started)
    result.vertex_indices = indices
    if result.status != 'optimal' or result.Sigma is None or result.extras.get('K_raw') is None:
        return result
    K = result.extras.pop('K_raw')
    V, W = weights[2], weights[3]
    margins = lyapunov_margins(K, result.Sigma, A, B, V, W)
    slacks = result.extras.pop('slacks_rel', np.zeros(len(indices)))
    result.max_violation = float(max(0.0, -np.min(margins))) \
        if np.min(margins) < -config.cert_tol else 0.0
    result.extras['violated_vertices'] = int(np.sum(margins < -config.cert_tol))
    result.extras['vertex_violation'] = [float(max(0.0, -m)) for m in margins]
    result.extras['slack_rel'] = [float(value) for value in slacks]
    scope = certify_gain_scope(K, A_all, B_all, weights, config)
    if scope is None:
        result.status = 'uncertified'
        result.reason = 'soft: the soft gain stabilises no set of recorded points ' \
            'quadratically'
        return _without_gain(result)
    points, vertices, Sigma = scope
    certificate = certify(K, Sigma, A_all[vertices], B_all[vertices], V, W,
                          rel_tol=config.cert_tol)
    n_points = A_all.shape[0]
    result.K = K
    result.Sigma = Sigma
    result.certified = certificate.certified
    result.full_hull_certified = bool(points.size == n_points)
    result.discarded = int(n_points - points.size)
    result.vertex_indices = vertices
    result.max_spectral_radius = certificate.max_spectral_radius
    result.worst_lmi_margin = certificate.worst_lmi_margin
    result.certified_scope = (
        'full hull (%d of %d vertices)' % (len(indices), len(indices))
        if result.full_hull_certified else
        'hull of %d of %d recorded points (soft: the soft gain certified with its own '
        'Lyapunov matrix; %d discarded; %d of %d soft-problem vertices violated by %.3g)'
        % (points.size, n_points, n_points - points.size,
           result.extras['violated_vertices'], len(indices), result.max_violation))
    result.extras['scope_point_count'] = int(points.size)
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


def _largest_feasible_prefix(attempt, low, high):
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


def _scenario(A_all, B_all, X, U, stats, weights, config, started, indices):
    """
    Grow a strictly feasible set of scenarios from the data's core; discard the rest.

    Start from the ``trim`` core (a strictly feasible set of the shallowest points). Each
    round ranks the points left out by their Lyapunov margin under the current solution
    (best first) and adds, by bisection, the longest prefix of that ranking for which the
    strict problem stays feasible; it stops when no point can be added. The points never
    added are the discarded scenarios.
    """
    V, W = weights[2], weights[3]
    n_points = A_all.shape[0]
    core = _trim(A_all, B_all, X, U, stats, weights, config, started, indices)
    if not core.has_gain:
        core.reason = 'scenario: no strictly feasible core (%s)' % core.reason
        return core
    order = np.argsort(_depth(X, U, stats), kind='stable')
    keep = np.zeros(n_points, dtype=bool)
    keep[order[:core.extras['kept_points']]] = True
    result = core
    rounds = 0
    while rounds < SCENARIO_MAX_ROUNDS and not keep.all():
        rounds += 1
        outside = np.flatnonzero(~keep)
        margins = lyapunov_margins(result.K, result.Sigma, A_all[outside], B_all[outside], V,
                                   W)
        ranking = outside[np.argsort(-margins, kind='stable')]

        def attempt(count):
            trial = keep.copy()
            trial[ranking[:count]] = True
            return _kept_design(A_all, B_all, X, U, trial, weights, config, started)[0]

        added, grown = _largest_feasible_prefix(attempt, 1, ranking.size)
        if added is None:
            break
        keep[ranking[:added]] = True
        result = grown
    discarded = np.flatnonzero(~keep)
    margins_discarded = lyapunov_margins(result.K, result.Sigma, A_all[discarded],
                                         B_all[discarded], V, W)
    violated = int(np.sum(margins_discarded < -config.cert_tol))
    n_decision = decision_variable_count(config.formulation, X.shape[1], U.shape[1])
    epsilon = campi_garatti_epsilon(n_points, violated, n_decision)
    result.discarded = int(discarded.size)
    result.max_violation = float(max(0.0, -np.min(margins_discarded))) \
        if violated else 0.0
    result.full_hull_certified = False
    result.certified_scope = (
        'hull of %d of %d recorded points (scenario: %d discarded, %d of them violated; '
        'violation probability <= %.3g at confidence 1-%.0e if the points are i.i.d.)'
        % (n_points - discarded.size, n_points, discarded.size, violated, epsilon,
           SCENARIO_BETA))
    result.extras.update({
        'rounds': rounds, 'discarded_violated': violated,
        'violation_bound': {'epsilon': epsilon, 'beta': SCENARIO_BETA, 'k': violated,
                            'd': n_decision, 'N': n_points,
                            'theorem': 'Campi and Garatti 2011, JOTA 148(2), Thm 2.1'},
        'discarded_point_indices': [int(i) for i in discarded]})
    return result


def _depth(X, U, stats):
    """Return the Mahalanobis depth ``z' Gamma_data^-1 z`` of each recorded point."""
    Z = np.hstack([X, U])
    return np.einsum('ij,jk,ik->i', Z, np.linalg.pinv(stats.Gamma), Z)


def _trim(A_all, B_all, X, U, stats, weights, config, started, indices):
    """Keep the shallowest points (Mahalanobis depth) that admit a strict gain."""
    depth = _depth(X, U, stats)
    order = np.argsort(depth, kind='stable')
    n_points = len(order)
    minimum = min(n_points, max(3, X.shape[1] + U.shape[1] + 1))

    def attempt(m):
        keep = np.zeros(n_points, dtype=bool)
        keep[order[:m]] = True
        return _kept_design(A_all, B_all, X, U, keep, weights, config, started, stats)[0]

    kept, result = _largest_feasible_prefix(attempt, minimum, n_points - 1)
    if kept is None:
        result.reason = 'trim: even the %d shallowest points admit no strict gain (%s)' \
            % (minimum, result.reason)
        return _without_gain(result)
    radius = float(np.sqrt(depth[order[kept - 1]]))
    result.discarded = n_points - kept
    result.full_hull_certified = False
    result.certified_scope = ('hull of the %d of %d points within Mahalanobis depth %.3g '
                              '(trim: %d discarded)' % (kept, n_points, radius,
                                                        n_points - kept))
    result.extras.update({'depth_radius': radius, 'kept_points': kept})
    return result
