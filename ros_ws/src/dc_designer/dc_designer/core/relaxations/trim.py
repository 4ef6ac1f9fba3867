"""
The ``trim`` relaxation: keep the data's core, the shallowest points that admit a gain.

Trimming by data depth: keep the ``m`` points of smallest Mahalanobis depth
``z' Gamma_data^-1 z`` (``z = [x; u]``) and find by bisection the largest ``m`` for which the
strict problem on their hull is feasible (nested sets: feasibility is monotone). The gain and
its ``Sigma`` pass the certificate at the kept points. The gain is then judged at every
recorded point's model (:func:`dc_designer.core.design.judged_on_points`): certified if
``(K, Sigma)`` passes there too, otherwise uncertified with its Lyapunov coverage (designed
on part of the data, it usually fails at some of the rest). The DC regulariser uses the
moments of all the data, so the design conforms to the distribution the current gain
produced.
"""

from dataclasses import dataclass, replace

from dc_designer.core.design import (design_on_points, inclusion_of, judged_on_points,
                                     relaxation_report)
from dc_designer.core.moments import mahalanobis_depth
from dc_designer.core.results import without_gain
from dc_designer.core.scope import largest_feasible_prefix
import numpy as np

NAME = 'trim'


@dataclass(frozen=True)
class TrimDetails:
    """The trim relaxation's record: the depth radius of the core and its size."""

    depth_radius: float
    kept_points: int

    def to_json_dict(self):
        """Return the fields as ``details`` keys."""
        return {'depth_radius': self.depth_radius, 'kept_points': self.kept_points}


def trim_core(problem):
    """
    Return the strict design on the largest feasible core, and its details (or ``None``).

    Returns
    -------
    result : DesignResult
        The strict design on the core (its gain passes the certificate at the core's
        points), or without a gain (the reason says why).
    details : TrimDetails or None
        ``None`` when even the smallest core admits no strict gain.

    """
    depth = mahalanobis_depth(problem.points_X, problem.points_U, problem.stats.Gamma)
    order = np.argsort(depth, kind='stable')
    n_points = len(order)
    minimum = min(n_points, max(3, problem.X.shape[1] + problem.U.shape[1] + 1))

    def attempt(m):
        keep = np.zeros(n_points, dtype=bool)
        keep[order[:m]] = True
        return design_on_points(problem, keep, problem.stats)[0]

    kept, result = largest_feasible_prefix(attempt, minimum, n_points - 1)
    if kept is None:
        return without_gain(result, result.status, 'trim: even the %d shallowest points admit '
                            'no strict gain (%s)' % (minimum, result.reason)), None
    radius = float(np.sqrt(depth[order[kept - 1]]))
    return (replace(result, discarded=n_points - kept),
            TrimDetails(depth_radius=radius, kept_points=kept))


def design(problem, strict):
    """Relax ``problem`` by trimming to its core (the relaxation protocol)."""
    result, details = trim_core(problem)
    if result.has_gain:
        result = judged_on_points(result, result.K, result.Sigma, problem.A_all,
                                  problem.B_all, problem.weights, problem.config,
                                  inclusion=inclusion_of(problem.model),
                                  n_recorded=len(problem.X))
    return replace(result, relaxation_report=relaxation_report(problem, strict, result.K,
                                                               details))
