"""
What a given gain can claim on a data set: certificate, Lyapunov coverage, validation.

:func:`judge_gain` is ``design --gain K``: anyone can check a gain, theirs or the designer's,
on a recorded data file, by the same rules the designer applies to its own
(:mod:`dc_designer.core.evidence`). The certificate is searched for with the gain's own
Lyapunov matrix (:func:`dc_designer.core.scope.certify_gain_scope`) and must hold at every
recorded point's model; the validation rolls the model out from the recorded states.
"""

from dataclasses import dataclass
import time
from typing import Optional

from dc_common.jsonable import json_ready
from dc_designer.core.acceptance import AcceptanceConfig, validate_gain
from dc_designer.core.design import verdict_at_points
from dc_designer.core.evidence import LyapunovCoverage, Validation
from dc_designer.core.moments import check_data
from dc_designer.core.scope import certify_gain_scope
import numpy as np


@dataclass(frozen=True)
class GainJudgement:
    """
    The claims a fixed gain can make on a data set (``design --gain --json``).

    Attributes
    ----------
    K : ndarray
        The gain.
    certified : bool
        The certificate holds at every recorded point with the gain's own Lyapunov matrix.
    reason : str or None
        Why it is not certified.
    lyapunov_scope : LyapunovCoverage or None
        Its coverage, when it reaches the minimum.
    validation : Validation
        Its rollouts on the model.
    max_divergence : float
        The validation's threshold for a basis.
    n_points : int
        Recorded points.
    elapsed_s : float
        Wall time.

    """

    K: np.ndarray
    certified: bool
    reason: Optional[str]
    lyapunov_scope: Optional[LyapunovCoverage]
    validation: Validation
    max_divergence: float
    n_points: int
    elapsed_s: float

    @property
    def basis(self):
        """Return ``'certificate'``, ``'validation'`` or ``'none'``."""
        if self.certified:
            return 'certificate'
        return 'validation' if self.validation.passes(self.max_divergence) else 'none'

    def to_json_dict(self):
        """Return the JSON object of ``design --gain --json``."""
        return json_ready({
            'K': self.K, 'basis': self.basis, 'certified': bool(self.certified),
            'reason': self.reason,
            'lyapunov_scope': (None if self.lyapunov_scope is None else
                               self.lyapunov_scope.to_json_dict()),
            'validation': self.validation.to_json_dict(),
            'max_divergence': float(self.max_divergence), 'n_points': int(self.n_points),
            'elapsed_s': float(self.elapsed_s)})


def judge_gain(K, X, U, model, config, validation=None, seed=0):
    """
    Judge the fixed gain ``K`` on the recorded pairs ``X, U``.

    Parameters
    ----------
    K : array_like, shape (n_u, n_x)
        The gain (``u = K x + v``).
    X, U : array_like
        The recorded pairs; their models (``model.jacobians``) are the points judged.
    model : PlantModel
        The Jacobians and the rollouts' dynamics and noise.
    config : DesignConfig
        Weights, tolerance, margin, ``coverage_min``, ``max_divergence``.
    validation : AcceptanceConfig, optional
        Rollouts, horizon, bound, start states (default: the acceptance test's).
    seed : int
        Seed of the validation's draws.

    Returns
    -------
    GainJudgement

    Raises
    ------
    ValueError
        A gain of the wrong shape or not finite, or bad data.

    """
    started = time.perf_counter()
    X, U = check_data(X, U, min_samples=1)
    K = np.asarray(K, dtype=float)
    if K.size != model.n_u * model.n_x or not np.all(np.isfinite(K)):
        raise ValueError('K: expected %d finite numbers (n_u x n_x) but found %s'
                         % (model.n_u * model.n_x, np.array2string(K.ravel())))
    K = K.reshape(model.n_u, model.n_x)
    A_all, B_all = model.jacobians(X, U)
    weights = config.weights(model)
    scope = certify_gain_scope(K, A_all, B_all, weights, config)
    if scope is None:
        certified, coverage = False, None
        reason = ('no common Lyapunov matrix at %.0f %% of the recorded points (the fewest '
                  'reported)' % (100 * config.coverage_min))
    else:
        certificate, certified, coverage = verdict_at_points(K, scope.Sigma, A_all, B_all,
                                                             weights, config)
        reason = certificate.reason
    checked = validate_gain(model, K, X, validation or AcceptanceConfig(), seed)
    return GainJudgement(K=K, certified=certified, reason=reason, lyapunov_scope=coverage,
                         validation=checked, max_divergence=config.max_divergence,
                         n_points=len(X), elapsed_s=time.perf_counter() - started)
