"""
The ``scenario`` relaxation: sampling and discarding, with a violation-probability bound.

The recorded points are the scenarios. Starting from the ``trim`` core, grow the set of kept
points greedily (rank the others by their Lyapunov margin under the current solution, add
the longest feasible prefix by bisection, repeat) until no point can be added; the rest are
discarded. The DC regulariser uses the moments of *all* the data, fixed before any point is
discarded, so the objective does not depend on which points are kept.

With ``k`` discarded points that the final gain violates, ``d`` decision variables and
confidence ``1 - beta``, the probability that a new point drawn from the same distribution
violates the gain's LMI is at most ``epsilon`` (Campi and Garatti, "A sampling-and-discarding
approach to chance-constrained optimization: feasibility and optimality", J. Optim. Theory
Appl. 148(2), 2011, Theorem 2.1):
``binom(k + d - 1, k) * sum_{i < k + d} binom(N, i) eps^i (1 - eps)^(N - i) <= beta_k``.
The theorem holds for a ``k`` fixed in advance; here ``k`` is found after the fact (the
discarded points the final gain violates), so the bound is a union over every ``k`` in
``0..N``: each at ``beta_k = beta / (N + 1)``, so that the one reported holds with
confidence ``1 - beta`` whatever ``k`` turned out to be. Discarded points that the final
gain happens to satisfy do not count in ``k``. The bound presumes independent samples;
closed-loop data are not, so it is reported as a bound under that assumption.

The theorem also assumes an objective fixed before sampling. The robust objective is; the DC
one is not (its regulariser uses the moments of the ``N`` sampled points themselves), so for
``formulation: dc`` the bound is computed the same way but reported as not justified
(``violation_bound.justified`` false, with the reason). Either way the gain is judged at
every point's model (:func:`dc_designer.core.design.judged_on_points`): certified only if it
passes the certificate at all of them.
"""

from dataclasses import dataclass, replace
import math
from typing import Optional

from dc_designer.core.certificate import lyapunov_margins
from dc_designer.core.design import (design_on_points, inclusion_of, judged_on_points,
                                     relaxation_report)
from dc_designer.core.moments import mahalanobis_depth
from dc_designer.core.relaxations.trim import trim_core, TrimDetails
from dc_designer.core.scope import largest_feasible_prefix
import numpy as np
from scipy.special import gammaln
from scipy.stats import binom

NAME = 'scenario'
SCENARIO_BETA = 1e-6
SCENARIO_MAX_ROUNDS = 20
THEOREM = ('Campi and Garatti 2011, JOTA 148(2), Thm 2.1, union over k = 0..N '
           '(beta / (N + 1) each)')
# Whether the theorem's fixed objective holds, by formulation, and why.
JUSTIFICATION = {
    'robust': (True, 'the objective is fixed before sampling'),
    'dc': (False, 'not justified: the DC regulariser uses the moments of the N sampled points '
                  'themselves, so the objective is not fixed before sampling as the theorem '
                  'requires'),
}


def decision_variable_count(formulation, n_x, n_u):
    """Return the number of scalar decision variables of the strict SDP."""
    count = n_x * (n_x + 1) // 2 + n_u * n_x + n_u * (n_u + 1) // 2
    if formulation == 'dc':
        n_z = n_x + n_u
        count += n_z * (n_z + 1) // 2 + n_u * (n_u + 1) // 2 + n_x * (n_x + 1) // 2
    return count


