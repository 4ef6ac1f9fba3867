"""
The ``soft`` relaxation: soft vertex LMIs for the gain, then its Lyapunov coverage.

One slack ``s_i >= 0`` per hull vertex, added as ``s_i I`` to the ``Sigma - W`` block of its
LMI (with ``Sigma >= W``, which every strictly feasible ``Sigma`` meets), and the
exact-penalty term ``rho * sum(s_i)`` in the objective, ``rho = SOFT_PENALTY * (tr Q + tr
R)``: the slack has the units of a covariance, and one unit of it costs 100 times the scale
of the LQR objective (``docs/results/relaxations.md`` has the measurements behind the
number). The soft solution's own ``Sigma`` then violates every vertex when the hull is far
from quadratically stabilisable (the slack is spread over all of them), so the gain's own
Lyapunov matrix is searched for on the longest prefix of the recorded points, ranked by
closed-loop spectral radius, whose hull admits one
(:func:`dc_designer.core.scope.certify_gain_scope`), and the gain is judged with it at every
recorded point (:func:`dc_designer.core.design.judged_on_points`): certified only if that
holds at all of them; otherwise it is returned uncertified with its coverage (shown from
``coverage_min`` up), and only a validation can stand behind it.
"""

from dataclasses import dataclass, replace
from typing import Optional

from dc_designer.core.certificate import lyapunov_margins
from dc_designer.core.design import (inclusion_of, judged_on_points, relaxation_report,
                                     solve_vertices, unsolved_reason)
from dc_designer.core.moments import design_covariance, jeffreys_divergence
from dc_designer.core.results import DesignResult, failed_design, Timings
from dc_designer.core.scope import certify_gain_scope
import numpy as np

NAME = 'soft'
SOFT_PENALTY = 100.0


@dataclass(frozen=True)
class SoftDetails:
    """
    The soft relaxation's record (``details`` of ``design --json``).

    Attributes
    ----------
    violated_vertices : int
        Soft-problem vertices whose LMI the soft gain and its ``Sigma`` violate.
    vertex_violation : list of float
        Per vertex, that violation relative to ``||Sigma||`` (0 where it holds).
    slack_rel : list of float
        Per vertex, the slack relative to ``||Sigma||``.
    scope_point_count : int or None
        Points of the prefix the gain's Lyapunov matrix was found on (``None``: none was).

    """

    violated_vertices: int
    vertex_violation: tuple
    slack_rel: tuple
    scope_point_count: Optional[int] = None

    def to_json_dict(self):
        """Return the fields as ``details`` keys (``scope_point_count`` only when set)."""
        out = {'violated_vertices': self.violated_vertices,
               'vertex_violation': list(self.vertex_violation),
               'slack_rel': list(self.slack_rel)}
        if self.scope_point_count is not None:
            out['scope_point_count'] = self.scope_point_count
        return out


@dataclass(frozen=True)
class SoftSolution:
    """The soft problem's solution: its design figures, the raw gain and the slacks."""

    result: DesignResult
    K: Optional[np.ndarray]
    slacks_rel: Optional[np.ndarray]


def solve_soft(A, B, stats, weights, config, started):
    """
    Solve the soft problem on vertices ``A, B``.

    Returns
    -------
    SoftSolution
        ``result`` has status ``'optimal'`` and no gain yet (it is certified by
        :func:`design`), or the solver's status and the reason; ``K`` and ``slacks_rel``
        (slack over ``||Sigma||``) for an optimal solve.

    """
    Q, R, V = weights[0], weights[1], weights[2]
    scale = SOFT_PENALTY if config.soft_penalty is None else float(config.soft_penalty)
    solution = solve_vertices(A, B, stats, weights, config,
                              slack_penalty=scale * float(np.trace(Q) + np.trace(R)))
    common = {'n_samples': stats.n_samples, 'n_vertices': A.shape[0],
              'Gamma_data': stats.Gamma, 'solver': solution.stats, 'Sigma': solution.Sigma,
              'objective': solution.objective,
              'timings': Timings(build_s=solution.setup_time_s, solve_s=solution.solve_time_s)}
    if solution.status != 'optimal':
        return SoftSolution(failed_design(config, solution.status, unsolved_reason(
            solution, config, A.shape[0]), started, **common), None, None)
    K = solution.L @ np.linalg.inv(solution.Sigma)
    Gamma_des = design_covariance(solution.Sigma, K, V)
    result = failed_design(config, 'optimal', 'soft solution, not yet certified', **common)
    result = replace(result, Gamma_des=Gamma_des,
                     divergence=jeffreys_divergence(stats.Gamma, Gamma_des))
    return SoftSolution(result, K, solution.slacks / np.linalg.norm(solution.Sigma, 2))


def design(problem, strict):
    """Relax ``problem`` with soft LMIs on the full hull (the relaxation protocol)."""
    indices = problem.hull_indices
    A, B = problem.A_all[indices], problem.B_all[indices]
    soft = solve_soft(A, B, problem.stats, problem.weights, problem.config, problem.started)
    result = replace(soft.result, vertex_indices=indices)
    if soft.K is None or result.Sigma is None:
        return replace(result, relaxation_report=relaxation_report(problem, strict, None, None))
    V, W = problem.weights[2], problem.weights[3]
    tol = problem.config.cert_tol
    margins = lyapunov_margins(soft.K, result.Sigma, A, B, V, W)
    max_violation = float(max(0.0, -np.min(margins))) if np.min(margins) < -tol else 0.0
    violated = int(np.sum(margins < -tol))
    details = SoftDetails(violated_vertices=violated,
                          vertex_violation=tuple(float(max(0.0, -m)) for m in margins),
                          slack_rel=tuple(float(value) for value in soft.slacks_rel))
    result = replace(result, max_violation=max_violation)
    gain_scope = certify_gain_scope(soft.K, problem.A_all, problem.B_all, problem.weights,
                                    problem.config)
    # Without a prefix of its own, the gain is judged with the soft problem's Sigma.
    Sigma = result.Sigma if gain_scope is None else gain_scope.Sigma
    judged = judged_on_points(result, soft.K, Sigma, problem.A_all, problem.B_all,
                              problem.weights, problem.config,
                              inclusion=inclusion_of(problem.model),
                              n_recorded=len(problem.X))
    if gain_scope is not None:
        details = replace(details, scope_point_count=int(gain_scope.points.size))
    # Soft LMIs keep every vertex: nothing is discarded.
    return replace(judged, discarded=0,
                   relaxation_report=relaxation_report(problem, strict, soft.K, details))