def campi_garatti_epsilon(n_samples, n_discarded, n_decision, beta=SCENARIO_BETA):
    """
    Return the violation-probability bound of sampling and discarding for a fixed ``k``.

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


@dataclass(frozen=True)
class ScenarioDetails:
    """
    The scenario relaxation's record.

    Attributes
    ----------
    rounds : int
        Growing rounds run.
    discarded_violated : int
        Discarded points whose LMI the final gain violates (``k`` of the bound).
    epsilon, beta : float
        The bound and its confidence parameter.
    n_decision, n_points : int
        ``d`` and ``N`` of the bound.
    formulation : str
        ``'robust'`` or ``'dc'``: whether the theorem's fixed objective holds
        (:data:`JUSTIFICATION`).
    discarded_point_indices : tuple of int
        The discarded points.
    core : TrimDetails or None
        The trim core's record, when no point was added to it.

    """

    rounds: int
    discarded_violated: int
    epsilon: float
    beta: float
    n_decision: int
    n_points: int
    discarded_point_indices: tuple
    formulation: str
    core: Optional[TrimDetails] = None

    def to_json_dict(self):
        """Return the fields as ``details`` keys (the bound as ``violation_bound``)."""
        out = {} if self.core is None else self.core.to_json_dict()
        justified, justification = JUSTIFICATION[self.formulation]
        out.update({
            'rounds': self.rounds, 'discarded_violated': self.discarded_violated,
            'violation_bound': {'epsilon': self.epsilon, 'beta': self.beta,
                                'k': self.discarded_violated, 'd': self.n_decision,
                                'N': self.n_points, 'theorem': THEOREM,
                                'justified': justified, 'justification': justification},
            'discarded_point_indices': list(self.discarded_point_indices)})
        return out


def union_epsilon(n_samples, n_discarded, n_decision, beta=SCENARIO_BETA):
    """Return the bound for a ``k`` chosen after the fact: ``beta / (N + 1)`` for each ``k``."""
    return campi_garatti_epsilon(n_samples, n_discarded, n_decision,
                                 beta=beta / (int(n_samples) + 1))


def _grow(problem, core, keep):
    """Grow the kept set from the core; return ``(result, keep, rounds, grew)``."""
    V, W = problem.weights[2], problem.weights[3]
    result, rounds, grew = core, 0, False
    while rounds < SCENARIO_MAX_ROUNDS and not keep.all():
        rounds += 1
        outside = np.flatnonzero(~keep)
        margins = lyapunov_margins(result.K, result.Sigma, problem.A_all[outside],
                                   problem.B_all[outside], V, W)
        ranking = outside[np.argsort(-margins, kind='stable')]

        def attempt(count):
            trial = keep.copy()
            trial[ranking[:count]] = True
            return design_on_points(problem, trial, problem.stats)[0]

        added, grown = largest_feasible_prefix(attempt, 1, ranking.size)
        if added is None:
            break
        keep[ranking[:added]] = True
        result, grew = grown, True
    return result, keep, rounds, grew


def design(problem, strict):
    """Relax ``problem`` by sampling and discarding (the relaxation protocol)."""
    core, core_details = trim_core(problem)
    if not core.has_gain:
        core = replace(core, reason='scenario: no strictly feasible core (%s)' % core.reason)
        return replace(core, relaxation_report=relaxation_report(problem, strict, core.K,
                                                                 core_details))
    n_points = problem.n_points
    order = np.argsort(mahalanobis_depth(problem.points_X, problem.points_U, problem.stats.Gamma),
                       kind='stable')
    keep = np.zeros(n_points, dtype=bool)
    keep[order[:core_details.kept_points]] = True
    result, keep, rounds, grew = _grow(problem, core, keep)
    discarded = np.flatnonzero(~keep)
    V, W = problem.weights[2], problem.weights[3]
    margins = lyapunov_margins(result.K, result.Sigma, problem.A_all[discarded],
                               problem.B_all[discarded], V, W)
    violated = int(np.sum(margins < -problem.config.cert_tol))
    n_decision = decision_variable_count(problem.config.formulation, problem.X.shape[1],
                                         problem.U.shape[1])
    epsilon = union_epsilon(n_points, violated, n_decision)
    details = ScenarioDetails(rounds=rounds, discarded_violated=violated, epsilon=epsilon,
                              beta=SCENARIO_BETA, n_decision=n_decision, n_points=n_points,
                              discarded_point_indices=tuple(int(i) for i in discarded),
                              formulation=problem.config.formulation,
                              core=None if grew else core_details)
    result = judged_on_points(result, result.K, result.Sigma, problem.A_all, problem.B_all,
                              problem.weights, problem.config,
                              inclusion=inclusion_of(problem.model),
                              n_recorded=len(problem.X))
    return replace(result, discarded=int(discarded.size),
                   max_violation=float(max(0.0, -np.min(margins))) if violated else 0.0,
                   relaxation_report=relaxation_report(problem, strict, result.K, details))
